//! The offline closed loop: supervisor + executor + the nonlinear two-axis
//! model and the feedback law, with no network. The executor and the robot
//! are [`SimExecutor`], the loop `simbot` runs: the robot is integrated at
//! the closed loop's step (1 ms), the law runs at its period (2 ms) and poses
//! reach the supervisor at 100 Hz, as on the robot. Tests, benchmarks and the
//! demo's figures use it.

use serde::Serialize;

use crate::executor::{Executor, Plan, SimExecutor};
use crate::feedback::FeedbackLaw;
use crate::library::Library;
use crate::map::Map;
use crate::primitive::AxisReference;
use crate::sim::{Ballbot, ClosedLoop, Disturbance, Drag, PositionState};
use crate::supervisor::{Decision, Observation, Supervisor, SwitchReason};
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
    let mut supervisor = Supervisor::default();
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
}
