//! `navd coverage`: how much of a map navd serves, on navd's own defaults
//! (issue 12, item 5).
//!
//! Seeded servable pairs (start at rest, goal at rest, both standable and in
//! one component of the standable set, [`crate::map::standable`]) are put to
//! the planner exactly as `navd serve` builds it: the library on
//! [`LibraryParams::default`], its gracefully prepares graph and the
//! connector planner on [`ConnectorParams::default`]. A pair is **served**
//! when [`Connectors::destination`] builds the goal's tree (the tree navd
//! would route the task on) and [`entry`] starts the robot toward it from
//! rest at the start (a start domain holds it, or a connector verifies):
//! navd would accept the task and start. The first pairs then run in the
//! offline closed loop ([`offline::run`]); a run **arrived** when the goal
//! policy completed within 5 cm of the goal and the footprint never touched
//! an obstacle. Optionally, seeded pushes in the same closed loop, and the
//! stop-and-go repertoire on the same pairs.
//!
//! The served pairs are evaluated one at a time, as navd meets requests, so
//! the connector times are what one request costs with the whole machine
//! (the connector's own verification is parallel); `--parallel` evaluates
//! two at a time instead. Closed-loop runs always go two at a time (rayon).

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::connector::{ConnectorError, ConnectorParams, Connectors, Measured};
use crate::graph::Graph;
use crate::library::Library;
use crate::map::standable::{self, Standable};
use crate::map::Map;
use crate::obstacle::Obstacles;
use crate::offline::{self, Scenario};
use crate::palette::cache;
use crate::palette::{Palette, PaletteParams};
use crate::primitive::{Repertoire, HOLD};
use crate::route::Route;
use crate::runner::TaskStep;
use crate::service::config::MapBudget;
use crate::service::state::served_library;
use crate::sim::Disturbance;
use crate::supervisor::{entry, Composition, Planning, Step};
use crate::tree::{Criterion, Goal, GoalError, JunctionKind, Tree};

/// Arguments of `navd coverage`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map (shapes YAML or ROS map_server YAML).
    #[arg(long)]
    map: PathBuf,
    /// Servable (start, goal) pairs to sample.
    #[arg(long, default_value_t = 500)]
    pairs: usize,
    /// The sampling seed (pairs and pushes); printed with the report.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run the first K pairs in the offline closed loop.
    #[arg(long = "closed-loop", value_name = "K", default_value_t = 50)]
    closed_loop: usize,
    /// Seeded pushes (0.2–0.6 m/s, random direction and time) in the offline
    /// closed loop, cycling over the served pairs.
    #[arg(long, value_name = "P", default_value_t = 0)]
    pushes: usize,
    /// Run the closed-loop pairs with the stop-and-go repertoire too and
    /// compare times to goal.
    #[arg(long)]
    baseline: bool,
    /// Draw rest pairs instead: start and goal at lattice points a hold
    /// holds (the routes the palette itself makes, with no connector or
    /// approach at either end).
    #[arg(long)]
    at_rest: bool,
    /// Evaluate the served pairs two at a time (faster; connector times then
    /// include the contention).
    #[arg(long)]
    parallel: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    palette: super::PaletteArgs,
}

/// How long a closed-loop run may take by default (s of simulated time).
pub const TIME_LIMIT: f64 = 120.0;
/// An arrival must end this close to the goal (m).
pub const ARRIVAL_TOLERANCE: f64 = 0.05;
/// Push speeds (m/s), uniform.
pub const PUSH_SPEED: [f64; 2] = [0.2, 0.6];
/// Pushes come no earlier than this (s) ...
pub const PUSH_EARLIEST: f64 = 0.5;
/// ... and no later than this share of the undisturbed time to goal ...
pub const PUSH_LATEST_SHARE: f64 = 0.8;
/// ... which is taken as this (s) when the undisturbed run did not arrive.
pub const PUSH_UNKNOWN_TIME: f64 = 6.0;
/// Refused pairs and failed runs listed in the report, at most.
pub const EXAMPLES: usize = 10;

/// What navd plans with on one map, built as `navd serve` builds it.
pub struct Setup<'a> {
    /// The map.
    pub map: &'a Map,
    /// The policies placed on it.
    pub library: Library,
    /// Their gracefully prepares graph.
    pub graph: Graph,
    /// The connector planner.
    pub connectors: Connectors,
    /// Build times (s): library, graph, connector planner.
    pub build_s: [f64; 3],
    /// How long a closed-loop run may take (s of simulated time;
    /// [`TIME_LIMIT`] unless changed).
    pub time_limit: f64,
}

impl<'a> Setup<'a> {
    /// The library, graph and connector planner of `palette` on `map`, with
    /// navd's defaults ([`crate::service::state::served_library`]), timed; a map
    /// navd would refuse is refused.
    pub fn build(palette: Arc<Palette>, map: &'a Map) -> anyhow::Result<Setup<'a>> {
        let t = Instant::now();
        let library = served_library(palette, map, &MapBudget::default())
            .with_context(|| format!("navd refuses map {}", map.name()))?;
        let library_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let graph = Graph::build(&library);
        let graph_s = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let connectors = Connectors::new(
            &library.palette,
            library.params.robot_radius,
            ConnectorParams::default(),
        );
        let connectors_s = t.elapsed().as_secs_f64();
        Ok(Setup {
            map,
            library,
            graph,
            connectors,
            build_s: [library_s, graph_s, connectors_s],
            time_limit: TIME_LIMIT,
        })
    }

    /// What a supervisor plans with.
    pub fn planning(&self) -> Planning<'_> {
        Planning {
            library: &self.library,
            graph: &self.graph,
            map: self.map,
            obstacles: Obstacles::none(),
            connectors: &self.connectors,
            deferred: None,
        }
    }

    /// The servable pairs of the map for this library's robot, seeded.
    pub fn sample_pairs(&self, n: usize, seed: u64) -> Vec<([f64; 2], [f64; 2])> {
        Standable::new(self.map, self.library.params.robot_radius, standable::MARGIN)
            .sample_pairs(self.map, n, seed)
    }

