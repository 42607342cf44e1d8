//! One robot as navd sees it: its last pose, the task it runs (a
//! [`TaskRunner`]), and the conversion of the runner's steps into protocol
//! messages. All decisions stay in the runner and its [`Supervisor`]; this
//! only translates them into self-contained [`PolicySwitch`]es and
//! [`Event`]s.

use std::sync::Arc;

use gracenav_proto as proto;
use proto::{Event, EventKind, PoseUpdate, Progress, RobotId, SwitchId, TaskId, TaskState};

use crate::connector::Measured;
use crate::library::Library;
use crate::route::{Leg, Route};
use crate::runner::{TaskRunner, TaskStep};
use crate::supervisor::{
    is_stop, leads_on, Composition, Decision, Deferred, Observation, Planning, StartWhen, Step, Supervisor,
    SwitchReason,
};
use crate::tree::Tree;

use super::state::Planner;

/// A message for the network, in the order it must go out.
#[derive(Debug, Clone, PartialEq)]
pub enum Outgoing {
    /// On the robot's switch key, reliably: a [`proto::PolicySwitch`].
    Switch(SwitchOrder),
    /// On the robot's events key.
    Event(Event),
}

/// A policy switch decided for a robot, spliced into its payload only when
/// it is sent: a re-capture's switch leaves before the one sent ahead of it
/// is spliced (a body copy each, tens of kilobytes).
#[derive(Debug, Clone, PartialEq)]
pub struct SwitchOrder {
    /// The robot it is for.
    pub robot: RobotId,
    /// The task it belongs to.
    pub task: TaskId,
    /// Its id.
    pub id: SwitchId,
    /// The library node or connector it runs.
    pub step: Step,
    /// When the robot starts it.
    pub when: StartWhen,
}

impl SwitchOrder {
    /// The [`proto::PolicySwitch`] payload, on the planner it was decided on.
    /// Fails only for a library with non-finite numbers, which loading
    /// refuses.
    pub fn payload(&self, planner: &Planner) -> Result<proto::SwitchPayload, proto::ProtoError> {
        planner.switches.encode(
            &planner.library,
            &self.robot,
            &self.task,
            self.id,
            &self.step,
            self.when,
        )
    }
}

/// How a task ended, for the task registry.
#[derive(Debug, Clone, PartialEq)]
pub struct Ended {
    /// The task.
    pub task: TaskId,
    /// `done` or `cancelled`.
    pub state: TaskState,
}

/// The task a robot is running.
#[derive(Debug, Clone)]
struct Running {
    task: TaskId,
    /// Its route, leg and supervisor.
    runner: TaskRunner,
    /// The task's first switch id: the supervisor counts up from it, so a
    /// pose's `executing` switch is this task's exactly when not below it.
    first_switch: u64,
    /// The obstacles that blocked the way it was on when its route was
    /// last repaired, for the events of the re-route.
    rerouted_by: Vec<String>,
    /// Obstacles blocked every way on: the robot was stopped and waits, and
    /// the switch that takes it on is a re-route.
    blocked: bool,
    /// It came to a new leg (a goal reached, a loop done) since the task
    /// registry last took its progress ([`Robot::moved_on`]).
    moved: bool,
}

/// What a robot decided on a pose or a start: the messages to send, and
/// the task it ended, if one did.
pub type Decided = (Vec<Outgoing>, Option<Ended>);

/// One robot.
#[derive(Debug, Clone)]
pub struct Robot {
    id: RobotId,
    /// The last valid pose received.
    pub last_pose: Option<PoseUpdate>,
    /// The lean rate, from the last two poses (rad/s).
    lean_rate: [f64; 2],
    /// The first switch id of the next task: ids count up for the robot's
    /// whole life in this navd, across tasks.
    next_switch: u64,
    running: Option<Running>,
}

impl Robot {
    /// A robot seen for the first time.
    pub fn new(id: RobotId) -> Self {
        Robot {
            id,
            last_pose: None,
            lean_rate: [0.0; 2],
            next_switch: 1,
            running: None,
        }
    }

    /// Its id.
    pub fn id(&self) -> &RobotId {
        &self.id
    }

    /// The tree of the running task's leg: the way toward the goal it is
    /// on now.
    pub fn tree(&self) -> Option<&Arc<Tree>> {
        self.running.as_ref().map(|run| run.runner.tree())
    }

    /// The task it runs, if any.
    pub fn running_task(&self) -> Option<&TaskId> {
        self.running.as_ref().map(|r| &r.task)
    }

