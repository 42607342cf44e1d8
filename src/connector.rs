//! Connector policies, computed on demand (DESIGN §4b): the policies that
//! take a robot from wherever it stands into the library, and from the
//! library to rest exactly at a goal point, so that navd serves every
//! standable place and not only the grid's start domains.
//!
//! A connector is a palette-like policy built for one state:
//!
//! - **σ(t)**: per axis the nonic flat output ([`FlatAxis::hermite`]) from a
//!   measured flat state `y, ẏ, ÿ = φ/k, y⁽³⁾ = φ̇/k` (so the reference
//!   starts where the robot is, lean included) to a trim state: the start
//!   state of a library node with a cost to go, or rest at the goal. Its
//!   duration T is the shortest on a 50 ms grid whose reference lean stays
//!   within the palette's design lean, and never shorter than the time the
//!   closed loop needs to bring S into G.
//! - **the feedback law**: the palette's, so that at the trim state where it
//!   hands over the gains are equal (condition iii), and with (ii) by
//!   construction the acceleration jump at the junction is zero.
//! - **the funnel**: S is a small ellipsoid around σ(0) (what a measurement
//!   and a pose period can be off by), G = g·S inside the successor's S
//!   (condition i). D(t) is the exact image of S under the closed loop
//!   linearised about upright ([`ErrorTube`], the same for every connector of
//!   a shape, computed once), D'(t) = margin × D(t); D' grown by the robot's
//!   radius must be clear on the map like any placed policy's.
//! - **verification**: closed-loop simulation of the nonlinear model from an
//!   independent, seeded sample set around σ(0) (the palette's checks: stay
//!   in D'(t), end in G, lean and torque within limits). The two axes of the
//!   model are independent planar ballbots, so a two-axis run is exactly a
//!   pair of one-axis runs: 2n + 1 runs per axis cover every pair of them
//!   whose amplitudes make a start in S, (2n + 1)² − … ≈ 4n² + 4n + 1 start
//!   states on and inside S for the price of 2(2n + 1) one-axis runs.
//!
//! Candidates are bounded: the trim states within [`ConnectorParams::reach`]
//! of the robot, ranked by an estimate of T plus the successor's cost to go;
//! exact durations for the best few, then verification in order of
//! T + cost to go until one passes. A connector that cannot be verified is
//! never returned; the error says why.

use std::collections::{BTreeMap, HashSet};
use std::sync::Arc;

use nalgebra::{Matrix2, Matrix4, RowVector4, Vector4};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::feedback::discretise;
use crate::funnel::{interpolate, Funnel, FunnelShape, Verification};
use crate::graph::Graph;
use crate::library::{Connector, Library};
use crate::map::Map;
use crate::model::{AxisState, BallbotParams};
use crate::obstacle::World;
use crate::palette::{NarrowParams, Palette, Policy};
use crate::primitive::{flat_state, AxisReference, FlatAxis, Primitive, HOLD};
use crate::sim::{ClosedLoop, PositionState};
use crate::tree::{goal_node, Criterion, Goal, GoalError, Tree};

/// How connectors are shaped, searched and verified.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConnectorParams {
    /// S and G of a connector from a measured state. S is what a
    /// measurement and the time until the switch arrives can be off by (at
    /// 0.5 m/s, 20 ms move the ball 1 cm); its position radius keeps D'
    /// inside the standable margin (0.05 m) at the start. G = g·S must fit
    /// in the S of the node it hands over to: (0.01 m, 0.02 m/s) fits every
    /// unshrunk S down to the quarter scale's (0.03 m, 0.02 m/s); a node
    /// whose S it does not fit is not a candidate.
    pub start: FunnelShape,
    /// S and G of an approach to a goal point from a full-size hold: S
    /// holds the G of every full-size policy (0.06 m, 0.04 m/s), G ends
    /// within 3 cm of the goal. From a hold of narrow scale k, S and G are
    /// 2⁻ᵏ of these, so that D' fits where the hold does.
    pub approach: FunnelShape,
    /// Trim states within this distance of where the robot would stop (m)
    /// are candidates; where none verifies, the next rings out (two and
    /// three times as far) are tried.
    pub reach: f64,
    /// The reference lean a connector from a moving state may ask for (deg):
    /// more than the palette's design lean, to brake a pushed robot before
    /// a wall.
    pub recovery_lean_deg: f64,
    /// Candidates whose exact duration is computed, best estimates first.
    pub candidates: usize,
    /// Candidates verified by simulation per request at most.
    pub verifications: usize,
    /// Longest connector (s).
    pub max_duration: f64,
    /// Sample directions per amplitude and axis in the verification set.
    pub directions: usize,
    /// D'(t) = margin × D(t).
    pub outer_margin: f64,
    /// T is at least the time at which the linear worst case is within
    /// this fraction of g, leaving the rest to the nonlinear model.
    pub contraction_slack: f64,
    /// How long after its pose a connector's switch reaches the robot (s):
    /// a pose period and the network. The connector starts from the state
    /// predicted that far ahead ([`Connectors::ahead`]).
    pub lead_time: f64,
    /// Seed of the verification sets (each connector mixes in its start).
    pub seed: u64,
}

impl Default for ConnectorParams {
    fn default() -> Self {
        ConnectorParams {
            start: FunnelShape {
                start_pos_radius: 0.02,
                start_vel_radius: 0.04,
                goal_ratio: 0.5,
            },
            approach: FunnelShape {
                start_pos_radius: 0.06,
                start_vel_radius: 0.04,
                goal_ratio: 0.5,
            },
            reach: 1.0,
            recovery_lean_deg: 7.5,
            candidates: 16,
            verifications: 4,
            max_duration: 8.0,
            directions: 8,
            outer_margin: 1.1,
            contraction_slack: 0.85,
            lead_time: 0.015,
            seed: 0x636f_6e6e_6563_7421,
        }
    }
}

/// What the executor measured, as a connector starts from it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Measured {
    /// Ball position state (x, y, ẋ, ẏ).
    pub state: PositionState,
    /// Body lean about each axis (rad).
    pub lean: [f64; 2],
    /// Its rate (rad/s): a pushed or re-captured robot's lean swings fast,
    /// and a reference that starts with the wrong rate leaves S at once.
    /// Poses do not carry it; navd differentiates successive poses.
    pub lean_rate: [f64; 2],
}

impl Measured {
    /// At rest and upright at `p`.
    pub fn at_rest(p: [f64; 2]) -> Self {
        Measured {
            state: [p[0], p[1], 0.0, 0.0],
            lean: [0.0; 2],
            lean_rate: [0.0; 2],
        }
    }

    /// Whether it moves faster than [`MOVING`].
    pub fn moving(&self) -> bool {
        self.state[2].hypot(self.state[3]) > MOVING
    }

    /// Each axis's flat state relative to the ball's position
    /// ([`flat_state`] at position 0): where a connector's nonic starts.
    fn flat(&self, model: &BallbotParams) -> [[f64; 5]; 2] {
        [0, 1].map(|i| flat_state(model, 0.0, self.state[i + 2], self.lean[i], self.lean_rate[i]))
    }
}

/// Why no connector could be had.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize, Deserialize)]
pub enum ConnectorError {
    /// No node with a cost to go starts near the robot.
    #[error("no policy that leads to the goal starts within {0:.2} m")]
    NoCandidate(f64),
    /// Every candidate's outer funnel, grown by the robot's radius, meets an
    /// obstacle, or needs a lean or a time beyond the limits.
    #[error("no connector fits: {0}")]
    Infeasible(String),
    /// Candidates fitted but none passed closed-loop verification.
    #[error("no connector verified: {0}")]
    NotVerified(String),
    /// None was computed: the step that asked is run again where one may
    /// be ([`crate::supervisor::Deferred`]); never reported.
    #[error("connector deferred")]
    Deferred,
}