    /// `n` seeded rest pairs: start and goal each the point of a hold of
    /// the library (any scale), drawn uniformly over the holds, different,
    /// and in one component of the standable set. Fewer when the map has
    /// fewer than two holds.
    pub fn rest_pairs(&self, n: usize, seed: u64) -> Vec<([f64; 2], [f64; 2])> {
        let standable = Standable::new(self.map, self.library.params.robot_radius, standable::MARGIN);
        let holds: Vec<[f64; 2]> = (0..self.library.len() as u32)
            .filter(|&id| self.library.policy(id).name() == HOLD)
            .map(|id| {
                let s = self.library.start_state(id);
                [s[0], s[1]]
            })
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::with_capacity(n.min(1 << 20));
        if holds.len() < 2 {
            return out;
        }
        // Different components are rare on these maps; the bound keeps a
        // map of islands from drawing forever.
        for _ in 0..n.saturating_mul(100) {
            if out.len() == n {
                break;
            }
            let (a, b) = (
                holds[rng.random_range(0..holds.len())],
                holds[rng.random_range(0..holds.len())],
            );
            if a != b && standable.is_servable(self.map, a, b) {
                out.push((a, b));
            }
        }
        out
    }

    /// The tree navd would route a point goal on.
    pub fn destination(&self, goal: [f64; 2]) -> Result<Tree, GoalError> {
        self.connectors.destination(
            &self.library,
            &self.graph,
            self.map,
            &Goal::Point(goal),
            Criterion::Fastest,
        )
    }
}

/// Why navd would refuse a pair.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Refusal {
    /// `goal` (no tree to the goal) or `start` (no way to start toward it).
    pub stage: &'static str,
    /// The error's variant in snake_case (`not_covered`, `no_candidate`, ...).
    pub reason: &'static str,
    /// The error's message.
    pub detail: String,
}

/// The variant of a goal error, in snake_case.
pub fn goal_reason(e: &GoalError) -> &'static str {
    match e {
        GoalError::OutsideMap(..) => "outside_map",
        GoalError::InObstacle(..) => "in_obstacle",
        GoalError::NotCovered(..) => "not_covered",
        GoalError::NoApproach(..) => "no_approach",
        GoalError::Unreachable(..) => "unreachable",
    }
}

/// The variant of a connector error, in snake_case.
pub fn connector_reason(e: &ConnectorError) -> &'static str {
    match e {
        ConnectorError::NoCandidate(..) => "no_candidate",
        ConnectorError::Infeasible(..) => "infeasible",
        ConnectorError::NotVerified(..) => "not_verified",
        ConnectorError::Deferred => "deferred",
    }
}

/// How the robot would start: a node whose start domain holds it, the
/// tree's arrival (an approach connector whose start domain holds it), or a
/// connector computed for it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FirstStep {
    /// A library node.
    Node,
    /// The tree's arrival.
    Arrival,
    /// A connector computed from the measured state.
    Connector,
}

/// One pair put to the planner.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Served {
    /// Start, at rest.
    pub start: [f64; 2],
    /// Goal, at rest.
    pub goal: [f64; 2],
    /// Time to build the goal's tree (ms).
    pub destination_ms: f64,
    /// Time of the `entry` call when it computed a connector or failed
    /// (ms); `None` when a start domain held the start.
    pub connector_ms: Option<f64>,
    /// How the robot would start, when it would.
    pub first: Option<FirstStep>,
    /// Why navd would refuse it, when it would.
    pub refusal: Option<Refusal>,
}

impl Served {
    /// Whether navd would accept the task and start.
    pub fn served(&self) -> bool {
        self.refusal.is_none()
    }
}

/// Put (`start`, `goal`) to the planner as navd would on a task submit;
/// the tree too when the goal has one.
pub fn serve(setup: &Setup, start: [f64; 2], goal: [f64; 2]) -> (Served, Option<Tree>) {
    let mut served = Served {
        start,
        goal,
        destination_ms: 0.0,
        connector_ms: None,
        first: None,
        refusal: None,
    };
    let t = Instant::now();
    let tree = setup.destination(goal);
    served.destination_ms = t.elapsed().as_secs_f64() * 1e3;
    let tree = match tree {
        Ok(tree) => tree,
        Err(e) => {
            served.refusal = Some(Refusal {
                stage: "goal",
                reason: goal_reason(&e),
                detail: e.to_string(),
            });
            return (served, None);
        }
    };
    let t = Instant::now();
    let first = entry(&setup.planning(), &tree, None, &Measured::at_rest(start), true);
    let ms = t.elapsed().as_secs_f64() * 1e3;
    match first {
        Ok(Step::Node(_)) => served.first = Some(FirstStep::Node),
        Ok(Step::Connector(c)) if tree.arrival().is_some_and(|a| Arc::ptr_eq(a, &c)) => {
            served.first = Some(FirstStep::Arrival)
        }
        Ok(Step::Connector(_)) => {
            served.first = Some(FirstStep::Connector);
            served.connector_ms = Some(ms);
        }
        Err(e) => {
            served.connector_ms = Some(ms);
            served.refusal = Some(match e {
                Some(e) => Refusal {
                    stage: "start",
                    reason: connector_reason(&e),
                    detail: e.to_string(),
                },
                // entry tries a connector when asked to: this cannot happen.
                None => Refusal {
                    stage: "start",
                    reason: "no_connector_tried",
                    detail: "entry returned no reason".into(),
                },
            });
        }
    }
    (served, Some(tree))
}

/// One offline closed-loop run, summarised.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Run {
    /// Reached, within [`ARRIVAL_TOLERANCE`] of the goal, no collision.
    pub arrived: bool,
    /// The goal policy completed in its goal domain.
    pub reached: bool,
    /// When it did (s).
    pub time_to_goal_s: Option<f64>,
    /// Distance from the goal at the end (m).
    pub final_error_m: f64,
    /// Smallest footprint clearance (m).
    pub min_clearance_m: f64,
    /// Peak lean (deg).
    pub max_lean_deg: f64,
    /// The largest reference acceleration jump at a nominal switch (m/s²).
    pub max_acc_jump: f64,
    /// Nominal junctions at a moving trim state: the policy taking over
    /// starts at speed, so the robot flows on.
    pub junctions_moving: usize,
    /// Nominal junctions at rest, between two motions.
    pub junctions_at_rest: usize,
    /// Nominal junctions into a trim at rest (the hold at a goal, or one
    /// on the way): at rest because the route stops there.
    pub junctions_into_hold: usize,
    /// Switches sent.
    pub switches: usize,
    /// Domain exits.
    pub exits: usize,
    /// Times the robot was told to balance.
    pub balances: usize,
    /// Why the last balance was ordered (no connector could be had), if any.
    pub balance_why: Option<String>,
    /// For a pushed run: whether the push left less room along its velocity
    /// before the footprint meets an obstacle than the least braking
    /// distance ([`Connectors::least_braking_distance`]), so that no
    /// planner could have kept it clear.
    pub no_room_to_brake: Option<bool>,
}

