//! The loop's side of the service: what a query, a built plan, a map put,
//! an obstacle update or a liveliness change does, one [`Input`] at a time,
//! on the [`Shared`] hub and planner. [`super::run`] declares the
//! callbacks that feed it.
//!
//! - [`tasks`]: submits, and the routes of restored tasks rebuilt;
//! - [`map`]: map puts;
//! - [`obstacles`]: obstacle updates and planning around them.

use std::collections::HashMap;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use gracenav_proto::{
    decode_with, encode, Echo, Keys, MapGet, MapVersion, Message, ProtoError, Reply, RobotTopic, TaskCancel,
    TaskId, TaskStatusRequest, TaskSubmit,
};
use serde::Serialize;
use tokio::sync::mpsc;
use zenoh::bytes::Encoding;
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};

use crate::obstacle::Overlay;
use crate::route::Route;

use super::config::ServiceConfig;
use super::obstacles::Board;
use super::replan::Replanner;
use super::robot::Outgoing;
use super::shared::Shared;
use super::state::Planner;
use super::throttle::Throttle;
use super::{avoiding, hub, wire};

mod map;
mod obstacles;
mod tasks;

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
            } => self.overlaid(on, overlay, repaired),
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
            } => self.started(query, submit, started, on, overlay).await,
        }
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
