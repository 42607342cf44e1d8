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
//! - [`robot`]: one robot's task and supervisor; decisions → messages.
//! - [`route`]: a task's trees, one per goal, and the order of its goals.
//! - [`switches`]: library nodes as switch payloads, bodies encoded once.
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
pub mod hub;
pub mod live;
pub mod obstacles;
pub mod outbox;
pub mod recorder;
mod replan;
pub mod robot;
pub mod route;
pub mod shared;
pub mod state;
pub mod store;
pub mod switches;
pub mod tap;
mod throttle;
mod wire;

use std::collections::HashMap;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use anyhow::Context;
use gracenav_proto::{
    decode_with, encode, Echo, ErrorCode, Keys, MapFile, MapGet, MapVersion, Message, ObstacleUpdate,
    ProtoError, Reply, RobotTopic, TaskCancel, TaskId, TaskStatus, TaskStatusRequest, TaskSubmit,
    MAX_OBSTACLES, MAX_OBSTACLE_UPDATE_BYTES,
};
use serde::Serialize;
use tokio::sync::mpsc;
use zenoh::bytes::Encoding;
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};

pub use config::{Mode, ServiceConfig};

use clock::{Clock, Now};
use hub::Hub;
use live::LiveView;
use obstacles::{Board, Overlay};
use recorder::Recorder;
use replan::Replanner;
use robot::Outgoing;
use route::Route;
use shared::{Core, Shared};
use state::Planner;
use store::Store;
use tap::TreeOf;
use throttle::Throttle;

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

/// Which queryable a query came in on.
#[derive(Debug, Clone, Copy)]
enum Kind {
    Submit,
    Cancel,
    Status,
    MapGet,
    MapPut,
}

impl Kind {
    /// Every queryable navd declares.
    const ALL: [Kind; 5] = [
        Kind::Submit,
        Kind::Cancel,
        Kind::Status,
        Kind::MapGet,
        Kind::MapPut,
    ];

    /// Its key under `keys`.
    fn key(self, keys: &Keys) -> String {
        match self {
            Kind::Submit => keys.task_submit(),
            Kind::Cancel => keys.task_cancel(),
            Kind::Status => keys.task_status(),
            Kind::MapGet => keys.map_get(),
            Kind::MapPut => keys.map_put(),
        }
    }

    /// Whether a query of this kind changes something: then it is taken
    /// only on its exact key ([`wire::exact`]).
    fn acts(self) -> bool {
        matches!(self, Kind::Submit | Kind::Cancel | Kind::MapPut)
    }
}

/// What the loop handles.
enum Input {
    /// A map put whose planner was built (or refused) on the blocking pool.
    MapBuilt {
        query: Query,
        planner: Result<Box<Planner>, ProtoError>,
        /// Whether its map has the planner's map's geometry ([`crate::map::Map::geometry`]).
        same_geometry: bool,
    },
    Query(Kind, Query),
    /// A submit whose trees were built (or failed) on the blocking pool.
    Planned {
        query: Query,
        submit: TaskSubmit,
        route: Result<Route, ProtoError>,
        /// What it was planned on: node ids mean nothing on another.
        on: Arc<Planner>,
    },
    /// A submit that starts at once, its start computed off the lock
    /// ([`hub::StartJob`], [`shared::OffLock`]).
    Started {
        query: Query,
        submit: TaskSubmit,
        /// `None` if computing it panicked (a bug): the submit is refused.
        started: Option<Box<hub::Started>>,
        /// What it was computed on: on another planner, or among other
        /// obstacles, it is computed again.
        on: Arc<Planner>,
        overlay: Arc<Overlay>,
    },
    /// A task restored from the store, its route rebuilt from its submit.
    Rebuilt {
        task: TaskId,
        route: Result<Route, ProtoError>,
        on: Arc<Planner>,
    },
    /// The obstacles re-planned around on the blocking pool: the overlay,
    /// and by task the route it was made for with that route repaired.
    Overlaid {
        on: Arc<Planner>,
        overlay: Arc<Overlay>,
        repaired: HashMap<TaskId, (Arc<Route>, Arc<Route>)>,
    },
    /// Planning around obstacles panicked (a bug): nothing came of it.
    ReplanFailed,
    /// The rest after a planning run around obstacles is over
    /// ([`Replanner`]).
    ReplanDue,
    /// The next scheduled start is due.
    Tick,
}

