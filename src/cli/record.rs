//! `navd record`: a Zenoh participant that writes every gracenav key under
//! a prefix into an MCAP file ([`crate::record`], through
//! [`Recorder`]) until SIGINT or SIGTERM, then finishes the file (summary
//! and footer) and exits 0.

use std::path::PathBuf;

use anyhow::Context;
use gracenav_link::ZenohArgs;
use gracenav_proto::Keys;

use super::serve::{init_logging, runtime, shutdown_signal};
use crate::service::recorder::Recorder;

/// Arguments of `navd record`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The MCAP file to write (replaced if it exists).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Key prefix of the deployment to record.
    #[arg(long, default_value = gracenav_proto::keys::DEFAULT_PREFIX)]
    prefix: String,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// Run `navd record` until SIGINT or SIGTERM, or until the file cannot be
/// written.
pub fn run(args: Args) -> anyhow::Result<()> {
    init_logging();
    let keys = Keys::new(&args.prefix).with_context(|| format!("--prefix {:?}", args.prefix))?;
    runtime()?.block_on(async {
        let session = args.zenoh.open_participant().await?;
        let mut recorder = Recorder::start(&session, keys, &args.out, None).await?;
        tracing::info!(out = %args.out.display(), prefix = %args.prefix, "recording");
        tokio::select! {
            _ = shutdown_signal() => {}
            _ = recorder.failed() => {}
        }
        let stats = recorder.stop().await;
        session.close().await.map_err(|e| anyhow::anyhow!(e))?;
        let stats = stats?;
        let bytes = std::fs::metadata(&args.out).map(|m| m.len()).unwrap_or(0);
        eprintln!(
            "navd record: {} messages on {} channels into {} ({bytes} bytes)",
            stats.messages,
            stats.per_channel.len(),
            args.out.display()
        );
        Ok(())
    })
}
