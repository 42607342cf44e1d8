//! The hybrid supervisor (DESIGN §5): a pure state machine per robot that
//! turns position states into policy switches.
//!
//! A policy starts only if the state is in its start domain S. The executor
//! runs it and, when its timer reaches t_f, starts the next policy of the tree
//! by itself: the supervisor sends that next switch *ahead*, as soon as a
//! policy becomes active, so a nominal run never waits on the network (G ⊂ S
//! of the next policy makes the hand-over natural). While a policy runs the
//! state must stay in D'(t); if it leaves (a push, a drag) the supervisor
//! re-captures: it starts the policy with the lowest cost to go among the
//! start domains that contain the state, or, if none does, a connector
//! computed for the measured state (DESIGN §4b, [`crate::connector`]) that
//! joins the tree gracefully. Only when no connector verifies does it tell
//! the executor to balance in place, and it tries again as the state
//! changes ([`RETRY_PERIOD`]), so a stranded robot recovers by itself. The
//! same holds for the first pose of a task, wherever the robot stands.
//!
//! A tree that ends with an arrival (an approach connector to a goal point
//! no hold's G contains) has its goal node replaced by the arrival: every
//! policy that would hand over to the goal node hands over to the arrival.
//!
//! The supervisor owns switch ids (increasing from 1); the executor reports
//! which one it is executing and for how long, so no clocks need to agree.
//!
//! A surveillance task is a sequence of trees, one per moving goal. When the
//! running policy is the current tree's goal, the supervisor sends ahead the
//! policy the *next* tree takes from there, so the robot passes the goal
//! without slowing down; the goal counts as reached when that hand-over runs.

use std::cell::Cell;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::connector::{ConnectorError, Connectors, Measured, STOP};
use crate::graph::Graph;
use crate::library::{diff, Connector, Library};
use crate::map::Map;
use crate::obstacle::{Obstacles, World};
use crate::palette::Policy;
use crate::primitive::AxisReference;
use crate::sim::PositionState;
use crate::tree::{Criterion, Tree};

/// What a supervisor plans with: the library, the map it was placed on, the
/// dynamic obstacles, and the connector planner for states that no start
/// domain holds.
#[derive(Debug, Clone, Copy)]
pub struct Planning<'a> {
    /// The placed policies.
    pub library: &'a Library,
    /// Their gracefully prepares graph: the way on from a node the
    /// obstacles block while it runs.
    pub graph: &'a Graph,
    /// Their map: connectors are checked against it.
    pub map: &'a Map,
    /// Obstacles reported since: connectors are checked against them too.
    /// (The trees the supervisor is given already avoid the nodes they
    /// block.)
    pub obstacles: &'a Obstacles,
    /// Connectors computed on demand.
    pub connectors: &'a Connectors,
    /// If set, no connector is computed: the flag is raised instead, and
    /// whatever the step decided is to be thrown away and the step run
    /// again where connectors may be computed ([`Deferred`]).
    pub deferred: Option<&'a Deferred>,
}

impl Planning<'_> {
    /// The map and the obstacles: what connectors keep clear of.
    pub fn world(&self) -> World<'_> {
        World {
            map: self.map,
            obstacles: self.obstacles,
        }
    }

    /// A connector from `at` into `tree` ([`Connectors::start`]).
    fn connector_into(&self, tree: &Tree, at: &Measured) -> Result<Connector, ConnectorError> {
        self.defer()?;
        self.connectors.start(self.library, &self.world(), tree, at)
    }

    /// A stopping connector from `at` ([`Connectors::stop`]).
    fn stop_from(&self, at: &Measured) -> Result<Connector, ConnectorError> {
        self.defer()?;
        self.connectors.stop(self.library, &self.world(), at)
    }

    fn defer(&self) -> Result<(), ConnectorError> {
        match self.deferred {
            Some(d) => {
                d.0.set(true);
                Err(ConnectorError::Deferred)
            }
            None => Ok(()),
        }
    }
}

/// Raised by a step that needed a connector its [`Planning`] was told not
/// to compute ([`Planning::deferred`]). A connector costs milliseconds of
/// closed-loop verification; navd's pose callback runs a robot's step with
/// connectors deferred on a copy of the robot, and only a step that
/// raised this is run again on the blocking pool, off the lock every robot
/// shares. What a deferred step decided is never used.
#[derive(Debug, Default)]
pub struct Deferred(Cell<bool>);

impl Deferred {
    /// Whether a step needed a connector.
    pub fn raised(&self) -> bool {
        self.0.get()
    }
}

/// What the executor reports with every pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Executor time (s); only differences matter.
    pub t: f64,
    /// Ball position state (x, y, ẋ, ẏ).
    pub state: PositionState,
    /// Body lean about each axis (rad): a connector's reference starts there.
    pub lean: [f64; 2],
    /// Its rate (rad/s), measured or estimated from successive poses.
    pub lean_rate: [f64; 2],
    /// The switch being executed and the time since it started (s), if any.
    pub executing: Option<(u64, f64)>,
}

/// When a switch takes effect.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum StartWhen {
    /// At once, replacing whatever runs.
    Now,
    /// When switch `n` reaches its t_f.
    After(u64),
}

/// What a switch runs: a library node, or a connector computed for this
/// robot's state (shared, not copied, between the decision, the supervisor
/// and the message it becomes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Step {
    /// Library node `n`.
    Node(u32),
    /// A connector policy.
    Connector(Arc<Connector>),
}