/// What a submit whose route was built comes to under the lock.
enum Planned {
    /// Its planner was replaced: plan again.
    Again,
    /// Accepted or refused.
    Answer(Result<TaskStatus, ProtoError>),
    /// To be started off the lock, on that planner among those obstacles.
    Start(Box<hub::StartJob>, Arc<Planner>, Arc<Overlay>),
}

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

/// The loop's state.
struct Service {
    keys: Keys,
    config: ServiceConfig,
    shared: Arc<Shared>,
    tx: mpsc::Sender<Input>,
    /// The obstacles reported (only the loop touches it).
    board: Mutex<Board>,
    /// The last overlay generation handed out.
    generation: AtomicU64,
    /// Where obstacles are planned around.
    replanner: Replanner,
    /// When each kind of refused query, and a bad liveliness key, was last
    /// logged.
    refusals: Mutex<Throttle>,
}

impl Service {
    async fn handle(&self, input: Input) {
        match input {
            Input::Query(Kind::Submit, query) => self.submit(query).await,
            Input::Query(Kind::Cancel, query) => {
                let result = self.decode::<TaskCancel>(Kind::Cancel, &query).and_then(|c| {
                    self.shared
                        .act(|core| split_answer(core.hub.cancel(&c, &core.planner, self.shared.now())))
                });
                self.reply(Kind::Cancel, &query, result).await;
            }
            Input::Query(Kind::MapGet, query) => {
                let result = self
                    .decode::<MapGet>(Kind::MapGet, &query)
                    .map(|_| self.shared.planner().map_data());
                self.reply(Kind::MapGet, &query, result).await;
            }
            Input::Query(Kind::MapPut, query) => self.map_put(query).await,
            Input::MapBuilt {
                query,
                planner,
                same_geometry,
            } => match planner {
                Ok(planner) => self.swap(query, *planner, same_geometry).await,
                Err(e) => self.reply::<MapVersion>(Kind::MapPut, &query, Err(e)).await,
            },
            Input::Query(Kind::Status, query) => {
                let result = self
                    .decode::<TaskStatusRequest>(Kind::Status, &query)
                    .and_then(|r| self.shared.read(|core| core.hub.status(&r, &core.planner)));
                self.reply(Kind::Status, &query, result).await;
            }
            Input::Rebuilt { task, route, on } => self.shared.act(|core| {
                // Planned before a map put: the rebuild after the swap brings it.
                if !Arc::ptr_eq(&on, &core.planner) {
                    return ((), Vec::new());
                }
                let route = route.map(|route| avoiding(route, core));
                (
                    (),
                    core.hub.rebuilt(&task, route, &core.planner, self.shared.now()),
                )
            }),
            Input::Tick => {
                let now = self.shared.now();
                self.shared
                    .act(|core| ((), core.hub.start_due(&core.planner, now)));
                if self.next_obstacle_change(now).is_some_and(|t| t <= now.mono) {
                    let mut board = self.lock_board();
                    board.expire(now.mono);
                    board.moving_on(now.mono);
                    drop(board);
                    self.replan_obstacles();
                }
            }
            Input::Overlaid {
                on,
                overlay,
                repaired,
            } => {
                self.shared.act(|core| {
                    // Made on a planner a map put replaced, or overtaken by
                    // a later update: the later one applies.
                    if !Arc::ptr_eq(&on, &core.planner) || overlay.generation() < core.overlay.generation() {
                        return ((), Vec::new());
                    }
                    core.overlay = overlay.clone();
                    (
                        (),
                        core.hub
                            .reroute(&overlay, repaired, &core.planner, self.shared.now()),
                    )
                });
                if self.replanner.done() {
                    self.replan_obstacles();
                }
            }
            Input::ReplanDue => {
                if self.replanner.due() {
                    self.replan_obstacles();
                }
            }
            Input::ReplanFailed => {
                tracing::error!("planning around obstacles panicked: planning again");
                if self.replanner.failed() {
                    self.replan_obstacles();
                }
            }
            Input::Planned {
                query,
                submit,
                route,
                on,
            } => self.planned(query, submit, route, &on).await,
            Input::Started {
                query,
                submit,
                started,
                on,
                overlay,
            } => {
                let (result, slow) = self.shared.act(|core| {
                    let now = self.shared.now();
                    let (result, out, slow) = match started {
                        Some(started) => {
                            let stale =
                                !Arc::ptr_eq(&on, &core.planner) || !Arc::ptr_eq(&overlay, &core.overlay);
                            core.hub
                                .submit_started(&submit, *started, stale, &core.planner, now)
                        }
                        None => {
                            let (out, slow) = core.hub.release(&submit.robot, &core.planner, now);
                            let error =
                                ProtoError::new(ErrorCode::Internal, "starting the task failed in navd");
                            (Err(error), out, slow)
                        }
                    };
                    ((result, slow.map(|s| (s, core.planner.clone()))), out)
                });
                if let Some((slow, planner)) = slow {
                    self.shared.run_slow(slow, planner);
                }
                self.accepted(&query, &submit, result).await;
            }
        }
    }

