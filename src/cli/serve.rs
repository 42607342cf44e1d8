//! `navd serve`: run the navigation service until SIGINT or SIGTERM, with
//! its settings from a TOML file (`--config`) and the flags, which win.
//! Its logging, runtime and signal handling serve `navd router` too.

use std::path::PathBuf;

use anyhow::Context;
use serde::de::{DeserializeOwned, IntoDeserializer};
use tracing_subscriber::EnvFilter;

use super::zenoh_args::ZenohArgs;
use crate::primitive::Repertoire;
use crate::service;
use crate::service::config::{LimitSettings, PlannerSettings, Settings};
use crate::supervisor::Composition;

/// Arguments of `navd serve`. Each flag overrides the `--config` file's key
/// of the same name; the defaults apply where neither gives one.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A TOML settings file (see navd.example.toml); flags override its keys.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Key prefix of every key [default: gracenav].
    #[arg(long)]
    prefix: Option<String>,
    /// The map to plan on (shapes or ROS map_server YAML) [default: maps/lab.yaml].
    #[arg(long, value_name = "FILE")]
    map: Option<PathBuf>,
    /// The task database (SQLite), so tasks survive a restart [default: none, tasks are kept in memory].
    #[arg(long, value_name = "FILE")]
    db: Option<PathBuf>,
    /// Record every key of the prefix (poses, switches, references, events, map versions) into this MCAP file, finished on SIGINT or SIGTERM [default: none].
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Serve a live view to Foxglove on this address (Foxglove: Open connection, ws://ADDR): every key of the prefix and the map, robots, funnels and obstacles in Foxglove's own schemas [default: none].
    #[arg(long, value_name = "HOST:PORT")]
    foxglove: Option<std::net::SocketAddr>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// The palette file (default: $GRACENAV_CACHE/palette.json or
    /// ~/.cache/gracenav/palette.json; palette-stop_and_go.json beside it
    /// for the stop_and_go repertoire).
    #[arg(long, value_name = "FILE")]
    cache: Option<PathBuf>,
    /// The primitives of the palette: graceful, or the stop_and_go baseline
    /// (hold and rest→rest moves only) [default: graceful].
    #[arg(long, value_name = "R", value_parser = snake_case::<Repertoire>)]
    repertoire: Option<Repertoire>,
    /// How supervisors compose policies: graceful (the gracefully prepares
    /// graph), or the prepares baseline (a cheaper policy started as soon
    /// as its start domain holds the state) [default: graceful].
    #[arg(long, value_name = "C", value_parser = snake_case::<Composition>)]
    composition: Option<Composition>,
    /// Spacing of the reference samples in each policy switch (s) [default: 0.05].
    #[arg(long, value_name = "S")]
    reference_period: Option<f64>,
    /// Seconds without a pose before a running task pauses and its robot is
    /// told to balance [default: 0.5].
    #[arg(long, value_name = "S")]
    pose_timeout: Option<f64>,
}

impl Args {
    /// The settings the flags give, to lay over the file's.
    fn settings(&self) -> Settings {
        Settings {
            prefix: self.prefix.clone(),
            map: self.map.clone(),
            palette_cache: self.cache.clone(),
            database: self.db.clone(),
            record: self.record.clone(),
            foxglove: self.foxglove,
            reference_period: self.reference_period,
            planner: PlannerSettings {
                repertoire: self.repertoire,
                composition: self.composition,
            },
            limits: LimitSettings {
                pose_timeout: self.pose_timeout,
                ..LimitSettings::default()
            },
            zenoh: self.zenoh.settings(),
            obstacles: Default::default(),
        }
    }

    /// The service configuration: defaults < `--config` file < flags.
    fn resolve(&self) -> anyhow::Result<service::ServiceConfig> {
        let file = match &self.config {
            Some(path) => Settings::from_file(path)?,
            None => Settings::default(),
        };
        self.settings().over(file).resolve()
    }
}

/// A flag's value as the TOML file spells it (a snake_case variant name),
/// so the file and the flags take the same words and refuse others alike.
fn snake_case<T: DeserializeOwned>(text: &str) -> Result<T, String> {
    T::deserialize(text.into_deserializer()).map_err(|e: serde::de::value::Error| e.to_string())
}

/// Run `navd serve` on a multi-thread runtime (zenoh needs one).
pub fn run(args: Args) -> anyhow::Result<()> {
    init_logging();
    let config = args.resolve()?;
    runtime()?.block_on(service::run(config, shutdown_signal()))
}

/// Logs to stderr, `info` unless RUST_LOG says otherwise.
pub(super) fn init_logging() {
    // zenoh's own info logs are noise for an operator.
    init_logging_at("info,zenoh=warn");
}