    /// Start `task` along `route` from `leg` (the first leg, or where a
    /// resumed task had come to) now, replacing (cancelling) any running
    /// task. With a known pose the first switch goes out at once rather than
    /// on the next pose.
    ///
    /// A robot that moves on a step of the task it replaces keeps to that
    /// step and hands over into the new task's tree at its end
    /// ([`Supervisor::taking_over`]), where that step leads on into it.
    pub fn start(
        &mut self,
        task: TaskId,
        route: Arc<Route>,
        leg: Leg,
        planner: &Planner,
        now: f64,
    ) -> Decided {
        self.start_with(task, route, leg, planner, None, now)
    }

    /// [`Robot::check_start`], then [`Robot::start`], unless either needs
    /// a connector: then `None`, and the robot is as it was, for the
    /// caller to start the task where the milliseconds of a connector's
    /// verification hold up no other robot (as [`Robot::on_pose_quick`]).
    pub fn start_quick(
        &mut self,
        task: TaskId,
        route: Arc<Route>,
        leg: Leg,
        planner: &Planner,
        now: f64,
    ) -> Option<Result<Decided, proto::ProtoError>> {
        let deferred = Deferred::default();
        let checked = self.check_start(&route, leg, planner, Some(&deferred));
        if deferred.raised() {
            return None;
        }
        if let Err(e) = checked {
            return Some(Err(e));
        }
        let mut trial = self.clone();
        let started = trial.start_with(task, route, leg, planner, Some(&deferred), now);
        if deferred.raised() {
            return None;
        }
        *self = trial;
        Some(Ok(started))
    }

    fn start_with(
        &mut self,
        task: TaskId,
        route: Arc<Route>,
        leg: Leg,
        planner: &Planner,
        deferred: Option<&Deferred>,
        now: f64,
    ) -> Decided {
        let mut out = Vec::new();
        let taken = self.taken_over(&route, leg, planner);
        let replaced = self.end(TaskState::Cancelled, now, &mut out);
        let (supervisor, first_switch) = match taken {
            Some((supervisor, running)) => {
                // The task runs from now, on the step it took over: a
                // domain exit from that step is this task's.
                out.push(self.event(&task, now, EventKind::Started));
                (supervisor, running)
            }
            None => (
                Supervisor::starting_at(self.next_switch).composing(planner.composition),
                self.next_switch,
            ),
        };
        self.running = Some(Running {
            task,
            runner: TaskRunner::new(route, leg, supervisor),
            first_switch,
            rerouted_by: Vec::new(),
            blocked: false,
            moved: false,
        });
        if let Some(pose) = self.last_pose.clone() {
            self.observe(&pose, planner, deferred, now, &mut out);
        }
        (out, replaced)
    }

    /// `Ok` if a task along `route` from `leg` can start on this robot now:
    /// it takes over the step the robot runs ([`Robot::start`]), or the
    /// tree is entered from the last pose ([`Planner::check_start`]), or no
    /// pose came yet (the first one starts it). Else `not_covered` or
    /// `unreachable`, saying why. With `deferred`, as
    /// [`Planner::check_start`].
    pub fn check_start(
        &self,
        route: &Route,
        leg: Leg,
        planner: &Planner,
        deferred: Option<&Deferred>,
    ) -> Result<(), proto::ProtoError> {
        let Some(pose) = &self.last_pose else {
            return Ok(());
        };
        if self.taken_over(route, leg, planner).is_some() {
            return Ok(());
        }
        let at = Measured {
            state: pose.state,
            lean: pose.lean,
            lean_rate: self.lean_rate,
        };
        planner.check_start(route.tree(leg), &at, deferred)
    }

    /// The running task's supervisor taken over for a task along `route`
    /// from `leg`, and the switch it took over: when the last pose reports
    /// a step of it running that leads on into that leg's tree. Not in the
    /// prepares baseline, which sends nothing ahead to hand over to.
    fn taken_over(&self, route: &Route, leg: Leg, planner: &Planner) -> Option<(Supervisor, u64)> {
        if planner.composition != Composition::Graceful {
            return None;
        }
        let run = self.running.as_ref()?;
        let executing = self.last_pose.as_ref()?.executing?.switch.0;
        let supervisor = Supervisor::taking_over(run.runner.supervisor(), &planner.library, executing)?;
        let planning = planner.planning(&route.overlay().obstacles);
        leads_on(&planning, route.tree(leg), supervisor.current_step()?).then_some((supervisor, executing))
    }

