//! The offline closed loop: supervisor + executor + the nonlinear two-axis
//! model and the feedback law, with no network. The executor and the robot
//! are [`SimExecutor`], the loop `simbot` runs: the robot is integrated at
//! the closed loop's step (1 ms), the law runs at its period (2 ms) and poses
//! reach the supervisor at 100 Hz, as on the robot. Tests, benchmarks and the
//! demo's figures use it.

use std::collections::HashMap;

use serde::Serialize;

use crate::executor::{Executor, Plan, SimExecutor};
use crate::feedback::FeedbackLaw;
use crate::library::Library;
use crate::map::Map;
use crate::primitive::AxisReference;
use crate::sim::{Ballbot, ClosedLoop, Disturbance, Drag, PositionState};
use crate::supervisor::{Composition, Decision, Observation, StartWhen, Supervisor, SwitchReason};
use crate::tree::Tree;

/// A library node as something to execute.
#[derive(Debug, Clone, Copy)]
pub struct NodePlan<'a> {
    library: &'a Library,
    node: u32,
}

impl<'a> NodePlan<'a> {
    /// Node `node` of `library`.
    pub fn new(library: &'a Library, node: u32) -> Self {
        NodePlan { library, node }
    }
}

impl Plan for NodePlan<'_> {
    fn duration(&self) -> f64 {
        self.library.policy(self.node).primitive.duration
    }
    fn reference(&self, t: f64) -> [AxisReference; 2] {
        self.library.reference(self.node, t)
    }
    fn law(&self) -> FeedbackLaw {
        self.library.policy(self.node).law
    }
}

/// One offline run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Scenario {
    /// The robot's initial position state (upright).
    pub start: PositionState,
    /// An optional drag.
    pub drag: Option<Drag>,
    /// Give up after this long (s).
    pub time_limit: f64,
    /// How the supervisor composes policies.
    pub composition: Composition,
}

/// A sample of the run, every pose period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceSample {
    /// Time (s).
    pub t: f64,
    /// Ball position state.
    pub state: PositionState,
    /// Body lean about x and y (rad).
    pub lean: [f64; 2],
    /// Reference position (m).
    pub reference: [f64; 2],
    /// Reference acceleration (m/s²).
    pub reference_acc: [f64; 2],
    /// The switch being executed, if any.
    pub switch: Option<u64>,
}

/// One switch from a running policy to another.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Junction {
    /// When (s).
    pub t: f64,
    /// |σ̈_b(0) − σ̈_a(t)| (m/s²).
    pub acc_jump: f64,
    /// Not a re-capture: the composition's own switch.
    pub nominal: bool,
}

/// Closed-loop smoothness of a run until its arrival: the ball's jerk by
/// finite differences of its velocity at the pose rate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Smoothness {
    /// Largest reference acceleration jump at a nominal switch (m/s²).
    pub max_acc_jump: f64,
    /// Peak |jerk| (m/s³).
    pub peak_jerk: f64,
    /// RMS |jerk| (m/s³).
    pub rms_jerk: f64,
}

impl Outcome {
    /// The run's [`Smoothness`].
    pub fn smoothness(&self) -> Smoothness {
        let end = self.arrival_time.unwrap_or(f64::INFINITY);
        let samples: Vec<&TraceSample> = self.trace.iter().filter(|s| s.t <= end).collect();
        let acc: Vec<(f64, [f64; 2])> = samples
            .windows(2)
            .map(|w| {
                (
                    w[1].t,
                    [0, 1].map(|i| (w[1].state[2 + i] - w[0].state[2 + i]) / (w[1].t - w[0].t)),
                )
            })
            .collect();
        let jerk: Vec<f64> = acc
            .windows(2)
            .map(|w| (w[1].1[0] - w[0].1[0]).hypot(w[1].1[1] - w[0].1[1]) / (w[1].0 - w[0].0))
            .collect();
        let peak_jerk = jerk.iter().fold(0.0, |m: f64, &j| m.max(j));
        let rms_jerk = (jerk.iter().map(|j| j * j).sum::<f64>() / jerk.len().max(1) as f64).sqrt();
        let max_acc_jump = self
            .junctions
            .iter()
            .filter(|j| j.nominal)
            .fold(0.0, |m: f64, j| m.max(j.acc_jump));
        Smoothness {
            max_acc_jump,
            peak_jerk,
            rms_jerk,
        }
    }
}

