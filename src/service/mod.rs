//! `navd serve`: the navigation service on Zenoh (DESIGN §6).
//!
//! The service is a thin async shell around the pure core. Poses are
//! handled where they arrive, in zenoh's subscriber callback: decoded, given
//! to the robot's supervisor, and the switch it decides queued at once on
//! the robot's lane ([`outbox`]), which puts it outside the lock
//! ([`shared`] says why deciding there is safe). Everything else (queries,
//! liveliness, timers) goes through one loop, since answering may need
//! work off the thread (queries inside a callback can deadlock, ZENOH.md).
//! Both decide on the one [`hub::Hub`] behind one lock. Loading the library,
//! building trees and computing connectors (a robot's re-capture, a task's
//! start) run on tokio's blocking pool, off that lock, so poses are served
//! meanwhile.
//!
//! Served: point goals and patrols (every tree of a task built when it is
//! accepted), cancel, status, every robot's poses, policy switches and
//! events. Executors are watched: a robot whose liveliness token goes, or
//! that sends no pose for the pose timeout (checked every 100 ms at most),
//! has its task paused until it is back.
//!
//! - [`clock`]: navd's two clocks, POSIX for stamps and schedules,
//!   monotonic for how long ago.
//! - [`config`]: [`ServiceConfig`] and the Zenoh configuration, built with
//!   `gracenav-link`, which also holds [`Mode`] and the queries a client
//!   asks navd ([`gracenav_link::query`], [`gracenav_link::wait_serving`], …).
//! - [`state`]: the [`state::Planner`]: map, library, graph, cached trees.
//! - [`robot`]: one robot's task ([`crate::runner::TaskRunner`]); its steps
//!   → messages.
//! - [`switches`]: library nodes as switch payloads, bodies encoded once.
//! - `dispatch`: the loop's side: what each query, built plan, map put,
//!   obstacle update or liveliness change does, one input at a time.
//! - [`hub`]: robots and the task registry: when each task starts; a
//!   robot's work that needs a connector checked out of it.
//! - [`shared`]: the hub and planner under their lock; the pose path.
//! - [`outbox`]: each robot's ordered lane of switches and events, put
//!   outside the lock.
//! - [`tap`]: the prefix's samples and navd's map versions, queued for a
//!   recording or the live view.
//! - [`recorder`]: an MCAP recording of the prefix's keys and their view
//!   (`--record`, `navd record`, the demo).
//! - [`live`]: the same channels served live to Foxglove (`--foxglove`).
//! - [`store`]: the task database that lets a restarted navd resume.
//! - `wire`: what a query or pose must be (exact key, JSON) to be read.

pub mod clock;
pub mod config;
mod dispatch;
pub mod hub;
pub mod live;
pub mod obstacles;
pub mod outbox;
mod pose_keys;
pub mod recorder;
mod replan;
pub mod robot;
pub mod shared;
pub mod state;
pub mod store;
pub mod switches;
pub mod tap;
mod throttle;
mod wire;

use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use gracenav_proto::{Keys, MAX_OBSTACLES, MAX_OBSTACLE_UPDATE_BYTES};
use tokio::sync::mpsc;
use zenoh::sample::Sample;

pub use config::{Mode, ServiceConfig};

use crate::obstacle::Overlay;
use crate::route::Route;

use clock::{Clock, Now};
use dispatch::{Input, Kind, Service};
use hub::Hub;
use live::LiveView;
use obstacles::Board;
use recorder::Recorder;
use replan::Replanner;
use robot::Outgoing;
use shared::{Core, Shared};
use state::Planner;
use store::Store;
use tap::TreeOf;

/// Inputs waiting for the loop. Bounded: when the loop falls behind, queries
/// are dropped in the callback (their clients time out) rather than
/// blocking zenoh's threads.
const INPUT_CAPACITY: usize = 4096;

