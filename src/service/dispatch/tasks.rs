//! Submits: decoded and prechecked, their routes built on the blocking
//! pool, accepted under the lock (a start that needs a connector computed
//! off it); and the routes of tasks restored from the store rebuilt.

use std::sync::Arc;

use gracenav_proto::{ErrorCode, ProtoError, TaskStatus, TaskSubmit};
use zenoh::query::Query;

use crate::obstacle::Overlay;
use crate::route::Route;

use super::super::avoiding;
use super::super::hub;
use super::super::shared::Urgency;
use super::super::state::Planner;
use super::{split_answer, Input, Kind, Service};

/// What a submit whose route was built comes to under the lock.
enum Planned {
    /// Its planner was replaced: plan again.
    Again,
    /// Accepted or refused.
    Answer(Result<TaskStatus, ProtoError>),
    /// To be started off the lock, on that planner among those obstacles.
    Start(Box<hub::StartJob>, Arc<Planner>, Arc<Overlay>),
}

impl Service {
    /// Accept a submit whose route was built, unless it was built on a
    /// planner a map put has replaced since: then plan it again. A task
    /// that starts at once on a robot that has sent a pose is started off
    /// the lock ([`shared::OffLock`]) and comes back as [`Input::Started`].
    pub(super) async fn planned(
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
                    Urgency::Start,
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
    pub(in crate::service) fn rebuild_restored(&self) {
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
    pub(super) async fn submit(&self, query: Query) {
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

    /// A submit that starts at once, its start computed off the lock: taken
    /// if the planner and obstacles it was computed among still stand, else
    /// computed again by the hub.
    pub(super) async fn started(
        &self,
        query: Query,
        submit: TaskSubmit,
        started: Option<Box<hub::Started>>,
        on: Arc<Planner>,
        overlay: Arc<Overlay>,
    ) {
        let (result, slow) = self.shared.act(|core| {
            let now = self.shared.now();
            let (result, out, slow) = match started {
                Some(started) => {
                    let stale = !Arc::ptr_eq(&on, &core.planner) || !Arc::ptr_eq(&overlay, &core.overlay);
                    core.hub
                        .submit_started(&submit, *started, stale, &core.planner, now)
                }
                None => {
                    let (out, slow) = core.hub.release(&submit.robot, &core.planner, now);
                    let error = ProtoError::new(ErrorCode::Internal, "starting the task failed in navd");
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