/// Run from rest at `start` toward the goal of `tree`, with `disturbances`.
pub fn run_closed_loop(
    setup: &Setup,
    tree: &Tree,
    start: [f64; 2],
    goal: [f64; 2],
    disturbances: Vec<Disturbance>,
) -> Run {
    let push_at = disturbances.iter().find_map(|d| match d {
        Disturbance::Push { at, .. } => Some(*at),
        Disturbance::Drag(_) => None,
    });
    let scenario = Scenario {
        start: [start[0], start[1], 0.0, 0.0],
        disturbances,
        time_limit: setup.time_limit,
        composition: Composition::Graceful,
    };
    let closed_loop = setup.library.palette.closed_loop();
    let route = Arc::new(Route::point(Arc::new(tree.clone())));
    let out = offline::run(&setup.planning(), route, &closed_loop, goal, &scenario);
    let metrics = out.metrics();
    let kinds: HashMap<u64, JunctionKind> = out
        .steps
        .iter()
        .filter_map(|(_, s)| match s {
            TaskStep::Switch { id, step, .. } => {
                Some((*id, JunctionKind::into(&step.policy(&setup.library).primitive)))
            }
            _ => None,
        })
        .collect();
    let (mut junctions_moving, mut junctions_at_rest, mut junctions_into_hold) = (0, 0, 0);
    for j in out.junctions.iter().filter(|j| j.nominal) {
        match kinds.get(&j.junction.to) {
            Some(JunctionKind::Moving) => junctions_moving += 1,
            Some(JunctionKind::AtRest) => junctions_at_rest += 1,
            Some(JunctionKind::IntoHold) => junctions_into_hold += 1,
            None => {}
        }
    }
    Run {
        arrived: out.reached && out.final_error_m <= ARRIVAL_TOLERANCE && out.min_clearance_m >= 0.0,
        reached: out.reached,
        time_to_goal_s: out.arrival_time,
        final_error_m: out.final_error_m,
        min_clearance_m: out.min_clearance_m,
        max_lean_deg: out.max_lean_deg,
        max_acc_jump: metrics.max_acc_jump,
        junctions_moving,
        junctions_at_rest,
        junctions_into_hold,
        switches: out.switches,
        exits: out.exits,
        balances: out.balances,
        balance_why: out.steps.iter().rev().find_map(|(_, s)| match s {
            TaskStep::Balance { why, .. } => Some(
                why.as_ref()
                    .map_or_else(|| "none tried".into(), |e| e.to_string()),
            ),
            _ => None,
        }),
        no_room_to_brake: push_at.map(|at| {
            let pushed = out
                .trace
                .iter()
                .find(|s| s.t > at)
                .map_or(scenario.start, |s| s.state);
            no_room_to_brake(setup, &pushed)
        }),
    }
}

/// Whether a robot in state `s` rolls into an obstacle before it can
/// possibly stop: the footprint's clearance along its velocity, in 1 cm
/// steps, drops below zero within the least braking distance.
fn no_room_to_brake(setup: &Setup, s: &[f64; 4]) -> bool {
    const STEP: f64 = 0.01;
    let speed = s[2].hypot(s[3]);
    if speed == 0.0 {
        return false;
    }
    let braking = setup.connectors.least_braking_distance(speed);
    let radius = setup.library.params.robot_radius;
    let direction = [s[2] / speed, s[3] / speed];
    (0..=(braking / STEP).ceil() as usize).any(|n| {
        let d = (n as f64 * STEP).min(braking);
        let p = [s[0] + d * direction[0], s[1] + d * direction[1]];
        setup.map.exact_clearance(p) < radius
    })
}

impl Run {
    /// Why it did not arrive: `collided` (the footprint touched an
    /// obstacle), `stranded` (told to balance and never reached the goal),
    /// `not_reached`, or `off_goal` (reached, but farther than
    /// [`ARRIVAL_TOLERANCE`]); `None` when it arrived.
    pub fn failure(&self) -> Option<&'static str> {
        if self.arrived {
            None
        } else if self.min_clearance_m < 0.0 {
            Some("collided")
        } else if !self.reached && self.balances > 0 {
            Some("stranded")
        } else if !self.reached {
            Some("not_reached")
        } else {
            Some("off_goal")
        }
    }
}

fn failure_kinds<'a>(runs: impl IntoIterator<Item = &'a Run>) -> BTreeMap<&'static str, usize> {
    let mut by = BTreeMap::new();
    for kind in runs.into_iter().filter_map(Run::failure) {
        *by.entry(kind).or_insert(0) += 1;
    }
    by
}

/// A push, on the run's clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Push {
    /// The index of the pair in the sample.
    pub pair: usize,
    /// When (s).
    pub at: f64,
    /// The velocity added (m/s).
    pub velocity: [f64; 2],
}

/// A pushed run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Pushed {
    /// The push.
    pub push: Push,
    /// The run.
    pub run: Run,
}

/// p50, p99 and max (nearest rank) of some timings (ms).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quantiles {
    /// How many.
    pub count: usize,
    /// Median.
    pub p50: Option<f64>,
    /// 99th percentile.
    pub p99: Option<f64>,
    /// Largest.
    pub max: Option<f64>,
}

impl Quantiles {
    /// Of `values`, in any order.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Quantiles {
        let mut v: Vec<f64> = values.into_iter().collect();
        v.sort_by(f64::total_cmp);
        Quantiles {
            count: v.len(),
            p50: nearest_rank(&v, 0.5),
            p99: nearest_rank(&v, 0.99),
            max: v.last().copied(),
        }
    }
}

/// The `q`-quantile of `sorted` (ascending) by nearest rank: the
/// ⌈q·n⌉-th value; `None` if it is empty.
pub fn nearest_rank(sorted: &[f64], q: f64) -> Option<f64> {
    let n = sorted.len();
    (n > 0).then(|| sorted[((q * n as f64).ceil() as usize).clamp(1, n) - 1])
}

/// A failed closed-loop run, to replay.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Failure {
    /// The index of the pair in the sample.
    pub pair: usize,
    /// Start.
    pub start: [f64; 2],
    /// Goal.
    pub goal: [f64; 2],
    /// The push, if the run had one.
    pub push: Option<Push>,
    /// The run.
    pub run: Run,
}

