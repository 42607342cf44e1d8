//! Funnels: the verified domains of a motion policy (DESIGN §3), and the
//! closed-loop simulations that size and verify them.
//!
//! Every domain is a hyper-ellipsoid over the position state error
//! `e = s − σ(t)`, `s = (x, y, ẋ, ẏ)`, of one shape:
//!
//! ```text
//! ‖e‖ = sqrt((e_x² + e_y²)/ρ_p² + (e_ẋ² + e_ẏ²)/ρ_v²)
//! S = {‖e‖ ≤ 1},   G = {‖e‖ ≤ g}
//! ```
//!
//! so both are `{eᵀ P e ≤ 1}` with `P = diag(1/ρ_p², 1/ρ_p², 1/ρ_v², 1/ρ_v²)`
//! (scaled by `1/g²` for G); `g < 1` makes `G ⊂ S` at every trim state. The
//! tubes in between have their own position and velocity radii over time,
//! `D(t) = {|e_p|²/a(t)² + |e_v|²/b(t)² ≤ 1}` and likewise `D'(t)` with
//! `a'(t), b'(t)`. Every domain is invariant under the 90° rotations that
//! place policies on a map.
//!
//! `D(t)` is the smallest such ellipsoid, with the aspect of the per-time
//! maxima of position and velocity error, that holds every closed-loop
//! trajectory from a *sizing* set of start states (on the surface of S and
//! inside it); `D'(t)` is `D(t)` widened by a margin. A second, larger and independently seeded
//! *verification* set must then stay inside `D'(t)`, end in `G` and keep lean
//! and torque within limits, so the check can fail. A policy that fails is
//! shrunk or rejected: S becomes `{‖e‖ ≤ s}` for the largest verified
//! `s ∈ [g, 1]` (bisection) while G stays `{‖e‖ ≤ g}`. Every G then still fits
//! in every S, and a short policy, which cannot contract S₀ to g·S₀ in its
//! time, only has to contract by `g/s`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::primitive::{AxisReference, Primitive};
use crate::sim::{Ballbot, ClosedLoop, ControlSample, PositionState};

/// The start and goal domains a policy is asked to verify.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FunnelShape {
    /// Position radius ρ_p of the start domain S (m).
    pub start_pos_radius: f64,
    /// Velocity radius ρ_v of S (m/s).
    pub start_vel_radius: f64,
    /// g: the goal domain is G = g·S.
    pub goal_ratio: f64,
}

impl FunnelShape {
    /// Whether its G = g·S lies in the S of `next` around the same state:
    /// `P_G − P_S ⪰ 0` for the ellipsoid matrices `{e: eᵀ P e ≤ 1}`,
    /// which for these diagonal ones (ρ⁻² per position and velocity axis)
    /// is entrywise.
    pub fn goal_inside(&self, next: &Funnel) -> bool {
        let g2 = self.goal_ratio * self.goal_ratio;
        let goal = [self.start_pos_radius, self.start_vel_radius].map(|r| r.powi(-2) / g2);
        let start = [next.pos_radius, next.vel_radius].map(|r| r.powi(-2));
        goal.iter().zip(start).all(|(a, b)| a - b >= -1e-12)
    }

    /// S scaled by `k` in position and velocity; g kept.
    pub fn scaled(&self, k: f64) -> FunnelShape {
        FunnelShape {
            start_pos_radius: self.start_pos_radius * k,
            start_vel_radius: self.start_vel_radius * k,
            goal_ratio: self.goal_ratio,
        }
    }
}

