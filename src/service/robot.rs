//! One robot as navd sees it: its last pose, the task it runs with that
//! task's supervisor, and the conversion of the supervisor's decisions into
//! protocol messages. All decisions stay in [`Supervisor`]; this only
//! translates them into self-contained [`PolicySwitch`]es and [`Event`]s.

use std::sync::Arc;

use gracenav_proto as proto;
use proto::{Event, EventKind, PoseUpdate, Progress, RobotId, SwitchId, TaskId, TaskState};

use crate::connector::Measured;
use crate::library::Library;
use crate::supervisor::{
    is_stop, leads_on, Composition, Decision, Deferred, Observation, Planning, StartWhen, Step, Supervisor,
    SwitchReason,
};
use crate::tree::Tree;

use super::route::{Leg, Route};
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
    route: Arc<Route>,
    leg: Leg,
    supervisor: Supervisor,
    /// The task's first switch id: the supervisor counts up from it, so a
    /// pose's `executing` switch is this task's exactly when not below it.
    first_switch: u64,
    /// The obstacles that blocked the way it was on when its route was
    /// last repaired, for the events of the re-route.
    rerouted_by: Vec<String>,
    /// Obstacles blocked every way on: the robot was stopped and waits, and
    /// the switch that takes it on is a re-route.
    blocked: bool,
}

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
        self.running.as_ref().map(|run| run.route.tree(run.leg))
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
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        &mut self,
        task: TaskId,
        route: Arc<Route>,
        leg: Leg,
        planner: &Planner,
        now: f64,
    ) -> (Vec<Outgoing>, Option<Ended>) {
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
            route,
            leg,
            supervisor,
            first_switch,
            rerouted_by: Vec::new(),
            blocked: false,
        });
        if let Some(pose) = self.last_pose.clone() {
            self.observe(&pose, planner, None, now, &mut out);
        }
        (out, replaced)
    }

    /// `Ok` if a task along `route` from `leg` can start on this robot now:
    /// it takes over the step the robot runs ([`Robot::start`]), or the
    /// tree is entered from the last pose ([`Planner::check_start`]), or no
    /// pose came yet (the first one starts it). Else `not_covered` or
    /// `unreachable`, saying why.
    pub fn check_start(&self, route: &Route, leg: Leg, planner: &Planner) -> Result<(), proto::ProtoError> {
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
        planner.check_start(route.tree(leg), &at)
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
        let supervisor = Supervisor::taking_over(&run.supervisor, &planner.library, executing)?;
        let planning = planner.planning(&route.overlay().obstacles);
        leads_on(&planning, route.tree(leg), supervisor.current_step()?).then_some((supervisor, executing))
    }

    /// Let go of the running task without ending it (its routes are about
    /// to be rebuilt): the executor keeps the switches it has. The leg it
    /// had come to, if a task was running.
    pub fn suspend(&mut self) -> Option<Leg> {
        let run = self.running.take()?;
        self.next_switch = run.supervisor.next_switch_id();
        Some(run.leg)
    }

    /// Stop the running task if it is `task`; `None` if it is not running.
    /// A robot that executes a switch is sent a stopping connector at once,
    /// so it comes to rest within its braking distance instead of after the
    /// switches it holds; where none verifies, it ends those.
    pub fn cancel(&mut self, task: &TaskId, planner: &Planner, now: f64) -> Option<(Vec<Outgoing>, Ended)> {
        if self.running_task() != Some(task) {
            return None;
        }
        let mut out = Vec::new();
        if let (Some(run), Some(pose)) = (self.running.as_mut(), &self.last_pose) {
            let route = run.route.clone();
            match run.supervisor.halt(
                &planner.planning(&route.overlay().obstacles),
                &observation(pose, self.lean_rate),
            ) {
                Some(Ok(Decision::Switch { id, step, when, .. })) => {
                    out.push(Outgoing::Switch(SwitchOrder {
                        robot: self.id.clone(),
                        task: run.task.clone(),
                        id: SwitchId(id),
                        step,
                        when,
                    }))
                }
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
    pub fn reroute(
        &mut self,
        route: Arc<Route>,
        planner: &Planner,
        now: f64,
    ) -> (Vec<Outgoing>, Option<Ended>) {
        let mut out = Vec::new();
        let Some(run) = self.running.as_mut() else {
            return (out, None);
        };
        // The way it was on, from the running step: what blocks it is what
        // the events name.
        let old = run.route.tree(run.leg);
        let way: Vec<u32> = run
            .supervisor
            .current_step()
            .and_then(Step::lead)
            .map(|n| {
                std::iter::successors(Some(n), |&n| old.next(n))
                    .take(REROUTE_LOOKAHEAD)
                    .collect()
            })
            .unwrap_or_default();
        run.rerouted_by = route.overlay().naming(&way);
        run.route = route;
        let ended = match self.last_pose.clone() {
            Some(pose) => self.observe(&pose, planner, None, now, &mut out),
            None => None,
        };
        (out, ended)
    }

    /// Take a decoded pose: run the supervisor and translate what it decides.
    pub fn on_pose(
        &mut self,
        pose: PoseUpdate,
        planner: &Planner,
        now: f64,
    ) -> (Vec<Outgoing>, Option<Ended>) {
        self.take_pose(pose, planner, None, now)
    }

    /// [`Robot::on_pose`], unless the pose's step needs a connector (a
    /// re-capture off every start domain, a stop, a retry while
    /// balancing): then `None`, and the robot is as it was, for the caller
    /// to run `on_pose` where the milliseconds of a connector's
    /// verification hold up no other robot.
    pub fn on_pose_quick(
        &mut self,
        pose: &PoseUpdate,
        planner: &Planner,
        now: f64,
    ) -> Option<(Vec<Outgoing>, Option<Ended>)> {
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
    ) -> (Vec<Outgoing>, Option<Ended>) {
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

    /// The running task's progress along its route.
    pub fn progress(&self, library: &Library) -> Progress {
        let mut progress = Progress::default();
        if let Some(run) = &self.running {
            progress.goal_index = run.leg.goal_index;
            progress.loop_index = run.leg.loop_index;
            if let Some(step) = run.supervisor.current_step() {
                let (policies, time) = to_go(library, run.route.tree(run.leg), step);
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
        let next = run.route.after(run.leg);
        let route = run.route.clone();
        let tree = route.tree(run.leg).clone();
        let planning = Planning {
            deferred,
            ..planner.planning(&route.overlay().obstacles)
        };
        let decisions = run
            .supervisor
            .observe_toward(&planning, &tree, next.map(|l| &**route.tree(l)), &obs);
        let mut reached = false;
        let mut events = Vec::new();
        for d in decisions {
            match d {
                Decision::Switch {
                    id,
                    step,
                    when,
                    reason,
                } => {
                    let id = SwitchId(id);
                    let (policies_to_go, time_to_go) = to_go(library, run.route.tree(run.leg), &step);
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
                Decision::Balance { state, why } => {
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
                Decision::GoalReached => {
                    let leg = run.leg;
                    if !leg.resting {
                        events.push(EventKind::GoalReached {
                            goal_index: leg.goal_index,
                            loop_index: leg.loop_index,
                        });
                    }
                    if run.route.ends_loop(leg) {
                        events.push(EventKind::LoopDone {
                            loop_index: leg.loop_index,
                        });
                    }
                    match run.route.after(leg) {
                        Some(next) => run.leg = next,
                        None => reached = true,
                    }
                }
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
        self.next_switch = run.supervisor.next_switch_id();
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
mod tests {
    use super::*;
    use crate::executor::{SimExecutor, SwitchPlan};
    use crate::palette::tests::palette;
    use crate::service::state::Planner;
    use crate::sim::Ballbot;
    use proto::{Loops, MovingGoal, Optimality};

    use crate::cli::surveillance_patrol;
    use crate::obstacle::{Obstacle, ObstacleShape, Obstacles};
    use crate::service::obstacles::Overlay;

    fn patrol_planner() -> Planner {
        let map = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab_patrol.yaml"));
        Planner::open(map, Arc::new(palette().clone()), 16, 0.01, Default::default()).unwrap()
    }

    /// Hand what the robot decided to `sim` as navd would send it: its
    /// switches, through their wire form, to the executor now; its events
    /// returned.
    fn deliver(
        out: &mut Vec<Outgoing>,
        sim: &mut SimExecutor<SwitchPlan>,
        planner: &Planner,
    ) -> impl Iterator<Item = Event> {
        let mut events = Vec::new();
        for o in out.drain(..) {
            match o {
                Outgoing::Switch(order) => {
                    let payload = order.payload(planner).expect("the lab library is finite");
                    let switch = proto::decode(&payload.to_vec()).expect("navd's switches decode");
                    sim.executor.accept_switch(&switch, sim.time())
                }
                Outgoing::Event(e) => events.push(e),
            }
        }
        events.into_iter()
    }

    /// Run `robot` on the nonlinear model from `start` at rest, poses at
    /// 100 Hz, until its task ends or `limit` seconds pass; every event and
    /// the position state when it was published.
    fn closed_loop(
        planner: &Planner,
        goal: &proto::Goal,
        start: [f64; 2],
        limit: f64,
    ) -> Vec<(EventKind, [f64; 4])> {
        let route = Arc::new(planner.route(goal, Optimality::Fastest).unwrap());
        let model = palette().params.model;
        let mut sim: SimExecutor<SwitchPlan> = SimExecutor::new(
            palette().closed_loop(),
            Ballbot::upright(&model, &[start[0], start[1], 0.0, 0.0]),
        );
        let mut robot = Robot::new(RobotId::new("bb1").unwrap());
        let pose = sim.executor.pose(0.0, sim.state(), [0.0; 2]);
        robot.on_pose(pose, planner, 0.0);
        let task = TaskId::new("t1").unwrap();
        let (mut out, _) = robot.start(task, route, Leg::default(), planner, 0.0);
        let mut events = Vec::new();
        while sim.time() < limit {
            let state = sim.state();
            events.extend(deliver(&mut out, &mut sim, planner).map(|e| (e.kind, state)));
            if events.iter().any(|(k, _)| matches!(k, EventKind::Done)) {
                break;
            }
            sim.advance(0.01);
            let t = sim.time();
            let pose = sim.executor.pose(t, sim.state(), sim.robot.lean());
            out = robot.on_pose(pose, planner, t).0;
        }
        events
    }

    /// A person on the lab's way from `start` to (2.5, 2.75), as a swept
    /// obstacle: what the route is repaired for.
    fn person_overlay(planner: &Planner, center: [f64; 2], generation: u64) -> Arc<Overlay> {
        let swept = Obstacles::new(
            &[Obstacle {
                label: "test/person".into(),
                shape: ObstacleShape::Circle { center, radius: 0.1 },
                velocity: [0.0; 2],
            }],
            2.0,
            generation,
        );
        Arc::new(Overlay::new(swept, &planner.library))
    }

    /// What a run among obstacles gave: its events, nominal junctions and
    /// the footprint's least clearance to the person while present.
    struct Run {
        events: Vec<EventKind>,
        junctions: Vec<crate::executor::Junction>,
        least_gap: f64,
    }

    /// Drive `robot` on the nonlinear model from rest at `start` to (2.5,
    /// 2.75) on the lab, poses at 100 Hz, for at most 40 s; at each pose
    /// `obstacles(t, robot, route)` may return a person's centre, or `None`
    /// for gone, and the route is repaired when it changes, as navd does.
    fn run_among(
        planner: &Planner,
        start: [f64; 2],
        mut person_at: impl FnMut(f64, &Robot, &Route) -> Option<[f64; 2]>,
    ) -> Run {
        let radius = planner.library.params.robot_radius;
        let model = palette().params.model;
        let goal = proto::Goal::Point { x: 2.5, y: 2.75 };
        let route = Arc::new(planner.route(&goal, Optimality::Fastest).unwrap());
        let mut sim: SimExecutor<SwitchPlan> = SimExecutor::new(
            palette().closed_loop(),
            Ballbot::upright(&model, &[start[0], start[1], 0.0, 0.0]),
        );
        let mut robot = Robot::new(RobotId::new("bb1").unwrap());
        robot.on_pose(sim.executor.pose(0.0, sim.state(), [0.0; 2]), planner, 0.0);
        let (mut out, _) = robot.start(
            TaskId::new("t1").unwrap(),
            route.clone(),
            Leg::default(),
            planner,
            0.0,
        );
        let mut run = Run {
            events: Vec::new(),
            junctions: Vec::new(),
            least_gap: f64::INFINITY,
        };
        let (mut person, mut generation): (Option<[f64; 2]>, u64) = (None, 0);
        while sim.time() < 40.0 {
            run.events
                .extend(deliver(&mut out, &mut sim, planner).map(|e| e.kind));
            if run.events.iter().any(|k| matches!(k, EventKind::Done)) {
                break;
            }
            sim.advance(0.01);
            let t = sim.time();
            run.junctions.extend(sim.executor.take_junctions());
            let pose = sim.executor.pose(t, sim.state(), sim.robot.lean());
            out = robot.on_pose(pose, planner, t).0;
            if let Some(c) = person {
                let s = sim.state();
                run.least_gap = run.least_gap.min((s[0] - c[0]).hypot(s[1] - c[1]) - 0.1 - radius);
            }
            let now = person_at(t, &robot, &route);
            if now != person {
                generation += 1;
                let overlay = match now {
                    Some(c) => person_overlay(planner, c, generation),
                    None => Arc::new(Overlay::new(
                        Obstacles::new(&[], 2.0, generation),
                        &planner.library,
                    )),
                };
                let current = robot
                    .running
                    .as_ref()
                    .map(|r| r.route.clone())
                    .unwrap_or(route.clone());
                let repaired = Arc::new(planner.repaired(&current, overlay));
                out.extend(robot.reroute(repaired, planner, t).0);
                person = now;
            }
        }
        run
    }

    fn lab_planner() -> Planner {
        let map = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab.yaml"));
        Planner::open(map, Arc::new(palette().clone()), 16, 0.01, Default::default()).unwrap()
    }

    fn assert_graceful(run: &Run, what: &str) {
        assert_eq!(
            run.events.last(),
            Some(&EventKind::Done),
            "{what}: {:?}",
            run.events
        );
        for j in run.junctions.iter().filter(|j| j.after) {
            assert!(j.acc_jump < 1e-6, "{what}: a nominal junction jumps {j:?}");
        }
        assert!(
            run.least_gap >= 0.0,
            "{what}: the footprint met the person: {:.3} m",
            run.least_gap
        );
        for k in &run.events {
            assert!(
                !matches!(k, EventKind::DomainExit { .. }),
                "{what}: {k:?} in {:?}",
                run.events
            );
        }
    }

    /// A person steps onto the way a robot is on, 1 s into its run, on a
    /// seeded node of that way: the route is repaired, and the robot goes
    /// around without cutting a policy short or touching the person.
    #[test]
    fn a_robot_goes_around_an_obstacle_that_steps_onto_its_way() {
        use rand::{Rng, SeedableRng};
        let planner = lab_planner();
        let mut rerouted = 0;
        for seed in 0..3u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let start = [0.5 + 0.25 * rng.random_range(0..3) as f64, 0.5];
            let (mut placed, mut tried) = (None, false);
            let run = run_among(&planner, start, |t, robot, route| {
                if !tried && t >= 1.0 {
                    // On the way, past the running node and short of the
                    // goal (a person within 0.57 m of it blocks the task:
                    // it waits), a tenth, two tenths … nine tenths along
                    // one of the nodes left.
                    let r = robot.running.as_ref().unwrap();
                    let step = r.supervisor.current_step().unwrap();
                    let s = robot.last_pose.as_ref().unwrap().state;
                    let along = |n: u32, f: f64| {
                        let r = planner
                            .library
                            .reference(n, f * planner.library.policy(n).primitive.duration);
                        [r[0].pos, r[1].pos]
                    };
                    let far = |p: [f64; 2], q: [f64; 2], d: f64| (p[0] - q[0]).hypot(p[1] - q[1]) >= d;
                    // Clear of the running step's end too, or its own D'
                    // meets the person and it is cut short. A connector
                    // (how a robot at rest starts) leads to a node not yet
                    // started: the way left begins there.
                    let tree = route.tree(r.leg);
                    let (end, left) = match step {
                        Step::Node(n) => (planner.library.end_state(*n), tree.path_from(*n)[1..].to_vec()),
                        Step::Connector(c) => (
                            c.end_state(),
                            c.successor.map_or_else(Vec::new, |n| tree.path_from(n)),
                        ),
                    };
                    let open: Vec<(u32, [f64; 2])> = left
                        .iter()
                        .flat_map(|&n| (1..10).map(move |k| (n, f64::from(k) / 10.0)))
                        .map(|(n, f)| (n, along(n, f)))
                        .filter(|&(_, p)| {
                            far(p, [2.5, 2.75], 0.75)
                                && far(p, [s[0], s[1]], 0.6)
                                && far(p, [end[0], end[1]], 0.6)
                        })
                        .collect();
                    tried = true;
                    if open.is_empty() {
                        // A short way (a bend start, then the stop into the
                        // goal) leaves no such point: nobody steps on it.
                        eprintln!("seed {seed}: start {start:?}, no room on the way for a person");
                    } else {
                        let (node, at) = open[rng.random_range(0..open.len())];
                        placed = Some(at);
                        eprintln!("seed {seed}: start {start:?}, person at {at:?} (node {node})");
                    }
                }
                placed
            });
            assert_graceful(&run, &format!("seed {seed}"));
            rerouted += usize::from(run.events.iter().any(|k| {
                matches!(k, EventKind::Rerouted { obstacles, .. } if obstacles == &["test/person".to_owned()])
            }));
            for k in &run.events {
                assert!(
                    !matches!(k, EventKind::Balancing { .. } | EventKind::Blocked { .. }),
                    "seed {seed}: {k:?} in {:?}",
                    run.events
                );
            }
        }
        assert!(
            rerouted >= 2,
            "most seeds put the person on the way: {rerouted} of 3 re-routed"
        );
    }

    /// A person stands on the goal: the robot is stopped (`blocked`) and
    /// waits; when the person leaves it goes on by itself (`rerouted`) and
    /// arrives.
    #[test]
    fn a_robot_waits_for_a_person_on_its_goal_and_goes_on_when_they_leave() {
        let planner = lab_planner();
        let run = run_among(&planner, [0.75, 0.5], |t, _, _| {
            (1.0..8.0).contains(&t).then_some([2.5, 2.75])
        });
        assert_graceful(&run, "goal blocked from 1 s to 8 s");
        let kinds: Vec<&EventKind> = run
            .events
            .iter()
            .filter(|k| matches!(k, EventKind::Blocked { .. } | EventKind::Rerouted { .. }))
            .collect();
        assert!(
            matches!(kinds[..], [EventKind::Blocked { obstacles }, EventKind::Rerouted { .. }] if obstacles == &["test/person".to_owned()]),
            "{:?}",
            run.events
        );
    }

    #[test]
    fn a_patrol_passes_its_goals_in_order_at_speed_loop_after_loop_then_rests() {
        let planner = patrol_planner();
        let patrol = surveillance_patrol(Loops::Count(2));
        let proto::Goal::Patrol { goals, .. } = &patrol else {
            unreachable!("the surveillance goal is a patrol")
        };
        let events = closed_loop(&planner, &patrol, [0.75, 0.75], 60.0);
        let reached: Vec<(u32, u32)> = events
            .iter()
            .filter_map(|(k, _)| match k {
                EventKind::GoalReached {
                    goal_index,
                    loop_index,
                } => Some((*goal_index, *loop_index)),
                _ => None,
            })
            .collect();
        let want: Vec<(u32, u32)> = (0..2).flat_map(|l| (0..4).map(move |g| (g, l))).collect();
        assert_eq!(reached, want, "events: {events:?}");
        for (kind, s) in &events {
            if let EventKind::GoalReached { goal_index, .. } = kind {
                let g = &goals[*goal_index as usize];
                let (dp, dv) = ((s[0] - g.x).hypot(s[1] - g.y), (s[2] - g.vx).hypot(s[3] - g.vy));
                assert!(
                    dp < 0.1 && dv < 0.1,
                    "goal {goal_index} passed {dp:.3} m, {dv:.3} m/s off"
                );
            }
            assert!(
                !matches!(kind, EventKind::DomainExit { .. } | EventKind::Balancing { .. }),
                "{kind:?} at {s:?}"
            );
        }
        let loops_done = events
            .iter()
            .filter(|(k, _)| matches!(k, EventKind::LoopDone { .. }))
            .count();
        assert_eq!(loops_done, 2);
        let (last, s) = events.last().unwrap();
        assert_eq!(*last, EventKind::Done);
        assert!(s[2].hypot(s[3]) < 0.05, "not at rest when done: {s:?}");
    }

    #[test]
    fn a_patrol_that_cannot_lead_on_is_refused_before_it_starts() {
        let planner = patrol_planner();
        // The second goal is on the d grid, the first between its points:
        // every policy keeps to its lattice coset, so none leads from one to
        // the other, although each can be reached on its own.
        let goal = proto::Goal::Patrol {
            goals: vec![
                MovingGoal {
                    x: 2.25,
                    y: 0.75,
                    vx: 0.5,
                    vy: 0.0,
                },
                MovingGoal {
                    x: 1.0,
                    y: 2.5,
                    vx: -0.5,
                    vy: 0.0,
                },
            ],
            loops: Loops::Count(1),
        };
        let err = planner.route(&goal, Optimality::Fastest).unwrap_err();
        assert_eq!(err.code, proto::ErrorCode::Unreachable, "{err:?}");
        assert!(
            err.message.contains("goal 1 cannot be reached from goal 0"),
            "{}",
            err.message
        );
    }

    /// A robot given a new goal while it moves, from a seeded pair on the
    /// lab: driven toward `a`, then at `at` s a task to `b` replaces the
    /// first as the hub would start it (checked, then started). The check,
    /// and the second task's events and junctions until it ends.
    fn preempted(
        planner: &Planner,
        start: [f64; 2],
        [a, b]: [[f64; 2]; 2],
        at: f64,
    ) -> (Result<(), proto::ProtoError>, Run) {
        let route = |g: [f64; 2]| {
            let goal = proto::Goal::Point { x: g[0], y: g[1] };
            Arc::new(planner.route(&goal, Optimality::Fastest).unwrap())
        };
        let model = palette().params.model;
        let mut sim: SimExecutor<SwitchPlan> = SimExecutor::new(
            palette().closed_loop(),
            Ballbot::upright(&model, &[start[0], start[1], 0.0, 0.0]),
        );
        let mut robot = Robot::new(RobotId::new("bb1").unwrap());
        robot.on_pose(sim.executor.pose(0.0, sim.state(), [0.0; 2]), planner, 0.0);
        let first = TaskId::new("t1").unwrap();
        let (mut out, _) = robot.start(first, route(a), Leg::default(), planner, 0.0);
        let second = TaskId::new("t2").unwrap();
        let mut run = Run {
            events: Vec::new(),
            junctions: Vec::new(),
            least_gap: f64::INFINITY,
        };
        let mut check = None;
        while sim.time() < 40.0 {
            let events = deliver(&mut out, &mut sim, planner);
            run.events
                .extend(events.filter(|e| e.task == second).map(|e| e.kind));
            if run.events.iter().any(|k| matches!(k, EventKind::Done)) {
                break;
            }
            sim.advance(0.01);
            let t = sim.time();
            let junctions = sim.executor.take_junctions();
            if check.is_some() {
                run.junctions.extend(junctions);
            }
            let pose = sim.executor.pose(t, sim.state(), sim.robot.lean());
            out = robot.on_pose(pose, planner, t).0;
            if check.is_none() && t >= at {
                let b = route(b);
                let checked = robot.check_start(&b, Leg::default(), planner);
                if checked.is_err() {
                    return (checked, run);
                }
                check = Some(checked);
                out.extend(robot.start(second.clone(), b, Leg::default(), planner, t).0);
            }
        }
        (check.unwrap_or(Ok(())), run)
    }

    /// Seeded (start, goal) pairs on the lab, and a second seeded goal sent
    /// while the robot moves, 1–3.5 s in: every new goal is taken (before,
    /// about one in seven was refused as `not_covered`, the moving state in
    /// no start domain and no connector fitting), and the robot gets there
    /// without a domain exit, its hand-over into the new tree at t_f where
    /// the references meet.
    #[test]
    fn a_new_goal_sent_while_the_robot_moves_is_taken_and_reached_gracefully() {
        use crate::map::standable::{self, Standable};
        let planner = lab_planner();
        let radius = planner.library.params.robot_radius;
        let standable = Standable::new(&planner.map, radius, standable::MARGIN);
        let seed = 7;
        let pairs = standable.sample_pairs(&planner.map, 12, seed);
        let mut took_over = 0;
        for (k, &(start, a)) in pairs.iter().enumerate() {
            let b = pairs[(k + 1) % pairs.len()].1;
            let at = 1.0 + 0.5 * (k % 6) as f64;
            let what = format!("seed {seed} pair {k}: {start:?} -> {a:?}, then {b:?} at {at} s");
            let (check, run) = preempted(&planner, start, [a, b], at);
            if let Err(e) = check {
                panic!("{what}: refused: {} {}", e.code, e.message);
            }
            assert_graceful(&run, &what);
            let starts = run
                .events
                .iter()
                .filter(|k| matches!(k, EventKind::Started))
                .count();
            assert_eq!(starts, 1, "{what}: {:?}", run.events);
            // The first junction is the hand-over from the step taken over.
            if run.junctions.first().is_some_and(|j| j.after) {
                took_over += 1;
            }
        }
        eprintln!("{took_over} of {} new goals taken over at t_f", pairs.len());
        assert!(took_over > 0, "no new goal handed over at t_f");
    }
}
