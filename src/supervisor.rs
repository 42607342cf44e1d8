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
//! start domains that contain the state, or, if none does, tells the executor
//! to balance in place, and tries again on every later pose.
//!
//! The supervisor owns switch ids (increasing from 1); the executor reports
//! which one it is executing and for how long, so no clocks need to agree.
//!
//! A surveillance task is a sequence of trees, one per moving goal. When the
//! running policy is the current tree's goal, the supervisor sends ahead the
//! policy the *next* tree takes from there, so the robot passes the goal
//! without slowing down; the goal counts as reached when that hand-over runs.

use serde::{Deserialize, Serialize};

use crate::library::{diff, Library};
use crate::sim::PositionState;
use crate::tree::Tree;

/// What the executor reports with every pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Executor time (s); only differences matter.
    pub t: f64,
    /// Ball position state (x, y, ẋ, ẏ).
    pub state: PositionState,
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

/// A decision for the executor (and the events it implies).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Decision {
    /// Execute library node `policy` as switch `id`.
    Switch {
        /// Switch id.
        id: u64,
        /// Library node.
        policy: u32,
        /// Now, or after another switch ends.
        when: StartWhen,
        /// Why it was sent.
        reason: SwitchReason,
    },
    /// No start domain holds the state: balance in place.
    Balance {
        /// The state that no start domain holds.
        state: PositionState,
    },
    /// The goal policy ran to t_f and the state is in its goal domain, or,
    /// toward a next goal, the executor handed over from the goal policy to
    /// the next tree's policy. The caller moves on to the next tree.
    GoalReached {
        /// The goal node.
        policy: u32,
    },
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
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// Nothing sent yet.
    Idle,
    /// Told to balance.
    Balancing,
    /// `current` sent; `ahead` is the next switch sent for after it.
    Running {
        current: (u64, u32),
        ahead: Option<(u64, u32)>,
    },
}

/// One robot's supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    mode: Mode,
    composition: Composition,
    next_id: u64,
    goal_reported: bool,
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

    /// The same, composing policies as `composition` says.
    pub fn composing(self, composition: Composition) -> Self {
        Supervisor { composition, ..self }
    }

    /// The next switch id that will be issued.
    pub fn next_switch_id(&self) -> u64 {
        self.next_id
    }

    /// The node the executor should be running now, if any.
    pub fn current_policy(&self) -> Option<u32> {
        match self.mode {
            Mode::Running { current, .. } => Some(current.1),
            _ => None,
        }
    }

    /// Take one observation and decide, toward the goal of `tree`.
    pub fn observe(&mut self, library: &Library, tree: &Tree, obs: &Observation) -> Vec<Decision> {
        self.observe_toward(library, tree, None, obs)
    }

    /// Take one observation and decide, toward the goal of `tree` and then,
    /// without stopping there, toward the goal of `next`.
    pub fn observe_toward(
        &mut self,
        library: &Library,
        tree: &Tree,
        next: Option<&Tree>,
        obs: &Observation,
    ) -> Vec<Decision> {
        let mut out = Vec::new();
        match self.mode {
            Mode::Idle => self.capture(library, tree, next, &obs.state, SwitchReason::Start, &mut out),
            Mode::Balancing => {
                if let Some(best) = best_start(library, tree, &obs.state) {
                    self.start(tree, next, best, SwitchReason::Resume, &mut out);
                }
            }
            Mode::Running { current, ahead } => {
                let Some((id, elapsed)) = obs.executing else {
                    return out; // the executor has not started our switch yet
                };
                let (active, tree, next) = if id == current.0 {
                    (current, tree, next)
                } else if ahead.map(|a| a.0) == Some(id) {
                    let a = ahead.expect("matched above");
                    self.mode = Mode::Running {
                        current: a,
                        ahead: None,
                    };
                    match next {
                        // Handed over past the goal: from here on the next
                        // tree leads, and the caller brings the one after it.
                        Some(next) if current.1 == tree.goal => {
                            out.push(Decision::GoalReached { policy: current.1 });
                            (a, next, None)
                        }
                        _ => (a, tree, next),
                    }
                } else {
                    return out; // an older switch still reported: wait for ours
                };
                if self.composition == Composition::Prepares
                    && self.sooner(library, tree, next, active.1, &obs.state, &mut out)
                {
                    return out;
                }
                self.send_ahead(tree, next, &mut out);
                self.check(library, tree, next, active.1, elapsed, &obs.state, &mut out);
            }
        }
        out
    }

    /// Check the running node against its funnel; re-capture on an exit. A
    /// goal passed on the way to `next` is checked like any other policy.
    #[allow(clippy::too_many_arguments)]
    fn check(
        &mut self,
        library: &Library,
        tree: &Tree,
        next: Option<&Tree>,
        node: u32,
        elapsed: f64,
        s: &PositionState,
        out: &mut Vec<Decision>,
    ) {
        let policy = library.policy(node);
        let r = library.reference(node, elapsed);
        let e = diff(s, &[r[0].pos, r[1].pos, r[0].vel, r[1].vel]);
        let t_f = policy.primitive.duration;
        if node == tree.goal && next.is_none() && elapsed >= t_f {
            if !self.goal_reported && policy.funnel.in_goal(&e) {
                self.goal_reported = true;
                out.push(Decision::GoalReached { policy: node });
            }
            if policy.funnel.in_outer(t_f, &e) {
                return;
            }
        } else if policy.funnel.in_outer(elapsed, &e) && elapsed <= t_f + HAND_OVER_GRACE {
            return;
        }
        self.exits += 1;
        self.capture(library, tree, next, s, SwitchReason::Recapture, out);
    }

    /// [`Composition::Prepares`]: start the best policy whose start domain
    /// holds `s` if it is cheaper to go from than `node`.
    fn sooner(
        &mut self,
        library: &Library,
        tree: &Tree,
        next: Option<&Tree>,
        node: u32,
        s: &PositionState,
        out: &mut Vec<Decision>,
    ) -> bool {
        let here = tree.cost_to_go(node).unwrap_or(f64::INFINITY);
        match best_start(library, tree, s) {
            Some(best) if best != node && tree.cost_to_go(best).is_some_and(|c| c < here - 1e-9) => {
                self.start(tree, next, best, SwitchReason::Sooner, out);
                true
            }
            _ => false,
        }
    }

    fn capture(
        &mut self,
        library: &Library,
        tree: &Tree,
        next: Option<&Tree>,
        s: &PositionState,
        reason: SwitchReason,
        out: &mut Vec<Decision>,
    ) {
        match best_start(library, tree, s) {
            Some(best) => self.start(tree, next, best, reason, out),
            None => {
                self.mode = Mode::Balancing;
                out.push(Decision::Balance { state: *s });
            }
        }
    }

    fn start(
        &mut self,
        tree: &Tree,
        next: Option<&Tree>,
        node: u32,
        reason: SwitchReason,
        out: &mut Vec<Decision>,
    ) {
        let id = self.issue();
        self.mode = Mode::Running {
            current: (id, node),
            ahead: None,
        };
        self.goal_reported = false;
        out.push(Decision::Switch {
            id,
            policy: node,
            when: StartWhen::Now,
            reason,
        });
        self.send_ahead(tree, next, out);
    }

    /// Send the tree's next node after the current one, if there is one and
    /// none was sent yet; past the goal, the next tree's.
    fn send_ahead(&mut self, tree: &Tree, next_tree: Option<&Tree>, out: &mut Vec<Decision>) {
        let Mode::Running { current, ahead: None } = self.mode else {
            return;
        };
        if self.composition == Composition::Prepares {
            return;
        }
        let after_goal = || next_tree.filter(|_| current.1 == tree.goal)?.next(current.1);
        let Some(next) = tree.next(current.1).or_else(after_goal) else {
            return; // the goal: it holds
        };
        let id = self.issue();
        self.mode = Mode::Running {
            current,
            ahead: Some((id, next)),
        };
        out.push(Decision::Switch {
            id,
            policy: next,
            when: StartWhen::After(current.0),
            reason: SwitchReason::Next,
        });
    }

    fn issue(&mut self) -> u64 {
        let id = self.next_id;
        self.next_id += 1;
        id
    }
}

