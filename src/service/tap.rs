//! [`Tap`]: what a recording or a live view is made of. Every sample put
//! under a prefix on a Zenoh session, and navd's map at each new version,
//! stamped with its receive time and queued for a thread of the caller's.
//!
//! It subscribes to `{prefix}/**` and asks navd for its map every
//! [`MAP_POLL`], keeping each new version. Zenoh's callback only stamps a
//! sample and queues it, so a slow consumer never holds up the session
//! (and through it navd); a full queue drops samples, counted and logged.
//! On navd's own session the subscriber sees navd's puts too: Zenoh
//! delivers a session's publications to its own subscribers.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use gracenav_proto::{decode, encode, Keys, MapData, MapGet, Reply, RobotId};
use zenoh::bytes::Encoding;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

use super::config::MapBudget;
use crate::library::{Library, LibraryParams};
use crate::tree::Tree;
use crate::view::View;

/// Which tree a robot is on now and the library it is over: navd's
/// ([`super::shared::Shared::tree_of`]), for a view drawn inside navd
/// ([`crate::view::View::tree`]). A recorder outside navd has none.
pub type TreeOf = Arc<dyn Fn(&RobotId) -> Option<(Arc<Library>, Arc<Tree>)> + Send + Sync>;

/// The view of `keys` as navd draws it: robots with navd's footprint
/// ([`LibraryParams::robot_radius`]), maps within navd's default
/// `[limits] max_map_cells`.
pub fn navd_view(keys: Keys) -> View {
    View::new(
        keys,
        LibraryParams::default().robot_radius,
        MapBudget::default().max_map_cells,
    )
}

/// How often the tap asks navd for its map (a map put is a query to navd,
/// which no subscriber sees; a new version shows in the reply).
const MAP_POLL: Duration = Duration::from_secs(2);

/// Samples queued between Zenoh's callback and a consumer at most: 8 s of
/// ten robots' poses.
pub const QUEUE: usize = 8192;

/// One sample, as it arrived.
pub struct Incoming {
    /// Its key.
    pub key: String,
    /// When it arrived (ns since the UNIX epoch, from a [`Clock`]).
    pub log_time: u64,
    /// Its sender's Zenoh timestamp, if it set one (ns since the UNIX epoch).
    pub publish_time: Option<u64>,
    /// Its payload.
    pub payload: Vec<u8>,
}

/// Nanoseconds since the UNIX epoch that never go back: the wall clock
/// read once, then a monotonic clock's progress.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    wall: u64,
    start: Instant,
}

impl Clock {
    /// A clock that starts now.
    pub fn start() -> Clock {
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        Clock {
            wall,
            start: Instant::now(),
        }
    }

    /// Now, in ns since the UNIX epoch.
    pub fn now(&self) -> u64 {
        self.wall + self.start.elapsed().as_nanos() as u64
    }
}

/// A subscription to a prefix's keys and the poll of navd's map, feeding a
/// queue; `None` is never sent by the tap, so a consumer's own `None` can
/// end it.
pub struct Tap {
    subscriber: Subscriber<()>,
    map_poll: tokio::task::JoinHandle<()>,
}

impl Tap {
    /// Queue every sample under `keys`' prefix seen on `session`, and each
    /// new version of navd's map, into `queue`; `who` names the consumer in
    /// the log.
    pub async fn start(
        session: &Session,
        keys: &Keys,
        clock: Clock,
        queue: SyncSender<Option<Incoming>>,
        who: &'static str,
    ) -> anyhow::Result<Tap> {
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
                        tracing::warn!(dropped = n, "the {who}'s queue is full: samples dropped");
                    }
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| format!("subscribing to {}/**", keys.prefix()))?;
        let map_poll = tokio::spawn(poll_map(session.clone(), keys.clone(), queue, clock));
        Ok(Tap { subscriber, map_poll })
    }

    /// Stop queueing.
    pub async fn stop(self) {
        self.map_poll.abort();
        if let Err(e) = self.subscriber.undeclare().await {
            tracing::warn!(error = %e, "undeclaring a tap's subscriber");
        }
    }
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

/// Hand every queued sample to `f` (as `Some`), a batch every `tick`, and
/// `None` after each batch, until `None` arrives on the queue or every
/// sender is gone. The consumer sleeps between batches instead of waiting
/// on the queue, so a sample's arrival wakes no thread: at ten robots' 1000
/// poses a second, a wake-up per sample cost navd more CPU than recording
/// them.
pub fn consume<E>(
    samples: &Receiver<Option<Incoming>>,
    tick: Duration,
    mut f: impl FnMut(Option<Incoming>) -> Result<(), E>,
) -> Result<(), E> {
    loop {
        std::thread::sleep(tick);
        loop {
            match samples.try_recv() {
                Ok(Some(s)) => f(Some(s))?,
                Ok(None) | Err(TryRecvError::Disconnected) => return Ok(()),
                Err(TryRecvError::Empty) => break,
            }
        }
        f(None)?;
    }
}