/// How a log line names the source of an obstacle sample whose key names
/// none: one name for them all, so that a flood of bad keys is one source
/// to the log.
const NO_SOURCE: &str = "(no valid source)";

/// How a log line names the source of an obstacle sample: the source of
/// its key, or [`NO_SOURCE`].
fn sample_source(keys: &Keys, sample: &Sample) -> String {
    keys.parse_obstacle_key(sample.key_expr().as_str())
        .map_or_else(|| NO_SOURCE.to_owned(), |s| s.to_string())
}

/// Which tree a robot is on, read from `shared`, for navd's own views.
fn tree_of(shared: &Arc<Shared>) -> TreeOf {
    let shared = shared.clone();
    Arc::new(move |robot| shared.tree_of(robot))
}

/// Obstacle updates waiting for the loop, at most; beyond, they are
/// dropped in the callback and counted. Each update replaces its source's
/// last, so what the loop takes in one turn, it plans around once.
const OBSTACLE_CAPACITY: usize = 256;

/// The longest the loop sleeps without looking at the clock again: bounds
/// how late a scheduled task starts if the wall clock is stepped meanwhile.
const MAX_NAP: Duration = Duration::from_secs(60);

/// How long shutdown waits for a robot's lane to put what it holds.
const LANE_FLUSH: Duration = Duration::from_secs(1);

/// How often the loop looks for silent robots, at most: a robot is found
/// silent at most this long after its pose timeout.
const POSE_CHECK: Duration = Duration::from_millis(100);