/// How funnels are shaped, sized and verified.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FunnelParams {
    /// The shape of every policy but the capture.
    pub standard: FunnelShape,
    /// The capture policy's: a hold with a wide S whose G fits inside every
    /// standard S at rest, so that a robot left between grid points (after a
    /// drag) is caught and handed to the grid's policies.
    pub capture: FunnelShape,
    /// D'(t) = margin × D(t), the sizing envelope.
    pub outer_margin: f64,
    /// Funnel sample spacing in time (s).
    pub sample_step: f64,
    /// Sizing set: start states on the surface of S, and inside it.
    pub sizing_samples: (usize, usize),
    /// Verification set: start states on the surface of S, and inside it.
    pub verify_samples: (usize, usize),
    /// Closed-loop lean limit (deg).
    pub lean_limit_deg: f64,
    /// Smallest scale of S a shrunk policy may keep; below it the policy is
    /// rejected. At least every shape's g: G is g·S of the full shape, so
    /// a shrunk S must still hold the G of its predecessors.
    pub min_scale: f64,
    /// Bisection steps when shrinking.
    pub bisection_steps: usize,
    /// Seed of the sample sets; each policy derives its own from its name.
    pub seed: u64,
}

impl Default for FunnelParams {
    fn default() -> Self {
        FunnelParams {
            // S of 0.12 m and 0.08 m/s: the outer funnels this verifies are
            // about 0.2 m wide, so with the robot's 0.25 m a policy fits half
            // a metre from a wall (the lab's grid points next to its walls).
            // A velocity radius of 0.12 m/s widened D' by 3 cm and lost them.
            standard: FunnelShape {
                start_pos_radius: 0.12,
                start_vel_radius: 0.08,
                goal_ratio: 0.5,
            },
            capture: FunnelShape {
                start_pos_radius: 0.3,
                start_vel_radius: 0.15,
                goal_ratio: 0.2,
            },
            outer_margin: 1.1,
            sample_step: 0.05,
            sizing_samples: (64, 16),
            verify_samples: (128, 32),
            lean_limit_deg: 12.0,
            min_scale: 0.5,
            bisection_steps: 5,
            seed: 0x6772_6163_656e_6176,
        }
    }
}

/// A verified funnel around a primitive's reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Funnel {
    /// ρ_p of S (m).
    pub pos_radius: f64,
    /// ρ_v of S (m/s).
    pub vel_radius: f64,
    /// g: G = g·S.
    pub goal_ratio: f64,
    /// Spacing of the samples of `nominal` and `outer` (s).
    pub step: f64,
    /// `[a(t_k), b(t_k)]`: position (m) and velocity (m/s) radii of D(t_k).
    pub nominal: Vec<[f64; 2]>,
    /// `[a'(t_k), b'(t_k)]`: the radii of D'(t_k).
    pub outer: Vec<[f64; 2]>,
}

impl Funnel {
    /// ‖e‖, the funnel norm of a position state error.
    #[inline]
    pub fn norm(&self, e: &PositionState) -> f64 {
        ellipse_norm(e, self.pos_radius, self.vel_radius)
    }

    /// Whether the error lies in the start domain S.
    pub fn in_start(&self, e: &PositionState) -> bool {
        self.norm(e) <= 1.0
    }

    /// Whether the error lies in the goal domain G.
    pub fn in_goal(&self, e: &PositionState) -> bool {
        self.norm(e) <= self.goal_ratio
    }

    /// Whether the error at time `t` lies in the outer funnel D'(t).
    pub fn in_outer(&self, t: f64, e: &PositionState) -> bool {
        tube_norm(&self.outer_radii(t), e) <= 1.0
    }

    /// How far into D'(t) the error is: < 1 inside, 1 on the surface.
    pub fn outer_norm(&self, t: f64, e: &PositionState) -> f64 {
        tube_norm(&self.outer_radii(t), e)
    }

    /// `[a'(t), b'(t)]`, linear between samples and held after the last one.
    pub fn outer_radii(&self, t: f64) -> [f64; 2] {
        interpolate(&self.outer, self.step, t)
    }

    /// `[a(t), b(t)]`, linear between samples and held after the last one.
    pub fn nominal_radii(&self, t: f64) -> [f64; 2] {
        interpolate(&self.nominal, self.step, t)
    }

    /// The largest position radius of D' over the whole policy (m): what the
    /// map must keep clear around the reference, before the robot's radius.
    pub fn outer_pos_radius(&self) -> f64 {
        self.outer.iter().fold(0.0, |a: f64, r| a.max(r[0]))
    }

