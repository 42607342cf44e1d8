//! The `simbot` command line: flags → [`Config`] and a Zenoh session
//! configured as navd configures its own (multicast scouting off, explicit
//! endpoints), then [`run`] until SIGINT, SIGTERM or `--duration`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use gracenav_link::ZenohArgs;
use gracenav_proto::{Keys, RobotId};
use tracing_subscriber::EnvFilter;

use super::{run, Config, Noise, Summary};
use crate::sim::{Disturbance, Drag};

/// A simulated ballbot that follows navd's policy switches over Zenoh.
///
/// Prints a JSON summary line on stdout when it stops; logs go to stderr.
#[derive(Debug, Parser)]
#[command(name = "simbot", version, about, allow_negative_numbers = true)]
pub struct Args {
    /// The robot it plays.
    #[arg(long, default_value = "bb1")]
    robot: RobotId,
    /// Where it stands at first, upright and at rest, as X,Y (m).
    #[arg(long, value_name = "X,Y", value_parser = parse_pair, allow_hyphen_values = true)]
    start: [f64; 2],
    /// Key prefix of every key.
    #[arg(long, default_value = gracenav_proto::keys::DEFAULT_PREFIX)]
    prefix: String,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// When to push the robot (simulated s).
    #[arg(long, value_name = "T", requires = "push")]
    push_at: Option<f64>,
    /// The velocity the push adds to the ball, as VX,VY (m/s).
    #[arg(long, value_name = "VX,VY", requires = "push_at", value_parser = parse_pair, allow_hyphen_values = true)]
    push: Option<[f64; 2]>,
    /// When to pick the robot up and drag it (simulated s).
    #[arg(long, value_name = "T", requires_all = ["drag_to", "drag_for"])]
    drag_at: Option<f64>,
    /// Where to carry it, as X,Y (m); it is left there upright and at rest.
    #[arg(long, value_name = "X,Y", requires = "drag_at", value_parser = parse_pair, allow_hyphen_values = true)]
    drag_to: Option<[f64; 2]>,
    /// How long the drag lasts (s).
    #[arg(long, value_name = "S", requires = "drag_at")]
    drag_for: Option<f64>,
    /// Standard deviation of the noise on the published x and y (m).
    #[arg(long, value_name = "M", default_value_t = 0.0)]
    noise_pos: f64,
    /// Standard deviation of the noise on the published ẋ and ẏ (m/s).
    #[arg(long, value_name = "M/S", default_value_t = 0.0)]
    noise_vel: f64,
    /// Seed of the measurement noise.
    #[arg(long, value_name = "N", default_value_t = 1)]
    seed: u64,
    /// Delay added to every published pose (ms).
    #[arg(long, value_name = "MS", default_value_t = 0)]
    latency_ms: u64,
    /// Write a JSON line per pose period to FILE.
    #[arg(long, value_name = "FILE")]
    log: Option<PathBuf>,
    /// Stop after S seconds of simulated time (default: run until SIGINT or SIGTERM).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
}

impl Args {
    /// The simbot these flags describe.
    pub fn config(&self) -> anyhow::Result<Config> {
        let keys = Keys::new(&self.prefix).with_context(|| format!("--prefix {:?}", self.prefix))?;
        let finite = |name: &str, v: Option<f64>| match v {
            Some(v) if !v.is_finite() || v < 0.0 => Err(anyhow::anyhow!("{name} must be ≥ 0, got {v}")),
            _ => Ok(()),
        };
        finite("--push-at", self.push_at)?;
        finite("--drag-at", self.drag_at)?;
        finite("--duration", self.duration)?;
        anyhow::ensure!(
            self.drag_for.is_none_or(|d| d.is_finite() && d > 0.0),
            "--drag-for must be positive"
        );
        let push = self
            .push_at
            .zip(self.push)
            .map(|(at, velocity)| Disturbance::Push { at, velocity });
        let drag = match (self.drag_at, self.drag_to, self.drag_for) {
            (Some(start), Some(to), Some(duration)) => Some(Disturbance::Drag(Drag { start, duration, to })),
            _ => None,
        };
        Ok(Config {
            disturbances: push.into_iter().chain(drag).collect(),
            noise: Noise {
                pos: self.noise_pos,
                vel: self.noise_vel,
                seed: self.seed,
            },
            latency: Duration::from_millis(self.latency_ms),
            log: self.log.clone(),
            duration: self.duration,
            ..Config::new(self.robot.clone(), keys, self.start)
        })
    }