impl Step {
    /// Its policy: σ, law and funnel.
    pub fn policy<'a>(&'a self, library: &'a Library) -> &'a Policy {
        match self {
            Step::Node(n) => library.policy(*n),
            Step::Connector(c) => &c.policy,
        }
    }

    /// Its world-frame reference `t` after it started.
    pub fn reference(&self, library: &Library, t: f64) -> [AxisReference; 2] {
        match self {
            Step::Node(n) => library.reference(*n, t),
            Step::Connector(c) => c.reference(&library.palette.params.model, t),
        }
    }

    /// The library node, if it is one.
    pub fn node(&self) -> Option<u32> {
        match self {
            Step::Node(n) => Some(*n),
            Step::Connector(_) => None,
        }
    }

    /// The library node it leads to next on `tree` (itself for a node).
    pub fn lead(&self) -> Option<u32> {
        match self {
            Step::Node(n) => Some(*n),
            Step::Connector(c) => c.successor,
        }
    }
}

/// A decision for the executor (and the events it implies).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Decision {
    /// Execute `step` as switch `id`.
    Switch {
        /// Switch id.
        id: u64,
        /// A library node or a connector.
        step: Step,
        /// Now, or after another switch ends.
        when: StartWhen,
        /// Why it was sent.
        reason: SwitchReason,
    },
    /// No start domain holds the state and no connector could be had:
    /// balance in place (the supervisor keeps trying).
    Balance {
        /// The state that no start domain holds.
        state: PositionState,
        /// Why no connector was sent.
        why: Option<ConnectorError>,
    },
    /// The state is in the goal policy's goal domain G: at any time of a
    /// hold at the goal (the robot is there, at rest), at t_f of any other
    /// goal policy; or,
    /// toward a next goal, the executor handed over from the goal policy to
    /// the next tree's policy. The caller moves on to the next tree.
    GoalReached,
}

/// Why a switch was sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwitchReason {
    /// The first policy of a task.
    Start,
    /// The tree's next policy, sent ahead.
    Next,
    /// After leaving D'(t) (or G at t_f).
    Recapture,
    /// From balancing, once a start domain holds the state again.
    Resume,
    /// [`Composition::Prepares`]: the state entered the start domain of a
    /// policy with a lower cost to go.
    Sooner,
    /// The task was cancelled: a stopping connector, at once.
    Stop,
    /// Obstacles changed the tree: a new switch sent ahead in place of one
    /// whose way they block, or, when they hit the running step's own D'
    /// or left no way on from it, a new step at once (a stop when no
    /// unblocked way is left).
    Reroute,
}

/// How policies follow each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Composition {
    /// Gracefully prepares: the tree's next policy is sent ahead and takes
    /// over exactly at t_f, where the two references meet in position,
    /// velocity, acceleration and lean.
    #[default]
    Graceful,
    /// The baseline of the paper's predecessor (sequential composition on
    /// the prepares relation alone): nothing is sent ahead; as soon as the
    /// state enters the start domain of a policy with a lower cost to go,
    /// that policy starts, its reference from its own start state.
    Prepares,
}

/// The supervisor's view of the executor.
#[derive(Debug, Clone, PartialEq)]
enum Mode {
    /// Nothing sent yet.
    Idle,
    /// Told to balance; a connector was last tried at executor time `tried`.
    Balancing { tried: f64 },
    /// `current` sent; `ahead` is the next switch sent for after it, and
    /// `replaced` those sent ahead before it that re-routes took back (the
    /// executor may have handed over to one already).
    Running {
        current: (u64, Step),
        ahead: Option<(u64, Step)>,
        replaced: Vec<(u64, Step)>,
    },
}

/// One robot's supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    mode: Mode,
    composition: Composition,
    next_id: u64,
    goal_reported: bool,
    /// The obstacles' generation the running connector was last checked
    /// against ([`Obstacles::generation`]).
    checked: u64,
    /// The switch taken over from another task's supervisor
    /// ([`Supervisor::taking_over`]) if it ends at rest with nothing to
    /// follow (a stop, or a connector to that task's goal): at its t_f the
    /// robot is entered into this tree from where it rests.
    carried: Option<u64>,
    /// Domain exits seen so far.
    pub exits: usize,
}

impl Default for Supervisor {
    fn default() -> Self {
        Supervisor {
            mode: Mode::Idle,
            composition: Composition::Graceful,
            next_id: 1,
            goal_reported: false,
            checked: 0,
            carried: None,
            exits: 0,
        }
    }
}

impl Supervisor {
    /// A supervisor whose first switch id is `first_id` (to carry on after a
    /// previous task or a restart without reusing ids).
    pub fn starting_at(first_id: u64) -> Self {
        Supervisor {
            next_id: first_id.max(1),
            ..Default::default()
        }
    }