    /// Let go of the running task without ending it (its routes are about
    /// to be rebuilt): the executor keeps the switches it has. The leg it
    /// had come to, if a task was running.
    pub fn suspend(&mut self) -> Option<Leg> {
        let run = self.running.take()?;
        self.next_switch = run.runner.supervisor().next_switch_id();
        Some(run.runner.leg())
    }

    /// Stop the running task if it is `task`; `None` if it is not running.
    /// A robot that executes a switch is sent a stopping connector at once,
    /// so it comes to rest within its braking distance instead of after the
    /// switches it holds; where none verifies, it ends those.
    pub fn cancel(&mut self, task: &TaskId, planner: &Planner, now: f64) -> Option<(Vec<Outgoing>, Ended)> {
        self.cancel_with(task, planner, None, now)
    }

    /// [`Robot::cancel`], unless its stop needs a connector (a robot that
    /// executes a switch): then the task ends at once, without a stop yet,
    /// and the robot as it was before comes back too, for the caller to
    /// compute the stop on it ([`Robot::cancel`] on that copy) where the
    /// milliseconds of a connector's verification hold up no other robot.
    pub fn cancel_quick(
        &mut self,
        task: &TaskId,
        planner: &Planner,
        now: f64,
    ) -> Option<(Vec<Outgoing>, Ended, Option<Robot>)> {
        let deferred = Deferred::default();
        let mut trial = self.clone();
        let (out, ended) = trial.cancel_with(task, planner, Some(&deferred), now)?;
        if !deferred.raised() {
            *self = trial;
            return Some((out, ended, None));
        }
        let before = self.clone();
        let mut out = Vec::new();
        let ended = self.end(TaskState::Cancelled, now, &mut out)?;
        Some((out, ended, Some(before)))
    }

    fn cancel_with(
        &mut self,
        task: &TaskId,
        planner: &Planner,
        deferred: Option<&Deferred>,
        now: f64,
    ) -> Option<(Vec<Outgoing>, Ended)> {
        if self.running_task() != Some(task) {
            return None;
        }
        let mut out = Vec::new();
        if let (Some(run), Some(pose)) = (self.running.as_mut(), &self.last_pose) {
            let route = run.runner.route().clone();
            let planning = Planning {
                deferred,
                ..planner.planning(&route.overlay().obstacles)
            };
            match run.runner.halt(&planning, &observation(pose, self.lean_rate)) {
                Some(Ok(Decision::Switch { id, step, when, .. })) => {
                    out.push(Outgoing::Switch(SwitchOrder {
                        robot: self.id.clone(),
                        task: run.task.clone(),
                        id: SwitchId(id),
                        step,
                        when,
                    }))
                }
                // Deferred: computed again where connectors may be.
                Some(Err(_)) if deferred.is_some_and(Deferred::raised) => {}
                Some(Err(why)) => {
                    tracing::info!(robot = %self.id, %why, "cancelled: no stop verified, the robot ends its switches")
                }
                _ => {}
            }
        }
        let ended = self.end(TaskState::Cancelled, now, &mut out)?;
        Some((out, ended))
    }

    /// Go on along `route`, the running task's route repaired for new
    /// obstacles ([`Route::repaired`]), at once from the last pose: the
    /// supervisor sends a new switch ahead where the old one's way is
    /// blocked, or re-captures where the running step itself is.
    pub fn reroute(&mut self, route: Arc<Route>, planner: &Planner, now: f64) -> Decided {
        let mut out = Vec::new();
        let Some(run) = self.running.as_mut() else {
            return (out, None);
        };
        // The way it was on, from the running step: what blocks it is what
        // the events name.
        let old = run.runner.tree();
        let way: Vec<u32> = run
            .runner
            .supervisor()
            .current_step()
            .and_then(Step::lead)
            .map(|n| {
                std::iter::successors(Some(n), |&n| old.next(n))
                    .take(REROUTE_LOOKAHEAD)
                    .collect()
            })
            .unwrap_or_default();
        run.rerouted_by = route.overlay().naming(&way);
        run.runner.reroute(route);
        let ended = match self.last_pose.clone() {
            Some(pose) => self.observe(&pose, planner, None, now, &mut out),
            None => None,
        };
        (out, ended)
    }

    /// Take a decoded pose: run the supervisor and translate what it decides.
    pub fn on_pose(&mut self, pose: PoseUpdate, planner: &Planner, now: f64) -> Decided {
        self.take_pose(pose, planner, None, now)
    }