/// How long past t_f a non-goal policy may still be reported before the
/// supervisor treats the missing hand-over as an exit (s): one pose period
/// and a little network delay.
const HAND_OVER_GRACE: f64 = 0.05;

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
    use crate::library::tests::lab_library;
    use crate::tree::tests::lab_tree;

    fn setup() -> (&'static Library, &'static Tree) {
        (lab_library(), &lab_tree().1)
    }

    fn obs(state: PositionState, executing: Option<(u64, f64)>) -> Observation {
        Observation {
            t: 0.0,
            state,
            executing,
        }
    }

    #[test]
    fn first_pose_starts_the_best_policy_and_sends_the_next_ahead() {
        let (lib, tree) = setup();
        let mut sup = Supervisor::default();
        let d = sup.observe(lib, tree, &obs([1.0, 0.5, 0.0, 0.0], None));
        let [Decision::Switch {
            id: 1,
            policy: first,
            when: StartWhen::Now,
            reason: SwitchReason::Start,
        }, Decision::Switch {
            id: 2,
            policy: next,
            when: StartWhen::After(1),
            reason: SwitchReason::Next,
        }] = d[..]
        else {
            panic!("{d:?}");
        };
        assert_eq!(Some(first), best_start(lib, tree, &[1.0, 0.5, 0.0, 0.0]));
        assert_eq!(tree.next(first), Some(next));
        // While the first runs nominally, nothing more is said.
        let r = lib.reference(first, 0.5);
        let on_track = [r[0].pos, r[1].pos, r[0].vel, r[1].vel];
        assert!(sup.observe(lib, tree, &obs(on_track, Some((1, 0.5)))).is_empty());
        // Once the executor reports the switch sent ahead, the one after it goes out.
        let r = lib.reference(next, 0.1);
        let d = sup.observe(
            lib,
            tree,
            &obs([r[0].pos, r[1].pos, r[0].vel, r[1].vel], Some((2, 0.1))),
        );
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

    #[test]
    fn a_state_no_start_domain_holds_makes_the_robot_balance_then_resume() {
        let (lib, tree) = setup();
        let mut sup = Supervisor::default();
        let fast = [1.7, 1.3, 1.5, -1.5];
        assert_eq!(
            sup.observe(lib, tree, &obs(fast, None)),
            vec![Decision::Balance { state: fast }]
        );
        let d = sup.observe(lib, tree, &obs([1.0, 0.5, 0.0, 0.0], None));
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
    fn leaving_the_outer_funnel_recaptures_with_the_lowest_cost_to_go() {
        let (lib, tree) = setup();
        let mut sup = Supervisor::default();
        sup.observe(lib, tree, &obs([1.0, 0.5, 0.0, 0.0], None));
        let pushed = [1.5, 1.0, 0.0, 0.0];
        let d = sup.observe(lib, tree, &obs(pushed, Some((1, 0.2))));
        let Decision::Switch {
            id: 3,
            policy,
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
}
