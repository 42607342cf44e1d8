//! The `navd` command line: one subcommand per stage or job, each a thin
//! layer that reads files, calls the core and prints what it returns.

mod baselines;
mod bench;
mod coverage;
pub(crate) mod demo;
mod fleet;
mod latency;
mod library;
mod palette;
mod record;
mod replay;
mod router;
mod serve;
mod walk;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::{Parser, Subcommand};

use crate::graph::Graph;
use crate::library::Library;
use crate::palette::cache::{self, Origin};
use crate::palette::{Palette, PaletteParams};
use crate::tree::{Goal, Tree};

pub use demo::surveillance_patrol;

/// gracenav's navigation service and offline tools.
#[derive(Debug, Parser)]
#[command(name = "navd", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Build (or load) and verify the motion policy palette.
    Palette(palette::Args),
    /// Place the palette on a map: library, graphs and a tree to one goal.
    Library(library::Args),
    /// Measure the offline stages (medians) beside the paper and scipy.
    Bench(bench::Args),
    /// How much of a map navd serves: seeded servable pairs, the offline closed loop, pushes.
    Coverage(coverage::Args),
    /// Run the navigation service: serve tasks to robots over Zenoh.
    Serve(serve::Args),
    /// Run a Zenoh router for a site: navd, robots and clients join it as clients.
    Router(router::Args),
    /// Record every key of a deployment (poses, switches, references, events, map versions) into an MCAP file, until SIGINT or SIGTERM.
    Record(record::Args),
    /// Publish an MCAP recording back onto Zenoh, on its keys and at its pace.
    Replay(replay::Args),
    /// Measure pose → switch latency through Zenoh on loopback beside a raw Zenoh ping-pong.
    Latency(latency::Args),
    /// How many robots one navd carries: N synthetic robots at 100 Hz against a navd process (CPU, RSS, latency, late switches).
    FleetBench(fleet::Args),
    /// The paper's experiments end to end: navd, simulated robots, figures, a recording (demo.mcap).
    Demo(demo::Args),
    /// Graceful navigation against the prepares-only and stop-and-go baselines, end to end.
    Baselines(baselines::Args),
    /// An obstacle source: a person walking back and forth along waypoints, put on {p}/obstacles/{source} 10 times a second.
    Walk(walk::Args),
}

/// Parse the arguments and run the subcommand; errors go to stderr.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Palette(args) => palette::run(args),
        Command::Library(args) => library::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Coverage(args) => coverage::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Router(args) => router::run(args),
        Command::Record(args) => record::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Baselines(args) => baselines::run(args),
        Command::Latency(args) => latency::run(args),
        Command::FleetBench(args) => fleet::run(args),
        Command::Walk(args) => walk::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // The reader of a report stopped early (`navd palette | head`): the
        // report ends there, as any Unix tool's does.
        Err(e) if is_broken_pipe(&e) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("navd: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn is_broken_pipe(e: &anyhow::Error) -> bool {
    e.chain()
        .filter_map(|c| c.downcast_ref::<std::io::Error>())
        .any(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
}

/// Standard output for a report: write to it with `writeln!(…)?`, not
/// `println!`, which panics when the reader has gone ([`main`] ends
/// quietly instead).
fn stdout() -> std::io::StdoutLock<'static> {
    std::io::stdout().lock()
}

/// Where the palette comes from, for every subcommand that needs one.
#[derive(Debug, clap::Args)]
pub struct PaletteArgs {
    /// The palette file (default: $GRACENAV_CACHE/palette.json or ~/.cache/gracenav/palette.json).
    #[arg(long, value_name = "FILE")]
    cache: Option<PathBuf>,
    /// Rebuild the palette even if the file holds a valid one.
    #[arg(long)]
    rebuild: bool,
}

impl PaletteArgs {
    /// The default palette, from the cache file or built (and saved).
    pub fn load(&self) -> anyhow::Result<Arc<Palette>> {
        Ok(Arc::new(self.load_with_origin()?.0))
    }

    fn load_with_origin(&self) -> anyhow::Result<(Palette, f64, Origin, PathBuf)> {
        let path = self.cache.clone().unwrap_or_else(cache::default_path);
        let (palette, secs, origin) = cache::load_or_build(&path, &PaletteParams::default(), self.rebuild)
            .map_err(|e| anyhow::anyhow!(e))?;
        if let Origin::Built(Some(why)) = &origin {
            eprintln!("navd: rebuilt the palette: {why}");
        }
        Ok((palette, secs, origin, path))
    }
}

/// `X,Y` (a point goal) or `X,Y,VX,VY` (a moving goal).
pub fn parse_goal(text: &str) -> Result<Goal, String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    if v.iter().any(|x| !x.is_finite()) {
        return Err("goal coordinates must be finite".into());
    }
    match v[..] {
        [x, y] => Ok(Goal::Point([x, y])),
        [x, y, vx, vy] => Ok(Goal::Moving([x, y, vx, vy])),
        _ => Err(format!("expected X,Y or X,Y,VX,VY, got {} numbers", v.len())),
    }
}

/// Heap bytes of library (placed policies and start index), graph and one
/// tree, per library policy.
pub fn bytes_per_policy(library: &Library, graph: &Graph, tree: &Tree) -> f64 {
    (library.bytes() + graph.bytes() + tree.bytes()) as f64 / library.len().max(1) as f64
}

/// `tcp/127.0.0.1:{port}`: the loopback endpoints of the benches and the
/// demo, which take a base `--port`.
fn loopback(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A loopback peer listening on `listen` and connecting to `connect`,
/// configured as navd configures its own session.
fn loopback_peer(listen: u16, connect: Option<u16>) -> anyhow::Result<zenoh::Config> {
    crate::service::config::ZenohConfig {
        listen: Some(vec![loopback(listen)]),
        connect: Some(connect.map(loopback).into_iter().collect()),
        ..Default::default()
    }
    .session()
}