    /// [`Robot::on_pose`], unless the pose's step needs a connector (a
    /// re-capture off every start domain, a stop, a retry while
    /// balancing): then `None`, and the robot is as it was, for the caller
    /// to run `on_pose` where the milliseconds of a connector's
    /// verification hold up no other robot.
    pub fn on_pose_quick(&mut self, pose: &PoseUpdate, planner: &Planner, now: f64) -> Option<Decided> {
        if self.running.is_none() {
            // Nothing runs, so nothing is decided: no connector either.
            return Some(self.on_pose(pose.clone(), planner, now));
        }
        let deferred = Deferred::default();
        let mut trial = self.clone();
        let taken = trial.take_pose(pose.clone(), planner, Some(&deferred), now);
        if deferred.raised() {
            return None;
        }
        *self = trial;
        Some(taken)
    }

    fn take_pose(
        &mut self,
        pose: PoseUpdate,
        planner: &Planner,
        deferred: Option<&Deferred>,
        now: f64,
    ) -> Decided {
        // After a navd restart the executor may still run switches of the
        // last navd: count on from them, so that ids never repeat.
        if let Some(e) = pose.executing.filter(|_| self.running.is_none()) {
            self.next_switch = self.next_switch.max(e.switch.0 + 1);
        }
        self.lean_rate = match &self.last_pose {
            Some(prev) if pose.time > prev.time && pose.time - prev.time <= LEAN_RATE_GAP => {
                let dt = pose.time - prev.time;
                [0, 1].map(|i| (pose.lean[i] - prev.lean[i]) / dt)
            }
            _ => [0.0; 2],
        };
        let mut out = Vec::new();
        let ended = self.observe(&pose, planner, deferred, now, &mut out);
        self.last_pose = Some(pose);
        (out, ended)
    }

    /// The leg the running task came to, if it moved on to it since this
    /// was last asked: the registry records a task's progress from this,
    /// not from the events the step sent.
    pub fn moved_on(&mut self) -> Option<Leg> {
        let run = self.running.as_mut()?;
        std::mem::take(&mut run.moved).then_some(run.runner.leg())
    }

    /// The running task's progress along its route.
    pub fn progress(&self, library: &Library) -> Progress {
        let mut progress = Progress::default();
        if let Some(run) = &self.running {
            let leg = run.runner.leg();
            progress.goal_index = leg.goal_index;
            progress.loop_index = leg.loop_index;
            if let Some(step) = run.runner.supervisor().current_step() {
                let (policies, time) = to_go(library, run.runner.tree(), step);
                progress.policies_to_go = Some(policies);
                progress.time_to_go = Some(time);
            }
        }
        progress
    }