/// The linear image of a start domain S through the closed loop: per funnel
/// sample, the radii `[a, b]` of the smallest tube of D's shape that holds
/// it, and the worst funnel norm ‖e‖ (in S's metric) of any error that
/// started in S.
///
/// The error `e = z − z_ref` of the law `τ = τ_ref + K(z_ref − z)` on the
/// model linearised about upright evolves as `e⁺ = (A_d − B_d K) e` whatever
/// the reference, so one table serves every connector of the shape. With
/// `N(t)` the 2×2 map from an S-normalised start error `(u_p, u_v)` to
/// `(e_p, e_v)(t)` (the same for both axes), the tube's aspect is that of
/// N's row norms and its stretch `sqrt(1 + |cos ∠(rows)|)` makes it hold
/// the whole image; the worst norm is `‖diag(1/ρ_p, 1/ρ_v) N(t)‖₂`.
#[derive(Debug, Clone, PartialEq)]
struct ErrorTube {
    shape: FunnelShape,
    step: f64,
    radii: Vec<[f64; 2]>,
    /// The earliest time from which the worst norm stays within
    /// `slack × g` (s).
    contraction: f64,
}

impl ErrorTube {
    fn new(cl: &ClosedLoop, shape: FunnelShape, step: f64, horizon: f64, slack: f64) -> ErrorTube {
        let (a, b) = cl.model.linearise();
        let (ad, bd) = discretise(&a, &b, cl.law.period);
        let k = RowVector4::from(cl.law.gains);
        let acl: Matrix4<f64> = ad - bd * k;
        let (rp, rv) = (shape.start_pos_radius, shape.start_vel_radius);
        let mut cols = [Vector4::new(rp, 0.0, 0.0, 0.0), Vector4::new(0.0, 0.0, rv, 0.0)];
        let periods = (horizon / cl.law.period).ceil() as usize;
        let bins = (horizon / step).ceil() as usize + 2;
        let mut radii = vec![[0.0f64; 2]; bins];
        let mut contraction = 0.0;
        for n in 0..=periods {
            let t = n as f64 * cl.law.period;
            let row = |i: usize| [cols[0][i], cols[1][i]];
            let (r0, r1) = (row(0), row(2));
            let (n0, n1) = (r0[0].hypot(r0[1]), r1[0].hypot(r1[1]));
            let cos = if n0 > 0.0 && n1 > 0.0 {
                ((r0[0] * r1[0] + r0[1] * r1[1]) / (n0 * n1)).abs()
            } else {
                0.0
            };
            let stretch = (1.0 + cos).sqrt();
            let here = [n0 * stretch, n1 * stretch];
            let kbin = ((t / step).floor() as usize).min(bins - 1);
            // An interval's maximum bounds both of its ends, so the
            // interpolated tube holds the whole interval.
            for slot in &mut radii[kbin..(kbin + 2).min(bins)] {
                slot[0] = slot[0].max(here[0]);
                slot[1] = slot[1].max(here[1]);
            }
            let scaled = Matrix2::new(r0[0] / rp, r0[1] / rp, r1[0] / rv, r1[1] / rv);
            let worst = scaled.singular_values().max();
            if worst > slack * shape.goal_ratio {
                contraction = t + cl.law.period;
            }
            cols = [acl * cols[0], acl * cols[1]];
        }
        ErrorTube {
            shape,
            step,
            radii,
            contraction,
        }
    }

    /// The funnel of a connector with this S whose nominal runs are
    /// `runs`: D(t) the linear image of S, and D'(t) the margin times D(t)
    /// widened by the nominal runs' deviation `d(t)` from the reference
    /// (what the linearisation leaves out: the cos φ and sin φ terms):
    /// `D'(t) = m (1 + ‖d(t)‖_D(t)) D(t)`, which holds `e_lin + d` for every
    /// `e_lin` in `m D(t)` by the triangle inequality of D's norm.
    fn funnel(&self, runs: &Runs, margin: f64) -> Funnel {
        let periods = runs.periods();
        let period = runs.period;
        let bins =
            (((periods - 1) as f64 * period / self.step).ceil() as usize + 1).min(self.radii.len() - 1);
        let nominal = self.radii[..=bins].to_vec();
        let mut widen = vec![0.0f64; bins + 1];
        for k in 0..periods {
            let t = k as f64 * period;
            let r = interpolate(&self.radii, self.step, t);
            let [dx, dy] = [0, 1].map(|i| runs.nominal[i].errors[k]);
            let d = ((dx[0] * dx[0] + dy[0] * dy[0]) / (r[0] * r[0])
                + (dx[1] * dx[1] + dy[1] * dy[1]) / (r[1] * r[1]))
                .sqrt();
            let kbin = ((t / self.step).floor() as usize).min(bins);
            for slot in &mut widen[kbin..(kbin + 2).min(bins + 1)] {
                *slot = slot.max(d);
            }
        }
        Funnel {
            pos_radius: self.shape.start_pos_radius,
            vel_radius: self.shape.start_vel_radius,
            goal_ratio: self.shape.goal_ratio,
            step: self.step,
            outer: nominal
                .iter()
                .zip(&widen)
                .map(|(r, w)| r.map(|x| x * margin * (1.0 + w)))
                .collect(),
            nominal,
        }
    }
}

/// Second derivatives of the ten Hermite basis nonics on [0, 1] at a grid of
/// τ, so that the peak lean of any connector of any duration is a few
/// hundred multiply-adds: with `y(t) = Σ_k (s_k H₀ₖ(t/T) + e_k H₁ₖ(t/T)) Tᵏ`,
/// `ÿ(t) = T⁻² Σ_k (s_k H₀ₖ''(τ) + e_k H₁ₖ''(τ)) Tᵏ` and `φ = k ÿ`.
#[derive(Debug, Clone, PartialEq)]
struct LeanBasis {
    /// `[end][k][j]`: H''_{end,k}(τ_j).
    second: [[Vec<f64>; 5]; 2],
}

/// τ grid points of [`LeanBasis`]; a peak between them is missed by well
/// under a per cent, and verification checks the closed loop's lean anyway.
const LEAN_GRID: usize = 200;
/// Golden-section steps of [`LeanBasis::least_peak_stop`]: 0.618⁵⁰ of
/// its bracket, far below a millimetre.
const GOLDEN_STEPS: usize = 50;

impl LeanBasis {
    fn new() -> Self {
        let unit = |k: usize| std::array::from_fn::<f64, 5, _>(|i| f64::from(u8::from(i == k)));
        let zero = [0.0; 5];
        let second = |end: usize, k: usize| -> Vec<f64> {
            let f = if end == 0 {
                FlatAxis::hermite(&unit(k), &zero, 1.0)
            } else {
                FlatAxis::hermite(&zero, &unit(k), 1.0)
            };
            (0..=LEAN_GRID)
                .map(|j| f.derivatives(j as f64 / LEAN_GRID as f64)[2])
                .collect()
        };
        LeanBasis {
            second: [0, 1].map(|e| std::array::from_fn(|k| second(e, k))),
        }
    }

