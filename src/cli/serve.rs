//! `navd serve`: run the navigation service until SIGINT or SIGTERM, with
//! its settings from a TOML file (`--config`) and the flags, which win.
//! Its logging, runtime and signal handling serve `navd router` too.

use std::path::PathBuf;

use anyhow::Context;
use figment::providers::Serialized;
use figment::Figment;
use gracenav_link::ZenohArgs;
use serde::de::{DeserializeOwned, IntoDeserializer};
use serde::Serialize;
use tracing_subscriber::EnvFilter;

use crate::primitive::Repertoire;
use crate::service;
use crate::service::ServiceConfig;
use crate::supervisor::Composition;

/// Arguments of `navd serve`. Each flag overrides the `--config` file's key
/// of the same name; [`ServiceConfig::default`] applies where neither gives
/// one (navd.example.toml shows every default; `--print-config` prints the
/// configuration in effect).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A TOML settings file (see navd.example.toml, which shows every
    /// default); flags override its keys.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the configuration in effect (defaults, file and flags) as TOML,
    /// and exit.
    #[arg(long)]
    print_config: bool,
    /// Key prefix of every key (`prefix`).
    #[arg(long)]
    prefix: Option<String>,
    /// The map to plan on, shapes or ROS map_server YAML (`map`).
    #[arg(long, value_name = "FILE")]
    map: Option<PathBuf>,
    /// The task database (SQLite), so tasks survive a restart (`database`;
    /// none by default: tasks are kept in memory).
    #[arg(long, value_name = "FILE")]
    db: Option<PathBuf>,
    /// Record every key of the prefix (poses, switches, references, events, map versions) into this MCAP file, finished on SIGINT or SIGTERM (`record`).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Serve a live view to Foxglove on this address (Foxglove: Open connection, ws://ADDR): every key of the prefix and the map, robots, funnels and obstacles in Foxglove's own schemas (`foxglove`).
    #[arg(long, value_name = "HOST:PORT")]
    foxglove: Option<std::net::SocketAddr>,
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// The palette file (`palette_cache`; by default
    /// $GRACENAV_CACHE/palette.json or ~/.cache/gracenav/palette.json,
    /// palette-stop_and_go.json beside it for the stop_and_go repertoire).
    #[arg(long, value_name = "FILE")]
    cache: Option<PathBuf>,
    /// The primitives of the palette: graceful, or the stop_and_go baseline
    /// (hold and rest→rest moves only) (`[planner] repertoire`).
    #[arg(long, value_name = "R", value_parser = snake_case::<Repertoire>)]
    repertoire: Option<Repertoire>,
    /// How supervisors compose policies: graceful (the gracefully prepares
    /// graph), or the prepares baseline (a cheaper policy started as soon
    /// as its start domain holds the state) (`[planner] composition`).
    #[arg(long, value_name = "C", value_parser = snake_case::<Composition>)]
    composition: Option<Composition>,
    /// Spacing of the reference samples in each policy switch, s (`reference_period`).
    #[arg(long, value_name = "S")]
    reference_period: Option<f64>,
    /// Seconds without a pose before a running task pauses and its robot is
    /// told to balance (`[limits] pose_timeout`).
    #[arg(long, value_name = "S")]
    pose_timeout: Option<f64>,
}

impl Args {
    /// The keys the flags give, to lay over the file's.
    fn flags(&self) -> Figment {
        let flags = Figment::new()
            .merge(given("prefix", &self.prefix))
            .merge(given("map", &self.map))
            .merge(given("database", &self.db))
            .merge(given("record", &self.record))
            .merge(given("foxglove", &self.foxglove))
            .merge(given("palette_cache", &self.cache))
            .merge(given("planner.repertoire", &self.repertoire))
            .merge(given("planner.composition", &self.composition))
            .merge(given("reference_period", &self.reference_period))
            .merge(given("limits.pose_timeout", &self.pose_timeout));
        let z = &self.zenoh;
        let list = |v: &Vec<String>| (!v.is_empty()).then(|| v.clone());
        flags
            .merge(given("zenoh.mode", &z.mode))
            .merge(given("zenoh.listen", &list(&z.listen)))
            .merge(given("zenoh.connect", &list(&z.connect)))
            .merge(given("zenoh.config", &z.zenoh_config))
    }

    /// The service configuration: defaults < `--config` file < flags.
    fn resolve(&self) -> anyhow::Result<ServiceConfig> {
        ServiceConfig::layered(self.config.as_deref(), self.flags())
    }
}

/// The key `key` set to `value` if the flag was given, else nothing.
fn given<T: Serialize>(key: &str, value: &Option<T>) -> Figment {
    match value {
        Some(value) => Figment::from(Serialized::default(key, value)),
        None => Figment::new(),
    }
}