    /// The Zenoh configuration: a client listens nowhere.
    pub fn zenoh_config(&self) -> anyhow::Result<zenoh::Config> {
        self.zenoh.participant_config()
    }
}

/// `X,Y`: two finite numbers.
fn parse_pair(text: &str) -> Result<[f64; 2], String> {
    let v: Vec<f64> = text
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    match v[..] {
        [x, y] if x.is_finite() && y.is_finite() => Ok([x, y]),
        [_, _] => Err("the numbers must be finite".into()),
        _ => Err(format!("expected X,Y, got {} numbers", v.len())),
    }
}

/// Parse the flags, run, print the summary; errors go to stderr.
pub fn main() -> ExitCode {
    let args = Args::parse();
    // RUST_LOG overrides; zenoh's own info logs are noise here.
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run_args(&args).and_then(|summary| Ok(serde_json::to_string(&summary)?)) {
        Ok(line) => {
            println!("{line}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("simbot: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run_args(args: &Args) -> anyhow::Result<Summary> {
    let config = args.config()?;
    let zenoh_config = args.zenoh_config()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(async {
        let session = zenoh::open(zenoh_config)
            .await
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| {
                format!(
                    "opening a zenoh session to {:?}",
                    args.zenoh.participant_connect()
                )
            })?;
        let summary = run(session.clone(), config, shutdown_signal()).await;
        session.close().await.map_err(|e| anyhow::anyhow!(e))?;
        summary
    })
}

/// Resolves on the first SIGINT or, on unix, SIGTERM.
async fn shutdown_signal() {
    #[cfg(unix)]
    if let Ok(mut term) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
        return;
    }
    let _ = tokio::signal::ctrl_c().await;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(args: &[&str]) -> Result<Args, clap::Error> {
        Args::try_parse_from(["simbot"].iter().chain(args))
    }

    #[test]
    fn the_flags_become_a_config_with_its_disturbances() {
        let args = parse(&[
            "--robot",
            "bb2",
            "--start",
            "0.5,1",
            "--prefix",
            "site/gn",
            "--push-at",
            "2",
            "--push",
            "-0.3,0.1",
            "--drag-at",
            "4.0",
            "--drag-to",
            "1.6,1.1",
            "--drag-for",
            "1.5",
            "--noise-pos",
            "0.01",
            "--latency-ms",
            "20",
            "--duration",
            "30",
        ])
        .unwrap();
        let c = args.config().unwrap();
        assert_eq!(c.robot.as_str(), "bb2");
        assert_eq!(c.keys.prefix(), "site/gn");
        assert_eq!(c.start, [0.5, 1.0]);
        assert_eq!(
            c.disturbances,
            [
                Disturbance::Push {
                    at: 2.0,
                    velocity: [-0.3, 0.1]
                },
                Disturbance::Drag(Drag {
                    start: 4.0,
                    duration: 1.5,
                    to: [1.6, 1.1]
                }),
            ]
        );
        assert_eq!((c.noise.pos, c.noise.vel), (0.01, 0.0));
        assert_eq!(c.latency, Duration::from_millis(20));
        assert_eq!(c.duration, Some(30.0));
        args.zenoh_config().unwrap();
    }

    #[test]
    fn incomplete_or_bad_flags_are_refused() {
        assert!(parse(&[]).is_err(), "--start is required");
        assert!(parse(&["--start", "1"]).is_err());
        assert!(
            parse(&["--start", "1,2", "--push-at", "1"]).is_err(),
            "a push needs its velocity"
        );
        assert!(parse(&["--start", "1,2", "--drag-at", "1", "--drag-to", "2,2"]).is_err());
        assert!(parse(&["--start", "1,inf"]).is_err());
        let bad = |args: &[&str]| parse(args).unwrap().config().is_err();
        assert!(bad(&["--start", "1,2", "--prefix", "a/*"]));
        assert!(bad(&["--start", "1,2", "--duration", "-1"]));
        assert!(bad(&[
            "--start",
            "1,2",
            "--drag-at",
            "1",
            "--drag-to",
            "2,2",
            "--drag-for",
            "0"
        ]));
    }
}