    /// The stop of duration `t_f` from `start` that leans least: the end
    /// position e (relative, at rest) minimising the peak |ÿ|, and that
    /// peak. ÿ(τ_j) = h_j + e u_j is affine in e, so the peak
    /// max_j |h_j + e u_j| is convex in e and a golden-section search finds
    /// its minimum. A robot leaning into a turn or braking already stops
    /// where its own acceleration takes it, not where its velocity alone
    /// points (where the unwinding of that acceleration costs lean).
    fn least_peak_stop(&self, start: &[f64; 5], t_f: f64) -> (f64, f64) {
        let mut h = vec![0.0; LEAN_GRID + 1];
        let mut scale = t_f.powi(-2);
        let mut bound = 1e-3;
        for (s_k, basis) in start.iter().zip(&self.second[0]) {
            let w = s_k * scale;
            for (h, b) in h.iter_mut().zip(basis) {
                *h += w * b;
            }
            bound += s_k.abs() * scale * t_f * t_f;
            scale *= t_f;
        }
        let u: Vec<f64> = self.second[1][0].iter().map(|v| v * t_f.powi(-2)).collect();
        let peak = |e: f64| {
            h.iter()
                .zip(&u)
                .map(|(h, u)| (h + e * u).abs())
                .fold(0.0, f64::max)
        };
        let (mut lo, mut hi) = (-bound, bound);
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        let (mut a, mut b) = (hi - phi * (hi - lo), lo + phi * (hi - lo));
        let (mut fa, mut fb) = (peak(a), peak(b));
        for _ in 0..GOLDEN_STEPS {
            if fa <= fb {
                hi = b;
                (b, fb) = (a, fa);
                a = hi - phi * (hi - lo);
                fa = peak(a);
            } else {
                lo = a;
                (a, fa) = (b, fb);
                b = lo + phi * (hi - lo);
                fb = peak(b);
            }
        }
        let e = 0.5 * (lo + hi);
        (e, peak(e))
    }

    /// Peak |ÿ| of the nonic from `start` to `end` (flat states) in `t_f`.
    fn peak_accel(&self, start: &[f64; 5], end: &[f64; 5], t_f: f64) -> f64 {
        let mut w = [[0.0; 5]; 2];
        let mut scale = t_f.powi(-2);
        for k in 0..5 {
            w[0][k] = start[k] * scale;
            w[1][k] = end[k] * scale;
            scale *= t_f;
        }
        (0..=LEAN_GRID)
            .map(|j| {
                (0..5)
                    .map(|k| w[0][k] * self.second[0][k][j] + w[1][k] * self.second[1][k][j])
                    .sum::<f64>()
                    .abs()
            })
            .fold(0.0, f64::max)
    }
}

/// Where a connector ends: a library node's start trim state, or rest at a goal.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Target {
    state: PositionState,
    successor: Option<u32>,
    /// Cost to go from the end (s).
    cost: f64,
    /// Its duration where it was chosen for one (a least-lean stop); else
    /// the shortest that fits the lean cap.
    duration: Option<f64>,
}

/// Whether every point of the segment a–b has clearance ≥ `need`: samples
/// 2 cm apart, each within 1 cm of the segment's points between them.
fn segment_clear(world: &World, a: [f64; 2], b: [f64; 2], need: f64) -> bool {
    const STEP: f64 = 0.02;
    let n = ((b[0] - a[0]).hypot(b[1] - a[1]) / STEP).ceil().max(1.0) as usize;
    (0..=n).all(|i| {
        let u = i as f64 / n as f64;
        let p = [a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1])];
        world.clearance(p) >= need + 0.5 * STEP || world.exact_clearance(p) >= need + 0.5 * STEP
    })
}

/// The connector planner of a palette: its closed loop, the connector
/// shapes' error tubes and the lean basis, all computed once.
#[derive(Debug, Clone)]
pub struct Connectors {
    closed_loop: ClosedLoop,
    params: ConnectorParams,
    robot_radius: f64,
    design_lean: f64,
    recovery_lean: f64,
    lean_limit: f64,
    start_tube: ErrorTube,
    /// One per scale of the palette: an approach from a hold of scale k.
    approach_tubes: Vec<ErrorTube>,
    basis: LeanBasis,
}

impl Connectors {
    /// The planner for `palette`'s policies and a robot of `robot_radius`.
    pub fn new(palette: &Palette, robot_radius: f64, params: ConnectorParams) -> Connectors {
        let closed_loop = palette.closed_loop();
        let f = &palette.params.funnel;
        let tube = |shape| {
            ErrorTube::new(
                &closed_loop,
                shape,
                f.sample_step,
                params.max_duration,
                params.contraction_slack,
            )
        };
        Connectors {
            start_tube: tube(params.start),
            approach_tubes: (0..=palette.params.narrow.scales)
                .map(|k| tube(params.approach.scaled(NarrowParams::factor(k))))
                .collect(),
            closed_loop,
            params,
            robot_radius,
            design_lean: palette.params.primitives.design_lean_deg.to_radians(),
            recovery_lean: params.recovery_lean_deg.to_radians(),
            lean_limit: f.lean_limit_deg.to_radians(),
            basis: LeanBasis::new(),
        }
    }

    /// A connector from the measured state `at` into `tree`: to the start
    /// state of a node with a cost to go, or (when the tree ends with an
    /// arrival and the goal is near) straight to rest at the goal,
    /// minimising its duration plus the cost to go after it.
    pub fn start(
        &self,
        library: &Library,
        world: &World,
        tree: &Tree,
        at: &Measured,
    ) -> Result<Connector, ConnectorError> {
        let at = &self.ahead(at);
        let s = at.state;
        // Where the robot would come to rest if it braked at once: a moving
        // robot's candidates lie ahead of it, not around it.
        let k = self.closed_loop.model.lean_per_accel();
        let speed = s[2].hypot(s[3]);
        let braking = 2.46 * speed * k / self.lean_cap(at) * 0.5;
        let centre = [s[0] + s[2] * braking, s[1] + s[3] * braking];
        let mut seen: HashSet<[u64; 4]> = HashSet::new();
        let mut why = ConnectorError::NoCandidate(self.params.reach * REACH_RINGS as f64);
        for ring in 1..=REACH_RINGS {
            let reach = self.params.reach * ring as f64;
            // Ordered by state: candidates whose estimates tie are ranked
            // in this order (the sorts below are stable), so the same
            // state always gets the same connector. A hash map's order
            // differs from one map to the next.
            let mut best: BTreeMap<[u64; 4], Target> = BTreeMap::new();
            for id in library.starts_within(centre, reach) {
                let Some(cost) = tree.cost_to_go(id) else {
                    continue;
                };
                let state = library.start_state(id);
                let key = state.map(f64::to_bits);
                if seen.contains(&key) {
                    continue; // a nearer ring's
                }
                let candidate = Target {
                    state,
                    successor: Some(id),
                    cost,
                    duration: None,
                };
                best.entry(key)
                    .and_modify(|t| {
                        if (cost, id) < (t.cost, t.successor.unwrap_or(u32::MAX)) {
                            *t = candidate;
                        }
                    })
                    .or_insert(candidate);
            }
            seen.extend(best.keys().copied());
            let mut targets: Vec<Target> = best.into_values().collect();
            if let Some(arrival) = tree.arrival() {
                let goal = arrival.end_state();
                let arrival_time = arrival.policy.primitive.duration;
                // Costs to go end where the arrival starts: one constant for
                // every node, which a direct connector must pay in its own time.
                let d = (goal[0] - centre[0]).hypot(goal[1] - centre[1]);
                if d <= reach && (ring == 1 || d > reach - self.params.reach) {
                    targets.push(Target {
                        state: goal,
                        successor: None,
                        cost: -arrival_time,
                        duration: None,
                    });
                }
            }
            if targets.is_empty() {
                continue;
            }
            match self.best_connector(library, world, at, targets, &self.start_tube) {
                Ok(c) => return Ok(c),
                Err(e) => why = e,
            }
        }
        Err(why)
    }