    fn observe(
        &mut self,
        pose: &PoseUpdate,
        planner: &Planner,
        deferred: Option<&Deferred>,
        now: f64,
        out: &mut Vec<Outgoing>,
    ) -> Option<Ended> {
        let library = &*planner.library;
        let run = self.running.as_mut()?;
        let obs = observation(pose, self.lean_rate);
        // The switch of this task the robot reports running: the one a
        // domain exit leaves.
        let ours = pose
            .executing
            .map(|e| e.switch)
            .filter(|s| s.0 >= run.first_switch);
        let route = run.runner.route().clone();
        let planning = Planning {
            deferred,
            ..planner.planning(&route.overlay().obstacles)
        };
        let before = run.runner.leg();
        let steps = run.runner.observe(&planning, &obs);
        run.moved |= run.runner.leg() != before && !run.runner.is_done();
        let mut reached = false;
        let mut events = Vec::new();
        for step in steps {
            match step {
                TaskStep::Switch {
                    id,
                    step,
                    when,
                    reason,
                    leg,
                } => {
                    let id = SwitchId(id);
                    let (policies_to_go, time_to_go) = to_go(library, run.runner.route().tree(leg), &step);
                    let name = step.policy(library).label();
                    let stop = is_stop(&step);
                    // On again after obstacles blocked every way: a way
                    // opened, which is a re-route too.
                    let reason = match reason {
                        SwitchReason::Recapture | SwitchReason::Resume if run.blocked => {
                            SwitchReason::Reroute
                        }
                        other => other,
                    };
                    out.push(Outgoing::Switch(SwitchOrder {
                        robot: self.id.clone(),
                        task: run.task.clone(),
                        id,
                        step,
                        when,
                    }));
                    match reason {
                        SwitchReason::Start => {
                            events.push(EventKind::Started);
                            events.push(EventKind::Switch {
                                switch: id,
                                policy: name,
                                policies_to_go,
                                time_to_go,
                            });
                        }
                        SwitchReason::Next | SwitchReason::Sooner | SwitchReason::Stop => {
                            events.push(EventKind::Switch {
                                switch: id,
                                policy: name,
                                policies_to_go,
                                time_to_go,
                            })
                        }
                        SwitchReason::Reroute if stop => {
                            run.blocked = true;
                            events.push(EventKind::Blocked {
                                obstacles: run.rerouted_by.clone(),
                            });
                        }
                        SwitchReason::Reroute => {
                            run.blocked = false;
                            events.push(EventKind::Rerouted {
                                switch: id,
                                policy: name,
                                time_to_go,
                                obstacles: run.rerouted_by.clone(),
                            });
                        }
                        SwitchReason::Recapture | SwitchReason::Resume => {
                            if let (SwitchReason::Recapture, Some(left)) = (reason, ours) {
                                events.push(EventKind::DomainExit {
                                    switch: left,
                                    state: pose.state,
                                });
                            }
                            events.push(EventKind::Recaptured {
                                switch: id,
                                policy: name,
                                time_to_go,
                            });
                        }
                    }
                }
                TaskStep::Balance { state, why } => {
                    // A stop for obstacles that ended is no exit: the robot
                    // waits where it was brought to rest.
                    if let Some(left) = ours.filter(|_| !run.blocked) {
                        events.push(EventKind::DomainExit { switch: left, state });
                    }
                    if let Some(why) = &why {
                        tracing::info!(robot = %self.id, ?state, %why, "no connector: balancing");
                    }
                    events.push(EventKind::Balancing {
                        state,
                        why: why.map(|e| e.to_string()),
                    });
                }
                TaskStep::GoalReached { leg } => events.push(EventKind::GoalReached {
                    goal_index: leg.goal_index,
                    loop_index: leg.loop_index,
                }),
                TaskStep::LoopDone { loop_index } => events.push(EventKind::LoopDone { loop_index }),
                TaskStep::Done => reached = true,
            }
        }
        let task = run.task.clone();
        out.extend(events.into_iter().map(|kind| self.event(&task, now, kind)));
        if reached {
            return self.end(TaskState::Done, now, out);
        }
        None
    }

    /// End the running task in `state` (`done` or `cancelled`), with its event.
    fn end(&mut self, state: TaskState, now: f64, out: &mut Vec<Outgoing>) -> Option<Ended> {
        let run = self.running.take()?;
        self.next_switch = run.runner.supervisor().next_switch_id();
        let kind = match state {
            TaskState::Done => EventKind::Done,
            _ => EventKind::Cancelled,
        };
        out.push(self.event(&run.task, now, kind));
        Some(Ended {
            task: run.task,
            state,
        })
    }

    fn event(&self, task: &TaskId, now: f64, kind: EventKind) -> Outgoing {
        Outgoing::Event(Event {
            robot: self.id.clone(),
            task: task.clone(),
            time: now,
            kind,
        })
    }
}

/// How many nodes of the way a robot was on are looked at to name the
/// obstacles that blocked it.
const REROUTE_LOOKAHEAD: usize = 64;

/// Poses further apart than this (s) give no lean rate: the robot may have
/// done anything in between.
const LEAN_RATE_GAP: f64 = 0.1;

/// What the supervisor sees of a pose, with the lean rate estimated.
fn observation(pose: &PoseUpdate, lean_rate: [f64; 2]) -> Observation {
    Observation {
        t: pose.time,
        state: pose.state,
        lean: pose.lean,
        lean_rate,
        executing: pose.executing.map(|e| (e.switch.0, e.elapsed)),
    }
}

/// Policies after `step` and the time to run `step` and all of them (s):
/// the durations along the tree, whatever it minimises, and the arrival's.
fn to_go(library: &Library, tree: &Tree, step: &Step) -> (u32, f64) {
    let path = step.lead().map_or_else(Vec::new, |n| tree.path_from(n));
    let arrival = tree.arrival().map(|a| a.policy.primitive.duration);
    let mut time: f64 = path.iter().map(|&n| library.policy(n).primitive.duration).sum();
    let mut policies = path.len();
    if let Step::Connector(c) = step {
        time += c.policy.primitive.duration;
        policies += 1;
    }
    // With an arrival the goal node does not run: the arrival does.
    if let Some(a) = arrival.filter(|_| path.last() == Some(&tree.goal)) {
        time += a - library.policy(tree.goal).primitive.duration;
    }
    (policies.saturating_sub(1) as u32, time)
}

#[cfg(test)]
mod tests;
