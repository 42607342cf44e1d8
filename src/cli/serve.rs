//! `navd serve`: run the navigation service until SIGINT or SIGTERM.

use std::path::PathBuf;

use anyhow::Context;
use tracing_subscriber::EnvFilter;

use crate::service::{self, Mode, ServiceConfig};

/// Arguments of `navd serve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Key prefix of every key.
    #[arg(long, default_value = gracenav_proto::keys::DEFAULT_PREFIX)]
    prefix: String,
    /// The map to plan on (shapes or ROS map_server YAML).
    #[arg(long, value_name = "FILE", default_value = "maps/lab.yaml")]
    map: PathBuf,
    /// Zenoh endpoint to listen on (repeatable; peer mode).
    #[arg(long = "listen", value_name = "EP", default_value = "tcp/127.0.0.1:7447")]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to (repeatable): peers, or routers in client mode.
    #[arg(long = "connect", value_name = "EP")]
    connect: Vec<String>,
    /// Join as an embedded peer or as a client of zenohd routers.
    #[arg(long, value_enum, default_value = "peer")]
    mode: Mode,
    /// The palette file (default: $GRACENAV_CACHE/palette.json or ~/.cache/gracenav/palette.json).
    #[arg(long, value_name = "FILE")]
    cache: Option<PathBuf>,
    /// Spacing of the reference samples in each policy switch (s).
    #[arg(long, value_name = "S", default_value_t = ServiceConfig::default().reference_period)]
    reference_period: f64,
}

/// Run `navd serve` on a multi-thread runtime (zenoh needs one).
pub fn run(args: Args) -> anyhow::Result<()> {
    // RUST_LOG overrides; zenoh's own info logs are noise for an operator.
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info,zenoh=warn"));
    // A second init (tests calling run twice) keeps the first subscriber.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour codes only for a terminal, not for log files.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
    let config = ServiceConfig {
        prefix: args.prefix,
        map: args.map,
        palette_cache: args.cache,
        listen: args.listen,
        connect: args.connect,
        mode: args.mode,
        reference_period: args.reference_period,
        ..ServiceConfig::default()
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    runtime.block_on(service::run(config, shutdown_signal()))
}

/// Resolves on the first SIGINT or SIGTERM.
async fn shutdown_signal() {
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
