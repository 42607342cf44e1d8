//! [`Recorder`]: a recording ([`crate::record`]) of every key under a
//! prefix seen on a Zenoh session, for `navd record`, `navd serve --record`
//! and the demo's `demo.mcap`.
//!
//! It subscribes to `{prefix}/**` and asks navd for its map every
//! [`MAP_POLL`], keeping each new version. Zenoh's callback only stamps a
//! sample with its receive time and queues it; a thread of its own
//! decodes, writes and flushes, so a slow disk never holds up the session
//! (and through it navd). A full queue drops samples, counted and logged.
//! On navd's own session the subscriber sees navd's puts too: Zenoh
//! delivers a session's publications to its own subscribers.

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use gracenav_proto::{decode, encode, Keys, MapData, MapGet, Reply};
use zenoh::bytes::Encoding;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

use crate::record::{RecordError, Recording, Stats, Written};

/// How often the recorder asks navd for its map (a map put is a query to
/// navd, which no subscriber sees; a new version shows in the reply).
const MAP_POLL: Duration = Duration::from_secs(2);

/// Samples queued between Zenoh's callback and the writer at most: 8 s of
/// ten robots' poses.
const QUEUE: usize = 8192;

/// How long the writer waits for a sample before it checks whether the
/// open chunk is due to be flushed.
const IDLE_TICK: Duration = Duration::from_millis(100);

/// One sample on its way to the file.
struct Incoming {
    key: String,
    log_time: u64,
    publish_time: Option<u64>,
    payload: Vec<u8>,
}

/// Nanoseconds since the UNIX epoch that never go back: the wall clock
/// read once, then a monotonic clock's progress.
#[derive(Debug, Clone, Copy)]
struct Clock {
    wall: u64,
    start: Instant,
}

impl Clock {
    fn new() -> Clock {
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Clock {
            wall,
            start: Instant::now(),
        }
    }

    fn now(&self) -> u64 {
        self.wall + self.start.elapsed().as_nanos() as u64
    }
}

/// A recording of one deployment's keys on a Zenoh session, written by a
/// thread of its own. [`stop`](Self::stop) finishes the file.
pub struct Recorder {
    subscriber: Subscriber<()>,
    map_poll: tokio::task::JoinHandle<()>,
    queue: SyncSender<Option<Incoming>>,
    writer: Option<tokio::task::JoinHandle<Result<Stats, RecordError>>>,
    /// The writer's result once it has ended, if it ended before `stop`.
    ended: Option<Result<Result<Stats, RecordError>, tokio::task::JoinError>>,
}

impl Recorder {
    /// Create `out` and record every key under `keys`' prefix seen on
    /// `session` into it.
    pub async fn start(session: &Session, keys: Keys, out: &Path) -> anyhow::Result<Recorder> {
        let recording = Recording::create(out, keys.clone())?;
        let clock = Clock::new();
        let (queue, samples) = mpsc::sync_channel::<Option<Incoming>>(QUEUE);
        let writer = tokio::task::spawn_blocking(move || {
            let written = write_all(recording, &samples, clock);
            // Said when it happens, not only when the recorder is stopped.
            if let Err(e) = &written {
                tracing::error!(error = %e, "the recording stopped");
            }
            written
        });
        let dropped = Arc::new(AtomicU64::new(0));
        let sink = queue.clone();
        let subscriber = session
            .declare_subscriber(format!("{}/**", keys.prefix()))
            .callback(move |sample: Sample| {
                if sample.kind() != SampleKind::Put {
                    return;
                }
                let incoming = Incoming {
                    key: sample.key_expr().as_str().to_owned(),
                    log_time: clock.now(),
                    publish_time: sample.timestamp().map(|t| t.get_time().as_nanos()),
                    payload: sample.payload().to_bytes().into_owned(),
                };
                if sink.try_send(Some(incoming)).is_err() {
                    let n = dropped.fetch_add(1, Ordering::Relaxed) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!(dropped = n, "the recorder's queue is full: samples dropped");
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| format!("subscribing to {}/**", keys.prefix()))?;
        let map_poll = tokio::spawn(poll_map(session.clone(), keys, queue.clone(), clock));
        Ok(Recorder {
            subscriber,
            map_poll,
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
        self.map_poll.abort();
        if let Err(e) = self.subscriber.undeclare().await {
            tracing::warn!(error = %e, "undeclaring the recorder's subscriber");
        }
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

/// The writer: every queued sample into `recording`, a chunk flushed at
/// least every [`crate::record::CHUNK_SPAN_NS`], until `None` arrives.
fn write_all(
    mut recording: Recording<std::io::BufWriter<std::fs::File>>,
    samples: &mpsc::Receiver<Option<Incoming>>,
    clock: Clock,
) -> Result<Stats, RecordError> {
    loop {
        match samples.recv_timeout(IDLE_TICK) {
            Ok(Some(s)) => {
                if let Written::Invalid(e) =
                    recording.write(&s.key, s.log_time, s.publish_time, &s.payload)?
                {
                    tracing::warn!(key = %gracenav_proto::Echo(&s.key), error = %e, "not recorded: the payload is not its key's message");
                }
            }
            Ok(None) | Err(RecvTimeoutError::Disconnected) => break,
            Err(RecvTimeoutError::Timeout) => recording.tick(clock.now())?,
        }
    }
    let (out, stats) = recording.finish()?;
    out.into_inner()
        .map_err(|e| mcap::McapError::from(e.into_error()))?
        .sync_all()
        .map_err(mcap::McapError::from)?;
    Ok(stats)
}

/// Ask navd for its map every [`MAP_POLL`] and queue each new version's
/// reply on `{p}/map/get`, the key it answered on.
async fn poll_map(session: Session, keys: Keys, queue: SyncSender<Option<Incoming>>, clock: Clock) {
    let request = encode(&MapGet {}).expect("an empty request encodes");
    let mut version = None;
    let mut every = tokio::time::interval(MAP_POLL);
    loop {
        every.tick().await;
        let Ok(replies) = session
            .get(keys.map_get())
            .payload(request.clone())
            .encoding(Encoding::APPLICATION_JSON)
            .timeout(MAP_POLL)
            .await
        else {
            continue;
        };
        let Ok(reply) = replies.recv_async().await else {
            continue;
        };
        let Ok(sample) = reply.result() else { continue };
        let payload = sample.payload().to_bytes().into_owned();
        let Ok(Reply::Ok(map)) = decode::<Reply<MapData>>(&payload) else {
            continue;
        };
        if version.as_ref() == Some(&map.version) {
            continue;
        }
        version = Some(map.version);
        let incoming = Incoming {
            key: keys.map_get(),
            log_time: clock.now(),
            publish_time: sample.timestamp().map(|t| t.get_time().as_nanos()),
            payload,
        };
        if queue.try_send(Some(incoming)).is_err() {
            // Asked again next time: the version is not taken as seen.
            version = None;
        }
    }
}