    /// A supervisor for a new task that takes over the step the executor
    /// runs for `previous` (reported as switch `executing`), so that a
    /// robot given a new goal while it moves hands over into the new tree
    /// at that step's t_f, where the references meet (gracefully prepares),
    /// instead of being switched mid-step; `None` when the executor runs
    /// none of `previous`'s steps, or runs a trim that holds still (a robot
    /// at rest starts afresh rather than wait out a hold's t_f).
    ///
    /// What `previous` sent ahead of that step is taken back as a re-route
    /// takes it back: the new tree's next step, sent ahead in its place,
    /// is the one the executor takes at t_f.
    pub fn taking_over(previous: &Supervisor, library: &Library, executing: u64) -> Option<Supervisor> {
        let Mode::Running {
            current,
            ahead,
            replaced,
        } = &previous.mode
        else {
            return None;
        };
        let mut sent = std::iter::once(current).chain(ahead).chain(replaced);
        let running = sent.find(|s| s.0 == executing)?.clone();
        if running.1.policy(library).primitive.holds_still() {
            return None;
        }
        // Oldest first, as re-routes keep them.
        let taken_back: Vec<(u64, Step)> = replaced
            .iter()
            .chain(ahead)
            .filter(|s| s.0 != running.0)
            .cloned()
            .collect();
        let kept = taken_back.len().saturating_sub(MAX_REPLACED);
        let rests = matches!(&running.1, Step::Connector(c) if c.successor.is_none());
        Some(Supervisor {
            carried: rests.then_some(running.0),
            mode: Mode::Running {
                current: running,
                ahead: None,
                replaced: taken_back[kept..].to_vec(),
            },
            composition: previous.composition,
            next_id: previous.next_id,
            ..Default::default()
        })
    }

    /// The same, composing policies as `composition` says.
    pub fn composing(self, composition: Composition) -> Self {
        Supervisor { composition, ..self }
    }

    /// The next switch id that will be issued.
    pub fn next_switch_id(&self) -> u64 {
        self.next_id
    }

    /// What the executor should be running now, if anything.
    pub fn current_step(&self) -> Option<&Step> {
        match &self.mode {
            Mode::Running { current, .. } => Some(&current.1),
            _ => None,
        }
    }

    /// Take one observation and decide, toward the goal of `tree`.
    pub fn observe(&mut self, planning: &Planning, tree: &Tree, obs: &Observation) -> Vec<Decision> {
        self.observe_toward(planning, tree, None, obs)
    }

    /// Take one observation and decide, toward the goal of `tree` and then,
    /// without stopping there, toward the goal of `next`.
    pub fn observe_toward(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next: Option<&Tree>,
        obs: &Observation,
    ) -> Vec<Decision> {
        let mut out = Vec::new();
        match self.mode.clone() {
            Mode::Idle => self.capture(planning, tree, next, obs, SwitchReason::Start, true, &mut out),
            Mode::Balancing { tried } => {
                let retry = obs.t - tried >= RETRY_PERIOD || obs.t < tried;
                self.capture(planning, tree, next, obs, SwitchReason::Resume, retry, &mut out);
                if matches!(self.mode, Mode::Balancing { .. }) {
                    // Balancing goes on; say so once, not every pose.
                    out.clear();
                    if !retry {
                        self.mode = Mode::Balancing { tried };
                    }
                }
            }
            Mode::Running {
                current,
                ahead,
                replaced,
            } => {
                let Some((id, elapsed)) = obs.executing else {
                    return out; // the executor has not started our switch yet
                };
                let taken = ahead.into_iter().chain(replaced).find(|a| a.0 == id);
                let (active, tree, next) = if id == current.0 {
                    (current, tree, next)
                } else if let Some(a) = taken {
                    self.mode = Mode::Running {
                        current: a.clone(),
                        ahead: None,
                        replaced: Vec::new(),
                    };
                    match next {
                        // Handed over past the goal: from here on the next
                        // tree leads, and the caller brings the one after it.
                        Some(next) if current.1 == Step::Node(tree.goal) => {
                            out.push(Decision::GoalReached);
                            (a, next, None)
                        }
                        _ => (a, tree, next),
                    }
                } else {
                    return out; // an older switch still reported: wait for ours
                };
                if self.composition == Composition::Prepares {
                    if let Some(node) = active.1.node() {
                        if self.sooner(planning, tree, next, node, &obs.state, &mut out) {
                            return out;
                        }
                    }
                }
                if self.cut_off(planning, tree, next, &active.1, elapsed) {
                    self.capture(planning, tree, next, obs, SwitchReason::Reroute, true, &mut out);
                    return out;
                }
                self.reroute_ahead(planning, tree, next, &mut out);
                self.send_ahead(planning, tree, next, &mut out);
                self.check(planning, tree, next, &active, elapsed, obs, &mut out);
            }
        }
        out
    }

    /// Stop the robot where it is (a cancel): a stopping connector from the
    /// measured state at once, if the executor is running anything. `None`
    /// when it runs nothing; an error when no stop verifies (the executor
    /// then ends the switches it has).
    pub fn halt(
        &mut self,
        planning: &Planning,
        obs: &Observation,
    ) -> Option<Result<Decision, ConnectorError>> {
        obs.executing?;
        let at = Measured {
            state: obs.state,
            lean: obs.lean,
            lean_rate: obs.lean_rate,
        };
        let stop = match planning.stop_from(&at) {
            Ok(stop) => Step::Connector(Arc::new(stop)),
            Err(e) => return Some(Err(e)),
        };
        let id = self.issue();
        self.mode = Mode::Running {
            current: (id, stop.clone()),
            ahead: None,
            replaced: Vec::new(),
        };
        Some(Ok(Decision::Switch {
            id,
            step: stop,
            when: StartWhen::Now,
            reason: SwitchReason::Stop,
        }))
    }