    /// Its S and g as a shape.
    pub fn shape(&self) -> FunnelShape {
        FunnelShape {
            start_pos_radius: self.pos_radius,
            start_vel_radius: self.vel_radius,
            goal_ratio: self.goal_ratio,
        }
    }

    /// `G₁ ⊂ S₂` for two funnels around the same state
    /// ([`FunnelShape::goal_inside`]).
    pub fn goal_inside_start_of(&self, next: &Funnel) -> bool {
        self.shape().goal_inside(next)
    }
}

/// `sqrt(|e_p|²/a² + |e_v|²/b²)` for tube radii `[a, b]`.
#[inline]
fn tube_norm(radii: &[f64; 2], e: &PositionState) -> f64 {
    let (p2, v2) = split_error(e);
    (p2 / (radii[0] * radii[0]) + v2 / (radii[1] * radii[1])).sqrt()
}

/// `(|e_p|², |e_v|²)`.
#[inline]
fn split_error(e: &PositionState) -> (f64, f64) {
    (e[0] * e[0] + e[1] * e[1], e[2] * e[2] + e[3] * e[3])
}

/// Radii `[a, b]` at `t` from samples `step` apart: linear between
/// samples, held after the last one.
pub(crate) fn interpolate(samples: &[[f64; 2]], step: f64, t: f64) -> [f64; 2] {
    let last = samples.len() - 1;
    let u = (t / step).max(0.0);
    let k = (u.floor() as usize).min(last);
    if k == last {
        return samples[last];
    }
    let w = u - k as f64;
    [0, 1].map(|i| samples[k][i] * (1.0 - w) + samples[k + 1][i] * w)
}

/// The outcome of verifying one policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    /// Whether the verification set passed.
    pub verified: bool,
    /// Closed-loop simulations run to verify the final funnel (sizing + verification sets).
    pub samples: usize,
    /// Scale of S relative to the requested radii (1 unless shrunk).
    pub scale: f64,
    /// Why the policy was shrunk or rejected, if it was.
    pub reason: Option<String>,
    /// Largest closed-loop lean over the verification set (deg).
    pub peak_lean_deg: f64,
    /// Largest closed-loop torque over the verification set (N m).
    pub peak_torque: f64,
    /// Largest final ‖e‖ over the verification set (must be ≤ g).
    pub worst_final_norm: f64,
}

/// Size and verify the funnel of `primitive` under `closed_loop`, shrinking S
/// by bisection if the full size fails. Deterministic for given parameters.
pub fn verify(
    primitive: &Primitive,
    closed_loop: &ClosedLoop,
    params: &FunnelParams,
    shape: &FunnelShape,
) -> (Funnel, Verification) {
    let seed = params.seed ^ name_seed(&primitive.name);
    let attempt = |scale: f64| size_and_verify(primitive, closed_loop, params, shape, scale, seed);
    let (funnel, first) = attempt(1.0);
    if first.verified {
        return (funnel, first);
    }
    let at_full = first.reason.clone().unwrap_or_default();
    let (mut best, mut hi) = (attempt(params.min_scale), 1.0);
    if !best.1.verified {
        let mut v = first;
        v.reason = Some(format!(
            "rejected: at {:.2} of its size S {}; at full size {at_full}",
            params.min_scale,
            best.1.reason.as_deref().unwrap_or_default()
        ));
        return (funnel, v);
    }
    // Bisection on the scale of S, keeping the largest verified one.
    for _ in 0..params.bisection_steps {
        let mid = 0.5 * (best.1.scale + hi);
        let candidate = attempt(mid);
        if candidate.1.verified {
            best = candidate;
        } else {
            hi = mid;
        }
    }
    best.1.reason = Some(format!("shrunk to {:.2} S: at full size {at_full}", best.1.scale));
    best
}