/// What happened.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// Whether the goal policy completed in its goal domain.
    pub reached: bool,
    /// When (s).
    pub arrival_time: Option<f64>,
    /// Distance from the goal position at the end (m).
    pub final_error_m: f64,
    /// Speed at the end (m/s).
    pub final_speed: f64,
    /// Smallest distance from the footprint to an obstacle or the map's edge (m).
    pub min_clearance_m: f64,
    /// Peak body lean (deg).
    pub max_lean_deg: f64,
    /// Switches sent.
    pub switches: usize,
    /// Domain exits the supervisor saw.
    pub exits: usize,
    /// Switches that re-captured the robot after an exit (directly, or after balancing).
    pub recaptures: usize,
    /// Times the supervisor told the robot to balance.
    pub balances: usize,
    /// At every switch of a running policy to another, the jump of the
    /// reference acceleration |σ̈_b(0) − σ̈_a(t)| (m/s²), t being where `a`
    /// was left; `nominal` unless the switch re-captured the robot.
    pub junctions: Vec<Junction>,
    /// Decisions in order, with the time they were made.
    pub decisions: Vec<(f64, Decision)>,
    /// The run at the pose rate.
    pub trace: Vec<TraceSample>,
}

/// Poses reach the supervisor at 100 Hz.
const POSE_PERIOD: f64 = 0.01;

/// Run `scenario` toward the goal of `tree`.
pub fn run(
    library: &Library,
    tree: &Tree,
    map: &Map,
    closed_loop: &ClosedLoop,
    goal: [f64; 2],
    scenario: &Scenario,
) -> Outcome {
    let model = closed_loop.model;
    let mut sim = SimExecutor::new(*closed_loop, Ballbot::upright(&model, &scenario.start));
    if let Some(drag) = scenario.drag {
        sim.disturbances.add(Disturbance::Drag(drag));
    }
    let mut supervisor = Supervisor::default().composing(scenario.composition);
    let mut nodes: HashMap<u64, u32> = HashMap::new();
    let mut out = Outcome {
        reached: false,
        arrival_time: None,
        final_error_m: f64::INFINITY,
        final_speed: f64::INFINITY,
        min_clearance_m: f64::INFINITY,
        max_lean_deg: 0.0,
        switches: 0,
        exits: 0,
        recaptures: 0,
        balances: 0,
        junctions: Vec::new(),
        decisions: Vec::new(),
        trace: Vec::new(),
    };
    let poses = (scenario.time_limit / POSE_PERIOD).round() as usize;
    for _ in 0..poses {
        let t = sim.time();
        let obs = Observation {
            t,
            state: sim.state(),
            executing: sim.executor.executing(t),
        };
        for d in supervisor.observe(library, tree, &obs) {
            if let Some(j) = junction(library, &nodes, obs.executing, t, &d) {
                out.junctions.push(j);
            }
            if let Decision::Switch { id, policy, .. } = d {
                nodes.insert(id, policy);
            }
            apply(&mut sim.executor, &mut out, library, t, d);
        }
        record(&mut out, &mut sim, map, library.params.robot_radius);
        if out.reached {
            break;
        }
        sim.advance(POSE_PERIOD);
    }
    out.exits = supervisor.exits;
    let s = sim.state();
    out.final_error_m = (s[0] - goal[0]).hypot(s[1] - goal[1]);
    out.final_speed = s[2].hypot(s[3]);
    out
}

/// The reference acceleration jump `d` makes: from where the running policy
/// is now (`start: now`) or from its end (sent ahead), to the new policy's
/// start. `None` for a first switch or not a switch.
fn junction(
    library: &Library,
    nodes: &HashMap<u64, u32>,
    executing: Option<(u64, f64)>,
    t: f64,
    d: &Decision,
) -> Option<Junction> {
    let Decision::Switch {
        policy, when, reason, ..
    } = *d
    else {
        return None;
    };
    let (from, at) = match when {
        StartWhen::Now => {
            let (id, elapsed) = executing?;
            (*nodes.get(&id)?, elapsed)
        }
        StartWhen::After(prev) => {
            let node = *nodes.get(&prev)?;
            (node, library.policy(node).primitive.duration)
        }
    };
    let (a, b) = (library.reference(from, at), library.reference(policy, 0.0));
    Some(Junction {
        t,
        acc_jump: (a[0].acc - b[0].acc).hypot(a[1].acc - b[1].acc),
        nominal: !matches!(reason, SwitchReason::Recapture | SwitchReason::Resume),
    })
}

