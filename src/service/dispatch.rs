//! The loop's side of the service: what a query, a built plan, a map put,
//! an obstacle update or a liveliness change does, one [`Input`] at a time,
//! on the [`Shared`] hub and planner. [`super::run`] declares the
//! callbacks that feed it.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use gracenav_proto::{
    decode_with, encode, Echo, ErrorCode, Keys, MapFile, MapGet, MapVersion, Message, ObstacleUpdate,
    ProtoError, Reply, RobotTopic, TaskCancel, TaskId, TaskStatus, TaskStatusRequest, TaskSubmit,
};
use serde::Serialize;
use tokio::sync::mpsc;
use zenoh::bytes::Encoding;
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};

use crate::obstacle::Overlay;
use crate::route::Route;

use super::clock::Now;
use super::config::ServiceConfig;
use super::obstacles::Board;
use super::replan::Replanner;
use super::robot::Outgoing;
use super::shared::Shared;
use super::state::Planner;
use super::throttle::Throttle;
use super::{avoiding, hub, wire, NO_SOURCE};

/// Which queryable a query came in on.
#[derive(Debug, Clone, Copy)]
pub(super) enum Kind {
    Submit,
    Cancel,
    Status,
    MapGet,
    MapPut,
}

impl Kind {
    /// Every queryable navd declares.
    pub(super) const ALL: [Kind; 5] = [
        Kind::Submit,
        Kind::Cancel,
        Kind::Status,
        Kind::MapGet,
        Kind::MapPut,
    ];

    /// Its key under `keys`.
    pub(super) fn key(self, keys: &Keys) -> String {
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
    pub(super) fn acts(self) -> bool {
        matches!(self, Kind::Submit | Kind::Cancel | Kind::MapPut)
    }
}

/// What the loop handles.
pub(super) enum Input {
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

/// The loop's state.
pub(super) struct Service {
    pub(super) keys: Keys,
    pub(super) config: ServiceConfig,
    pub(super) shared: Arc<Shared>,
    pub(super) tx: mpsc::Sender<Input>,
    /// The obstacles reported (only the loop touches it).
    pub(super) board: Mutex<Board>,
    /// The last overlay generation handed out.
    pub(super) generation: AtomicU64,
    /// Where obstacles are planned around.
    pub(super) replanner: Replanner,
    /// When each kind of refused query, and a bad liveliness key, was last
    /// logged.
    pub(super) refusals: Mutex<Throttle>,
}

impl Service {
    pub(super) async fn handle(&self, input: Input) {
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
    pub(super) fn rebuild_restored(&self) {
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
    pub(super) fn obstacles(&self, sample: &Sample, bounds: [[f64; 2]; 2]) -> bool {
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
    pub(super) fn source_liveliness(&self, sample: &Sample) {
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
    pub(super) fn next_obstacle_change(&self, now: Now) -> Option<f64> {
        self.lock_board()
            .next_change(now.mono, self.config.obstacles.horizon)
    }

    /// Plan around the board's obstacles as they are now, on the planning
    /// thread ([`Replanner`]), unless a run is in flight or resting (then
    /// the next run does): the nodes they block and every route repaired;
    /// it comes back as [`Input::Overlaid`].
    pub(super) fn replan_obstacles(&self) {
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
    pub(super) fn liveliness(&self, sample: &Sample) {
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