    /// A lower bound on how far a robot moving at `speed` rolls before it
    /// can be at rest: braking at once at the recovery lean, as if the lean
    /// took no time to build, `v² / (2 a)` with `a = φ_max / k`. A push
    /// that leaves less room than this before the footprint meets an
    /// obstacle cannot be survived by any connector.
    pub fn least_braking_distance(&self, speed: f64) -> f64 {
        let accel = self.recovery_lean / self.closed_loop.model.lean_per_accel();
        speed * speed / (2.0 * accel)
    }

    /// Where a robot measured `at` will be when a switch computed now
    /// reaches it, [`ConnectorParams::lead_time`] later: carried on at its
    /// velocity and the acceleration its lean implies (ẍ ≈ φ/k on the
    /// linearised model), so that a connector from a moving state starts
    /// near the robot and not behind it. At rest it stays where it is.
    pub fn ahead(&self, at: &Measured) -> Measured {
        let k = self.closed_loop.model.lean_per_accel();
        let dt = self.params.lead_time;
        let mut out = *at;
        for i in 0..2 {
            let (lean, rate) = (at.lean[i], at.lean_rate[i]);
            let acc = (lean + 0.5 * rate * dt) / k;
            out.state[i] += at.state[i + 2] * dt + 0.5 * acc * dt * dt;
            out.state[i + 2] += acc * dt;
            out.lean[i] = lean + rate * dt;
        }
        out
    }

    /// The lean a connector from `at` may ask for: the palette's design
    /// lean from rest, more to recover a moving robot, and never less than
    /// the robot leans already.
    fn lean_cap(&self, at: &Measured) -> f64 {
        let cap = if at.moving() {
            self.recovery_lean
        } else {
            self.design_lean
        };
        cap.max(at.lean[0].abs().max(at.lean[1].abs()))
    }

    /// An approach connector from rest at `from` (the start state of a hold
    /// of narrow scale `scale`) to rest at `goal`.
    pub fn approach(
        &self,
        library: &Library,
        map: &Map,
        from: [f64; 2],
        scale: u8,
        goal: [f64; 2],
    ) -> Result<Connector, ConnectorError> {
        let target = Target {
            state: [goal[0], goal[1], 0.0, 0.0],
            successor: None,
            cost: 0.0,
            duration: None,
        };
        self.best_connector(
            library,
            &World::of(map),
            &Measured::at_rest(from),
            vec![target],
            &self.approach_tubes[usize::from(scale)],
        )
    }

    /// A stopping connector from the measured state `at` (a cancel, or a
    /// robot no connector into the tree verifies from): to rest where the
    /// stop of each duration that leans least ends
    /// ([`LeanBasis::least_peak_stop`], the shortest few that fit the lean
    /// cap), or at a fraction of where a symmetric braking profile of the
    /// shortest duration would end (`x + v T/2`); shorter stops preferred,
    /// anywhere that D' is clear. It hands over to nothing: the executor
    /// holds its end.
    pub fn stop(&self, library: &Library, world: &World, at: &Measured) -> Result<Connector, ConnectorError> {
        let at = &self.ahead(at);
        let s = at.state;
        let model = &self.closed_loop.model;
        let k = model.lean_per_accel();
        let lean_cap = self.lean_cap(at);
        let start = at.flat(model);
        let t = self.start_tube.contraction.max(MIN_DURATION);
        let to = |d: [f64; 2], duration| Target {
            state: [s[0] + d[0], s[1] + d[1], 0.0, 0.0],
            successor: None,
            // Ten seconds per metre: the shortest stop that fits
            // and verifies, however long it takes.
            cost: 10.0 * d[0].hypot(d[1]),
            duration,
        };
        // Beside a wall, a stop straight on may leave too little room for
        // its funnel; the same stop bent away from the wall (either side of
        // the velocity) may not.
        let speed = s[2].hypot(s[3]).max(1e-9);
        let side = [-s[3] / speed, s[2] / speed];
        let least: Vec<([f64; 2], f64)> = (0..)
            .map(|n| t + n as f64 * COARSE_STEP)
            .take_while(|&t_f| t_f <= self.params.max_duration)
            .filter_map(|t_f| {
                let [(ex, px), (ey, py)] = [0, 1].map(|i| self.basis.least_peak_stop(&start[i], t_f));
                (k * px.max(py) <= lean_cap).then_some(([ex, ey], t_f))
            })
            .take(LEAST_STOPS)
            .collect();
        let bent = least.iter().flat_map(|&(e, t_f)| {
            STOP_SIDESTEPS.iter().map(move |&o| {
                let mut bent = to([e[0] + o * side[0], e[1] + o * side[1]], Some(t_f));
                bent.cost += SIDESTEP_COST * o.abs();
                bent
            })
        });
        let along = STOP_FRACTIONS
            .iter()
            .map(|&c| to([s[2] * c * t, s[3] * c * t], None));
        let targets = bent.chain(along).collect();
        let mut stop = self.best_connector(library, world, at, targets, &self.start_tube)?;
        stop.policy.primitive.name = STOP.into();
        Ok(stop)
    }

    /// The tree toward `goal`. A point goal that a hold's G holds within a
    /// centimetre is the hold's, as [`Tree::for_goal`] builds it; any other
    /// standable point goal ends with an approach connector from the
    /// nearest hold that leads somewhere (coarse grid first: it joins the
    /// most of the library). Moving goals are [`Tree::for_goal`]'s.
    pub fn destination(
        &self,
        library: &Library,
        graph: &Graph,
        map: &Map,
        goal: &Goal,
        criterion: Criterion,
    ) -> Result<Tree, GoalError> {
        let Goal::Point(p) = *goal else {
            return Tree::for_goal(library, graph, map, goal, criterion);
        };
        match goal_node(library, map, goal) {
            Ok(node) => {
                let s = library.start_state(node);
                if (s[0] - p[0]).hypot(s[1] - p[1]) <= EXACT_GOAL {
                    return Tree::for_goal(library, graph, map, goal, criterion);
                }
            }
            Err(e @ (GoalError::OutsideMap(..) | GoalError::InObstacle(..))) => return Err(e),
            Err(_) => {}
        }
        let mut holds: Vec<(u8, f64, u32)> = library
            .starts_within(p, self.params.reach * REACH_RINGS as f64)
            .filter(|&id| library.policy(id).name() == HOLD)
            .map(|id| {
                let s = library.start_state(id);
                (library.placed(id).round, (s[0] - p[0]).hypot(s[1] - p[1]), id)
            })
            .collect();
        holds.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut why = None;
        for &(_, _, hold) in holds.iter().take(self.params.candidates) {
            let tree = Tree::build(library, graph, hold, criterion);
            if tree.reachable() <= 1 {
                continue;
            }
            let s = library.start_state(hold);
            match self.approach(library, map, [s[0], s[1]], library.policy(hold).scale, p) {
                Ok(arrival) => return Ok(tree.with_arrival(Arc::new(arrival))),
                Err(e) => why = Some(e),
            }
        }
        Err(match why {
            Some(e) => GoalError::NoApproach(goal.state(), e.to_string()),
            None => GoalError::NotCovered(goal.state(), "hold"),
        })
    }