/// Logs to stderr, filtered by `default` unless RUST_LOG says otherwise.
pub(super) fn init_logging_at(default: &str) {
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    // A second init (tests calling run twice) keeps the first subscriber.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal, not for log files.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

/// A multi-thread tokio runtime: zenoh panics on a current-thread one.
pub(super) fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")
}

/// Resolves on the first SIGINT or SIGTERM.
pub(super) async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = interrupt => {}
                    _ = term.recv() => {}
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot watch SIGTERM; SIGINT still stops navd");
                let _ = interrupt.await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = interrupt.await;
    }
    tracing::info!("shutdown signal received");
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        serve: Args,
    }

    fn resolve(args: &[&str]) -> anyhow::Result<service::ServiceConfig> {
        let cli = Cli::try_parse_from(std::iter::once("serve").chain(args.iter().copied()))?;
        cli.serve.resolve()
    }

    #[test]
    fn flags_override_the_config_file() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("navd.toml");
        std::fs::write(
            &file,
            "prefix = \"from-file\"\ndatabase = \"tasks.sqlite\"\n[zenoh]\nlisten = [\"tcp/127.0.0.1:7001\"]\n",
        )
        .unwrap();
        let file = file.to_str().unwrap();
        let c = resolve(&["--config", file]).unwrap();
        assert_eq!(c.prefix, "from-file");
        assert_eq!(c.listen, ["tcp/127.0.0.1:7001"]);
        assert_eq!(c.database, Some(dir.path().join("tasks.sqlite")));
        let c = resolve(&[
            "--config",
            file,
            "--prefix",
            "from-flag",
            "--listen",
            "tcp/127.0.0.1:7009",
            "--db",
            "other.sqlite",
        ])
        .unwrap();
        assert_eq!(c.prefix, "from-flag");
        assert_eq!(c.listen, ["tcp/127.0.0.1:7009"]);
        assert_eq!(
            c.database,
            Some(PathBuf::from("other.sqlite")),
            "a flag's path is the working directory's"
        );
    }

    #[test]
    fn no_flags_and_no_file_are_the_defaults() {
        let c = resolve(&[]).unwrap();
        assert_eq!(c.listen, ["tcp/127.0.0.1:7447"]);
        assert_eq!(c.mode, service::Mode::Peer);
        assert_eq!(c.database, None);
        assert_eq!(c.pose_timeout, 0.5);
    }

    #[test]
    fn the_pose_timeout_flag_overrides_the_file_and_is_checked() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("navd.toml");
        std::fs::write(&file, "[limits]\npose_timeout = 2.0\n").unwrap();
        let file = file.to_str().unwrap();
        assert_eq!(resolve(&["--config", file]).unwrap().pose_timeout, 2.0);
        let c = resolve(&["--config", file, "--pose-timeout", "0.3"]).unwrap();
        assert_eq!(c.pose_timeout, 0.3);
        let e = format!("{:#}", resolve(&["--pose-timeout", "0.001"]).unwrap_err());
        assert!(e.contains("pose_timeout"), "{e}");
    }

    #[test]
    fn the_planner_flags_override_the_file_and_refuse_unknown_words() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("navd.toml");
        std::fs::write(&file, "[planner]\ncomposition = \"prepares\"\n").unwrap();
        let file = file.to_str().unwrap();
        let c = resolve(&["--config", file, "--repertoire", "stop_and_go"]).unwrap();
        assert_eq!(
            (c.repertoire, c.composition),
            (Repertoire::StopAndGo, Composition::Prepares)
        );
        let c = resolve(&["--config", file, "--composition", "graceful"]).unwrap();
        assert_eq!(
            (c.repertoire, c.composition),
            (Repertoire::Graceful, Composition::Graceful)
        );
        let e = resolve(&["--repertoire", "stop-and-go"]).unwrap_err().to_string();
        assert!(
            e.contains("--repertoire") && e.contains("`graceful` or `stop_and_go`"),
            "{e}"
        );
        let e = resolve(&["--composition", "sequential"]).unwrap_err().to_string();
        assert!(e.contains("`graceful` or `prepares`"), "{e}");
    }

    #[test]
    fn a_bad_flag_endpoint_and_a_missing_file_are_reported() {
        let e = format!("{:#}", resolve(&["--connect", "no-protocol"]).unwrap_err());
        assert!(e.contains("no-protocol"), "{e}");
        let e = format!(
            "{:#}",
            resolve(&["--config", "/nonexistent/navd.toml"]).unwrap_err()
        );
        assert!(e.contains("/nonexistent/navd.toml"), "{e}");
    }
}