/// What `navd coverage` measures on one planner (no build figures).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Evaluation {
    /// Every sampled pair put to the planner, in sample order.
    pub served: Vec<Served>,
    /// The closed-loop runs of the first K pairs (`None`: refused, not run).
    pub runs: Vec<Option<Run>>,
    /// The pushed runs.
    pub pushed: Vec<Pushed>,
}

/// Put every pair to the planner (two at a time when `parallel`), run the
/// first `closed_loop` in the offline closed loop, and `pushes` seeded
/// pushes cycling over the served pairs.
pub fn evaluate(
    setup: &Setup,
    pairs: &[([f64; 2], [f64; 2])],
    closed_loop: usize,
    pushes: usize,
    seed: u64,
    parallel: bool,
) -> Evaluation {
    let one = |&(start, goal): &([f64; 2], [f64; 2])| serve(setup, start, goal).0;
    let served: Vec<Served> = if parallel {
        pairs.par_iter().map(one).collect()
    } else {
        pairs.iter().map(one).collect()
    };
    let k = closed_loop.min(pairs.len());
    let runs = closed_loop_runs(setup, &served[..k]);
    let pushed = pushed_runs(setup, &served, &runs, pushes, seed);
    Evaluation { served, runs, pushed }
}

/// The closed-loop runs of `served` (refused pairs are not run).
pub fn closed_loop_runs(setup: &Setup, served: &[Served]) -> Vec<Option<Run>> {
    served
        .par_iter()
        .map(|s| {
            if !s.served() {
                return None;
            }
            let tree = setup.destination(s.goal).ok()?;
            Some(run_closed_loop(setup, &tree, s.start, s.goal, Vec::new()))
        })
        .collect()
}

/// `pushes` seeded pushes, push j on the j-th served pair (cycling), at a
/// time uniform in [[`PUSH_EARLIEST`], [`PUSH_LATEST_SHARE`] × the
/// undisturbed time to goal] (from `runs` where the pair ran, else run
/// undisturbed first; [`PUSH_UNKNOWN_TIME`] if it did not arrive).
pub fn pushed_runs(
    setup: &Setup,
    served: &[Served],
    runs: &[Option<Run>],
    pushes: usize,
    seed: u64,
) -> Vec<Pushed> {
    let candidates: Vec<usize> = (0..served.len()).filter(|&i| served[i].served()).collect();
    if pushes == 0 || candidates.is_empty() {
        return Vec::new();
    }
    // Draw everything first, in order, so the pushes do not depend on the
    // threads.
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7075_7368_6573_2121);
    let mut by_pair: BTreeMap<usize, Vec<Draw>> = BTreeMap::new();
    for index in 0..pushes {
        let draw = Draw {
            index,
            speed: rng.random_range(PUSH_SPEED[0]..=PUSH_SPEED[1]),
            angle: rng.random_range(0.0..std::f64::consts::TAU),
            share: rng.random(),
        };
        by_pair
            .entry(candidates[index % candidates.len()])
            .or_default()
            .push(draw);
    }
    let groups: Vec<(usize, Vec<Draw>)> = by_pair.into_iter().collect();
    let mut out: Vec<(usize, Pushed)> = groups
        .par_iter()
        .flat_map_iter(|(pair, draws)| {
            let s = &served[*pair];
            let tree = setup.destination(s.goal).ok();
            let undisturbed = runs.get(*pair).cloned().flatten().or_else(|| {
                tree.as_ref()
                    .map(|tree| run_closed_loop(setup, tree, s.start, s.goal, Vec::new()))
            });
            let time = undisturbed
                .as_ref()
                .and_then(|r| r.arrived.then_some(r.time_to_goal_s).flatten())
                .unwrap_or(PUSH_UNKNOWN_TIME);
            let latest = (PUSH_LATEST_SHARE * time).max(PUSH_EARLIEST);
            draws
                .iter()
                .map(|d| {
                    let push = Push {
                        pair: *pair,
                        at: PUSH_EARLIEST + d.share * (latest - PUSH_EARLIEST),
                        velocity: [d.speed * d.angle.cos(), d.speed * d.angle.sin()],
                    };
                    let disturbance = Disturbance::Push {
                        at: push.at,
                        velocity: push.velocity,
                    };
                    let run = match &tree {
                        Some(tree) => run_closed_loop(setup, tree, s.start, s.goal, vec![disturbance]),
                        None => unreachable_run(),
                    };
                    (d.index, Pushed { push, run })
                })
                .collect::<Vec<_>>()
        })
        .collect();
    out.sort_by_key(|(j, _)| *j);
    out.into_iter().map(|(_, p)| p).collect()
}

/// One push's draws: its index, speed (m/s), direction (rad) and where in
/// its time window it comes (0–1).
struct Draw {
    index: usize,
    speed: f64,
    angle: f64,
    share: f64,
}

/// A run that could not start (its goal lost its tree: never, the planner
/// is deterministic).
fn unreachable_run() -> Run {
    Run {
        arrived: false,
        reached: false,
        time_to_goal_s: None,
        final_error_m: f64::INFINITY,
        min_clearance_m: f64::INFINITY,
        max_lean_deg: 0.0,
        max_acc_jump: 0.0,
        junctions_moving: 0,
        junctions_at_rest: 0,
        junctions_into_hold: 0,
        switches: 0,
        exits: 0,
        balances: 0,
        balance_why: None,
        no_room_to_brake: None,
    }
}

/// The stop-and-go comparison over the closed-loop pairs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Baseline {
    /// Its library's policies.
    pub library_policies: usize,
    /// Its build time (s): library + graph + connector planner.
    pub build_s: f64,
    /// Closed-loop pairs it served.
    pub served: usize,
    /// Of those it ran, the share that arrived (over all closed-loop pairs).
    pub closed_loop_arrived: f64,
    /// Pairs both arrived at.
    pub both_arrived: usize,
    /// Mean graceful time to goal over those (s).
    pub graceful_mean_time_s: Option<f64>,
    /// Mean stop-and-go time to goal over those (s).
    pub stop_and_go_mean_time_s: Option<f64>,
    /// Graceful ÷ stop-and-go.
    pub time_ratio: Option<f64>,
    /// Stop-and-go refusals by reason.
    pub refusals: BTreeMap<&'static str, usize>,
}