fn name_seed(name: &str) -> u64 {
    // FNV-1a: a stable, platform-independent seed from the policy's name.
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

/// Per-run statistics of one closed-loop simulation from one start error.
struct Run {
    /// `[max |e_p|, max |e_v|]` over each funnel sample interval and its neighbours.
    envelope: Vec<[f64; 2]>,
    final_norm: f64,
    peak_lean: f64,
    peak_torque: f64,
    /// First time the run left D'(t), if an outer funnel was given.
    left_outer_at: Option<(f64, f64)>,
}

fn simulate(
    primitive: &Primitive,
    cl: &ClosedLoop,
    shape: &Funnel,
    error: &PositionState,
    check_outer: bool,
) -> Run {
    let model = &cl.model;
    let start = primitive.reference(model, 0.0);
    let s0 = [
        start[0].pos + error[0],
        start[1].pos + error[1],
        start[0].vel + error[2],
        start[1].vel + error[3],
    ];
    let mut robot = Ballbot::upright(model, &s0);
    let bins = (primitive.duration / shape.step).ceil() as usize + 1;
    let mut run = Run {
        envelope: vec![[0.0; 2]; bins],
        final_norm: 0.0,
        peak_lean: 0.0,
        peak_torque: 0.0,
        left_outer_at: None,
    };
    let reference = |t: f64| primitive.reference(model, t);
    cl.follow(&mut robot, primitive.duration, reference, |s: &ControlSample| {
        let e = tracking_error(model, s);
        let n = shape.norm(&e);
        let (p2, v2) = split_error(&e);
        let k = ((s.t / shape.step).floor() as usize).min(bins - 1);
        // A sample interval's maximum bounds both of its ends, so that the
        // interpolated tube holds the whole interval.
        for slot in &mut run.envelope[k..(k + 2).min(bins)] {
            slot[0] = slot[0].max(p2.sqrt());
            slot[1] = slot[1].max(v2.sqrt());
        }
        run.final_norm = n;
        run.peak_lean = run
            .peak_lean
            .max(s.robot.lean()[0].abs())
            .max(s.robot.lean()[1].abs());
        run.peak_torque = run.peak_torque.max(s.command[0].abs()).max(s.command[1].abs());
        if check_outer && run.left_outer_at.is_none() && !shape.in_outer(s.t, &e) {
            run.left_outer_at = Some((s.t, shape.outer_norm(s.t, &e)));
        }
        true
    });
    run
}

/// `s − σ(t)` for a control sample.
pub fn tracking_error(model: &crate::model::BallbotParams, s: &ControlSample) -> PositionState {
    let p = s.robot.position_state(model);
    position_error(&p, &s.reference)
}

/// `s − σ` for a position state and a two-axis reference sample.
pub fn position_error(s: &PositionState, reference: &[AxisReference; 2]) -> PositionState {
    [
        s[0] - reference[0].pos,
        s[1] - reference[1].pos,
        s[2] - reference[0].vel,
        s[3] - reference[1].vel,
    ]
}

/// `n_surface` start errors uniform on the surface of the unit 4-ball and
/// `n_interior` uniform inside it, scaled to S's radii.
fn start_errors(funnel: &Funnel, (n_surface, n_interior): (usize, usize), seed: u64) -> Vec<PositionState> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n_surface + n_interior)
        .map(|i| {
            let g: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
            let len = g.iter().map(|v| v * v).sum::<f64>().sqrt();
            let radius = if i < n_surface {
                1.0
            } else {
                rng.random::<f64>().powf(0.25)
            };
            let u = g.map(|v| v / len * radius);
            [
                u[0] * funnel.pos_radius,
                u[1] * funnel.pos_radius,
                u[2] * funnel.vel_radius,
                u[3] * funnel.vel_radius,
            ]
        })
        .collect()
}