    /// Check the running step against its funnel; re-capture on an exit. A
    /// goal passed on the way to `next` is checked like any other policy.
    #[allow(clippy::too_many_arguments)]
    fn check(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next: Option<&Tree>,
        (id, step): &(u64, Step),
        elapsed: f64,
        obs: &Observation,
        out: &mut Vec<Decision>,
    ) {
        let library = planning.library;
        let policy = step.policy(library);
        let r = step.reference(library, elapsed);
        let e = diff(&obs.state, &[r[0].pos, r[1].pos, r[0].vel, r[1].vel]);
        let t_f = policy.primitive.duration;
        let carried = self.carried == Some(*id);
        if (carried || is_stop(step)) && elapsed >= t_f {
            // At rest where the stop (or the step taken over) ended: on
            // into the tree from there.
            let reason = if carried {
                SwitchReason::Next
            } else {
                SwitchReason::Resume
            };
            return self.capture(planning, tree, next, obs, reason, true, out);
        }
        // A step taken over ends at the other task's goal, not this one's.
        let at_goal = next.is_none() && !carried && ends_at_goal(tree, step);
        // A hold at the goal keeps its reference still, so from its first
        // instant a state in G is at the goal and at rest: the robot has
        // arrived, and the rest of t_f only keeps it there. Any other goal
        // step (a cruise goal, an arrival maneuver) is there only at t_f.
        let settled = elapsed >= t_f || policy.primitive.holds_still();
        if at_goal && settled && !self.goal_reported && policy.funnel.in_goal(&e) {
            self.goal_reported = true;
            out.push(Decision::GoalReached);
        }
        if at_goal && elapsed >= t_f {
            if policy.funnel.in_outer(t_f, &e) {
                return;
            }
        } else if policy.funnel.in_outer(elapsed, &e) && elapsed <= t_f + HAND_OVER_GRACE {
            return;
        }
        self.exits += 1;
        self.capture(planning, tree, next, obs, SwitchReason::Recapture, true, out);
    }

    /// [`Composition::Prepares`]: start the best policy whose start domain
    /// holds `s` if it is cheaper to go from than `node`.
    fn sooner(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next: Option<&Tree>,
        node: u32,
        s: &PositionState,
        out: &mut Vec<Decision>,
    ) -> bool {
        let here = tree.cost_to_go(node).unwrap_or(f64::INFINITY);
        match best_start(planning.library, tree, s) {
            Some(best) if best != node && tree.cost_to_go(best).is_some_and(|c| c < here - 1e-9) => {
                self.start(planning, tree, next, Step::Node(best), SwitchReason::Sooner, out);
                true
            }
            _ => false,
        }
    }

    /// Start what leads from the observed state: the tree's arrival if its
    /// S holds the state, else the start domain with the lowest cost to go,
    /// else (when `connect`) a connector computed for the state, else
    /// balance in place.
    #[allow(clippy::too_many_arguments)]
    fn capture(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next: Option<&Tree>,
        obs: &Observation,
        reason: SwitchReason,
        connect: bool,
        out: &mut Vec<Decision>,
    ) {
        let at = Measured {
            state: obs.state,
            lean: obs.lean,
            lean_rate: obs.lean_rate,
        };
        let why = match entry(planning, tree, next, &at, connect) {
            Ok(step) => return self.start(planning, tree, next, step, reason, out),
            Err(why) => why,
        };
        // A moving robot that no connector into the tree verifies from
        // (pushed toward a wall, leaning hard) comes to rest first, and is
        // connected from rest when the stop ends: that is where the library
        // is densest and the connectors' lean least. A robot that left a
        // stop, or balances already, is being moved by something else (a
        // hand, a second push): it balances and is retried, rather than
        // sent stop after stop.
        let stopping = match &self.mode {
            Mode::Balancing { .. } => true,
            Mode::Running { current, .. } => is_stop(&current.1),
            Mode::Idle => false,
        };
        if why.is_some() && !stopping && at.moving() {
            if let Ok(stop) = planning.stop_from(&at) {
                return self.start(planning, tree, next, Step::Connector(Arc::new(stop)), reason, out);
            }
        }
        self.mode = Mode::Balancing { tried: obs.t };
        out.push(Decision::Balance {
            state: obs.state,
            why,
        });
    }

    fn start(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next: Option<&Tree>,
        step: Step,
        reason: SwitchReason,
        out: &mut Vec<Decision>,
    ) {
        let id = self.issue();
        self.mode = Mode::Running {
            current: (id, step.clone()),
            ahead: None,
            replaced: Vec::new(),
        };
        self.goal_reported = false;
        out.push(Decision::Switch {
            id,
            step,
            when: StartWhen::Now,
            reason,
        });
        self.send_ahead(planning, tree, next, out);
    }

