//! One task run along its route: the supervisor, leg by leg.
//!
//! A task is a [`Route`] (one single-goal tree per goal, a patrol's order
//! and loops, a rest after the last goal) and the [`Supervisor`] that
//! switches the robot's policies toward the goal of the leg it is on and,
//! without stopping there, toward the next one's (DESIGN §5). The
//! [`TaskRunner`] owns both and the leg, and turns the supervisor's
//! decisions into [`TaskStep`]s: the switches and balances to send, and
//! where the task has come to (a goal reached, a loop done, the task done).
//!
//! The offline closed loop ([`crate::offline`]) and navd's robots run tasks
//! through it, patrols and point goals alike; a task's progress is the
//! runner's leg, never read back from what was sent.

use std::sync::Arc;

use serde::Serialize;

use crate::connector::ConnectorError;
use crate::route::{Leg, Route};
use crate::sim::PositionState;
use crate::supervisor::{Decision, Observation, Planning, StartWhen, Step, Supervisor, SwitchReason};
use crate::tree::Tree;

/// What a task does on one observation, in order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum TaskStep {
    /// Execute `step` as switch `id`, on the way along `leg`.
    Switch {
        /// Switch id.
        id: u64,
        /// A library node or a connector.
        step: Step,
        /// Now, or after another switch ends.
        when: StartWhen,
        /// Why it was sent.
        reason: SwitchReason,
        /// The leg whose tree it leads along.
        leg: Leg,
    },
    /// No start domain holds the state and no connector could be had:
    /// balance in place (the supervisor keeps trying).
    Balance {
        /// The state that no start domain holds.
        state: PositionState,
        /// Why no connector was sent.
        why: Option<ConnectorError>,
    },
    /// The goal of `leg` is reached (never said of the rest after a
    /// patrol's last goal, which is no goal of the task's).
    GoalReached {
        /// The leg whose goal it is.
        leg: Leg,
    },
    /// A patrol loop is done: its last goal reached.
    LoopDone {
        /// The loop, from 0.
        loop_index: u32,
    },
    /// The last leg's goal is reached: the task is done, and the runner
    /// decides nothing more.
    Done,
}

/// A task along its route, from a leg.
#[derive(Debug, Clone)]
pub struct TaskRunner {
    route: Arc<Route>,
    leg: Leg,
    supervisor: Supervisor,
    done: bool,
}

impl TaskRunner {
    /// `route` run from `leg` (the first, or where a resumed task had come
    /// to) by `supervisor` (fresh, or one taken over from the task before).
    pub fn new(route: Arc<Route>, leg: Leg, supervisor: Supervisor) -> TaskRunner {
        TaskRunner {
            route,
            leg,
            supervisor,
            done: false,
        }
    }

    /// Take one observation: the supervisor decides toward the goal of the
    /// leg's tree, and past it toward the next leg's, and the leg moves on
    /// as goals are reached. `planning`'s obstacles are the route's own
    /// ([`Route::overlay`]): the trees avoid exactly those.
    pub fn observe(&mut self, planning: &Planning, obs: &Observation) -> Vec<TaskStep> {
        if self.done {
            return Vec::new();
        }
        let route = self.route.clone();
        let planning = Planning {
            obstacles: &route.overlay().obstacles,
            ..*planning
        };
        let next = route.after(self.leg).map(|leg| &**route.tree(leg));
        let decisions = self
            .supervisor
            .observe_toward(&planning, route.tree(self.leg), next, obs);
        let mut steps = Vec::with_capacity(decisions.len());
        for decision in decisions {
            match decision {
                Decision::Switch {
                    id,
                    step,
                    when,
                    reason,
                } => steps.push(TaskStep::Switch {
                    id,
                    step,
                    when,
                    reason,
                    leg: self.leg,
                }),
                Decision::Balance { state, why } => steps.push(TaskStep::Balance { state, why }),
                Decision::GoalReached => self.reached(&mut steps),
            }
        }
        steps
    }

    /// The leg's goal reached: said, and the next leg taken, or the task
    /// done.
    fn reached(&mut self, steps: &mut Vec<TaskStep>) {
        let leg = self.leg;
        if !leg.resting {
            steps.push(TaskStep::GoalReached { leg });
        }
        if self.route.ends_loop(leg) {
            steps.push(TaskStep::LoopDone {
                loop_index: leg.loop_index,
            });
        }
        match self.route.after(leg) {
            Some(next) => self.leg = next,
            None => {
                self.done = true;
                steps.push(TaskStep::Done);
            }
        }
    }

    /// Stop the robot where it is (a cancel): [`Supervisor::halt`], on the
    /// route's obstacles.
    pub fn halt(
        &mut self,
        planning: &Planning,
        obs: &Observation,
    ) -> Option<Result<Decision, ConnectorError>> {
        let route = self.route.clone();
        let planning = Planning {
            obstacles: &route.overlay().obstacles,
            ..*planning
        };
        self.supervisor.halt(&planning, obs)
    }

    /// Go on along `route` instead, from the same leg: the route repaired
    /// for new obstacles ([`Route::repaired`]).
    pub fn reroute(&mut self, route: Arc<Route>) {
        self.route = route;
    }

    /// The route.
    pub fn route(&self) -> &Arc<Route> {
        &self.route
    }

    /// The leg it is on (after the last, once done).
    pub fn leg(&self) -> Leg {
        self.leg
    }

    /// The tree of the leg it is on.
    pub fn tree(&self) -> &Arc<Tree> {
        self.route.tree(self.leg)
    }

    /// The supervisor, for what it has sent.
    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }

    /// Whether the task is done.
    pub fn is_done(&self) -> bool {
        self.done
    }
}