/// The report of `navd coverage`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The map's name.
    pub map: String,
    /// The sampling seed.
    pub seed: u64,
    /// Whether the pairs are rest pairs (`--at-rest`): holds' points.
    pub at_rest: bool,
    /// Pairs asked for.
    pub pairs: usize,
    /// Servable pairs sampled.
    pub servable_pairs: usize,
    /// Pairs navd would accept and start.
    pub served: usize,
    /// served ÷ servable_pairs.
    pub served_fraction: f64,
    /// Refused pairs by reason.
    pub refusals: BTreeMap<&'static str, usize>,
    /// How served pairs start: node, arrival, connector.
    pub first_steps: BTreeMap<&'static str, usize>,
    /// Up to [`EXAMPLES`] refused pairs, every reason's first ones in turn.
    pub refused: Vec<Served>,
    /// `entry` calls that computed a connector or failed (ms).
    pub connector_ms: Quantiles,
    /// Goal trees (ms).
    pub destination_ms: Quantiles,
    /// Pairs run in the closed loop (the first K).
    pub closed_loop_pairs: usize,
    /// Of them, those navd would refuse (not run; they count as not arrived).
    pub closed_loop_refused: usize,
    /// The share of them that arrived (refused pairs did not).
    pub closed_loop_arrived: f64,
    /// Median time to goal of those that arrived (s).
    pub closed_loop_median_time_s: Option<f64>,
    /// Peak lean over the runs (deg).
    pub closed_loop_max_lean_deg: f64,
    /// The pair of that peak.
    pub closed_loop_max_lean_pair: Option<usize>,
    /// The largest nominal reference acceleration jump over the runs (m/s²).
    pub closed_loop_max_acc_jump: f64,
    /// Nominal junctions of the runs at a moving trim state ([`Run::junctions_moving`]).
    pub closed_loop_junctions_moving: usize,
    /// Nominal junctions of the runs at rest, between two motions.
    pub closed_loop_junctions_at_rest: usize,
    /// Nominal junctions of the runs into a trim at rest ([`Run::junctions_into_hold`]).
    pub closed_loop_junctions_into_hold: usize,
    /// Closed-loop runs that did not arrive, by [`Run::failure`].
    pub closed_loop_failure_kinds: BTreeMap<&'static str, usize>,
    /// Up to [`EXAMPLES`] closed-loop runs that did not arrive (refused
    /// pairs are in `refused`).
    pub closed_loop_failures: Vec<Failure>,
    /// Pushes run.
    pub pushes: usize,
    /// The share of pushed runs that arrived (`None` without pushes).
    pub pushes_arrived: Option<f64>,
    /// Peak lean over the pushed runs (deg).
    pub pushes_max_lean_deg: Option<f64>,
    /// Pushed runs that did not arrive, by [`Run::failure`].
    pub push_failure_kinds: BTreeMap<&'static str, usize>,
    /// Of them, those the push left no room to brake ([`Run::no_room_to_brake`]).
    pub push_failures_no_room: usize,
    /// Up to [`EXAMPLES`] pushed runs that did not arrive.
    pub push_failures: Vec<Failure>,
    /// Policies in the library.
    pub library_policies: usize,
    /// Library + graph + connector planner (s).
    pub build_s: f64,
    /// Library, graph, connector planner (s).
    pub build_parts_s: [f64; 3],
    /// Peak resident set (VmHWM, MB) after the graceful evaluation.
    pub peak_rss_mb: Option<f64>,
    /// Wall time of the evaluation (s), build excluded.
    pub wall_s: f64,
    /// The stop-and-go comparison, when asked.
    pub baseline: Option<Baseline>,
}

fn fraction(a: usize, b: usize) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn refusals(served: &[Served]) -> BTreeMap<&'static str, usize> {
    let mut by = BTreeMap::new();
    for r in served.iter().filter_map(|s| s.refusal.as_ref()) {
        *by.entry(r.reason).or_insert(0) += 1;
    }
    by
}

/// Up to [`EXAMPLES`] refused pairs: the first of every reason, then the
/// second of every reason, and so on (in sample order within a reason).
fn examples(served: &[Served]) -> Vec<Served> {
    let mut by: BTreeMap<&'static str, Vec<&Served>> = BTreeMap::new();
    for s in served {
        if let Some(r) = &s.refusal {
            by.entry(r.reason).or_default().push(s);
        }
    }
    let longest = by.values().map(Vec::len).max().unwrap_or(0);
    (0..longest)
        .flat_map(|k| by.values().filter_map(move |v| v.get(k)))
        .take(EXAMPLES)
        .map(|s| (*s).clone())
        .collect()
}

