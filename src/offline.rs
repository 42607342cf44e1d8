//! The offline closed loop: supervisor + executor + the nonlinear two-axis
//! model and the feedback law, with no network. The executor and the robot
//! are [`SimExecutor`], the loop `simbot` runs: the robot is integrated at
//! the closed loop's step (1 ms), the law runs at its period (2 ms) and poses
//! reach the supervisor at 100 Hz, as on the robot. A task runs along its
//! whole route ([`TaskRunner`]), a patrol's goals and loops as a point goal's
//! one leg. Tests, benchmarks and the demo's figures use it.

use std::collections::HashMap;
use std::sync::Arc;

use serde::Serialize;

use crate::executor::{Executor, Plan, SimExecutor};
use crate::feedback::FeedbackLaw;
use crate::library::Library;
use crate::map::Map;
use crate::metrics::{self, ClassifiedJunction, Metrics, Sample, Window};
use crate::primitive::AxisReference;
use crate::route::{Leg, Route};
use crate::runner::{TaskRunner, TaskStep};
use crate::sim::{Ballbot, ClosedLoop, Disturbance, PositionState};
use crate::supervisor::{Composition, Observation, Planning, Step, Supervisor, SwitchReason};

/// A step (a library node or a connector) as something to execute.
#[derive(Debug, Clone)]
pub struct StepPlan<'a> {
    library: &'a Library,
    step: Step,
}

impl<'a> StepPlan<'a> {
    /// `step` of `library`.
    pub fn new(library: &'a Library, step: Step) -> Self {
        StepPlan { library, step }
    }
}

impl Plan for StepPlan<'_> {
    fn duration(&self) -> f64 {
        self.step.policy(self.library).primitive.duration
    }
    fn reference(&self, t: f64) -> [AxisReference; 2] {
        self.step.reference(self.library, t)
    }
    fn law(&self) -> FeedbackLaw {
        self.step.policy(self.library).law
    }
}

/// One offline run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scenario {
    /// The robot's initial position state (upright).
    pub start: PositionState,
    /// Pushes and drags, on the run's clock.
    pub disturbances: Vec<Disturbance>,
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

impl Outcome {
    /// The run's [`Metrics`], from its first sample until its arrival or,
    /// without one, until it last ran a switch (as
    /// [`crate::simbot::log::metrics`] measures a robot's log).
    pub fn metrics(&self) -> Metrics {
        let samples: Vec<Sample> = self
            .trace
            .iter()
            .map(|s| Sample::of_state(s.t, s.state, s.lean))
            .collect();
        let window = Window {
            start: self.trace.first().map_or(0.0, |s| s.t),
            end: self.arrival_time.unwrap_or_else(|| {
                let running = self.trace.iter().rev().find(|s| s.switch.is_some());
                running.map_or(f64::NEG_INFINITY, |s| s.t)
            }),
            reached: self.arrival_time.is_some(),
        };
        metrics::measure(&samples, window, &self.junctions)
    }
}

/// What happened.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// Whether the task is done: the last goal policy completed in its goal
    /// domain.
    pub reached: bool,
    /// When (s).
    pub arrival_time: Option<f64>,
    /// Each goal of the route reached, with when (s), in order.
    pub goals: Vec<(f64, Leg)>,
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
    /// Every hand-over of the executor from a running policy to another,
    /// with its jump of the reference acceleration; `nominal` unless the
    /// switch re-captured the robot.
    pub junctions: Vec<ClassifiedJunction>,
    /// The task's steps in order, with the time they were taken.
    pub steps: Vec<(f64, TaskStep)>,
    /// The run at the pose rate.
    pub trace: Vec<TraceSample>,
}

/// Poses reach the supervisor at 100 Hz.
const POSE_PERIOD: f64 = 0.01;