    /// The verified connector to the best of `targets` from `at`, with S
    /// and the tube of `tube`.
    fn best_connector(
        &self,
        library: &Library,
        world: &World,
        at: &Measured,
        targets: Vec<Target>,
        tube: &ErrorTube,
    ) -> Result<Connector, ConnectorError> {
        let model = &self.closed_loop.model;
        let s = at.state;
        let start = at.flat(model);
        let lean_cap = self.lean_cap(at);
        let t_min = tube.contraction.max(MIN_DURATION);
        let end_flat = |t: &Target, i: usize| [t.state[i] - s[i], t.state[i + 2], 0.0, 0.0, 0.0];
        // Rank by an estimate, then take exact durations for the best few.
        // A target whose straight line from the robot comes closer to an
        // obstacle than S allows goes after every clear one: from rest the
        // connector runs along that line (beside a pillar, the nearest trim
        // states are often behind its curve). Lines are checked in order of
        // the estimate, only until enough clear ones are found. A successor
        // whose S does not hold the connector's G (the tube's, whatever the
        // run) is no candidate at all.
        let need = self.robot_radius + self.params.outer_margin * tube.shape.start_pos_radius;
        let mut by_estimate: Vec<(f64, Target)> = targets
            .into_iter()
            .filter(|t| {
                t.successor
                    .is_none_or(|b| tube.shape.goal_inside(&library.policy(b).funnel))
            })
            .map(|t| {
                (
                    self.estimate(&start, &[end_flat(&t, 0), end_flat(&t, 1)], t_min, lean_cap) + t.cost,
                    t,
                )
            })
            .collect();
        by_estimate.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (mut ranked, mut blocked) = (Vec::new(), Vec::new());
        for (_, t) in by_estimate {
            if ranked.len() == self.params.candidates {
                break;
            }
            if segment_clear(world, [s[0], s[1]], [t.state[0], t.state[1]], need) {
                ranked.push(t);
            } else {
                blocked.push(t);
            }
        }
        ranked.extend(blocked);
        let mut exact: Vec<(f64, f64, Target)> = ranked
            .into_iter()
            .take(self.params.candidates)
            .filter_map(|t| {
                let end = [end_flat(&t, 0), end_flat(&t, 1)];
                let t_f = match t.duration {
                    Some(t_f) => t_f,
                    None => self.fastest(&start, &end, t_min, lean_cap)?,
                };
                Some((t_f + t.cost, t_f, t))
            })
            .collect();
        if exact.is_empty() {
            return Err(ConnectorError::Infeasible(format!(
                "every candidate needs more than {:.1} s or {:.1}° of lean",
                self.params.max_duration,
                lean_cap.to_degrees()
            )));
        }
        exact.sort_by(|a, b| a.0.total_cmp(&b.0));
        let seed = self.params.seed ^ s.iter().fold(0u64, |h, v| h.rotate_left(13) ^ v.to_bits());
        let mut verified = 0;
        let mut last_failure = String::new();
        for (_, t_f, target) in exact {
            if verified == self.params.verifications {
                break;
            }
            let end = [0, 1].map(|i| target.state[i] - s[i]);
            let name = if target.successor.is_some() {
                CONNECTOR
            } else {
                APPROACH
            };
            let primitive =
                Primitive::connecting(model, name, &start, end, [target.state[2], target.state[3]], t_f);
            if primitive.peak_torque(model) > self.closed_loop.torque_limit {
                last_failure = "its feed-forward torque exceeds the motor's".into();
                continue;
            }
            let runs = Runs::new(&self.closed_loop, &primitive);
            let funnel = tube.funnel(&runs, self.params.outer_margin);
            let origin = [s[0], s[1]];
            if let Err(why) = self.clear(world, &primitive, &funnel, origin) {
                last_failure = why;
                continue;
            }
            verified += 1;
            let verification = self.verify(&runs, &funnel, seed);
            if verification.verified {
                return Ok(Connector {
                    policy: Policy {
                        primitive,
                        law: self.closed_loop.law,
                        funnel,
                        verification,
                        scale: 0,
                    },
                    origin,
                    successor: target.successor,
                });
            }
            last_failure = verification.reason.unwrap_or_default();
        }
        if verified == 0 {
            Err(ConnectorError::Infeasible(last_failure))
        } else {
            Err(ConnectorError::NotVerified(last_failure))
        }
    }

    /// A duration estimate for ranking: the time a rest-to-rest nonic over
    /// the distance, or a velocity change alone, needs at the lean cap.
    fn estimate(&self, start: &[[f64; 5]; 2], end: &[[f64; 5]; 2], t_min: f64, lean_cap: f64) -> f64 {
        let k = self.closed_loop.model.lean_per_accel();
        let accel = lean_cap / k;
        let distance = (end[0][0] - start[0][0]).hypot(end[1][0] - start[1][0]);
        let dv = (end[0][1] - start[0][1]).hypot(end[1][1] - start[1][1]);
        // Peak |s''| of the nonic smoothstep is 5.0 per unit distance and
        // unit time², peak |s'| 2.46: the rest-to-rest and velocity-step bounds.
        let by_distance = (5.0 * distance / accel).sqrt();
        let by_speed = 2.46 * dv / accel;
        t_min.max(by_distance).max(by_speed)
    }

    /// The shortest duration from `t_min` on a 50 ms grid whose reference
    /// lean stays within `lean_cap`: a coarse scan, then back to the
    /// shortest that still fits.
    fn fastest(&self, start: &[[f64; 5]; 2], end: &[[f64; 5]; 2], t_min: f64, lean_cap: f64) -> Option<f64> {
        let k = self.closed_loop.model.lean_per_accel();
        let fits = |t: f64| (0..2).all(|i| k * self.basis.peak_accel(&start[i], &end[i], t) <= lean_cap);
        let coarse = (0..)
            .map(|n| t_min + n as f64 * COARSE_STEP)
            .take_while(|&t| t <= self.params.max_duration)
            .find(|&t| fits(t))?;
        let mut t = coarse;
        while t - FINE_STEP >= t_min - 1e-12 && fits(t - FINE_STEP) {
            t -= FINE_STEP;
        }
        Some(t)
    }

    /// Whether connector `c`'s D', grown by the robot's radius, is clear of
    /// `world` along its reference; if not, where it meets what.
    pub fn clear_of(&self, world: &World, c: &Connector) -> Result<(), String> {
        self.clear(world, &c.policy.primitive, &c.policy.funnel, c.origin)
    }

    /// Whether D' grown by the robot's radius is clear along the reference:
    /// the clearance field first (one array read), exact geometry where the
    /// field's lower bound is too low.
    fn clear(
        &self,
        world: &World,
        primitive: &Primitive,
        funnel: &Funnel,
        origin: [f64; 2],
    ) -> Result<(), String> {
        let model = &self.closed_loop.model;
        let mut previous: Option<[f64; 2]> = None;
        for t in primitive.sample_times(CLEARANCE_STEP) {
            let r = primitive.reference(model, t);
            let p = [origin[0] + r[0].pos, origin[1] + r[1].pos];
            // Half the gap to the previous sample covers the path between them.
            let gap = previous.map_or(0.0, |q| 0.5 * (p[0] - q[0]).hypot(p[1] - q[1]));
            let need = self.robot_radius + funnel.outer_radii(t)[0] + gap;
            if world.clearance(p) < need {
                let have = world.exact_clearance(p);
                if have < need {
                    return Err(format!(
                        "its outer funnel meets an obstacle at ({:.2}, {:.2}), t = {t:.2} s (clearance {have:.3} m < {need:.3} m)",
                        p[0], p[1]
                    ));
                }
            }
            previous = Some(p);
        }
        Ok(())
    }