    /// Accept a submit whose route was built, unless it was built on a
    /// planner a map put has replaced since: then plan it again. A task
    /// that starts at once on a robot that has sent a pose is started off
    /// the lock ([`shared::OffLock`]) and comes back as [`Input::Started`].
    async fn planned(
        &self,
        query: Query,
        submit: TaskSubmit,
        route: Result<Route, ProtoError>,
        on: &Arc<Planner>,
    ) {
        let planned = self.shared.act(|core| {
            if !Arc::ptr_eq(on, &core.planner) {
                return (Planned::Again, Vec::new());
            }
            let now = self.shared.now();
            let route = match route {
                Ok(route) => Arc::new(avoiding(route, core)),
                Err(e) => return (Planned::Answer(Err(e)), Vec::new()),
            };
            match core.hub.prepare_start(&submit, &route, now) {
                Ok(Some(job)) => (
                    Planned::Start(Box::new(job), core.planner.clone(), core.overlay.clone()),
                    Vec::new(),
                ),
                Ok(None) => {
                    let (answer, out) = split_answer(core.hub.submit(&submit, route, &core.planner, now));
                    (Planned::Answer(answer), out)
                }
                Err(e) => (Planned::Answer(Err(e)), Vec::new()),
            }
        });
        match planned {
            Planned::Again => self.plan(query, submit),
            Planned::Answer(result) => self.accepted(&query, &submit, result).await,
            Planned::Start(job, on, overlay) => {
                let tx = self.tx.clone();
                let planner = on.clone();
                let (done, started) = tokio::sync::oneshot::channel();
                self.shared.off_lock.run(
                    move || job.run(&planner),
                    move |started| {
                        let _ = done.send(started);
                    },
                );
                tokio::spawn(async move {
                    let started = match started.await {
                        Ok(Ok(started)) => Some(Box::new(started)),
                        _ => {
                            tracing::error!("starting a task panicked");
                            None
                        }
                    };
                    // The loop is gone only when navd is shutting down: no reply then.
                    let _ = tx
                        .send(Input::Started {
                            query,
                            submit,
                            started,
                            on,
                            overlay,
                        })
                        .await;
                });
            }
        }
    }