impl Report {
    /// The report of `evaluation` of `pairs` asked for on `setup`.
    pub fn new(setup: &Setup, seed: u64, pairs: usize, evaluation: &Evaluation, wall_s: f64) -> Report {
        let served = &evaluation.served;
        let ok = served.iter().filter(|s| s.served()).count();
        let mut first_steps = BTreeMap::new();
        for f in served.iter().filter_map(|s| s.first) {
            let name = match f {
                FirstStep::Node => "node",
                FirstStep::Arrival => "arrival",
                FirstStep::Connector => "connector",
            };
            *first_steps.entry(name).or_insert(0) += 1;
        }
        let runs = &evaluation.runs;
        let ran: Vec<&Run> = runs.iter().flatten().collect();
        let arrived_times: Vec<f64> = ran
            .iter()
            .filter(|r| r.arrived)
            .filter_map(|r| r.time_to_goal_s)
            .collect();
        let failure = |pair: usize, push: Option<Push>, run: Run| Failure {
            pair,
            start: served[pair].start,
            goal: served[pair].goal,
            push,
            run,
        };
        let closed_loop_failures: Vec<Failure> = runs
            .iter()
            .enumerate()
            .filter_map(|(i, r)| {
                r.as_ref()
                    .filter(|r| !r.arrived)
                    .map(|r| failure(i, None, r.clone()))
            })
            .take(EXAMPLES)
            .collect();
        let pushed = &evaluation.pushed;
        let push_failures: Vec<Failure> = pushed
            .iter()
            .filter(|p| !p.run.arrived)
            .map(|p| failure(p.push.pair, Some(p.push), p.run.clone()))
            .take(EXAMPLES)
            .collect();
        let [library_s, graph_s, connectors_s] = setup.build_s;
        Report {
            map: setup.map.name().to_owned(),
            seed,
            at_rest: false,
            pairs,
            servable_pairs: served.len(),
            served: ok,
            served_fraction: fraction(ok, served.len()),
            refusals: refusals(served),
            first_steps,
            refused: examples(served),
            connector_ms: Quantiles::of(served.iter().filter_map(|s| s.connector_ms)),
            destination_ms: Quantiles::of(served.iter().map(|s| s.destination_ms)),
            closed_loop_pairs: runs.len(),
            closed_loop_refused: runs.iter().filter(|r| r.is_none()).count(),
            closed_loop_arrived: fraction(ran.iter().filter(|r| r.arrived).count(), runs.len()),
            closed_loop_median_time_s: Quantiles::of(arrived_times).p50,
            closed_loop_max_lean_deg: ran.iter().map(|r| r.max_lean_deg).fold(0.0, f64::max),
            closed_loop_max_lean_pair: runs
                .iter()
                .enumerate()
                .filter_map(|(i, r)| r.as_ref().map(|r| (i, r.max_lean_deg)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i),
            closed_loop_max_acc_jump: ran.iter().map(|r| r.max_acc_jump).fold(0.0, f64::max),
            closed_loop_junctions_moving: ran.iter().map(|r| r.junctions_moving).sum(),
            closed_loop_junctions_at_rest: ran.iter().map(|r| r.junctions_at_rest).sum(),
            closed_loop_junctions_into_hold: ran.iter().map(|r| r.junctions_into_hold).sum(),
            closed_loop_failure_kinds: failure_kinds(ran.iter().copied()),
            closed_loop_failures,
            pushes: pushed.len(),
            pushes_arrived: (!pushed.is_empty())
                .then(|| fraction(pushed.iter().filter(|p| p.run.arrived).count(), pushed.len())),
            pushes_max_lean_deg: (!pushed.is_empty())
                .then(|| pushed.iter().map(|p| p.run.max_lean_deg).fold(0.0, f64::max)),
            push_failure_kinds: failure_kinds(pushed.iter().map(|p| &p.run)),
            push_failures_no_room: pushed
                .iter()
                .filter(|p| !p.run.arrived && p.run.no_room_to_brake == Some(true))
                .count(),
            push_failures,
            library_policies: setup.library.len(),
            build_s: library_s + graph_s + connectors_s,
            build_parts_s: setup.build_s,
            peak_rss_mb: peak_rss_mb(),
            wall_s,
            baseline: None,
        }
    }
}

/// The stop-and-go repertoire on the pairs of `graceful` runs: serve them,
/// run those served, compare times to goal over the pairs both reach.
pub fn baseline(setup: &Setup, graceful: &Evaluation) -> Baseline {
    let k = graceful.runs.len();
    let served: Vec<Served> = graceful.served[..k]
        .iter()
        .map(|s| serve(setup, s.start, s.goal).0)
        .collect();
    let runs = closed_loop_runs(setup, &served);
    let (mut g, mut b) = (Vec::new(), Vec::new());
    for (gr, br) in graceful.runs.iter().zip(&runs) {
        if let (Some(gr), Some(br)) = (gr, br) {
            if let (true, true, Some(gt), Some(bt)) =
                (gr.arrived, br.arrived, gr.time_to_goal_s, br.time_to_goal_s)
            {
                g.push(gt);
                b.push(bt);
            }
        }
    }
    let (gm, bm) = (mean(&g), mean(&b));
    Baseline {
        library_policies: setup.library.len(),
        build_s: setup.build_s.iter().sum(),
        served: served.iter().filter(|s| s.served()).count(),
        closed_loop_arrived: fraction(runs.iter().flatten().filter(|r| r.arrived).count(), k),
        both_arrived: g.len(),
        graceful_mean_time_s: gm,
        stop_and_go_mean_time_s: bm,
        time_ratio: gm.zip(bm).map(|(g, b)| g / b),
        refusals: refusals(&served),
    }
}

/// The process's peak resident set (VmHWM, MB), on Linux.
pub fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Run `navd coverage`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let palette = args.palette.load()?;
    let map = Map::load(&args.map).with_context(|| format!("map {}", args.map.display()))?;
    let setup = Setup::build(palette, &map)?;
    anyhow::ensure!(!setup.library.is_empty(), "no policy fits on map {}", map.name());
    let pairs = if args.at_rest {
        setup.rest_pairs(args.pairs, args.seed)
    } else {
        setup.sample_pairs(args.pairs, args.seed)
    };
    eprintln!(
        "navd coverage: {} ({} policies, built in {:.2} s), {} {} pairs, seed {}",
        map.name(),
        setup.library.len(),
        setup.build_s.iter().sum::<f64>(),
        pairs.len(),
        if args.at_rest { "rest" } else { "servable" },
        args.seed
    );
    let t = Instant::now();
    let evaluation = evaluate(
        &setup,
        &pairs,
        args.closed_loop,
        args.pushes,
        args.seed,
        args.parallel,
    );
    let mut report = Report::new(
        &setup,
        args.seed,
        args.pairs,
        &evaluation,
        t.elapsed().as_secs_f64(),
    );
    report.at_rest = args.at_rest;
    drop(setup);
    if args.baseline {
        let mut params = PaletteParams::default();
        params.primitives.repertoire = Repertoire::StopAndGo;
        let path = cache::default_path_for(Repertoire::StopAndGo);
        let (palette, _, _) = cache::load_or_build(&path, &params, args.palette.rebuild)
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| format!("palette {}", path.display()))?;
        let setup = Setup::build(Arc::new(palette), &map)?;
        eprintln!(
            "navd coverage: stop-and-go baseline ({} policies, built in {:.2} s)",
            setup.library.len(),
            setup.build_s.iter().sum::<f64>()
        );
        report.baseline = Some(baseline(&setup, &evaluation));
    }
    if args.json {
        writeln!(super::stdout(), "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        write!(super::stdout(), "{}", text(&report))?;
    }
    Ok(())
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.digits$}"))
}

fn point(p: [f64; 2]) -> String {
    format!("({:.3}, {:.3})", p[0], p[1])
}