    /// Whether obstacles cut the running `step` (started `elapsed` ago)
    /// off, so that the robot must be re-captured at once: the obstacles
    /// reach its own D' while it runs, or no way on is left from it (for a
    /// connector, once it has reached t_f). The first is tested in space and time
    /// ([`meets_in_time`]), once per obstacle update: a node blocked only
    /// because the swept region W meets it (someone may walk there within
    /// the horizon) runs on to t_f, where it hands over gracefully to its
    /// best unblocked successor ([`Supervisor::follow`]); cutting it mid-way
    /// would jump the reference's acceleration for a risk its timing rules
    /// out.
    fn cut_off(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next: Option<&Tree>,
        step: &Step,
        elapsed: f64,
    ) -> bool {
        let leads = |n: u32| {
            tree.cost_to_go(n).is_some()
                || (n == tree.goal && next.is_some_and(|t| t.cost_to_go(n).is_some()))
        };
        let (clear, way_on) = match step {
            Step::Node(n) => (leads(*n), leads(*n) || best_after(planning, tree, *n).is_some()),
            Step::Connector(c) => (false, c.successor.is_none_or(leads)),
        };
        // A node with no way on stops the robot now: nothing is left to
        // hand over to, and a stop from where it is now is shorter than
        // one from where it ends. A connector (itself a way around them)
        // whose successor they block runs on unless they reach it, and
        // the robot is connected again at its end.
        let ended = elapsed >= step.policy(planning.library).primitive.duration;
        if !way_on && (step.node().is_some() || ended) {
            return true;
        }
        if clear {
            return false; // not blocked: its D' is clear of W, at every time
        }
        let generation = planning.obstacles.generation();
        if generation == self.checked {
            return false;
        }
        self.checked = generation;
        meets_in_time(planning, step, elapsed)
    }

    /// What follows `step` on `tree` (then `next_tree`): the tree's next
    /// node (the arrival in place of the goal node), a connector's
    /// successor, or past the goal the next tree's; `None` at the goal.
    /// A running node that obstacles block has no next on the tree; its
    /// way on is its cheapest successor that has one ([`best_after`]).
    fn follow(planning: &Planning, tree: &Tree, next_tree: Option<&Tree>, step: &Step) -> Option<Step> {
        let arrival = || tree.open_arrival().filter(|_| next_tree.is_none()).cloned();
        let toward = |n: u32| match arrival() {
            Some(a) if n == tree.goal => Step::Connector(a),
            _ => Step::Node(n),
        };
        match step {
            Step::Node(n) if *n == tree.goal => arrival()
                .map(Step::Connector)
                .or_else(|| next_tree?.next(*n).map(Step::Node)),
            Step::Node(n) => tree
                .next(*n)
                .or_else(|| best_after(planning, tree, *n))
                .map(toward),
            Step::Connector(c) => c.successor.map(toward),
        }
    }

    /// Send what follows the current step, if anything does and nothing
    /// was sent yet.
    fn send_ahead(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next_tree: Option<&Tree>,
        out: &mut Vec<Decision>,
    ) {
        let Mode::Running {
            current,
            ahead: None,
            replaced,
        } = &self.mode
        else {
            return;
        };
        if self.composition == Composition::Prepares {
            return;
        }
        let Some(follow) = Supervisor::follow(planning, tree, next_tree, &current.1) else {
            return; // the goal: it holds
        };
        let (current, replaced) = (current.clone(), replaced.clone());
        self.send_after(current, follow, replaced, SwitchReason::Next, out);
    }

    /// When obstacles changed what follows the current step (its next node
    /// is blocked, or a cheaper way opened), send the new one ahead in
    /// place of the old: the executor takes the last switch sent ahead of
    /// a switch, so the hand-over stays at t_f, graceful. If the old one
    /// was taken over already, the next observation finds it running (and
    /// [`Supervisor::cut_off`] if it is blocked).
    fn reroute_ahead(
        &mut self,
        planning: &Planning,
        tree: &Tree,
        next_tree: Option<&Tree>,
        out: &mut Vec<Decision>,
    ) {
        let Mode::Running {
            current,
            ahead: Some(ahead),
            ..
        } = &self.mode
        else {
            return;
        };
        let follow = Supervisor::follow(planning, tree, next_tree, &current.1);
        if self.composition == Composition::Prepares || follow.as_ref() == Some(&ahead.1) {
            return;
        }
        let Mode::Running {
            current,
            ahead: Some(ahead),
            mut replaced,
        } = std::mem::replace(&mut self.mode, Mode::Idle)
        else {
            unreachable!("matched above");
        };
        // A few are enough: the executor takes one within a pose period.
        if replaced.len() == MAX_REPLACED {
            replaced.remove(0);
        }
        replaced.push(ahead);
        match follow {
            Some(follow) => self.send_after(current, follow, replaced, SwitchReason::Reroute, out),
            None => {
                // Nothing follows any more: the current step holds at its
                // end, as a goal does.
                self.mode = Mode::Running {
                    current,
                    ahead: None,
                    replaced,
                };
            }
        }
    }

    fn send_after(
        &mut self,
        current: (u64, Step),
        follow: Step,
        replaced: Vec<(u64, Step)>,
        reason: SwitchReason,
        out: &mut Vec<Decision>,
    ) {
        let id = self.issue();
        self.mode = Mode::Running {
            current: current.clone(),
            ahead: Some((id, follow.clone())),
            replaced,
        };
        out.push(Decision::Switch {
            id,
            step: follow,
            when: StartWhen::After(current.0),
            reason,
        });
    }

    fn issue(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }
}

/// Whether a robot that runs `step` to its end is led on toward the goal
/// of `tree` from there: a node on the tree or with a successor on it, a
/// connector whose successor is, or a connector that ends at rest (a stop,
/// one to another tree's goal) from whose rest the robot can enter the
/// tree ([`entry`]). What [`Supervisor::taking_over`] needs of the step it
/// takes over.
pub fn leads_on(planning: &Planning, tree: &Tree, step: &Step) -> bool {
    let on = |n: u32| tree.cost_to_go(n).is_some() || best_after(planning, tree, n).is_some();
    match step {
        Step::Node(n) => on(*n),
        Step::Connector(c) => match c.successor {
            Some(n) => on(n),
            None => {
                let t_f = c.policy.primitive.duration;
                let r = step.reference(planning.library, t_f);
                let rest = Measured {
                    state: [r[0].pos, r[1].pos, 0.0, 0.0],
                    lean: [0.0; 2],
                    lean_rate: [0.0; 2],
                };
                entry(planning, tree, None, &rest, true).is_ok()
            }
        },
    }
}