    /// Reply to a submit with what became of it.
    async fn accepted(&self, query: &Query, submit: &TaskSubmit, result: Result<TaskStatus, ProtoError>) {
        if let Ok(status) = &result {
            tracing::info!(task = %status.task, robot = %status.robot, goal = ?submit.goal, "task accepted")
        }
        self.reply(Kind::Submit, query, result).await;
    }

    /// Rebuild the routes of the tasks restored from the store, one after
    /// the other on the blocking pool; each comes back as [`Input::Rebuilt`].
    fn rebuild_restored(&self) {
        let (unplanned, planner) = self
            .shared
            .read(|core| (core.hub.unplanned(), core.planner.clone()));
        if unplanned.is_empty() {
            return;
        }
        let tx = self.tx.clone();
        tokio::task::spawn_blocking(move || {
            for (task, submit) in unplanned {
                let route = planner.route(&submit.goal, submit.optimality);
                let on = planner.clone();
                // The loop is gone only when navd is shutting down.
                if tx.blocking_send(Input::Rebuilt { task, route, on }).is_err() {
                    break;
                }
            }
        });
    }

    /// Decode and precheck a submit here; build its tree on the blocking pool
    /// and come back as [`Input::Planned`].
    async fn submit(&self, query: Query) {
        let submit = match self.decode::<TaskSubmit>(Kind::Submit, &query).and_then(|s| {
            self.shared
                .read(|core| core.hub.precheck(&s, self.shared.now()))
                .map(|()| s)
        }) {
            Ok(s) => s,
            Err(e) => {
                return self
                    .reply::<gracenav_proto::TaskStatus>(Kind::Submit, &query, Err(e))
                    .await;
            }
        };
        self.plan(query, submit);
    }

    /// Build a submit's route on the blocking pool; it comes back as
    /// [`Input::Planned`].
    fn plan(&self, query: Query, submit: TaskSubmit) {
        let planner = self.shared.planner();
        let on = planner.clone();
        let tx = self.tx.clone();
        let (goal, optimality) = (submit.goal.clone(), submit.optimality);
        tokio::spawn(async move {
            let route = tokio::task::spawn_blocking(move || planner.route(&goal, optimality))
                .await
                .unwrap_or_else(|e| {
                    Err(ProtoError::new(
                        ErrorCode::Internal,
                        format!("building the tree failed: {e}"),
                    ))
                });
            // The loop is gone only when navd is shutting down: no reply then.
            let _ = tx
                .send(Input::Planned {
                    query,
                    submit,
                    route,
                    on,
                })
                .await;
        });
    }

    /// Decode a map put here; build its library and graph on the blocking
    /// pool and come back as [`Input::MapBuilt`].
    async fn map_put(&self, query: Query) {
        let file = match self.decode::<MapFile>(Kind::MapPut, &query) {
            Ok(file) => file,
            Err(e) => return self.reply::<MapVersion>(Kind::MapPut, &query, Err(e)).await,
        };
        let planner = self.shared.planner();
        let tx = self.tx.clone();
        tokio::spawn(async move {
            let built = tokio::task::spawn_blocking(move || {
                let built = planner.with_map(file).map(Box::new);
                let same = built
                    .as_ref()
                    .is_ok_and(|b| b.map.geometry() == planner.map.geometry());
                (built, same)
            })
            .await
            .unwrap_or_else(|e| {
                let e = ProtoError::new(ErrorCode::Internal, format!("building the library failed: {e}"));
                (Err(e), false)
            });
            let _ = tx
                .send(Input::MapBuilt {
                    query,
                    planner: built.0,
                    same_geometry: built.1,
                })
                .await;
        });
    }