    /// Closed-loop verification of a connector on the nonlinear model:
    /// one-axis runs from `n` seeded directions at amplitudes 1 and √½ per
    /// axis (and the nominal runs already in `runs`), combined in every
    /// pair that starts in S: each pair must stay in D'(t), end in G, and
    /// keep lean and torque within limits.
    fn verify(&self, runs: &Runs, funnel: &Funnel, seed: u64) -> Verification {
        let cl = &self.closed_loop;
        let n = self.params.directions.max(1);
        let amplitudes = [1.0, std::f64::consts::FRAC_1_SQRT_2];
        let starts: Vec<(usize, f64, [f64; 2])> = (0..2)
            .flat_map(|i| {
                let phase =
                    unit_fraction(seed.rotate_left(7 * i as u32 + 1)) * std::f64::consts::TAU / n as f64;
                amplitudes.into_iter().flat_map(move |a| {
                    (0..n).map(move |j| {
                        let theta = phase + std::f64::consts::TAU * j as f64 / n as f64;
                        (
                            i,
                            a,
                            [
                                a * funnel.pos_radius * theta.cos(),
                                a * funnel.vel_radius * theta.sin(),
                            ],
                        )
                    })
                })
            })
            .collect();
        // Runs in lanes of RUN_LANES (the last padded with copies of its
        // own last start, whose runs are dropped).
        let sampled: Vec<(usize, AxisRun)> = starts
            .par_chunks(RUN_LANES)
            .flat_map_iter(|chunk| {
                let lanes: [_; RUN_LANES] = std::array::from_fn(|l| chunk[l.min(chunk.len() - 1)]);
                runs.runs(cl, lanes)
                    .into_iter()
                    .zip(chunk)
                    .map(|(run, &(i, _, _))| (i, run))
            })
            .collect();
        let mut by_axis: [Vec<&AxisRun>; 2] = [vec![&runs.nominal[0]], vec![&runs.nominal[1]]];
        for (i, run) in &sampled {
            by_axis[*i].push(run);
        }
        let mut v = Verification {
            verified: true,
            samples: 0,
            scale: 1.0,
            reason: None,
            peak_lean_deg: 0.0,
            peak_torque: 0.0,
            worst_final_norm: 0.0,
        };
        for run in by_axis.iter().flatten() {
            v.peak_lean_deg = v.peak_lean_deg.max(run.peak_lean.to_degrees());
            v.peak_torque = v.peak_torque.max(run.peak_torque);
        }
        let fail = |v: &mut Verification, why: String| {
            if v.verified {
                v.verified = false;
                v.reason = Some(why);
            }
        };
        if v.peak_lean_deg > self.lean_limit.to_degrees() {
            let why = format!(
                "lean {:.1}° > {:.1}°",
                v.peak_lean_deg,
                self.lean_limit.to_degrees()
            );
            fail(&mut v, why);
        }
        if v.peak_torque > cl.torque_limit {
            let why = format!("torque {:.1} N m > {:.1} N m", v.peak_torque, cl.torque_limit);
            fail(&mut v, why);
        }
        let outer: Vec<[f64; 2]> = (0..runs.periods())
            .map(|k| funnel.outer_radii(k as f64 * cl.law.period))
            .collect();
        let (rp, rv) = (funnel.pos_radius, funnel.vel_radius);
        'pairs: for x in &by_axis[0] {
            for y in &by_axis[1] {
                if x.amplitude.powi(2) + y.amplitude.powi(2) > 1.0 + 1e-9 {
                    continue;
                }
                v.samples += 1;
                for (k, (ex, ey)) in x.errors.iter().zip(&y.errors).enumerate() {
                    let (p2, v2) = (ex[0] * ex[0] + ey[0] * ey[0], ex[1] * ex[1] + ey[1] * ey[1]);
                    let o = outer[k];
                    let norm = (p2 / (o[0] * o[0]) + v2 / (o[1] * o[1])).sqrt();
                    if norm > 1.0 {
                        let t = k as f64 * cl.law.period;
                        fail(
                            &mut v,
                            format!("left D' at t = {t:.2} s ({norm:.3} × its radius)"),
                        );
                        break 'pairs;
                    }
                }
                let (ex, ey) = (x.errors[x.errors.len() - 1], y.errors[y.errors.len() - 1]);
                let final_norm = ((ex[0] * ex[0] + ey[0] * ey[0]) / (rp * rp)
                    + (ex[1] * ex[1] + ey[1] * ey[1]) / (rv * rv))
                    .sqrt();
                v.worst_final_norm = v.worst_final_norm.max(final_norm);
            }
        }
        if v.worst_final_norm > funnel.goal_ratio {
            let why = format!(
                "ended outside G (‖e‖ = {:.3} > {:.3})",
                v.worst_final_norm, funnel.goal_ratio
            );
            fail(&mut v, why);
        }
        v
    }
}

/// A connector's reference at every control period, per axis, and the
/// nominal one-axis runs from its exact start: what the outer funnel is
/// sized around and what every sampled run follows.
struct Runs {
    references: [Vec<AxisReference>; 2],
    nominal: [AxisRun; 2],
    /// The control period (s).
    period: f64,
}

impl Runs {
    fn new(cl: &ClosedLoop, primitive: &Primitive) -> Runs {
        let periods = (primitive.duration / cl.law.period).round() as usize;
        let references = [0, 1].map(|i| {
            (0..=periods)
                .map(|n| primitive.axis_reference(&cl.model, i, n as f64 * cl.law.period))
                .collect::<Vec<_>>()
        });
        let mut runs = Runs {
            references,
            nominal: [AxisRun::default(), AxisRun::default()],
            period: cl.law.period,
        };
        runs.nominal = runs.runs(cl, [(0, 0.0, [0.0, 0.0]), (1, 0.0, [0.0, 0.0])]);
        runs
    }

    fn periods(&self) -> usize {
        self.references[0].len()
    }

    /// One-axis runs side by side ([`ClosedLoop::follow_axes`]): lane `l`,
    /// `(i, amplitude, e)`, is axis `i` from start error `e = (e_p, e_v)`
    /// (norm `amplitude` in S), the lean and its rate the reference's.
    fn runs<const N: usize>(&self, cl: &ClosedLoop, lanes: [(usize, f64, [f64; 2]); N]) -> [AxisRun; N] {
        let model = &cl.model;
        let mut states: [AxisState; N] = lanes.map(|(i, _, e)| {
            let r0 = self.references[i][0].control_state();
            model.from_control(&[r0[0] + e[0], r0[1], r0[2] + e[1], r0[3]])
        });
        let periods = self.periods();
        let mut runs: [AxisRun; N] = lanes.map(|(_, amplitude, _)| AxisRun {
            amplitude,
            errors: Vec::with_capacity(periods),
            peak_lean: 0.0,
            peak_torque: 0.0,
        });
        let period = self.period;
        // The period t falls on (t ≥ 0 is a whole number of periods, up to
        // rounding): `+ 0.5` and truncation, as a call to `round` costs as
        // much as a lane's arithmetic.
        let at = |t: f64| ((t / period + 0.5) as usize).min(periods - 1);
        let duration = (periods - 1) as f64 * period;
        cl.follow_axes(
            &mut states,
            duration,
            |l, t| self.references[lanes[l].0][at(t)],
            |t, x, command| {
                for (l, run) in runs.iter_mut().enumerate() {
                    let r = &self.references[lanes[l].0][at(t)];
                    let z = model.to_control(&x[l]);
                    run.errors.push([z[0] - r.pos, z[2] - r.vel]);
                    run.peak_lean = run.peak_lean.max(x[l][1].abs());
                    run.peak_torque = run.peak_torque.max(command[l].abs());
                }
                true
            },
        );
        runs
    }
}

/// One one-axis closed-loop run.
#[derive(Debug, Clone, Default)]
struct AxisRun {
    /// Its start error's norm in S (0, √½ or 1).
    amplitude: f64,
    /// `(e_p, e_v)` at every control period.
    errors: Vec<[f64; 2]>,
    peak_lean: f64,
    peak_torque: f64,
}