/// Run the service until `shutdown` resolves, then close the session.
pub async fn run(config: ServiceConfig, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    config.validate()?;
    let keys = Keys::new(&config.prefix)?;
    let zenoh_config = config.zenoh_config()?;
    // The database first: a bad one stops navd before seconds of loading.
    let hub_config = config.clone();
    let clock = Clock::default();
    let (hub, restored) = tokio::task::spawn_blocking(move || open_hub(&hub_config, clock.now()))
        .await
        .context("opening the task database panicked")??;
    let load_config = config.clone();
    let planner = tokio::task::spawn_blocking(move || Planner::load(&load_config))
        .await
        .context("loading the planner panicked")??;
    let planner = Arc::new(planner);

    let session = zenoh::open(zenoh_config)
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("opening the zenoh session")?;
    let (tx, mut rx) = mpsc::channel::<Input>(INPUT_CAPACITY);
    let shared = Arc::new(Shared::new(
        Core {
            hub,
            planner,
            overlay: Overlay::none(),
        },
        session.clone(),
        keys.clone(),
        config.limits.wire(),
        clock,
    ));

    let on_pose = shared.clone();
    let _poses = session
        .declare_subscriber(keys.all_poses())
        .callback(move |sample| on_pose.pose(&sample))
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("subscribing to poses")?;
    // Unbounded: a token change is rare and must not be lost, or a robot
    // would stay offline (or a dead one online) until it changes again.
    let (alive_tx, mut alive_rx) = mpsc::unbounded_channel::<Sample>();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.all_robots_alive())
        .history(true)
        .callback(move |sample| {
            // Closed only when the loop has ended.
            let _ = alive_tx.send(sample);
        })
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("subscribing to the executors' liveliness tokens")?;
    // A queue of their own: a flood of obstacle updates cannot crowd out
    // the queries.
    let (obstacle_tx, mut obstacle_rx) = mpsc::channel::<Sample>(OBSTACLE_CAPACITY);
    let obstacle_keys = keys.clone();
    let obstacle_drops = shared.clone();
    let _obstacles = session
        .declare_subscriber(keys.all_obstacles())
        .callback(move |sample| {
            // Too large to be a valid update: not queued, so that a flood
            // of large payloads cannot fill memory while the loop is busy.
            let bytes = sample.payload().len();
            if bytes > MAX_OBSTACLE_UPDATE_BYTES {
                let why = format!(
                    "{bytes} bytes, more than the {MAX_OBSTACLE_UPDATE_BYTES} an update of at most {MAX_OBSTACLES} obstacles needs: split them over several sources"
                );
                return obstacle_drops.bad_obstacles(&sample_source(&obstacle_keys, &sample), &why);
            }
            if obstacle_tx.try_send(sample).is_err() {
                obstacle_drops
                    .counters
                    .dropped_obstacle_updates
                    .fetch_add(1, Ordering::Relaxed);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("subscribing to obstacles")?;
    let (source_tx, mut source_rx) = mpsc::unbounded_channel::<Sample>();
    let _sources = session
        .liveliness()
        .declare_subscriber(keys.all_obstacles())
        .callback(move |sample| {
            let _ = source_tx.send(sample);
        })
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("subscribing to the obstacle sources' liveliness tokens")?;
    let mut queryables = Vec::new();
    for kind in Kind::ALL {
        let key = kind.key(&keys);
        let tx = tx.clone();
        let on_query = shared.clone();
        let queryable = session
            .declare_queryable(&key)
            .callback(move |query| {
                // A query dropped here gets no reply: the client times out,
                // as if navd were overloaded, which it is.
                if tx.try_send(Input::Query(kind, query)).is_err() {
                    on_query.counters.dropped_queries.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| format!("declaring the queryable {key}"))?;
        queryables.push(queryable);
    }
    // After the queryables, since it asks map/get; before the token, so the
    // recording holds everything navd does once it serves.
    let recorder = match &config.record {
        Some(path) => {
            let recorder = Recorder::start(&session, keys.clone(), path, Some(tree_of(&shared))).await?;
            tracing::info!(file = %path.display(), "recording");
            Some(recorder)
        }
        None => None,
    };
    let live = match config.foxglove {
        Some(addr) => {
            let live = LiveView::start(&session, keys.clone(), addr, Some(tree_of(&shared))).await?;
            tracing::info!(url = %format!("ws://{}:{}", addr.ip(), live.port()), "Foxglove live view");
            Some(live)
        }
        None => None,
    };
    // Declared last: once a client sees navd alive, its queries are served.
    let token = session
        .liveliness()
        .declare_token(keys.navd_alive())
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("declaring navd's liveliness token")?;
    tracing::info!(prefix = keys.prefix(), listen = ?config.zenoh.listen(), connect = ?config.zenoh.connect(), "navd serving");
    let mut pose_check = tokio::time::interval(pose_check_period(config.limits.pose_timeout));
    pose_check.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);

    let replanner = Replanner::start(tx.clone()).context("starting the obstacle planning thread")?;
    let service = Service {
        keys,
        config,
        shared,
        tx,
        board: Mutex::new(Board::default()),
        generation: AtomicU64::new(0),
        replanner,
        refusals: Mutex::default(),
    };
    service.shared.act(|_| ((), restored));
    service.rebuild_restored();
    tokio::pin!(shutdown);
    let timer = tokio::time::sleep(Duration::ZERO);
    tokio::pin!(timer);
    loop {
        // A scheduled start is a POSIX time, the obstacles' next change a
        // monotonic one: each is a wait from now on its own clock.
        let now = service.shared.now();
        let start = service.shared.read(|core| core.hub.next_start(now));
        let change = service.next_obstacle_change(now);
        timer.as_mut().reset(wake_in([
            start.map(|t| t - now.posix),
            change.map(|t| t - now.mono),
        ]));
        tokio::select! {
            // In this order: the queries already waiting go before a token
            // change that came after them, and before a robot is found
            // silent.
            biased;
            () = &mut shutdown => break,
            input = rx.recv() => match input {
                Some(input) => service.handle(input).await,
                None => break,
            },
            Some(sample) = obstacle_rx.recv() => {
                // What queued meanwhile is taken too, and planned around
                // once: each update replaces its source's last.
                let bounds = service.shared.planner().map.bounds();
                let mut changed = service.obstacles(&sample, bounds);
                for _ in 1..OBSTACLE_CAPACITY {
                    let Ok(sample) = obstacle_rx.try_recv() else { break };
                    changed |= service.obstacles(&sample, bounds);
                }
                if changed {
                    service.replan_obstacles();
                }
            }
            Some(sample) = alive_rx.recv() => service.liveliness(&sample),
            Some(sample) = source_rx.recv() => service.source_liveliness(&sample),
            () = &mut timer => service.handle(Input::Tick).await,
            _ = pose_check.tick() => service.shared.check_robots(),
        }
    }
    let c = &service.shared.counters;
    tracing::info!(
        poses = c.poses.load(Ordering::Relaxed),
        bad_poses = c.bad_poses.load(Ordering::Relaxed),
        dropped_queries = c.dropped_queries.load(Ordering::Relaxed),
        dropped_obstacle_updates = c.dropped_obstacle_updates.load(Ordering::Relaxed),
        bad_obstacle_updates = c.bad_obstacle_updates.load(Ordering::Relaxed),
        refused_robots = c.refused_robots.load(Ordering::Relaxed),
        dropped_messages = c.dropped_messages.load(Ordering::Relaxed),
        "navd shutting down"
    );
    // What the lanes still hold goes out before the session closes.
    drop(_poses);
    for lane in service.shared.close_lanes() {
        if tokio::time::timeout(LANE_FLUSH, lane).await.is_err() {
            tracing::warn!("a robot's lane did not flush before shutdown");
            break;
        }
    }
    // And every change issued is in the database, announced or not.
    let (mut written, issued) = service
        .shared
        .read(|core| (core.hub.journal().written(), core.hub.journal().issued()));
    if tokio::time::timeout(LANE_FLUSH, store::written_up_to(&mut written, issued))
        .await
        .is_err()
    {
        tracing::warn!("the task database's writes did not finish before shutdown");
    }
    if let Some(recorder) = recorder {
        match recorder.stop().await {
            Ok(stats) => tracing::info!(
                messages = stats.messages,
                channels = stats.per_channel.len(),
                "recording finished"
            ),
            Err(e) => tracing::error!(error = %format!("{e:#}"), "the recording could not be finished"),
        }
    }
    if let Some(live) = live {
        live.stop().await;
    }
    drop(token);
    drop(queryables);
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("closing the zenoh session")?;
    Ok(())
}

/// `route`, planned on the map alone, repaired for the obstacles `core`
/// plans around now.
fn avoiding(route: Route, core: &Core) -> Route {
    if core.overlay.generation() == 0 {
        return route;
    }
    core.planner.repaired(&route, core.overlay.clone())
}

/// The task registry on the configured database (or in memory), and the
/// events announcing what it restored. Blocking.
fn open_hub(config: &ServiceConfig, now: Now) -> anyhow::Result<(Hub, Vec<Outgoing>)> {
    let store = match &config.database {
        Some(path) => Store::open(path)?,
        None => {
            tracing::warn!("no task database (--db): accepted tasks will not survive a restart");
            Store::in_memory()?
        }
    };
    Ok(Hub::open(store, config, now)?)
}

/// How often to look for robots silent for `pose_timeout` (s): every
/// [`POSE_CHECK`], or twice per timeout if that is shorter.
fn pose_check_period(pose_timeout: f64) -> Duration {
    Duration::try_from_secs_f64(pose_timeout / 2.0).map_or(POSE_CHECK, |d| d.min(POSE_CHECK))
}

/// When the loop wakes for what is due in the shortest of `waits` (s; a
/// scheduled start, the obstacles' next change): at once if it is past,
/// after [`MAX_NAP`] at the latest.
fn wake_in(waits: [Option<f64>; 2]) -> tokio::time::Instant {
    let wait = waits.into_iter().flatten().fold(MAX_NAP, |nap, t| {
        Duration::try_from_secs_f64(t).map_or(Duration::ZERO, |d| d.min(nap))
    });
    tokio::time::Instant::now() + wait
}