fn apply<'a>(
    executor: &mut Executor<NodePlan<'a>>,
    out: &mut Outcome,
    library: &'a Library,
    t: f64,
    d: Decision,
) {
    match d {
        Decision::Switch {
            id,
            policy,
            when,
            reason,
        } => {
            executor.accept(id, when, NodePlan::new(library, policy), t);
            out.switches += 1;
            if matches!(reason, SwitchReason::Recapture | SwitchReason::Resume) {
                out.recaptures += 1;
            }
        }
        Decision::Balance { .. } => {
            executor.balance();
            out.balances += 1;
        }
        Decision::GoalReached { .. } => {
            out.reached = true;
            out.arrival_time = Some(t);
        }
    }
    out.decisions.push((t, d));
}

fn record(out: &mut Outcome, sim: &mut SimExecutor<NodePlan<'_>>, map: &Map, robot_radius: f64) {
    let t = sim.time();
    let state = sim.state();
    let lean = sim.robot.lean();
    let r = sim.reference();
    let clearance = map.exact_clearance([state[0], state[1]]) - robot_radius;
    out.min_clearance_m = out.min_clearance_m.min(clearance);
    out.max_lean_deg = out.max_lean_deg.max(lean[0].hypot(lean[1]).to_degrees());
    out.trace.push(TraceSample {
        t,
        state,
        lean,
        reference: [r[0].pos, r[1].pos],
        reference_acc: [r[0].acc, r[1].acc],
        switch: sim.executor.executing(t).map(|e| e.0),
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::library::tests::{lab_library, lab_map};
    use crate::tree::tests::lab_tree;

    /// Four starts around the lab, each a hold the robot can leave: nearer
    /// the walls, D' of every move grown by the robot's radius touches them.
    const STARTS: [[f64; 2]; 4] = [[0.5, 1.0], [2.5, 0.5], [0.5, 2.5], [1.5, 0.5]];

    #[test]
    fn offline_closed_loop_reaches_the_goal_from_four_starts_without_collision() {
        let lib = lab_library();
        let (_, tree) = lab_tree();
        let cl = lib.palette.closed_loop();
        for start in STARTS {
            let scenario = Scenario {
                start: [start[0], start[1], 0.0, 0.0],
                drag: None,
                time_limit: 60.0,
                composition: Composition::Graceful,
            };
            let out = run(lib, tree, lab_map(), &cl, [2.0, 2.0], &scenario);
            assert!(
                out.reached,
                "from {start:?}: not reached; decisions {:?}",
                &out.decisions[..out.decisions.len().min(6)]
            );
            assert!(
                out.final_error_m <= 0.05,
                "from {start:?}: {:.3} m from the goal",
                out.final_error_m
            );
            assert!(
                out.final_speed <= 0.05,
                "from {start:?}: still moving at {:.3} m/s",
                out.final_speed
            );
            assert!(
                out.min_clearance_m >= 0.0,
                "from {start:?}: clearance {:.3} m",
                out.min_clearance_m
            );
            assert_eq!(out.exits, 0, "from {start:?}: a nominal run leaves no funnel");
            assert!(out.switches >= 2);
        }
    }

    #[test]
    fn offline_closed_loop_recaptures_after_a_drag_and_still_arrives() {
        let lib = lab_library();
        let (_, tree) = lab_tree();
        let cl = lib.palette.closed_loop();
        let scenario = Scenario {
            start: [0.5, 1.0, 0.0, 0.0],
            drag: Some(Drag {
                start: 3.0,
                duration: 1.5,
                to: [1.6, 1.1],
            }),
            time_limit: 60.0,
            composition: Composition::Graceful,
        };
        let out = run(lib, tree, lab_map(), &cl, [2.0, 2.0], &scenario);
        assert!(
            out.exits >= 1,
            "the drag must force a domain exit: {:?}",
            out.decisions
        );
        assert!(out.recaptures >= 1, "and a re-capture: {:?}", out.decisions);
        assert!(out.reached, "not reached after the drag: {:?}", out.decisions);
        assert!(out.final_error_m <= 0.05);
        assert!(out.min_clearance_m >= 0.0);
    }

    /// The same task under the graceful graph and the two baselines the
    /// paper improves on: the prepares-only composition, and a stop-and-go
    /// palette (hold and rest→rest moves).
    #[test]
    fn graceful_switches_keep_the_reference_acceleration_and_the_baselines_do_not() {
        use crate::library::LibraryParams;
        use crate::palette::{Palette, PaletteParams};
        use crate::primitive::Repertoire;
        use crate::tree::{Criterion, Goal};
        let lib = lab_library();
        let (_, tree) = lab_tree();
        let cl = lib.palette.closed_loop();
        let task = |composition| Scenario {
            start: [0.5, 1.0, 0.0, 0.0],
            drag: None,
            time_limit: 60.0,
            composition,
        };
        let graceful = run(
            lib,
            tree,
            lab_map(),
            &cl,
            [2.0, 2.0],
            &task(Composition::Graceful),
        );
        let prepares = run(
            lib,
            tree,
            lab_map(),
            &cl,
            [2.0, 2.0],
            &task(Composition::Prepares),
        );
        let mut params = PaletteParams::default();
        params.primitives.repertoire = Repertoire::StopAndGo;
        let palette = std::sync::Arc::new(Palette::build(&params).unwrap());
        let stop_lib = Library::instantiate(palette, lab_map(), &LibraryParams::default());
        let stop_graph = crate::graph::Graph::build(&stop_lib);
        let stop_tree = Tree::for_goal(
            &stop_lib,
            &stop_graph,
            lab_map(),
            &Goal::Point([2.0, 2.0]),
            Criterion::Fastest,
        )
        .unwrap();
        let stop = run(
            &stop_lib,
            &stop_tree,
            lab_map(),
            &stop_lib.palette.closed_loop(),
            [2.0, 2.0],
            &task(Composition::Graceful),
        );
        // The prepares baseline is not asked to arrive: its restarted
        // references ask for an upright robot at rest from a leaning, moving
        // one, which leaves the new funnel (S holds the position state, not
        // the lean), and it may end balancing.
        for (name, o) in [
            ("graceful", &graceful),
            ("prepares", &prepares),
            ("stop-and-go", &stop),
        ] {
            let m = o.smoothness();
            eprintln!(
                "{name:<12} reached {} in {:?} s; max acc jump {:.2e} m/s², peak jerk {:.2} m/s³, rms jerk {:.3} m/s³, peak lean {:.2}°, {} switches",
                o.reached, o.arrival_time, m.max_acc_jump, m.peak_jerk, m.rms_jerk, o.max_lean_deg, o.switches
            );
            assert!(
                name == "prepares" || o.reached && o.final_error_m <= 0.05,
                "{name}: not at the goal ({:.3} m off): {:?}",
                o.final_error_m,
                &o.decisions[o.decisions.len().saturating_sub(6)..]
            );
        }
        let (g, p) = (graceful.smoothness(), prepares.smoothness());
        assert!(graceful.junctions.iter().filter(|j| j.nominal).count() >= 2);
        assert!(g.max_acc_jump <= 1e-6, "graceful jump {}", g.max_acc_jump);
        assert!(
            p.max_acc_jump > 1e-2,
            "the prepares baseline's reference restarts: {}",
            p.max_acc_jump
        );
        assert!(
            p.peak_jerk > g.peak_jerk,
            "prepares peak jerk {} vs {}",
            p.peak_jerk,
            g.peak_jerk
        );
        let mut stop_junctions = stop.junctions.iter().filter(|j| j.nominal);
        assert!(
            stop_junctions.clone().count() >= 2 && stop_junctions.all(|j| j.acc_jump <= 1e-6),
            "stop-and-go meets at rest"
        );
    }
}