/// Run `scenario` along `route`, from its first leg, until the task is done
/// or the time limit; `goal` is where the last leg ends, for the final
/// error.
pub fn run(
    planning: &Planning,
    route: Arc<Route>,
    closed_loop: &ClosedLoop,
    goal: [f64; 2],
    scenario: &Scenario,
) -> Outcome {
    let (library, map) = (planning.library, planning.map);
    let model = closed_loop.model;
    let mut sim = SimExecutor::new(*closed_loop, Ballbot::upright(&model, &scenario.start));
    for &d in &scenario.disturbances {
        sim.disturbances.add(d);
    }
    let supervisor = Supervisor::default().composing(scenario.composition);
    let mut runner = TaskRunner::new(route, Leg::default(), supervisor);
    let mut reasons: HashMap<u64, SwitchReason> = HashMap::new();
    let mut out = Outcome {
        reached: false,
        arrival_time: None,
        goals: Vec::new(),
        final_error_m: f64::INFINITY,
        final_speed: f64::INFINITY,
        min_clearance_m: f64::INFINITY,
        max_lean_deg: 0.0,
        switches: 0,
        exits: 0,
        recaptures: 0,
        balances: 0,
        junctions: Vec::new(),
        steps: Vec::new(),
        trace: Vec::new(),
    };
    let poses = (scenario.time_limit / POSE_PERIOD).round() as usize;
    for _ in 0..poses {
        let t = sim.time();
        let obs = Observation {
            t,
            state: sim.state(),
            lean: sim.robot.lean(),
            lean_rate: sim.robot.axes.map(|a| a[3]),
            executing: sim.executor.executing(t),
        };
        for step in runner.observe(planning, &obs) {
            if let TaskStep::Switch { id, reason, .. } = step {
                reasons.insert(id, reason);
            }
            apply(&mut sim.executor, &mut out, library, t, step);
        }
        classify(&mut out, &mut sim.executor, &reasons);
        record(&mut out, &mut sim, map, library.params.robot_radius);
        if out.reached {
            break;
        }
        sim.advance(POSE_PERIOD);
    }
    classify(&mut out, &mut sim.executor, &reasons);
    out.exits = runner.supervisor().exits;
    let s = sim.state();
    out.final_error_m = (s[0] - goal[0]).hypot(s[1] - goal[1]);
    out.final_speed = s[2].hypot(s[3]);
    out
}

/// Take the executor's new junctions, nominal unless the switch taking
/// over was sent to re-capture the robot.
fn classify<P: Plan>(out: &mut Outcome, executor: &mut Executor<P>, reasons: &HashMap<u64, SwitchReason>) {
    for junction in executor.take_junctions() {
        let reason = reasons.get(&junction.to);
        out.junctions.push(ClassifiedJunction {
            junction,
            nominal: !matches!(reason, Some(SwitchReason::Recapture | SwitchReason::Resume)),
        });
    }
}

fn apply<'a>(
    executor: &mut Executor<StepPlan<'a>>,
    out: &mut Outcome,
    library: &'a Library,
    t: f64,
    task_step: TaskStep,
) {
    match task_step {
        TaskStep::Switch {
            id,
            ref step,
            when,
            reason,
            ..
        } => {
            executor.accept(id, when, StepPlan::new(library, step.clone()), t);
            out.switches += 1;
            if matches!(reason, SwitchReason::Recapture | SwitchReason::Resume) {
                out.recaptures += 1;
            }
        }
        TaskStep::Balance { .. } => {
            executor.balance();
            out.balances += 1;
        }
        TaskStep::GoalReached { leg } => out.goals.push((t, leg)),
        TaskStep::LoopDone { .. } => {}
        TaskStep::Done => {
            out.reached = true;
            out.arrival_time = Some(t);
        }
    }
    out.steps.push((t, task_step));
}