fn counts(by: &BTreeMap<&'static str, usize>) -> String {
    if by.is_empty() {
        return "none".into();
    }
    by.iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn run_line(r: &Run) -> String {
    format!(
        "reached {}, error {:.3} m, clearance {:.3} m, lean {:.2}°, exits {}, balances {}",
        if r.reached { "yes" } else { "no" },
        r.final_error_m,
        r.min_clearance_m,
        r.max_lean_deg,
        r.exits,
        r.balances
    ) + &r
        .balance_why
        .as_ref()
        .map_or_else(String::new, |w| format!(" ({w})"))
        + if r.no_room_to_brake == Some(true) {
            "; the push left no room to brake"
        } else {
            ""
        }
}

/// The report as a table.
pub fn text(r: &Report) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let row = |s: &mut String, k: &str, v: String| {
        let _ = writeln!(s, "{k:<22} {v}");
    };
    row(
        &mut s,
        "map",
        format!(
            "{} (seed {}{})",
            r.map,
            r.seed,
            if r.at_rest { ", rest pairs" } else { "" }
        ),
    );
    row(
        &mut s,
        "library",
        format!(
            "{} policies, built in {:.3} s (library {:.3}, graph {:.3}, connectors {:.3}), peak RSS {} MB",
            r.library_policies,
            r.build_s,
            r.build_parts_s[0],
            r.build_parts_s[1],
            r.build_parts_s[2],
            opt(r.peak_rss_mb, 0)
        ),
    );
    row(
        &mut s,
        "servable pairs",
        format!("{} of {} asked", r.servable_pairs, r.pairs),
    );
    row(
        &mut s,
        "served",
        format!(
            "{} ({:.3}); first step {}",
            r.served,
            r.served_fraction,
            counts(&r.first_steps)
        ),
    );
    row(&mut s, "refusals", counts(&r.refusals));
    row(
        &mut s,
        "destination ms",
        format!(
            "p50 {}, p99 {}, max {}",
            opt(r.destination_ms.p50, 2),
            opt(r.destination_ms.p99, 2),
            opt(r.destination_ms.max, 2)
        ),
    );
    row(
        &mut s,
        "connector ms",
        format!(
            "p50 {}, p99 {}, max {} ({} computed or failed)",
            opt(r.connector_ms.p50, 2),
            opt(r.connector_ms.p99, 2),
            opt(r.connector_ms.max, 2),
            r.connector_ms.count
        ),
    );
    row(
        &mut s,
        "closed loop",
        format!(
            "{} pairs ({} refused, not run), arrived {:.3}, median time to goal {} s, peak lean {:.2}° (pair {}), max acc jump {:.2e} m/s²",
            r.closed_loop_pairs,
            r.closed_loop_refused,
            r.closed_loop_arrived,
            opt(r.closed_loop_median_time_s, 2),
            r.closed_loop_max_lean_deg,
            r.closed_loop_max_lean_pair.map_or_else(|| "-".into(), |p| p.to_string()),
            r.closed_loop_max_acc_jump
        ),
    );
    row(
        &mut s,
        "junctions",
        format!(
            "{} nominal: {} at a moving trim state, {} at rest between motions, {} into a hold",
            r.closed_loop_junctions_moving
                + r.closed_loop_junctions_at_rest
                + r.closed_loop_junctions_into_hold,
            r.closed_loop_junctions_moving,
            r.closed_loop_junctions_at_rest,
            r.closed_loop_junctions_into_hold
        ),
    );
    if !r.closed_loop_failure_kinds.is_empty() {
        row(&mut s, "  not arrived", counts(&r.closed_loop_failure_kinds));
    }
    if r.pushes > 0 {
        row(
            &mut s,
            "pushes",
            format!(
                "{}, arrived {}, peak lean {}°",
                r.pushes,
                opt(r.pushes_arrived, 3),
                opt(r.pushes_max_lean_deg, 2)
            ),
        );
        if !r.push_failure_kinds.is_empty() {
            row(
                &mut s,
                "  not arrived",
                format!(
                    "{}; {} with less room along the push than the least braking distance",
                    counts(&r.push_failure_kinds),
                    r.push_failures_no_room
                ),
            );
        }
    }
    if let Some(b) = &r.baseline {
        row(
            &mut s,
            "stop-and-go",
            format!(
                "{} policies, served {} of {}, arrived {:.3}; refusals {}",
                b.library_policies,
                b.served,
                r.closed_loop_pairs,
                b.closed_loop_arrived,
                counts(&b.refusals)
            ),
        );
        row(
            &mut s,
            "time to goal",
            format!(
                "over {} pairs both reach: graceful {} s, stop-and-go {} s, ratio {}",
                b.both_arrived,
                opt(b.graceful_mean_time_s, 2),
                opt(b.stop_and_go_mean_time_s, 2),
                opt(b.time_ratio, 3)
            ),
        );
    }
    row(&mut s, "wall time", format!("{:.1} s", r.wall_s));
    if !r.refused.is_empty() {
        let _ = writeln!(s, "\nrefused pairs ({}, every reason in turn):", r.refused.len());
        for p in &r.refused {
            let why = p
                .refusal
                .as_ref()
                .map_or(("", "", ""), |f| (f.stage, f.reason, f.detail.as_str()));
            let _ = writeln!(
                s,
                "  start {} goal {}  {} {}: {}",
                point(p.start),
                point(p.goal),
                why.0,
                why.1,
                why.2
            );
        }
    }
    for (title, failures) in [
        ("closed-loop failures", &r.closed_loop_failures),
        ("pushed runs that did not arrive", &r.push_failures),
    ] {
        if failures.is_empty() {
            continue;
        }
        let _ = writeln!(s, "\n{title} (first {}):", failures.len());
        for f in failures {
            let push = f.push.map_or_else(String::new, |p| {
                format!(
                    " push {:.2} m/s at {:.2} s [{:.3}, {:.3}]",
                    p.velocity[0].hypot(p.velocity[1]),
                    p.at,
                    p.velocity[0],
                    p.velocity[1]
                )
            });
            let what = run_line(&f.run);
            let _ = writeln!(
                s,
                "  pair {} start {} goal {}{push}: {what}",
                f.pair,
                point(f.start),
                point(f.goal)
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::library::tests::lab_map;
    use crate::palette::tests::palette;

    /// Issue 18: on seeded rest pairs of the lab (`GRACENAV_SEED` draws
    /// others), through the offline closed loop, the graceful repertoire
    /// arrives sooner on average than stop-and-go on the same pairs, flows
    /// through some of its junctions at speed where stop-and-go never does,
    /// and no nominal switch jumps the reference acceleration.
    #[test]
    fn on_seeded_lab_rest_pairs_graceful_arrives_sooner_than_stop_and_go_without_a_jump() {
        let seed = std::env::var("GRACENAV_SEED")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(18);
        let map = lab_map();
        let graceful = Setup::build(Arc::new(palette().clone()), map).unwrap();
        let pairs = graceful.rest_pairs(12, seed);
        assert_eq!(pairs.len(), 12);
        for (i, (s, g)) in pairs.iter().enumerate() {
            eprintln!("seed {seed} rest pair {i}: {} → {}", point(*s), point(*g));
        }
        let evaluation = evaluate(&graceful, &pairs, pairs.len(), 0, seed, false);
        let report = Report::new(&graceful, seed, pairs.len(), &evaluation, 0.0);
        let mut params = PaletteParams::default();
        params.primitives.repertoire = Repertoire::StopAndGo;
        let stop_and_go = Setup::build(Arc::new(Palette::build(&params).unwrap()), map).unwrap();
        let b = baseline(&stop_and_go, &evaluation);
        let stop_and_go_runs = closed_loop_runs(&stop_and_go, &evaluation.served);
        eprintln!(
            "seed {seed}: graceful {:?} s, stop-and-go {:?} s, ratio {:?}; graceful junctions {} moving, {} at rest, {} into a hold",
            b.graceful_mean_time_s,
            b.stop_and_go_mean_time_s,
            b.time_ratio,
            report.closed_loop_junctions_moving,
            report.closed_loop_junctions_at_rest,
            report.closed_loop_junctions_into_hold
        );
        assert_eq!(
            b.both_arrived,
            pairs.len(),
            "every pair arrives with both repertoires"
        );
        let ratio = b.time_ratio.unwrap();
        assert!(ratio < 1.0, "graceful ÷ stop-and-go = {ratio:.3}");
        assert!(report.closed_loop_junctions_moving > 0);
        for run in stop_and_go_runs.iter().flatten() {
            assert_eq!(
                run.junctions_moving, 0,
                "stop-and-go flows through nothing: {run:?}"
            );
        }
        for run in evaluation
            .runs
            .iter()
            .flatten()
            .chain(stop_and_go_runs.iter().flatten())
        {
            assert!(run.max_acc_jump <= 1e-6, "jump {:.2e} m/s²", run.max_acc_jump);
        }
    }

    #[test]
    fn a_small_lab_report_adds_up() {
        let map = lab_map();
        let mut setup = Setup::build(Arc::new(palette().clone()), map).unwrap();
        // Runs of these pairs arrive within about 12 s; a pushed robot left
        // balancing would otherwise retry connectors for two minutes.
        setup.time_limit = 20.0;
        let pairs = setup.sample_pairs(20, 7);
        assert_eq!(pairs.len(), 20, "the lab has room for 20 servable pairs");
        for &(start, goal) in &pairs {
            let st = Standable::new(map, setup.library.params.robot_radius, standable::MARGIN);
            assert!(st.is_servable(map, start, goal));
        }
        let evaluation = evaluate(&setup, &pairs, 2, 2, 7, false);
        let r = Report::new(&setup, 7, 20, &evaluation, 0.0);
        assert_eq!(r.servable_pairs, 20);
        assert_eq!(r.served + r.refusals.values().sum::<usize>(), r.servable_pairs);
        assert_eq!(r.first_steps.values().sum::<usize>(), r.served);
        for s in &evaluation.served {
            assert_eq!(s.served(), s.first.is_some(), "{s:?}");
            if let Some(f) = &s.refusal {
                assert!(!f.reason.is_empty() && !f.detail.is_empty(), "{s:?}");
                assert!(f.stage == "goal" || f.stage == "start");
            }
            if s.first == Some(FirstStep::Connector) {
                assert!(s.connector_ms.is_some());
            }
        }
        assert_eq!(r.refused.len(), r.refusals.values().sum::<usize>().min(EXAMPLES));
        let listed: std::collections::BTreeSet<_> = r
            .refused
            .iter()
            .filter_map(|s| s.refusal.as_ref().map(|f| f.reason))
            .collect();
        assert_eq!(
            listed.len(),
            r.refusals.len().min(EXAMPLES),
            "every reason has an example"
        );
        assert_eq!(r.closed_loop_pairs, 2);
        assert_eq!(evaluation.runs.len(), 2);
        for (s, run) in evaluation.served.iter().zip(&evaluation.runs) {
            assert_eq!(s.served(), run.is_some(), "only served pairs run");
        }
        let ran = evaluation.runs.iter().flatten().count();
        let arrived = evaluation.runs.iter().flatten().filter(|r| r.arrived).count();
        assert_eq!(r.closed_loop_refused, 2 - ran);
        assert_eq!(r.closed_loop_failures.len(), ran - arrived);
        assert_eq!(r.closed_loop_failure_kinds.values().sum::<usize>(), ran - arrived);
        let pushed_arrived = evaluation.pushed.iter().filter(|p| p.run.arrived).count();
        assert_eq!(
            r.push_failure_kinds.values().sum::<usize>(),
            r.pushes - pushed_arrived
        );
        assert_eq!(r.closed_loop_arrived, arrived as f64 / 2.0);
        assert_eq!(r.pushes, if r.served > 0 { 2 } else { 0 });
        for p in &evaluation.pushed {
            assert!(evaluation.served[p.push.pair].served());
            let speed = p.push.velocity[0].hypot(p.push.velocity[1]);
            assert!((PUSH_SPEED[0] - 1e-9..=PUSH_SPEED[1] + 1e-9).contains(&speed));
            assert!(p.push.at >= PUSH_EARLIEST);
        }
        for f in [r.served_fraction, r.closed_loop_arrived]
            .into_iter()
            .chain(r.pushes_arrived)
        {
            assert!((0.0..=1.0).contains(&f), "{f}");
        }
        assert_eq!(
            r.connector_ms.count,
            evaluation
                .served
                .iter()
                .filter(|s| s.connector_ms.is_some())
                .count()
        );
        assert!(r.destination_ms.p50.is_some() && r.destination_ms.count == 20);
        assert!(r.library_policies > 0 && r.build_s > 0.0);
        // The text and JSON forms carry the keys.
        let json = serde_json::to_value(&r).unwrap();
        for key in [
            "map",
            "seed",
            "pairs",
            "servable_pairs",
            "served_fraction",
            "refusals",
            "closed_loop_pairs",
            "closed_loop_arrived",
            "connector_ms",
            "destination_ms",
            "library_policies",
            "build_s",
            "peak_rss_mb",
            "pushes",
            "pushes_arrived",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert!(text(&r).contains("served"));
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let q = Quantiles::of((1..=100).map(f64::from));
        assert_eq!(
            (q.count, q.p50, q.p99, q.max),
            (100, Some(50.0), Some(99.0), Some(100.0))
        );
        let q = Quantiles::of([3.0]);
        assert_eq!((q.p50, q.p99, q.max), (Some(3.0), Some(3.0), Some(3.0)));
        assert_eq!(Quantiles::of([]).p50, None);
    }
}