/// The cheapest successor of node `n` that has a cost to go on `tree`:
/// where a node the tree gives no next (the obstacles block it) hands over
/// gracefully at its end.
fn best_after(planning: &Planning, tree: &Tree, n: u32) -> Option<u32> {
    planning
        .graph
        .successors(n)
        .filter_map(|b| tree.cost_to_go(b).map(|c| (c, b)))
        .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)))
        .map(|(_, b)| b)
}

/// Time step of the space-time test (s).
const SPACE_TIME_STEP: f64 = 0.01;

/// Whether the rest of `step`, started `elapsed` ago, meets an obstacle
/// where the obstacle will be: for τ from `elapsed` to t_f, D'(τ) around
/// the reference, grown by the robot's radius (and by half a step's
/// travel, for the reference between samples), against each obstacle
/// moved on by τ − elapsed ([`Obstacles::distance_at`]).
fn meets_in_time(planning: &Planning, step: &Step, elapsed: f64) -> bool {
    let library = planning.library;
    let policy = step.policy(library);
    let t_f = policy.primitive.duration;
    let radius = library.params.robot_radius;
    let mut tau = elapsed.clamp(0.0, t_f);
    loop {
        let r = step.reference(library, tau);
        let reach =
            policy.funnel.outer_radii(tau)[0] + radius + 0.5 * SPACE_TIME_STEP * r[0].vel.hypot(r[1].vel);
        if planning
            .obstacles
            .distance_at([r[0].pos, r[1].pos], tau - elapsed)
            < reach
        {
            return true;
        }
        if tau >= t_f {
            return false;
        }
        tau = (tau + SPACE_TIME_STEP).min(t_f);
    }
}

/// Whether `step` is the last of `tree`: its goal node when it has no
/// arrival, or a connector that ends at rest at the goal.
fn ends_at_goal(tree: &Tree, step: &Step) -> bool {
    match step {
        Step::Node(n) => *n == tree.goal && tree.arrival().is_none(),
        Step::Connector(c) => c.successor.is_none() && !is_stop(step),
    }
}

/// Whether `step` is a stop ([`Connectors::stop`]): it ends at rest short
/// of the goal, with nothing to follow.
pub fn is_stop(step: &Step) -> bool {
    matches!(step, Step::Connector(c) if c.policy.name() == STOP)
}

/// Switches sent ahead and then replaced by re-routes that the supervisor
/// still recognises when the executor reports one running.
const MAX_REPLACED: usize = 4;

/// How long past t_f a non-goal policy may still be reported before the
/// supervisor treats the missing hand-over as an exit (s): one pose period
/// and a little network delay.
const HAND_OVER_GRACE: f64 = 0.05;

/// While balancing, a connector is tried again at most this often (s of
/// executor time): the state changes little in between, and each try
/// costs milliseconds.
pub const RETRY_PERIOD: f64 = 0.25;

/// What a robot measured `at` starts toward the goal of `tree` with (and
/// then `next`'s, if it passes that goal): the tree's arrival if its S
/// holds the state, else the node with the lowest cost to go whose S holds
/// it, else (when `connect`) a connector computed for the state. When the
/// robot is at rest or that node only waits (a trim at rest short of the
/// goal), and the tree is the fastest, a connector is computed too and
/// taken if it is sooner. `Err` says why no connector could be had, or
/// nothing when none was tried.
pub fn entry(
    planning: &Planning,
    tree: &Tree,
    next: Option<&Tree>,
    at: &Measured,
    connect: bool,
) -> Result<Step, Option<ConnectorError>> {
    let s = &at.state;
    if let Some(arrival) = tree.open_arrival().filter(|a| next.is_none() && a.in_start(s)) {
        return Ok(Step::Connector(arrival.clone()));
    }
    let connector = || planning.connector_into(tree, at).map(Arc::new);
    if let Some(best) = best_start(planning.library, tree, s) {
        // A robot that only a trim at rest holds (a hold, or a capture's
        // wide S) would first stand still for its whole t_f, 3–4 s, before
        // it moves. One at rest anywhere else starts on whatever policy
        // happens to start there, often a narrow-scale move (a quarter of
        // the distance in the same time) to a start of the full size. A
        // connector straight into the tree, or to rest at a goal within
        // reach, is often sooner: on the lab's rest pairs it cuts the mean
        // time to goal from 7.6 s to 5.6 s. A moving robot that a start
        // domain holds keeps to it: recapture is about staying in the
        // funnels, and a connector costs milliseconds on every exit.
        let cost = tree.cost_to_go(best).unwrap_or(0.0);
        let waits = planning.library.policy(best).primitive.holds_still() || !at.moving();
        if connect && waits && cost > 0.0 && tree.criterion == Criterion::Fastest {
            if let Ok(c) = connector() {
                let after = c.successor.and_then(|n| tree.cost_to_go(n)).unwrap_or(0.0);
                if c.policy.primitive.duration + after < cost {
                    return Ok(Step::Connector(c));
                }
            }
        }
        return Ok(Step::Node(best));
    }
    if !connect {
        return Err(None);
    }
    connector().map(Step::Connector).map_err(Some)
}