    /// Plan on `planner` from now on. Every task still to run is planned
    /// again on it: robots follow their self-contained switches meanwhile,
    /// then are re-captured from wherever they are, or balance. A map of the
    /// same geometry (a comment, a name) places the same library, node for
    /// node: routes, trees and obstacles stay, and no task notices.
    async fn swap(&self, query: Query, planner: Planner, same_geometry: bool) {
        let version = MapVersion {
            name: planner.file.name.clone(),
            version: planner.map.version().to_owned(),
        };
        tracing::info!(map = %version.name, version = version.version, policies = planner.library.len(), same_geometry, "map replaced");
        self.shared.act(|core| {
            core.planner = Arc::new(planner);
            if same_geometry {
                return ((), Vec::new());
            }
            // Blocked nodes are the old library's: planned again below.
            core.overlay = Overlay::none();
            ((), core.hub.map_changed(self.shared.now()))
        });
        // Results still in flight on the old planner are dropped when they
        // come back: these bring them again.
        self.rebuild_restored();
        self.replan_obstacles();
        self.reply(Kind::MapPut, &query, Ok(version)).await;
    }

    /// A sample on `{p}/obstacles/{source}`: the source's list replaces
    /// its last, on a map whose corners are `bounds`. Whether what is
    /// planned around changed. A bad one is dropped, counted and logged
    /// ([`Shared::bad_obstacles`]), and changes nothing.
    fn obstacles(&self, sample: &Sample, bounds: [[f64; 2]; 2]) -> bool {
        let key = sample.key_expr().as_str();
        let Some(source) = self.keys.parse_obstacle_key(key) else {
            let why = format!("the key {} names no valid source", Echo(key));
            self.shared.bad_obstacles(NO_SOURCE, &why);
            return false;
        };
        // Lifetimes and motion are intervals: on the monotonic clock.
        let now = self.shared.now().mono;
        match sample.kind() {
            SampleKind::Delete => self.lock_board().forget(&source),
            SampleKind::Put => {
                let update = wire::readable(sample.encoding())
                    .and_then(|()| {
                        decode_with::<ObstacleUpdate>(
                            &sample.payload().to_bytes(),
                            &self.config.limits.wire(),
                        )
                    })
                    .map_err(|e| format!("{}: {}", e.code, e.message));
                let ttl = self.config.obstacles.ttl;
                match update.and_then(|u| self.lock_board().put(source.clone(), &u, now, ttl, bounds)) {
                    Ok(changed) => changed,
                    Err(why) => {
                        self.shared.bad_obstacles(source.as_str(), &why);
                        false
                    }
                }
            }
        }
    }

    /// An obstacle source's liveliness token went: its obstacles go.
    fn source_liveliness(&self, sample: &Sample) {
        let Some(source) = self.keys.parse_obstacle_key(sample.key_expr().as_str()) else {
            return;
        };
        if sample.kind() == SampleKind::Delete && self.lock_board().forget(&source) {
            tracing::info!(%source, "obstacle source gone: its obstacles are forgotten");
            self.replan_obstacles();
        }
    }

    fn lock_board(&self) -> std::sync::MutexGuard<'_, Board> {
        self.board.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// When the obstacles next change by themselves (one expires, or a
    /// moving one must be swept on), on the monotonic clock of `now`.
    fn next_obstacle_change(&self, now: Now) -> Option<f64> {
        self.lock_board()
            .next_change(now.mono, self.config.obstacles.horizon)
    }

    /// Plan around the board's obstacles as they are now, on the planning
    /// thread ([`Replanner`]), unless a run is in flight or resting (then
    /// the next run does): the nodes they block and every route repaired;
    /// it comes back as [`Input::Overlaid`].
    fn replan_obstacles(&self) {
        self.replanner.request(|| {
            let obstacles = self.lock_board().at(self.shared.now().mono);
            let generation = self.generation.fetch_add(1, Ordering::Relaxed) + 1;
            let (planner, routes) = self.shared.read(|core| (core.planner.clone(), core.hub.routes()));
            let horizon = self.config.obstacles.horizon;
            Box::new(move || {
                let swept = crate::obstacle::Obstacles::new(&obstacles, horizon, generation);
                let overlay = Arc::new(Overlay::new(swept, &planner.library));
                let repaired = routes
                    .into_iter()
                    .map(|(task, route)| {
                        let new = Arc::new(planner.repaired(&route, overlay.clone()));
                        (task, (route, new))
                    })
                    .collect();
                tracing::debug!(
                    obstacles = obstacles.len(),
                    blocked = overlay.blocked.ids().len(),
                    generation,
                    "obstacles planned around"
                );
                Input::Overlaid {
                    on: planner,
                    overlay,
                    repaired,
                }
            })
        });
    }