/// A flag's value as the TOML file spells it (a snake_case variant name),
/// so the file and the flags take the same words and refuse others alike.
fn snake_case<T: DeserializeOwned>(text: &str) -> Result<T, String> {
    T::deserialize(text.into_deserializer()).map_err(|e: serde::de::value::Error| e.to_string())
}

/// Run `navd serve` on a multi-thread runtime (zenoh needs one).
pub fn run(args: Args) -> anyhow::Result<()> {
    let config = args.resolve()?;
    if args.print_config {
        print!(
            "{}",
            toml::to_string(&config).context("printing the configuration")?
        );
        return Ok(());
    }
    init_logging();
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
        assert_eq!(c.zenoh.listen(), ["tcp/127.0.0.1:7001"]);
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
        assert_eq!(c.zenoh.listen(), ["tcp/127.0.0.1:7009"]);
        assert_eq!(
            c.database,
            Some(PathBuf::from("other.sqlite")),
            "a flag's path is the working directory's"
        );
    }

    #[test]
    fn no_flags_and_no_file_are_the_defaults() {
        let c = resolve(&[]).unwrap();
        assert_eq!(c.zenoh.listen(), ["tcp/127.0.0.1:7447"]);
        assert_eq!(c.zenoh.mode().unwrap(), service::Mode::Peer);
        assert_eq!(c.database, None);
        assert_eq!(c.limits.pose_timeout, 0.5);
    }

    #[test]
    fn the_pose_timeout_flag_overrides_the_file_and_is_checked() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("navd.toml");
        std::fs::write(&file, "[limits]\npose_timeout = 2.0\n").unwrap();
        let file = file.to_str().unwrap();
        assert_eq!(resolve(&["--config", file]).unwrap().limits.pose_timeout, 2.0);
        let c = resolve(&["--config", file, "--pose-timeout", "0.3"]).unwrap();
        assert_eq!(c.limits.pose_timeout, 0.3);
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
            (c.planner.repertoire, c.planner.composition),
            (Repertoire::StopAndGo, Composition::Prepares)
        );
        let c = resolve(&["--config", file, "--composition", "graceful"]).unwrap();
        assert_eq!(
            (c.planner.repertoire, c.planner.composition),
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
    fn every_flag_sets_its_key_and_the_printed_config_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let zenoh_file = dir.path().join("zenoh.json5");
        std::fs::write(&zenoh_file, "{}").unwrap();
        let zenoh_file = zenoh_file.to_str().unwrap();
        let c = resolve(&[
            "--prefix",
            "p",
            "--map",
            "m.yaml",
            "--db",
            "d.sqlite",
            "--record",
            "r.mcap",
            "--foxglove",
            "127.0.0.1:8765",
            "--cache",
            "c.json",
            "--repertoire",
            "stop_and_go",
            "--composition",
            "prepares",
            "--reference-period",
            "0.02",
            "--pose-timeout",
            "0.3",
            "--mode",
            "client",
            "--listen",
            "tcp/127.0.0.1:7001",
            "--connect",
            "tcp/127.0.0.1:7002",
            "--zenoh-config",
            zenoh_file,
        ])
        .unwrap();
        let expected = ServiceConfig {
            prefix: "p".into(),
            map: "m.yaml".into(),
            palette_cache: Some("c.json".into()),
            database: Some("d.sqlite".into()),
            record: Some("r.mcap".into()),
            foxglove: Some("127.0.0.1:8765".parse().unwrap()),
            reference_period: 0.02,
            planner: service::config::PlannerConfig {
                repertoire: Repertoire::StopAndGo,
                composition: Composition::Prepares,
            },
            limits: service::config::LimitsConfig {
                pose_timeout: 0.3,
                ..Default::default()
            },
            obstacles: Default::default(),
            zenoh: service::config::ZenohConfig {
                mode: Some(service::Mode::Client),
                listen: Some(vec!["tcp/127.0.0.1:7001".into()]),
                connect: Some(vec!["tcp/127.0.0.1:7002".into()]),
                config: Some(zenoh_file.into()),
            },
        };
        assert_eq!(c, expected);

        let printed = dir.path().join("printed.toml");
        std::fs::write(&printed, toml::to_string(&c).unwrap()).unwrap();
        let again = resolve(&["--config", printed.to_str().unwrap()]).unwrap();
        // Relative paths read back are the printed file's directory's.
        assert_eq!(again.map, dir.path().join("m.yaml"));
        assert_eq!(
            ServiceConfig {
                map: c.map.clone(),
                database: c.database.clone(),
                record: c.record.clone(),
                palette_cache: c.palette_cache.clone(),
                ..again
            },
            c
        );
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