/// A number in [0, 1) from a seed (splitmix64's finaliser).
fn unit_fraction(seed: u64) -> f64 {
    let mut z = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// The name of a connector into the library.
pub const CONNECTOR: &str = "connector";
/// The name of a connector that ends at rest at the goal.
pub const APPROACH: &str = "approach";
/// The name of a connector that ends at rest where the robot can stop
/// ([`Connectors::stop`]): not a goal, and nothing follows it.
pub const STOP: &str = "stop";

/// One-axis runs a verification simulates side by side: enough chains to
/// hide the integrator's latency, few enough that 2 × 8 directions make
/// whole lanes.
const RUN_LANES: usize = 4;
/// Rings of candidates tried at most, each [`ConnectorParams::reach`] wider.
const REACH_RINGS: usize = 3;
/// Faster than this (m/s), a robot is moving: a connector from it may lean
/// more, and one that none verifies from is stopped first.
pub const MOVING: f64 = 0.05;

/// Where a stop may end, as fractions of `v T` at the shortest duration T.
const STOP_FRACTIONS: [f64; 4] = [0.35, 0.42, 0.5, 0.6];
/// Least-lean stops tried, at the shortest durations that fit.
const LEAST_STOPS: usize = 3;
/// Offsets across the velocity of the least-lean stops' ends (m): the
/// stop straight on first.
const STOP_SIDESTEPS: [f64; 5] = [0.0, 0.05, -0.05, 0.1, -0.1];
/// What a sidestep costs (s per m of offset): enough that every straight
/// stop is verified first, and a bent one is tried only where the straight
/// ones meet an obstacle.
const SIDESTEP_COST: f64 = 100.0;

/// A point goal this close to a hold's rest position is that hold's (m).
const EXACT_GOAL: f64 = 0.01;
/// No connector is shorter (s): below it the nonic asks for jerks the loop
/// cannot follow.
const MIN_DURATION: f64 = 1.0;
const COARSE_STEP: f64 = 0.25;
const FINE_STEP: f64 = 0.05;
const CLEARANCE_STEP: f64 = 0.01;

#[cfg(test)]
pub(crate) mod tests {
    use std::sync::OnceLock;
    use std::time::Instant;

    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    use super::*;
    use crate::library::tests::{lab_library, lab_map};
    use crate::obstacle::Obstacles;
    use crate::palette::tests::palette;
    use crate::sim::Ballbot;
    use crate::supervisor::Planning;
    use crate::tree::tests::lab_tree;

    /// The connector planner of the default palette, built once.
    pub(crate) fn lab_connectors() -> &'static Connectors {
        static C: OnceLock<Connectors> = OnceLock::new();
        C.get_or_init(|| {
            Connectors::new(
                palette(),
                lab_library().params.robot_radius,
                ConnectorParams::default(),
            )
        })
    }

    /// What the lab's supervisors plan with.
    pub(crate) fn lab_planning() -> Planning<'static> {
        Planning {
            library: lab_library(),
            graph: &crate::tree::tests::lab_tree().0,
            map: lab_map(),
            obstacles: Obstacles::none(),
            connectors: lab_connectors(),
            deferred: None,
        }
    }

    #[test]
    fn the_linear_tube_holds_every_linear_error_from_s_and_contracts_into_g() {
        let c = lab_connectors();
        let cl = palette().closed_loop();
        let (a, b) = cl.model.linearise();
        let (ad, bd) = discretise(&a, &b, cl.law.period);
        let acl = ad - bd * RowVector4::from(cl.law.gains);
        let tube = &c.start_tube;
        let (rp, rv) = (tube.shape.start_pos_radius, tube.shape.start_vel_radius);
        assert!(
            tube.radii[0][0] >= rp && tube.radii[0][1] >= rv,
            "S ⊂ D(0): {:?}",
            tube.radii[0]
        );
        assert!(
            tube.contraction > 0.5 && tube.contraction < c.params.max_duration,
            "{}",
            tube.contraction
        );
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let theta: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let mut e = Vector4::new(rp * theta.cos(), 0.0, rv * theta.sin(), 0.0);
            let periods = (4.0 / cl.law.period) as usize;
            for n in 0..=periods {
                let t = n as f64 * cl.law.period;
                let r = interpolate(&tube.radii, tube.step, t);
                let norm = ((e[0] / r[0]).powi(2) + (e[2] / r[1]).powi(2)).sqrt();
                assert!(norm <= 1.0 + 1e-9, "t = {t}: {norm}");
                if t >= tube.contraction {
                    let g = ((e[0] / rp).powi(2) + (e[2] / rv).powi(2)).sqrt();
                    assert!(
                        g <= c.params.contraction_slack * tube.shape.goal_ratio + 1e-9,
                        "t = {t}: ‖e‖ = {g}"
                    );
                }
                e = acl * e;
            }
        }
    }

    #[test]
    fn the_lean_basis_gives_the_peak_lean_of_the_reference() {
        let c = lab_connectors();
        let model = palette().params.model;
        let start = [
            flat_state(&model, 0.0, 0.3, 0.02, 0.0),
            flat_state(&model, 0.0, -0.1, 0.0, 0.0),
        ];
        for t_f in [1.5, 2.5, 4.0] {
            let p = Primitive::connecting(&model, "c", &start, [0.7, -0.4], [0.0, 0.35], t_f);
            let fast = (0..2)
                .map(|i| {
                    model.lean_per_accel()
                        * c.basis.peak_accel(
                            &start[i],
                            &[[0.7, 0.0, 0.0, 0.0, 0.0], [-0.4, 0.35, 0.0, 0.0, 0.0]][i],
                            t_f,
                        )
                })
                .fold(0.0, f64::max);
            let exact = p.peak_lean(&model);
            assert!(
                (fast - exact).abs() <= 0.01 * exact,
                "T = {t_f}: {fast} vs {exact}"
            );
        }
    }

    /// Seeded random states at rest on the lab, standable (footprint with a
    /// 5 cm margin clear), printed so that a failure can be replayed.
    fn standable_states(seed: u64, n: usize) -> Vec<[f64; 2]> {
        let map = lab_map();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::new();
        while out.len() < n {
            let p = [rng.random_range(0.0..3.5), rng.random_range(0.0..3.5)];
            if map.exact_clearance(p) >= 0.30 {
                out.push(p);
            }
        }
        out
    }

    #[test]
    fn connectors_from_random_standable_states_verify_fit_and_hold_fresh_starts() {
        let c = lab_connectors();
        let (lib, map, tree) = (lab_library(), lab_map(), &lab_tree().1);
        let model = palette().params.model;
        let cl = palette().closed_loop();
        let seed = 2026;
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 1);
        let mut times = Vec::new();
        let mut served = 0;
        let starts = standable_states(seed, 24);
        for p in &starts {
            let at = Measured::at_rest(*p);
            let clock = Instant::now();
            let result = c.start(lib, &World::of(map), tree, &at);
            times.push(clock.elapsed().as_secs_f64() * 1e3);
            let Ok(conn) = result else {
                eprintln!("seed {seed}: no connector from {p:?}: {}", result.unwrap_err());
                continue;
            };
            served += 1;
            let f = &conn.policy.funnel;
            let t_f = conn.policy.primitive.duration;
            // Independent of the planner's own check: exact clearance along
            // the reference at 10 ms.
            for t in conn.policy.primitive.sample_times(0.01) {
                let r = conn.reference(&model, t);
                let need = f.outer_radii(t)[0] + lib.params.robot_radius;
                let have = map.exact_clearance([r[0].pos, r[1].pos]);
                assert!(have >= need - 1e-9, "from {p:?} at t={t}: {have:.3} < {need:.3}");
            }
            // Fresh two-axis runs from another seed's starts in S stay in D'
            // and end in G.
            for _ in 0..6 {
                let g: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
                let len = g.iter().map(|v| v * v).sum::<f64>().sqrt();
                let u = g.map(|v| v / len);
                let s0 = conn.start_state();
                let e0 = [
                    u[0] * f.pos_radius,
                    u[1] * f.pos_radius,
                    u[2] * f.vel_radius,
                    u[3] * f.vel_radius,
                ];
                let mut robot = Ballbot::upright(
                    &model,
                    &[s0[0] + e0[0], s0[1] + e0[1], s0[2] + e0[2], s0[3] + e0[3]],
                );
                let mut last = 0.0;
                cl.follow(
                    &mut robot,
                    t_f,
                    |t| conn.reference(&model, t),
                    |sample| {
                        let e = crate::funnel::tracking_error(&model, sample);
                        assert!(f.in_outer(sample.t, &e), "from {p:?}: left D' at {}", sample.t);
                        last = f.norm(&e);
                        true
                    },
                );
                assert!(last <= f.goal_ratio, "from {p:?}: ended at ‖e‖ = {last}");
            }
            let after = conn.successor.expect("into the tree");
            assert!(tree.cost_to_go(after).is_some());
        }
        times.sort_by(f64::total_cmp);
        eprintln!(
            "seed {seed}: {served} of {} random lab states got a connector; compute p50 {:.2} ms, max {:.2} ms",
            starts.len(),
            times[times.len() / 2],
            times[times.len() - 1]
        );
        assert!(
            served * 10 >= starts.len() * 9,
            "only {served} of {}",
            starts.len()
        );
    }

    #[test]
    fn a_moving_robot_gets_a_stop_that_ends_at_rest_within_half_a_metre() {
        let c = lab_connectors();
        let (lib, map) = (lab_library(), lab_map());
        let model = palette().params.model;
        eprintln!(
            "connector S→G contraction: start {:.2} s, approach {:.2} s",
            c.start_tube.contraction, c.approach_tubes[0].contraction
        );
        for (state, lean) in [
            ([1.0, 1.5, 0.5, 0.0], [0.0, 0.0]),
            ([2.0, 1.2, 0.0, -0.5], [0.0, 0.03]),
            ([0.6, 0.6, 0.35, 0.35], [0.02, 0.02]),
        ] {
            let at = Measured {
                state,
                lean,
                lean_rate: [0.0; 2],
            };
            let stop = c.stop(lib, &World::of(map), &at).unwrap();
            assert!(stop.successor.is_none());
            let end = stop.end_state();
            let travel = (end[0] - state[0]).hypot(end[1] - state[1]);
            assert!(travel <= 0.5, "from {state:?}: stops {travel:.2} m on");
            assert_eq!([end[2], end[3]], [0.0, 0.0]);
            // It starts where the robot will be when the switch arrives.
            let r0 = stop.reference(&model, 0.0);
            let ahead = c.ahead(&at).state;
            for i in 0..2 {
                assert!((r0[i].pos - ahead[i]).abs() < 1e-9 && (r0[i].vel - ahead[i + 2]).abs() < 1e-9);
                assert!((r0[i].lean - lean[i]).abs() < 1e-9);
            }
            eprintln!(
                "from {state:?}: rest {travel:.2} m on after {:.2} s",
                stop.policy.primitive.duration
            );
        }
    }

    #[test]
    fn stops_from_seeded_states_along_the_library_moves_verify_and_end_at_rest() {
        let c = lab_connectors();
        let (lib, map) = (lab_library(), lab_map());
        let model = palette().params.model;
        let seed = 12;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let moves: Vec<u32> = (0..lib.len() as u32)
            .filter(|&id| lib.policy(id).scale == 0 && lib.policy(id).name() != HOLD)
            .collect();
        let (n, mut stopped, mut failures) = (120, 0, Vec::new());
        for _ in 0..n {
            let id = moves[rng.random_range(0..moves.len())];
            let t = rng.random_range(0.1..0.9) * lib.policy(id).primitive.duration;
            let r = lib.reference(id, t);
            let at = Measured {
                state: [r[0].pos, r[1].pos, r[0].vel, r[1].vel],
                lean: [r[0].lean, r[1].lean],
                lean_rate: [r[0].lean_rate, r[1].lean_rate],
            };
            match c.stop(lib, &World::of(map), &at) {
                Ok(stop) => {
                    stopped += 1;
                    assert_eq!(stop.policy.name(), STOP);
                    assert!(stop.successor.is_none() && stop.policy.verification.verified);
                    let end = stop.end_state();
                    assert_eq!([end[2], end[3]], [0.0, 0.0]);
                    // Never further on than its velocity and the
                    // acceleration its lean implies would carry it over the
                    // stop's duration.
                    let travel = (end[0] - at.state[0]).hypot(end[1] - at.state[1]);
                    let speed = at.state[2].hypot(at.state[3]);
                    let accel = at.lean[0].hypot(at.lean[1]) / model.lean_per_accel();
                    let t_f = stop.policy.primitive.duration;
                    assert!(
                        travel <= speed * t_f + 0.5 * accel * t_f * t_f,
                        "{at:?}: {travel:.2} m"
                    );
                }
                Err(e) => failures.push(format!("{} at {t:.2} s: {e}", lib.policy(id).name())),
            }
        }
        eprintln!("seed {seed}: {stopped} of {n} stopped; failures {failures:#?}");
        // Measured: 0.89 of 595 states along every 97th library move.
        assert!(
            stopped as f64 >= 0.8 * n as f64,
            "seed {seed}: only {stopped} of {n}"
        );
    }

    #[test]
    fn a_goal_no_hold_holds_gets_an_approach_that_ends_at_rest_exactly_there() {
        let (lib, map) = (lab_library(), lab_map());
        let graph = &lab_tree().0;
        let c = lab_connectors();
        // 0.35 m from the box and 0.7 m from the wall: refused before connectors.
        let goal = [1.2, 2.8];
        assert!(Tree::for_goal(lib, graph, map, &Goal::Point(goal), Criterion::Fastest).is_err());
        let tree = c
            .destination(lib, graph, map, &Goal::Point(goal), Criterion::Fastest)
            .unwrap();
        let arrival = tree.arrival().expect("an approach");
        let end = arrival.end_state();
        assert!(
            (end[0] - goal[0]).abs() < 1e-9
                && (end[1] - goal[1]).abs() < 1e-9
                && end[2] == 0.0
                && end[3] == 0.0
        );
        assert!(arrival.policy.verification.verified);
        assert!(arrival.successor.is_none());
        // It starts at rest where the goal node starts, holding that node's
        // predecessors' G.
        let s = lib.start_state(tree.goal);
        assert_eq!(arrival.start_state(), s);
        assert!(tree.reachable() > 100, "{}", tree.reachable());
        let g = lib.policy(tree.goal).funnel.clone();
        assert!(g.goal_inside_start_of(&arrival.policy.funnel));
        // G ends within 5 cm of the goal.
        let f = &arrival.policy.funnel;
        assert!(f.pos_radius * f.goal_ratio <= 0.05);
        // A goal on a hold's rest position keeps the plain tree.
        let plain = c
            .destination(lib, graph, map, &Goal::Point([2.0, 2.0]), Criterion::Fastest)
            .unwrap();
        assert!(plain.arrival().is_none());
        // Bad goals are refused as before.
        assert!(matches!(
            c.destination(lib, graph, map, &Goal::Point([9.0, 1.0]), Criterion::Fastest),
            Err(GoalError::OutsideMap(..))
        ));
    }
}
