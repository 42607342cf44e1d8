//! `navd replay`: publish a recording ([`crate::record`]) back onto Zenoh,
//! each message on the key it was recorded on (or under another prefix),
//! at its recorded time relative to the first, scaled by `--speed`.
//!
//! A client can so be tested against a recorded run with no navd and no
//! robot. Replayed poses drive a live navd of the same prefix as a robot's
//! would: replay under a prefix of its own (`--prefix`) beside one.
//! Liveliness tokens and queries are not in a recording, so a replay
//! declares none and answers none.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use gracenav_link::ZenohArgs;
use gracenav_proto::{Keys, RobotTopic};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::Session;

use super::serve::{init_logging, runtime, shutdown_signal};
use crate::record::{Playback, ReadError, Recorded, MESSAGE_ENCODING, PREFIX_METADATA};

/// Arguments of `navd replay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The MCAP file to replay (written by navd record or navd demo).
    file: PathBuf,
    /// How many times faster than recorded (0.5: half speed).
    #[arg(long, value_name = "X", default_value_t = 1.0, value_parser = parse_speed)]
    speed: f64,
    /// Publish under this key prefix instead of the recorded one.
    #[arg(long)]
    prefix: Option<String>,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn parse_speed(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 => Ok(x),
        Ok(x) => Err(format!("the speed must be a positive number, got {x}")),
        Err(e) => Err(format!("{text:?}: {e}")),
    }
}

/// How long a replay waits after its session opens before the first
/// message: the subscribers it connects to declare their interest to it in
/// that time, and a put before that would reach no one.
const SETTLE: Duration = Duration::from_millis(500);

/// Run `navd replay` to the recording's end, or until SIGINT or SIGTERM.
pub fn run(args: Args) -> anyhow::Result<()> {
    init_logging();
    let playback =
        Playback::open(&args.file).with_context(|| format!("replaying {}", args.file.display()))?;
    let to = match &args.prefix {
        Some(p) => Some(Keys::new(p).with_context(|| format!("--prefix {p:?}"))?),
        None => None,
    };
    runtime()?.block_on(async {
        let session = args.zenoh.open_participant().await?;
        tokio::time::sleep(SETTLE).await;
        let replayed = tokio::select! {
            r = replay(&session, &playback, to.as_ref(), args.speed) => r.map(Some),
            _ = shutdown_signal() => Ok(None),
        };
        session.close().await.map_err(|e| anyhow::anyhow!(e))?;
        match replayed? {
            Some(n) => eprintln!("navd replay: {n} messages from {}", args.file.display()),
            None => eprintln!("navd replay: stopped before the end of {}", args.file.display()),
        }
        Ok(())
    })
}

/// Publish every message of `playback` at its time; how many were sent.
async fn replay(
    session: &Session,
    playback: &Playback,
    to: Option<&Keys>,
    speed: f64,
) -> anyhow::Result<u64> {
    let start = tokio::time::Instant::now();
    let mut first = None;
    let mut sent = 0;
    for message in playback.messages() {
        let message = match message {
            Ok(m) => m,
            Err(ReadError::Truncated) => {
                tracing::warn!("{}; replayed what came before", ReadError::Truncated);
                break;
            }
            Err(e) => return Err(e.into()),
        };
        let Some(key) = key_of(&message, to) else { continue };
        let t0 = *first.get_or_insert(message.log_time);
        let offset = message.log_time.saturating_sub(t0) as f64 / speed;
        tokio::time::sleep_until(start + Duration::from_nanos(offset as u64)).await;
        // As their senders put them: a late pose is worthless, a switch
        // or an event must not be lost.
        let topic = key.rsplit('/').next();
        let lossy = [RobotTopic::Pose, RobotTopic::Reference]
            .iter()
            .any(|t| topic == Some(t.as_str()));
        let congestion = if lossy {
            CongestionControl::Drop
        } else {
            CongestionControl::Block
        };
        session
            .put(&key, message.data.into_owned())
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(congestion)
            .await
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| format!("publishing on {key}"))?;
        sent += 1;
    }
    Ok(sent)
}

/// The key to replay `message` on: its topic, moved under `to`'s prefix if
/// one is given. `None` for a channel that is not gracenav's JSON (another
/// tool's file), or one whose prefix is not known when `to` is given.
fn key_of(message: &Recorded, to: Option<&Keys>) -> Option<String> {
    let channel = &message.channel;
    if channel.message_encoding != MESSAGE_ENCODING {
        return None;
    }
    match to {
        None => Some(channel.topic.clone()),
        Some(to) => {
            let from = channel.metadata.get(PREFIX_METADATA)?;
            let rest = channel.topic.strip_prefix(from.as_str())?.strip_prefix('/')?;
            Some(format!("{}/{rest}", to.prefix()))
        }
    }
}