fn size_and_verify(
    primitive: &Primitive,
    cl: &ClosedLoop,
    params: &FunnelParams,
    shape: &FunnelShape,
    scale: f64,
    seed: u64,
) -> (Funnel, Verification) {
    let bins = (primitive.duration / params.sample_step).ceil() as usize + 1;
    let mut funnel = Funnel {
        pos_radius: shape.start_pos_radius * scale,
        vel_radius: shape.start_vel_radius * scale,
        // G stays g·S of the full shape while S shrinks: every predecessor's G
        // must still fit (scale ≥ g), and a shorter policy needs less contraction.
        goal_ratio: shape.goal_ratio / scale,
        step: params.sample_step,
        nominal: vec![[f64::INFINITY; 2]; bins],
        outer: vec![[f64::INFINITY; 2]; bins],
    };
    let sizing = start_errors(&funnel, params.sizing_samples, seed);
    let runs: Vec<Run> = sizing
        .iter()
        .map(|e| simulate(primitive, cl, &funnel, e, false))
        .collect();
    funnel.nominal = (0..bins).map(|k| tube_holding(&runs, k, &funnel)).collect();
    funnel.outer = funnel
        .nominal
        .iter()
        .map(|r| r.map(|x| x * params.outer_margin))
        .collect();

    let checks = start_errors(&funnel, params.verify_samples, seed.rotate_left(17) ^ 0x5eed);
    let lean_limit = params.lean_limit_deg.to_radians();
    let mut v = Verification {
        verified: true,
        samples: sizing.len() + checks.len(),
        scale,
        reason: None,
        peak_lean_deg: 0.0,
        peak_torque: 0.0,
        worst_final_norm: 0.0,
    };
    for e in &checks {
        let run = simulate(primitive, cl, &funnel, e, true);
        v.peak_lean_deg = v.peak_lean_deg.max(run.peak_lean.to_degrees());
        v.peak_torque = v.peak_torque.max(run.peak_torque);
        v.worst_final_norm = v.worst_final_norm.max(run.final_norm);
        let failure = if let Some((t, n)) = run.left_outer_at {
            Some(format!("left D' at t = {t:.2} s ({n:.3} × its radius)"))
        } else if run.final_norm > funnel.goal_ratio {
            Some(format!(
                "ended outside G (‖e‖ = {:.3} > {:.3})",
                run.final_norm, funnel.goal_ratio
            ))
        } else if run.peak_lean > lean_limit {
            Some(format!(
                "lean {:.1}° > {:.1}°",
                run.peak_lean.to_degrees(),
                params.lean_limit_deg
            ))
        } else if run.peak_torque > cl.torque_limit {
            Some(format!(
                "torque {:.1} N m > {:.1} N m",
                run.peak_torque, cl.torque_limit
            ))
        } else {
            None
        };
        if v.reason.is_none() && failure.is_some() {
            v.verified = false;
            v.reason = failure;
        }
    }
    (funnel, v)
}

/// The radii `[a, b]` of the smallest ellipsoid `|e_p|²/a² + |e_v|²/b² ≤ 1`
/// with the aspect of the per-sample maxima that holds every run's envelope
/// point at sample `k`, and at least S at the start (so S ⊂ D(0)).
fn tube_holding(runs: &[Run], k: usize, funnel: &Funnel) -> [f64; 2] {
    let floor = if k == 0 {
        [funnel.pos_radius, funnel.vel_radius]
    } else {
        [funnel.pos_radius, funnel.vel_radius].map(|r| r * funnel.goal_ratio * MIN_TUBE_FRACTION)
    };
    let max = runs.iter().fold(floor, |m, r| {
        [m[0].max(r.envelope[k][0]), m[1].max(r.envelope[k][1])]
    });
    let stretch = runs
        .iter()
        .map(|r| tube_norm(&max, &[r.envelope[k][0], 0.0, r.envelope[k][1], 0.0]))
        .fold(1.0, f64::max);
    max.map(|x| x * stretch)
}

/// The tubes never pinch below this fraction of G's radii: a run that passes
/// through the reference exactly must not make the tube vanish there.
const MIN_TUBE_FRACTION: f64 = 0.25;

/// `sqrt(|e_p|²/pos² + |e_v|²/vel²)`: the norm of a start domain with
/// radii `pos` and `vel`; [`Funnel::norm`] for its own.
#[inline]
pub fn ellipse_norm(e: &PositionState, pos: f64, vel: f64) -> f64 {
    ((e[0] * e[0] + e[1] * e[1]) / (pos * pos) + (e[2] * e[2] + e[3] * e[3]) / (vel * vel)).sqrt()
}