fn record(out: &mut Outcome, sim: &mut SimExecutor<StepPlan<'_>>, map: &Map, robot_radius: f64) {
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
pub(crate) mod tests {
    use super::*;
    use crate::connector::tests::lab_planning;
    use crate::connector::Connectors;
    use crate::library::tests::{lab_library, lab_map};
    use crate::obstacle::Obstacles;
    use crate::sim::Drag;
    use crate::tree::tests::lab_tree;
    use crate::tree::Tree;

    /// That the run `what` ended done, at rest within 5 cm (and 5 cm/s) of
    /// its goal, its footprint clear of every obstacle all the way.
    pub(crate) fn assert_arrived(out: &Outcome, what: &str) {
        assert!(
            out.reached,
            "{what}: not done; last steps {:?}",
            &out.steps[out.steps.len().saturating_sub(6)..]
        );
        assert!(
            out.final_error_m <= 0.05,
            "{what}: {:.3} m from the goal",
            out.final_error_m
        );
        assert!(
            out.final_speed <= 0.05,
            "{what}: still moving at {:.3} m/s",
            out.final_speed
        );
        assert!(
            out.min_clearance_m >= 0.0,
            "{what}: clearance {:.3} m",
            out.min_clearance_m
        );
    }

    /// A point goal's route along `tree`.
    fn point(tree: &Tree) -> Arc<Route> {
        Arc::new(Route::point(Arc::new(tree.clone())))
    }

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
                disturbances: Vec::new(),
                time_limit: 60.0,
                composition: Composition::Graceful,
            };
            let out = run(&lab_planning(), point(tree), &cl, [2.0, 2.0], &scenario);
            assert_arrived(&out, &format!("from {start:?}"));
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
            disturbances: vec![Disturbance::Drag(Drag {
                start: 3.0,
                duration: 1.5,
                to: [1.6, 1.1],
            })],
            time_limit: 60.0,
            composition: Composition::Graceful,
        };
        let out = run(&lab_planning(), point(tree), &cl, [2.0, 2.0], &scenario);
        assert!(
            out.exits >= 1,
            "the drag must force a domain exit: {:?}",
            out.steps
        );
        assert!(out.recaptures >= 1, "and a re-capture: {:?}", out.steps);
        assert!(out.reached, "not reached after the drag: {:?}", out.steps);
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
            disturbances: Vec::new(),
            time_limit: 60.0,
            composition,
        };
        let graceful = run(
            &lab_planning(),
            point(tree),
            &cl,
            [2.0, 2.0],
            &task(Composition::Graceful),
        );
        let prepares = run(
            &lab_planning(),
            point(tree),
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
        let stop_connectors = Connectors::new(
            &stop_lib.palette,
            stop_lib.params.robot_radius,
            Default::default(),
        );
        let stop_planning = Planning {
            library: &stop_lib,
            graph: &stop_graph,
            map: lab_map(),
            obstacles: Obstacles::none(),
            connectors: &stop_connectors,
            deferred: None,
        };
        let stop = run(
            &stop_planning,
            point(&stop_tree),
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
            let m = o.metrics();
            eprintln!(
                "{name:<12} reached {} in {:?} s; max acc jump {:.2e} m/s² over {} nominal junctions, peak jerk {:.2} m/s³, rms jerk {:.3} m/s³, peak lean {:.2}°, {} switches",
                m.reached, m.time_to_goal_s, m.max_acc_jump, m.nominal_junctions, m.peak_jerk, m.rms_jerk, m.max_lean_deg, o.switches
            );
            assert!(
                name == "prepares" || o.reached && o.final_error_m <= 0.05,
                "{name}: not at the goal ({:.3} m off): {:?}",
                o.final_error_m,
                &o.steps[o.steps.len().saturating_sub(6)..]
            );
        }
        let (g, p, s) = (graceful.metrics(), prepares.metrics(), stop.metrics());
        assert!(g.nominal_junctions >= 2, "{g:?}");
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
        assert!(
            s.nominal_junctions >= 2 && s.max_acc_jump <= 1e-6,
            "stop-and-go meets at rest: {s:?}"
        );
    }
}
