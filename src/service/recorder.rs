//! [`Recorder`]: a recording ([`crate::record`]) of every key under a
//! prefix seen on a Zenoh session, with the view of it ([`crate::view`]),
//! for `navd record`, `navd serve --record` and the demo's `demo.mcap`.
//!
//! A [`Tap`] queues what arrives; a thread of its own decodes, draws,
//! writes and flushes, so a slow disk never holds up the session (and
//! through it navd).

use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use anyhow::Context;
use gracenav_proto::Keys;
use zenoh::Session;

use super::tap::{consume, navd_view, Clock, Incoming, Tap, TreeOf, QUEUE};
use crate::record::{RecordError, Recording, Stats, Written};
use crate::view::View;

/// How often the writer takes what is queued, and checks whether the open
/// chunk is due to be flushed.
const TICK: Duration = Duration::from_millis(50);

/// A recording of one deployment's keys on a Zenoh session, written by a
/// thread of its own. [`stop`](Self::stop) finishes the file.
pub struct Recorder {
    tap: Tap,
    queue: mpsc::SyncSender<Option<Incoming>>,
    writer: Option<tokio::task::JoinHandle<Result<Stats, RecordError>>>,
    /// The writer's result once it has ended, if it ended before `stop`.
    ended: Option<Result<Result<Stats, RecordError>, tokio::task::JoinError>>,
}

impl Recorder {
    /// Create `out` and record every key under `keys`' prefix seen on
    /// `session` into it, with its view: robots drawn with navd's
    /// footprint radius ([`navd_view`]). With `trees`
    /// (inside navd), each robot's tree is drawn whenever it changes.
    pub async fn start(
        session: &Session,
        keys: Keys,
        out: &Path,
        trees: Option<TreeOf>,
    ) -> anyhow::Result<Recorder> {
        let recording = Recording::create(out, keys.clone())?;
        let view = navd_view(keys.clone());
        let clock = Clock::start();
        let (queue, samples) = mpsc::sync_channel::<Option<Incoming>>(QUEUE);
        let writer = tokio::task::spawn_blocking(move || {
            let written = write_all(recording, view, trees, &samples, clock);
            // Said when it happens, not only when the recorder is stopped.
            if let Err(e) = &written {
                tracing::error!(error = %e, "the recording stopped");
            }
            written
        });
        let tap = Tap::start(session, &keys, clock, queue.clone(), "recorder").await?;
        Ok(Recorder {
            tap,
            queue,
            writer: Some(writer),
            ended: None,
        })
    }

    /// Resolves if the writer ends before [`stop`](Self::stop): the file
    /// could not be written.
    pub async fn failed(&mut self) {
        if let Some(writer) = &mut self.writer {
            self.ended = Some(writer.await);
            self.writer = None;
        }
    }

    /// Stop listening, write what is queued, finish the file; what it holds.
    pub async fn stop(self) -> anyhow::Result<Stats> {
        self.tap.stop().await;
        // The writer may have ended already, with its error.
        let _ = self.queue.send(None);
        let ended = match (self.ended, self.writer) {
            (Some(ended), _) => ended,
            (None, Some(writer)) => writer.await,
            (None, None) => unreachable!("a writer that ended left its result"),
        };
        Ok(ended.context("the recorder's writer panicked")??)
    }
}

/// The writer: every queued sample into `recording`, with the frames it
/// makes of `view` (and the trees of `trees`), a chunk flushed at least every
/// [`crate::record::CHUNK_SPAN_NS`], until `None` arrives.
fn write_all(
    mut recording: Recording<std::io::BufWriter<std::fs::File>>,
    mut view: View,
    trees: Option<TreeOf>,
    samples: &mpsc::Receiver<Option<Incoming>>,
    clock: Clock,
) -> Result<Stats, RecordError> {
    consume(samples, TICK, |sample| {
        let Some(s) = sample else {
            return recording.tick(clock.now());
        };
        match recording.write(&s.key, s.log_time, s.publish_time, &s.payload)? {
            Written::Message => {
                for frame in view.observe(&s.key, s.log_time, &s.payload) {
                    recording.write_frame(&frame)?;
                }
                if let Some(frame) = trees
                    .as_ref()
                    .and_then(|t| view.tree_after(&s.key, s.log_time, &**t))
                {
                    recording.write_frame(&frame)?;
                }
            }
            Written::Invalid(e) => {
                tracing::warn!(key = %gracenav_proto::Echo(&s.key), error = %e, "not recorded: the payload is not its key's message");
            }
            Written::Foreign => {}
        }
        Ok(())
    })?;
    let (out, stats) = recording.finish()?;
    out.into_inner()
        .map_err(|e| mcap::McapError::from(e.into_error()))?
        .sync_all()
        .map_err(mcap::McapError::from)?;
    Ok(stats)
}
