//! Obstacle updates: each source's list on the board, and the board
//! planned around on the planning thread, every route repaired for it.

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::{Arc, PoisonError};

use gracenav_proto::{decode_with, Echo, ObstacleUpdate, TaskId};
use zenoh::sample::{Sample, SampleKind};

use crate::obstacle::Overlay;
use crate::route::Route;

use super::super::clock::Now;
use super::super::obstacles::Board;
use super::super::state::Planner;
use super::super::{wire, NO_SOURCE};
use super::{Input, Service};

impl Service {
    /// A sample on `{p}/obstacles/{source}`: the source's list replaces
    /// its last, on a map whose corners are `bounds`. Whether what is
    /// planned around changed. A bad one is dropped, counted and logged
    /// ([`Shared::bad_obstacles`]), and changes nothing.
    pub(in crate::service) fn obstacles(&self, sample: &Sample, bounds: [[f64; 2]; 2]) -> bool {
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
    pub(in crate::service) fn source_liveliness(&self, sample: &Sample) {
        let Some(source) = self.keys.parse_obstacle_key(sample.key_expr().as_str()) else {
            return;
        };
        if sample.kind() == SampleKind::Delete && self.lock_board().forget(&source) {
            tracing::info!(%source, "obstacle source gone: its obstacles are forgotten");
            self.replan_obstacles();
        }
    }

    pub(super) fn lock_board(&self) -> std::sync::MutexGuard<'_, Board> {
        self.board.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// When the obstacles next change by themselves (one expires, or a
    /// moving one must be swept on), on the monotonic clock of `now`.
    pub(in crate::service) fn next_obstacle_change(&self, now: Now) -> Option<f64> {
        self.lock_board()
            .next_change(now.mono, self.config.obstacles.horizon)
    }

    /// Plan around the board's obstacles as they are now, on the planning
    /// thread ([`Replanner`]), unless a run is in flight or resting (then
    /// the next run does): the nodes they block and every route repaired;
    /// it comes back as [`Input::Overlaid`].
    pub(in crate::service) fn replan_obstacles(&self) {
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

    /// Plan among `overlay`'s obstacles from now on, unless it was made on a
    /// planner a map put replaced or a later update overtook it; then the
    /// next planning run, if one is due.
    pub(super) fn overlaid(
        &self,
        on: Arc<Planner>,
        overlay: Arc<Overlay>,
        repaired: HashMap<TaskId, (Arc<Route>, Arc<Route>)>,
    ) {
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
}