    /// An executor's liveliness token appeared (also those alive when navd
    /// started) or went.
    fn liveliness(&self, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let robot = match self.keys.parse_robot_key(key) {
            Some(k) if k.topic == RobotTopic::Alive => k.robot,
            _ => {
                let due = self
                    .refusals
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner)
                    .admit("liveliness", Instant::now());
                if let Some(held_back) = due {
                    tracing::warn!(
                        key = %Echo(key),
                        held_back,
                        "liveliness token on a key that names no valid robot: ignored"
                    )
                }
                return;
            }
        };
        self.shared.act(|core| {
            let out = match sample.kind() {
                SampleKind::Put => core.hub.executor_back(&robot, &core.planner, self.shared.now()),
                SampleKind::Delete => core.hub.executor_gone(&robot, self.shared.now()),
            };
            ((), out)
        });
    }

    /// A query of `kind` decoded, once its key and encoding are ones navd
    /// takes ([`wire`]).
    fn decode<T: Message>(&self, kind: Kind, query: &Query) -> Result<T, ProtoError> {
        if kind.acts() {
            wire::exact(query.key_expr().as_str(), &kind.key(&self.keys))?;
        }
        if let Some(encoding) = query.encoding() {
            wire::readable(encoding)?;
        }
        let bytes = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
        decode_with(&bytes, &self.config.limits.wire())
    }

    /// Answer `query`, which reached navd's queryable of `kind`, on that
    /// queryable's own key: a query on a wildcard (`{p}/**`) so gets one
    /// reply per queryable, each saying which key answered, rather than
    /// replies that Zenoh would consolidate into one on the query's key.
    ///
    /// A refusal is logged at most once a second per queryable and code
    /// (with how many were held back), so a flood of bad queries costs a
    /// line a second, not one each.
    async fn reply<T>(&self, kind: Kind, query: &Query, result: Result<T, ProtoError>)
    where
        T: Serialize,
        Reply<T>: Message,
    {
        let key = kind.key(&self.keys);
        if let Err(e) = &result {
            let due = self
                .refusals
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .admit(&format!("{kind:?}/{}", e.code), Instant::now());
            if let Some(held_back) = due {
                tracing::info!(query = %key, code = %e.code, message = e.message, held_back, "query refused");
            }
        }
        reply(&key, query, result).await
    }
}

/// A hub call's answer, and what it publishes: nothing if it refused.
fn split_answer<S>(r: Result<(S, Vec<Outgoing>), ProtoError>) -> (Result<S, ProtoError>, Vec<Outgoing>) {
    match r {
        Ok((answer, out)) => (Ok(answer), out),
        Err(e) => (Err(e), Vec::new()),
    }
}

/// Answer `query` with one reply on `on`, errors in the envelope.
async fn reply<T>(on: &str, query: &Query, result: Result<T, ProtoError>)
where
    T: Serialize,
    Reply<T>: Message,
{
    let reply = Reply::from(result);
    let bytes = encode(&reply).or_else(|e| encode(&Reply::<T>::Error(e)));
    let bytes = match bytes {
        Ok(b) => b,
        Err(e) => {
            tracing::error!(error = %e, "cannot encode a reply");
            return;
        }
    };
    let sent = query.reply(on, bytes).encoding(Encoding::APPLICATION_JSON).await;
    if let Err(e) = sent {
        tracing::warn!(key = %Echo(query.key_expr().as_str()), error = %e, "reply failed");
    }
}