/// The node with the lowest cost to go whose start domain contains `s`
/// (ties to the lowest id, so decisions are deterministic).
pub fn best_start(library: &Library, tree: &Tree, s: &PositionState) -> Option<u32> {
    library
        .start_domains_containing(s)
        .into_iter()
        .filter_map(|id| tree.cost_to_go(id).map(|c| (c, id)))
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)))
        .map(|(_, id)| id)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::connector::tests::lab_planning;
    use crate::library::tests::lab_library;
    use crate::tree::tests::lab_tree;

    fn setup() -> (Planning<'static>, &'static Library, &'static Tree) {
        (lab_planning(), lab_library(), &lab_tree().1)
    }

    fn obs(state: PositionState, executing: Option<(u64, f64)>) -> Observation {
        at(0.0, state, executing)
    }

    fn at(t: f64, state: PositionState, executing: Option<(u64, f64)>) -> Observation {
        Observation {
            t,
            state,
            lean: [0.0; 2],
            lean_rate: [0.0; 2],
            executing,
        }
    }

    fn on_track(lib: &Library, node: u32, t: f64) -> PositionState {
        let r = lib.reference(node, t);
        [r[0].pos, r[1].pos, r[0].vel, r[1].vel]
    }

    /// The state on `step`'s reference at `t`.
    fn on_step(lib: &Library, step: &Step, t: f64) -> PositionState {
        let r = step.reference(lib, t);
        [r[0].pos, r[1].pos, r[0].vel, r[1].vel]
    }

    #[test]
    fn first_pose_starts_the_best_policy_or_a_sooner_connector_and_sends_the_next_ahead() {
        let (planning, lib, tree) = setup();
        let mut sup = Supervisor::default();
        let rest = [1.0, 0.5, 0.0, 0.0];
        let d = sup.observe(&planning, tree, &obs(rest, None));
        let [Decision::Switch {
            id: 1,
            step: first,
            when: StartWhen::Now,
            reason: SwitchReason::Start,
        }, Decision::Switch {
            id: 2,
            step: Step::Node(next),
            when: StartWhen::After(1),
            reason: SwitchReason::Next,
        }] = &d[..]
        else {
            panic!("{d:?}");
        };
        // The best start domain, unless a connector from rest is sooner.
        let best = best_start(lib, tree, &rest).unwrap();
        let best_cost = tree.cost_to_go(best).unwrap();
        match first {
            Step::Node(n) => assert_eq!(*n, best),
            Step::Connector(c) => {
                let after = tree.cost_to_go(c.successor.unwrap()).unwrap();
                assert!(c.policy.primitive.duration + after < best_cost, "{c:?}");
            }
        }
        let followed = match first {
            Step::Node(n) => tree.next(*n),
            Step::Connector(c) => c.successor,
        };
        assert_eq!(followed, Some(*next));
        // While the first runs nominally, nothing more is said.
        assert!(sup
            .observe(&planning, tree, &obs(on_step(lib, first, 0.5), Some((1, 0.5))))
            .is_empty());
        // Once the executor reports the switch sent ahead, the one after it goes out.
        let d = sup.observe(&planning, tree, &obs(on_track(lib, *next, 0.1), Some((2, 0.1))));
        assert!(
            matches!(
                d[..],
                [Decision::Switch {
                    id: 3,
                    when: StartWhen::After(2),
                    reason: SwitchReason::Next,
                    ..
                }]
            ),
            "{d:?}"
        );
    }

    /// A robot at rest that only a rest→rest move holds (no hold, nothing
    /// that waits) takes a connector when one is sooner; a moving robot in
    /// a start domain keeps to the domain's policy.
    #[test]
    fn at_rest_a_sooner_connector_is_taken_and_moving_the_start_domain_is_kept() {
        let (planning, lib, tree) = setup();
        let connector_first = (0..lib.len() as u32)
            .filter(|&id| !lib.policy(id).primitive.holds_still() && tree.cost_to_go(id).is_some())
            .map(|id| lib.start_state(id))
            .filter(|s| s[2] == 0.0 && s[3] == 0.0)
            .find_map(
                |s| match entry(&planning, tree, None, &Measured::at_rest([s[0], s[1]]), true) {
                    Ok(Step::Connector(c)) => Some((s, c)),
                    _ => None,
                },
            );
        let (s, c) = connector_first.expect("somewhere in the lab a connector beats the moves from rest");
        let best = best_start(lib, tree, &s).unwrap();
        assert!(!lib.policy(best).primitive.holds_still());
        let after = c.successor.and_then(|n| tree.cost_to_go(n)).unwrap_or(0.0);
        assert!(c.policy.primitive.duration + after < tree.cost_to_go(best).unwrap());
        // Moving, at the start of a policy that starts at speed.
        let at_speed = (0..lib.len() as u32)
            .filter(|&id| tree.cost_to_go(id).is_some())
            .map(|id| lib.start_state(id))
            .find(|s| s[2].hypot(s[3]) > 0.1)
            .unwrap();
        let moving = Measured {
            state: at_speed,
            ..Measured::at_rest([0.0; 2])
        };
        assert!(moving.moving());
        assert!(matches!(
            entry(&planning, tree, None, &moving, true),
            Ok(Step::Node(_))
        ));
    }

    #[test]
    fn a_state_no_connector_can_serve_makes_the_robot_balance_say_why_then_resume() {
        let (planning, _, tree) = setup();
        let mut sup = Supervisor::default();
        let fast = [1.7, 1.3, 1.5, -1.5];
        let d = sup.observe(&planning, tree, &obs(fast, None));
        let [Decision::Balance { state, why: Some(_) }] = &d[..] else {
            panic!("{d:?}");
        };
        assert_eq!(*state, fast);
        // Still there a moment later: balancing goes on without a word.
        assert!(sup.observe(&planning, tree, &at(0.01, fast, None)).is_empty());
        let d = sup.observe(&planning, tree, &at(0.02, [1.0, 0.5, 0.0, 0.0], None));
        assert!(
            matches!(
                d[0],
                Decision::Switch {
                    reason: SwitchReason::Resume,
                    when: StartWhen::Now,
                    ..
                }
            ),
            "{d:?}"
        );
    }

    #[test]
    fn a_robot_off_every_start_domain_gets_a_connector_that_joins_the_tree_gracefully() {
        let (planning, lib, tree) = setup();
        let mut sup = Supervisor::default();
        // Between grid points, at rest: no S holds it.
        let s = [1.2, 0.62, 0.0, 0.0];
        assert!(best_start(lib, tree, &s).is_none());
        let d = sup.observe(&planning, tree, &obs(s, None));
        let [Decision::Switch {
            id: 1,
            step: Step::Connector(c),
            when: StartWhen::Now,
            reason: SwitchReason::Start,
        }, Decision::Switch {
            id: 2,
            step: Step::Node(next),
            when: StartWhen::After(1),
            reason: SwitchReason::Next,
        }] = &d[..]
        else {
            panic!("{d:?}");
        };
        assert_eq!(c.successor, Some(*next));
        assert!(c.policy.verification.verified);
        assert!(tree.cost_to_go(*next).is_some());
        let model = lib.palette.params.model;
        let start = c.reference(&model, 0.0);
        assert!((start[0].pos - s[0]).abs() < 1e-9 && (start[1].pos - s[1]).abs() < 1e-9);
        // It ends exactly where its successor starts, at the same
        // acceleration (zero: a trim state) and lean.
        let (end, then) = (
            c.reference(&model, c.policy.primitive.duration),
            lib.reference(*next, 0.0),
        );
        for i in 0..2 {
            assert!((end[i].pos - then[i].pos).abs() < 1e-9, "{end:?} vs {then:?}");
            assert!((end[i].vel - then[i].vel).abs() < 1e-9);
            assert!(end[i].acc.abs() < 1e-9 && then[i].acc.abs() < 1e-9);
            assert!(end[i].lean.abs() < 1e-9);
        }
        assert!(c.policy.funnel.goal_inside_start_of(&lib.policy(*next).funnel));
    }

    #[test]
    fn leaving_the_outer_funnel_recaptures_with_the_lowest_cost_to_go() {
        let (planning, lib, tree) = setup();
        let mut sup = Supervisor::default();
        sup.observe(&planning, tree, &obs([1.0, 0.5, 0.0, 0.0], None));
        let pushed = [1.5, 1.0, 0.0, 0.0];
        let d = sup.observe(&planning, tree, &obs(pushed, Some((1, 0.2))));
        let Decision::Switch {
            id: 3,
            step: Step::Node(policy),
            when: StartWhen::Now,
            reason: SwitchReason::Recapture,
        } = d[0]
        else {
            panic!("{d:?}");
        };
        assert_eq!(Some(policy), best_start(lib, tree, &pushed));
        assert_eq!(sup.exits, 1);
        let chosen = tree.cost_to_go(policy).unwrap();
        for other in lib.start_domains_containing(&pushed) {
            assert!(tree.cost_to_go(other).is_none_or(|c| c >= chosen));
        }
    }

    #[test]
    fn a_stop_ends_short_of_the_goal_and_the_robot_is_connected_on_from_its_rest() {
        let (planning, lib, tree) = setup();
        let mut sup = Supervisor::default();
        let d = sup.observe(&planning, tree, &obs([1.0, 0.5, 0.0, 0.0], None));
        let Decision::Switch { step: first, .. } = &d[0] else {
            panic!("{d:?}");
        };
        // Stopped half-way through its first policy.
        let t = 0.5 * first.policy(lib).primitive.duration;
        let moving = obs(on_step(lib, first, t), Some((1, t)));
        let Some(Ok(Decision::Switch {
            id,
            step: stop,
            when: StartWhen::Now,
            reason: SwitchReason::Stop,
        })) = sup.halt(&planning, &moving)
        else {
            panic!("no stop");
        };
        assert!(is_stop(&stop) && !ends_at_goal(tree, &stop));
        let t_f = stop.policy(lib).primitive.duration;
        let end = stop.reference(lib, t_f);
        let rest = [end[0].pos, end[1].pos, 0.0, 0.0];
        // At its end the robot is not at the goal: it goes on from there.
        let d = sup.observe(&planning, tree, &at(10.0, rest, Some((id, t_f))));
        assert!(!d.iter().any(|d| matches!(d, Decision::GoalReached)), "{d:?}");
        assert!(
            matches!(
                d.first(),
                Some(Decision::Switch {
                    when: StartWhen::Now,
                    reason: SwitchReason::Resume,
                    ..
                })
            ),
            "{d:?}"
        );
    }
}
