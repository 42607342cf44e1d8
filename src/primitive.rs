//! Motion primitives: feasible state trajectories built from flat outputs
//! (DESIGN §2–3), and the primitive set Σ(d).
//!
//! On the linearised planar model the output `y = x + L_f φ` is flat:
//! `φ = k ÿ`, `x = y − L_f k ÿ`. A nonic polynomial `y(t)` fixes `y` and its
//! first four derivatives at both ends, so a primitive that starts and ends at
//! trim conditions (`ÿ = y⁽³⁾ = y⁽⁴⁾ = 0`) has continuous position, velocity,
//! acceleration, lean, lean rate, lean acceleration and torque, and meets any
//! other primitive at the same trim state with equal position, velocity and
//! acceleration.
//!
//! This module owns the primitives in their local frame (start at the origin,
//! motion in the first quadrant); the palette turns them into policies and the
//! library places them on a map in four orientations.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::model::BallbotParams;

/// Number of coefficients of a nonic polynomial.
const NONIC: usize = 10;

/// One axis's flat output `y(t) = Σ cᵢ tⁱ`, a polynomial of degree ≤ 9.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlatAxis {
    /// Coefficients c₀ … c₉.
    pub coeffs: [f64; NONIC],
}

impl FlatAxis {
    /// The nonic with `y(0) = p0`, `ẏ(0) = v0`, `y(T) = p1`, `ẏ(T) = v1` and
    /// `ÿ = y⁽³⁾ = y⁽⁴⁾ = 0` at both ends: rest or cruise at both trim conditions.
    pub fn between_trims(p0: f64, v0: f64, p1: f64, v1: f64, duration: f64) -> Self {
        Self::hermite(&[p0, v0, 0.0, 0.0, 0.0], &[p1, v1, 0.0, 0.0, 0.0], duration)
    }

    /// The nonic with `y⁽ᵏ⁾(0) = start[k]` and `y⁽ᵏ⁾(T) = end[k]` for
    /// k = 0 … 4: ten conditions for ten coefficients (Hermite
    /// interpolation), so any flat state, a measured one included, can be
    /// joined to any other.
    pub fn hermite(start: &[f64; 5], end: &[f64; 5], duration: f64) -> Self {
        let mut m = SMatrix::<f64, NONIC, NONIC>::zeros();
        let mut rhs = SVector::<f64, NONIC>::zeros();
        for (e, (t, values)) in [(0.0, start), (duration, end)].into_iter().enumerate() {
            for (k, &value) in values.iter().enumerate() {
                let row = e * 5 + k;
                for i in k..NONIC {
                    m[(row, i)] = falling_factorial(i, k) * t.powi((i - k) as i32);
                }
                rhs[row] = value;
            }
        }
        let c = m
            .lu()
            .solve(&rhs)
            .expect("Hermite interpolation with distinct end times is non-singular");
        FlatAxis {
            coeffs: std::array::from_fn(|i| c[i]),
        }
    }

    /// `y` and its first five derivatives at `t`.
    pub fn derivatives(&self, t: f64) -> [f64; 6] {
        std::array::from_fn(|k| horner_derivative(&self.coeffs, k, t))
    }
}

/// `i!/(i−k)!`: the factor that the k-th derivative brings to `tⁱ`.
fn falling_factorial(i: usize, k: usize) -> f64 {
    ((i - k + 1)..=i).map(|j| j as f64).product()
}

/// The k-th derivative of `Σ cᵢ tⁱ` at `t`, by Horner's rule.
fn horner_derivative(c: &[f64; NONIC], k: usize, t: f64) -> f64 {
    (k..NONIC)
        .rev()
        .fold(0.0, |acc, i| acc * t + falling_factorial(i, k) * c[i])
}

/// The reference of one axis at one instant: everything the feedback law and
/// the executor need, consistent with the model's dynamics.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AxisReference {
    /// Ball position x (m).
    pub pos: f64,
    /// Ball velocity ẋ (m/s).
    pub vel: f64,
    /// Ball acceleration ẍ (m/s²).
    pub acc: f64,
    /// Ball jerk x⁽³⁾ (m/s³).
    pub jerk: f64,
    /// Body lean φ (rad).
    pub lean: f64,
    /// Lean rate φ̇ (rad/s).
    pub lean_rate: f64,
    /// Lean acceleration φ̈ (rad/s²).
    pub lean_acc: f64,
    /// Feed-forward motor torque τ (N m).
    pub torque: f64,
}

impl AxisReference {
    /// The reference carried by flat-output derivatives `y⁽⁰…⁵⁾`:
    /// `φ = k y⁽²⁾`, `x = y − L_f φ` and their derivatives; the torque is the
    /// first row of the nonlinear model, `τ = α θ̈ + (α + β cos φ) φ̈ − β sin φ φ̇²`
    /// with `θ̈ = ẍ/r − φ̈`.
    pub fn from_flat(model: &BallbotParams, y: &[f64; 6]) -> Self {
        let k = model.lean_per_accel();
        let lf = model.flat_length();
        let (lean, lean_rate, lean_acc) = (k * y[2], k * y[3], k * y[4]);
        let acc = y[2] - lf * lean_acc;
        let theta_acc = acc / model.ball_radius - lean_acc;
        let (s, c) = lean.sin_cos();
        let torque = model.alpha() * theta_acc + (model.alpha() + model.beta() * c) * lean_acc
            - model.beta() * s * lean_rate * lean_rate;
        AxisReference {
            pos: y[0] - lf * lean,
            vel: y[1] - lf * lean_rate,
            acc,
            jerk: y[3] - lf * k * y[5],
            lean,
            lean_rate,
            lean_acc,
            torque,
        }
    }

    /// A trim condition: constant velocity `vel` through `pos`, upright.
    pub fn trim(model: &BallbotParams, pos: f64, vel: f64) -> Self {
        Self::from_flat(model, &[pos, vel, 0.0, 0.0, 0.0, 0.0])
    }

    /// The control-coordinate state `[x, φ, ẋ, φ̇]` the feedback law tracks.
    pub fn control_state(&self) -> [f64; 4] {
        [self.pos, self.lean, self.vel, self.lean_rate]
    }

    /// Residual of the nonlinear dynamic constraint (the model's second row),
    /// `Θ = (α + β cos φ) θ̈ + (α + γ + 2β cos φ) φ̈ − β sin φ φ̇² − m_b g l sin φ`
    /// (N m). Zero for a trajectory the unactuated body can follow exactly.
    pub fn constraint_residual(&self, model: &BallbotParams) -> f64 {
        let (a, b, g) = (model.alpha(), model.beta(), model.gamma());
        let theta_acc = self.acc / model.ball_radius - self.lean_acc;
        let (s, c) = self.lean.sin_cos();
        (a + b * c) * theta_acc + (a + g + 2.0 * b * c) * self.lean_acc
            - b * s * self.lean_rate * self.lean_rate
            - model.gravity_stiffness() * s
    }
}

/// The flat output `y` and its first four derivatives of one axis whose
/// ball is at `pos` with velocity `vel`, leaning `lean` at rate `lean_rate`:
/// `y = x + L_f φ`, `ẏ = ẋ + L_f φ̇`, `ÿ = φ/k`, `y⁽³⁾ = φ̇/k`, and
/// `y⁽⁴⁾ = 0` (the lean acceleration is not measured). The inverse of
/// [`AxisReference::from_flat`] on the linearised model, so a reference built
/// from it starts where the robot is.
pub fn flat_state(model: &BallbotParams, pos: f64, vel: f64, lean: f64, lean_rate: f64) -> [f64; 5] {
    let (k, lf) = (model.lean_per_accel(), model.flat_length());
    [
        pos + lf * lean,
        vel + lf * lean_rate,
        lean / k,
        lean_rate / k,
        0.0,
    ]
}

/// Whether a primitive holds a trim condition or moves between two of them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PrimitiveKind {
    /// Steady state with no shape change: hold a point or cruise.
    Trim,
    /// A fixed-duration motion from one trim condition to another.
    Maneuver,
}

/// A feasible state trajectory σ(t), t ∈ [0, T], in its local frame: it starts
/// at the origin and its net motion is `displacement`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Primitive {
    /// A name that says what it does, e.g. `turn90_left`.
    pub name: String,
    /// Trim or maneuver.
    pub kind: PrimitiveKind,
    /// Net motion Δ = σ(T) − σ(0) (m): a whole multiple of d per axis in the
    /// primitive set; anything for a connector.
    pub displacement: [f64; 2],
    /// Velocity at the start (m/s): a trim's, except for a connector.
    pub start_velocity: [f64; 2],
    /// Trim velocity at the end (m/s).
    pub end_velocity: [f64; 2],
    /// Duration T (s).
    pub duration: f64,
    /// The flat output of each axis.
    pub axes: [FlatAxis; 2],
}

impl Primitive {
    /// The primitive through trim conditions `(0, v0)` and `(Δ, v1)` in time T.
    pub fn between_trims(
        name: impl Into<String>,
        kind: PrimitiveKind,
        displacement: [f64; 2],
        start_velocity: [f64; 2],
        end_velocity: [f64; 2],
        duration: f64,
    ) -> Self {
        let axis = |i: usize| {
            FlatAxis::between_trims(0.0, start_velocity[i], displacement[i], end_velocity[i], duration)
        };
        Primitive {
            name: name.into(),
            kind,
            displacement,
            start_velocity,
            end_velocity,
            duration,
            axes: [axis(0), axis(1)],
        }
    }

    /// The primitive scaled in space by `k` and kept in time: σ_k(t) = k σ(t).
    /// Positions, velocities and accelerations scale by k, so on the
    /// linearised model the reference lean and torque do too; a funnel
    /// scaled by k around it is the same funnel in the error's own units.
    /// This is how the narrow scales are made (DESIGN §3): Σ(k d) at k times
    /// the speeds, every maneuver as long as its full-size original.
    pub fn scaled(&self, k: f64) -> Primitive {
        let mul = |v: [f64; 2]| [v[0] * k, v[1] * k];
        Primitive::between_trims(
            self.name.clone(),
            self.kind,
            mul(self.displacement),
            mul(self.start_velocity),
            mul(self.end_velocity),
            self.duration,
        )
    }

    /// A maneuver from any flat state to a trim condition: axis `i` starts
    /// at `start[i]` (`y` and four derivatives in the local frame, as
    /// [`flat_state`] gives them) and ends at `(end_position[i],
    /// end_velocity[i])` at rest or cruise, upright. Its start need not be
    /// a trim, so its reference at t = 0 is the flat state's, not a trim's.
    pub fn connecting(
        model: &BallbotParams,
        name: impl Into<String>,
        start: &[[f64; 5]; 2],
        end_position: [f64; 2],
        end_velocity: [f64; 2],
        duration: f64,
    ) -> Self {
        let axis = |i: usize| {
            FlatAxis::hermite(
                &start[i],
                &[end_position[i], end_velocity[i], 0.0, 0.0, 0.0],
                duration,
            )
        };
        let axes = [axis(0), axis(1)];
        Primitive {
            name: name.into(),
            kind: PrimitiveKind::Maneuver,
            displacement: end_position,
            // ẋ = ẏ − L_f φ̇ with φ̇ = k y⁽³⁾, from the flat state itself.
            start_velocity: [0, 1]
                .map(|i| start[i][1] - model.flat_length() * model.lean_per_accel() * start[i][3]),
            end_velocity,
            duration,
            axes,
        }
    }

    /// The reference at time `t`; before 0 it is the start trim condition and
    /// after T the end trim condition carried on (a cruise keeps cruising).
    pub fn reference(&self, model: &BallbotParams, t: f64) -> [AxisReference; 2] {
        std::array::from_fn(|i| self.axis_reference(model, i, t))
    }

    /// [`Primitive::reference`] of axis `i` alone.
    pub fn axis_reference(&self, model: &BallbotParams, i: usize, t: f64) -> AxisReference {
        if t < 0.0 {
            AxisReference::trim(model, 0.0, self.start_velocity[i])
        } else if t >= self.duration {
            let v = self.end_velocity[i];
            AxisReference::trim(model, self.displacement[i] + v * (t - self.duration), v)
        } else {
            AxisReference::from_flat(model, &self.axes[i].derivatives(t))
        }
    }

    /// Sample times 0, h, 2h, …, T (the last one exactly T).
    pub fn sample_times(&self, step: f64) -> impl Iterator<Item = f64> + '_ {
        let n = (self.duration / step).ceil().max(1.0) as usize;
        (0..=n).map(move |i| (i as f64 * step).min(self.duration))
    }

    /// Largest lean magnitude of the reference over either axis (rad).
    pub fn peak_lean(&self, model: &BallbotParams) -> f64 {
        self.peak(model, |r| r.lean.abs())
    }

    /// Largest feed-forward torque magnitude over either axis (N m).
    pub fn peak_torque(&self, model: &BallbotParams) -> f64 {
        self.peak(model, |r| r.torque.abs())
    }

    /// Whether it is a trim at rest (a hold, a capture): its reference is
    /// one point, still, for all of T.
    pub fn holds_still(&self) -> bool {
        self.kind == PrimitiveKind::Trim && self.start_velocity == [0.0, 0.0]
    }

    /// Whether the flat output never moves against the net motion Δ:
    /// ẏ(t)·Δ ≥ 0 throughout. A maneuver forced into a short net motion at
    /// speed may back up first to stay within the lean limit, and covers its
    /// ground slower than a plain move. (The ball itself always backs off a
    /// little as the body starts to lean, the non-minimum-phase dip; the flat
    /// output, the body's centre of percussion, does not.)
    pub fn keeps_going(&self) -> bool {
        let d = self.displacement;
        self.sample_times(PEAK_SAMPLE_STEP).all(|t| {
            let v = self.axes.each_ref().map(|a| a.derivatives(t)[1]);
            v[0] * d[0] + v[1] * d[1] >= -1e-9
        })
    }

    fn peak(&self, model: &BallbotParams, f: impl Fn(&AxisReference) -> f64) -> f64 {
        self.sample_times(PEAK_SAMPLE_STEP)
            .flat_map(|t| self.reference(model, t))
            .map(|r| f(&r))
            .fold(0.0, f64::max)
    }
}

/// Sampling step for peaks of a reference (s); a nonic of a few seconds has no
/// feature shorter than this.
const PEAK_SAMPLE_STEP: f64 = 0.005;

/// One of the four orientations in which policies are placed: a rotation of
/// the local frame by `quarter_turns × 90°` counter-clockwise.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Orientation(pub u8);

impl Orientation {
    /// All four orientations, 0°, 90°, 180°, 270°.
    pub const ALL: [Orientation; 4] = [Orientation(0), Orientation(1), Orientation(2), Orientation(3)];

    /// Rotate a planar vector: `(x, y) ↦ (−y, x)` per quarter turn.
    #[inline]
    pub fn rotate(self, v: [f64; 2]) -> [f64; 2] {
        match self.0 % 4 {
            0 => v,
            1 => [-v[1], v[0]],
            2 => [-v[0], -v[1]],
            _ => [v[1], -v[0]],
        }
    }

    /// The angle of the rotation (deg).
    pub fn degrees(self) -> u16 {
        u16::from(self.0 % 4) * 90
    }
}

/// The parameters of the primitive set Σ(d).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrimitiveParams {
    /// Distance parameter d (m): every net motion is a whole multiple of it.
    pub d: f64,
    /// Cruise speed (m/s), the same along the axes and the diagonals.
    pub cruise_speed: f64,
    /// Largest reference lean a maneuver may ask for (deg); each maneuver takes
    /// the shortest duration (on a 50 ms grid) that stays within it.
    pub design_lean_deg: f64,
    /// Duration of the hold trim (s).
    pub hold_duration: f64,
    /// Duration of the capture trim (s): long enough to bring its wide S
    /// into a G that fits the standard S.
    pub capture_duration: f64,
    /// Which primitives the set holds.
    #[serde(default)]
    pub repertoire: Repertoire,
    /// Longest leg of a bend, in units of d (0 = no bends; see [`bends`]).
    #[serde(default = "default_bend_reach")]
    pub bend_reach: u8,
    /// Speed of the fast tier (m/s; 0 = none): straight cruises at it and
    /// the speed-ups and slow-downs between it and the cruise speed (see
    /// [`FAST`]). Full size only.
    #[serde(default = "default_fast_speed")]
    pub fast_speed: f64,
}

fn default_fast_speed() -> f64 {
    // Walking pace, for the open stretches of a site: there a route is
    // mostly cruise, and at 0.5 m/s a rest→rest move (peak 0.7 m/s) is
    // nearly as fast. One cruise speed of 0.7 m/s instead slows a room
    // (turns need more room: lab rest pairs 0.869 of stop-and-go's time,
    // from 0.834), so the tier comes on top of the 0.5 m/s one.
    1.0
}

fn default_bend_reach() -> u8 {
    // 2 d holds the lab task's (3, 2) d; 3 d gains a little more in a room
    // (lab's served pairs 0.918 of stop-and-go's time, from 0.929) for
    // 38 % more library on an open site (depot 5.9 M policies, from 4.3 M).
    2
}

/// The primitives of a set: all of them, or the stop-and-go baseline that
/// the paper improves on (hold and rest→rest moves only, so every junction
/// is at rest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Repertoire {
    /// Hold, capture, cruises and every maneuver.
    #[default]
    Graceful,
    /// Hold, capture and the rest→rest moves.
    StopAndGo,
}

impl Default for PrimitiveParams {
    fn default() -> Self {
        PrimitiveParams {
            d: 0.5,
            cruise_speed: 0.5,
            design_lean_deg: 6.0,
            hold_duration: 3.0,
            capture_duration: 4.0,
            repertoire: Repertoire::Graceful,
            bend_reach: default_bend_reach(),
            fast_speed: default_fast_speed(),
        }
    }
}

/// A trim velocity direction of the primitive set, as a unit vector.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Heading {
    Rest,
    East,
    North,
    West,
    NorthEast,
}

impl Heading {
    fn velocity(self, speed: f64) -> [f64; 2] {
        let h = std::f64::consts::FRAC_1_SQRT_2 * speed;
        match self {
            Heading::Rest => [0.0, 0.0],
            Heading::East => [speed, 0.0],
            Heading::North => [0.0, speed],
            Heading::West => [-speed, 0.0],
            Heading::NorthEast => [h, h],
        }
    }
}

/// The primitive set: (name, Δ in units of d, start heading, end heading).
/// Trims come first (hold, cruises); everything else is a maneuver.
///
/// The diagonal 1d cruise (1.4 s) and the 1d starts, stops and 90° turns
/// (1.6 s) are too short for the feedback law to bring all of the full S into
/// G; verification shrinks their S (funnel.rs) to 0.6–0.8. They are what lets
/// a patrol turn around one obstacle in a 3.5 m room. The 1d axis cruise
/// (1 s) is left out: in that time the worst start error does not shrink at
/// all (‖e‖ ends at 1.1× its start, the law first leans the body), so no S
/// verifies.
const TRIMS: &[(&str, [f64; 2], Heading)] = &[
    ("cruise_e2", [2.0, 0.0], Heading::East),
    ("cruise_ne", [1.0, 1.0], Heading::NorthEast),
    ("cruise_ne2", [2.0, 2.0], Heading::NorthEast),
];

const MANEUVERS: &[(&str, [f64; 2], Heading, Heading)] = &[
    ("move_1_0", [1.0, 0.0], Heading::Rest, Heading::Rest),
    ("move_2_0", [2.0, 0.0], Heading::Rest, Heading::Rest),
    ("move_1_1", [1.0, 1.0], Heading::Rest, Heading::Rest),
    ("move_2_1", [2.0, 1.0], Heading::Rest, Heading::Rest),
    ("move_1_2", [1.0, 2.0], Heading::Rest, Heading::Rest),
    ("move_2_2", [2.0, 2.0], Heading::Rest, Heading::Rest),
    ("move_3_0", [3.0, 0.0], Heading::Rest, Heading::Rest),
    ("move_3_1", [3.0, 1.0], Heading::Rest, Heading::Rest),
    ("start_e", [1.0, 0.0], Heading::Rest, Heading::East),
    ("start_e2", [2.0, 0.0], Heading::Rest, Heading::East),
    ("start_ne", [1.0, 1.0], Heading::Rest, Heading::NorthEast),
    ("start_ne2", [2.0, 2.0], Heading::Rest, Heading::NorthEast),
    ("stop_e", [1.0, 0.0], Heading::East, Heading::Rest),
    ("stop_e2", [2.0, 0.0], Heading::East, Heading::Rest),
    ("stop_ne", [1.0, 1.0], Heading::NorthEast, Heading::Rest),
    ("stop_ne2", [2.0, 2.0], Heading::NorthEast, Heading::Rest),
    ("turn90_left", [1.0, 1.0], Heading::East, Heading::North),
    ("turn90_right", [1.0, 1.0], Heading::North, Heading::East),
    ("turn90_left_wide", [2.0, 2.0], Heading::East, Heading::North),
    ("turn90_right_wide", [2.0, 2.0], Heading::North, Heading::East),
    ("turn45_left", [2.0, 1.0], Heading::East, Heading::NorthEast),
    ("turn45_right", [2.0, 1.0], Heading::NorthEast, Heading::East),
    ("turn45_right_n", [1.0, 2.0], Heading::North, Heading::NorthEast),
    ("turn45_left_ne", [1.0, 2.0], Heading::NorthEast, Heading::North),
    ("s_curve_e", [2.0, 1.0], Heading::East, Heading::East),
    ("s_curve_n", [1.0, 2.0], Heading::North, Heading::North),
    ("s_curve_e_long", [3.0, 1.0], Heading::East, Heading::East),
    ("s_curve_n_long", [1.0, 3.0], Heading::North, Heading::North),
    ("u_turn_left", [0.0, 2.0], Heading::East, Heading::West),
    ("u_turn_right", [0.0, 2.0], Heading::West, Heading::East),
];

/// The fast tier's trims (name, Δ in units of d, heading), at
/// [`PrimitiveParams::fast_speed`]: 2 s and more, long enough for the
/// feedback law to bring S into G at that speed.
const FAST_TRIMS: &[(&str, [f64; 2], Heading)] = &[
    ("cruise_e4_fast", [4.0, 0.0], Heading::East),
    ("cruise_ne3_fast", [3.0, 3.0], Heading::NorthEast),
];

/// A speed of the primitive set along a heading.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pace {
    /// [`PrimitiveParams::cruise_speed`].
    Cruise,
    /// [`PrimitiveParams::fast_speed`].
    Fast,
}

/// The fast tier's maneuvers (name, Δ in units of d, heading, start and
/// end pace): straight from the cruise speed to the fast one and back. A
/// robot gets up to speed with a start and a speed-up, and turns only at
/// the cruise speed, where a room has space for it.
#[rustfmt::skip]
const FAST: &[(&str, [f64; 2], Heading, [Pace; 2])] = &[
    ("speed_up_e3", [3.0, 0.0], Heading::East, [Pace::Cruise, Pace::Fast]),
    ("slow_down_e3", [3.0, 0.0], Heading::East, [Pace::Fast, Pace::Cruise]),
    ("speed_up_ne2", [2.0, 2.0], Heading::NorthEast, [Pace::Cruise, Pace::Fast]),
    ("slow_down_ne2", [2.0, 2.0], Heading::NorthEast, [Pace::Fast, Pace::Cruise]),
];

/// The hold trim's name: the goal policy of a point goal.
pub const HOLD: &str = "hold";
/// The capture trim's name: a hold with a wide funnel (see `FunnelParams::capture`).
pub const CAPTURE: &str = "capture";

/// Duration grid for maneuvers (s).
const DURATION_STEP: f64 = 0.05;
const MAX_MANEUVER_DURATION: f64 = 12.0;

/// The primitive set Σ(d): hold, cruises along an axis and a diagonal,
/// rest→rest moves, starts, stops, 45° and 90° turns, S-curves and U-turns,
/// the bends, and the fast tier's cruises, speed-ups and slow-downs, all in
/// the first quadrant.
///
/// Trims take the time their motion needs at their speed. Each maneuver takes
/// the shortest duration on a 50 ms grid whose reference lean stays within
/// `design_lean_deg`; a maneuver with no such duration up to 12 s is left out
/// (it cannot happen for the defaults, and a test says so).
pub fn primitive_set(model: &BallbotParams, params: &PrimitiveParams) -> Vec<Primitive> {
    let v = params.cruise_speed;
    let scale = |u: [f64; 2]| [u[0] * params.d, u[1] * params.d];
    let rest = |name: &str, duration| {
        Primitive::between_trims(
            name,
            PrimitiveKind::Trim,
            [0.0, 0.0],
            [0.0; 2],
            [0.0; 2],
            duration,
        )
    };
    let mut set = vec![
        rest(HOLD, params.hold_duration),
        rest(CAPTURE, params.capture_duration),
    ];
    let stop_and_go = params.repertoire == Repertoire::StopAndGo;
    let trim = |&(name, units, heading): &(&str, [f64; 2], Heading), speed: f64| {
        let delta = scale(units);
        let vel = heading.velocity(speed);
        let duration = delta[0].hypot(delta[1]) / speed;
        Primitive::between_trims(name, PrimitiveKind::Trim, delta, vel, vel, duration)
    };
    set.extend(TRIMS.iter().filter(|_| !stop_and_go).map(|t| trim(t, v)));
    let lean_limit = params.design_lean_deg.to_radians();
    let kept = |&&(_, _, from, to): &&(&str, [f64; 2], Heading, Heading)| {
        !stop_and_go || matches!((from, to), (Heading::Rest, Heading::Rest))
    };
    let fastest = |name: &str, delta, v0, v1| {
        let steps = (MAX_MANEUVER_DURATION / DURATION_STEP) as usize;
        (10..=steps)
            .map(|i| i as f64 * DURATION_STEP)
            .map(|t| Primitive::between_trims(name, PrimitiveKind::Maneuver, delta, v0, v1, t))
            .find(|p| p.peak_lean(model) <= lean_limit)
    };
    set.extend(
        MANEUVERS
            .iter()
            .filter(kept)
            .filter_map(|&(name, units, from, to)| {
                fastest(name, scale(units), from.velocity(v), to.velocity(v))
            }),
    );
    let fast = params.fast_speed;
    if !stop_and_go && fast > 0.0 {
        set.extend(FAST_TRIMS.iter().map(|t| trim(t, fast)));
        let speed = |pace| match pace {
            Pace::Cruise => v,
            Pace::Fast => fast,
        };
        set.extend(FAST.iter().filter_map(|&(name, units, heading, [from, to])| {
            let (v0, v1) = (heading.velocity(speed(from)), heading.velocity(speed(to)));
            fastest(name, scale(units), v0, v1)
        }));
    }
    if !stop_and_go {
        set.extend(
            bends(params.bend_reach)
                .filter_map(|(name, units, from, to)| {
                    fastest(&name, scale(units), from.velocity(v), to.velocity(v))
                })
                .filter(Primitive::keeps_going),
        );
    }
    set
}

/// The bends: starts from rest to a cruise heading, and the stops that
/// mirror them, for every net motion (i, j) d with 0 ≤ i, j ≤ `reach`
/// whose direction is within 45° of the heading, but those the maneuver
/// table holds already (`start_e`, `stop_ne2`, …). Most end in a heading
/// other than their motion's; the rest carry the table's straight starts
/// and stops out to the reach.
///
/// They are what lets a route in a room flow through its one junction: a
/// displacement (3, 2) d that no rest→rest move covers is a bend start to a
/// cruise heading and a stop from it, where stop-and-go needs two moves and a
/// stop between them. Named `start_{i}_{j}_{heading}` and
/// `stop_{i}_{j}_{heading}`; those that back up are dropped
/// ([`Primitive::keeps_going`]).
fn bends(reach: u8) -> impl Iterator<Item = (String, [f64; 2], Heading, Heading)> {
    let headings = [
        (Heading::East, "e"),
        (Heading::NorthEast, "ne"),
        (Heading::North, "n"),
    ];
    let reach = 0..=reach;
    reach
        .clone()
        .flat_map(move |i| reach.clone().map(move |j| [f64::from(i), f64::from(j)]))
        .filter(|u| u[0] + u[1] > 0.0)
        .flat_map(move |u| {
            headings.into_iter().flat_map(move |(h, tag)| {
                let name = |kind: &str| format!("{kind}_{}_{}_{tag}", u[0], u[1]);
                [
                    (name("start"), u, Heading::Rest, h),
                    (name("stop"), u, h, Heading::Rest),
                ]
            })
        })
        .filter(|(_, u, from, to)| {
            // One of the two is at rest, so the sum is the moving heading.
            let (a, b) = (from.velocity(1.0), to.velocity(1.0));
            let heading = [a[0] + b[0], a[1] + b[1]];
            let cos = (u[0] * heading[0] + u[1] * heading[1]) / u[0].hypot(u[1]);
            cos >= std::f64::consts::FRAC_1_SQRT_2 - 1e-9
        })
        .filter(|(_, u, from, to)| {
            !MANEUVERS
                .iter()
                .any(|&(_, tu, tf, tt)| tu == *u && tf == *from && tt == *to)
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set() -> (BallbotParams, PrimitiveParams, Vec<Primitive>) {
        let model = BallbotParams::CMU;
        let params = PrimitiveParams::default();
        let set = primitive_set(&model, &params);
        (model, params, set)
    }

    #[test]
    fn nonic_meets_its_boundary_conditions() {
        let f = FlatAxis::between_trims(0.2, 0.5, 1.7, -0.3, 2.5);
        let a = f.derivatives(0.0);
        let b = f.derivatives(2.5);
        let want_a = [0.2, 0.5, 0.0, 0.0, 0.0];
        let want_b = [1.7, -0.3, 0.0, 0.0, 0.0];
        for k in 0..5 {
            assert!((a[k] - want_a[k]).abs() < 1e-9, "y^({k})(0) = {}", a[k]);
            assert!((b[k] - want_b[k]).abs() < 1e-9, "y^({k})(T) = {}", b[k]);
        }
    }

    #[test]
    fn every_maneuver_of_the_set_is_present_and_within_the_design_lean() {
        let (model, params, set) = set();
        let tabled = 2 + TRIMS.len() + MANEUVERS.len() + FAST_TRIMS.len() + FAST.len();
        assert!(
            set.len() > tabled && set.len() <= tabled + bends(params.bend_reach).count(),
            "{} primitives",
            set.len()
        );
        let names = MANEUVERS.iter().map(|m| m.0).chain(FAST.iter().map(|m| m.0));
        for name in names {
            assert!(set.iter().any(|p| p.name == name), "{name}");
        }
        for p in &set {
            let lean = p.peak_lean(&model).to_degrees();
            assert!(lean <= params.design_lean_deg + 1e-9, "{}: {lean:.2}°", p.name);
        }
        let move_1_0 = set.iter().find(|p| p.name == "move_1_0").unwrap();
        // DESIGN §3: 0.5 m rest to rest in about 2.5 s needs about 5° of lean.
        assert!((1.8..2.8).contains(&move_1_0.duration), "{}", move_1_0.duration);
    }

    /// The fast tier: straight cruises at the fast speed, and straight
    /// changes between it and the cruise speed; stop-and-go has none, nor
    /// has a set with no fast speed.
    #[test]
    fn the_fast_tier_goes_straight_between_the_cruise_and_the_fast_speed() {
        let (model, params, set) = set();
        let tiered =
            |p: &&Primitive| FAST_TRIMS.iter().any(|t| t.0 == p.name) || FAST.iter().any(|m| m.0 == p.name);
        let fast: Vec<&Primitive> = set.iter().filter(tiered).collect();
        assert_eq!(fast.len(), FAST_TRIMS.len() + FAST.len());
        let speed = |v: [f64; 2]| v[0].hypot(v[1]);
        let along = |v: [f64; 2], d: [f64; 2]| {
            (v[0] * d[1] - v[1] * d[0]).abs() < 1e-9 && v[0] * d[0] + v[1] * d[1] > 0.0
        };
        for p in &fast {
            let (v0, v1) = (speed(p.start_velocity), speed(p.end_velocity));
            assert!((v0.max(v1) - params.fast_speed).abs() < 1e-9, "{}", p.name);
            let slow = v0.min(v1);
            assert!(
                (slow - params.cruise_speed).abs() < 1e-9 || (slow - params.fast_speed).abs() < 1e-9,
                "{}",
                p.name
            );
            assert!(
                along(p.start_velocity, p.displacement) && along(p.end_velocity, p.displacement),
                "{}",
                p.name
            );
            // Within the design lean as every primitive is (tested above).
            assert!(p.keeps_going(), "{}", p.name);
        }
        for params in [
            PrimitiveParams {
                repertoire: Repertoire::StopAndGo,
                ..params
            },
            PrimitiveParams {
                fast_speed: 0.0,
                ..params
            },
        ] {
            assert!(!primitive_set(&model, &params).iter().any(|p| tiered(&p)));
        }
    }

    /// The bends of a set: maneuvers with one end at rest and one at
    /// speed that the table does not list.
    fn bends_of(set: &[Primitive]) -> Vec<&Primitive> {
        let rest = |v: [f64; 2]| v == [0.0, 0.0];
        set.iter()
            .filter(|p| p.kind == PrimitiveKind::Maneuver && rest(p.start_velocity) != rest(p.end_velocity))
            .filter(|p| !MANEUVERS.iter().any(|m| m.0 == p.name))
            .collect()
    }

    #[test]
    fn bends_end_cruising_within_45_degrees_of_their_motion_and_keep_going() {
        let (model, params, set) = set();
        let bends = bends_of(&set);
        assert!(!bends.is_empty());
        for p in &bends {
            let v = if p.start_velocity == [0.0, 0.0] {
                p.end_velocity
            } else {
                p.start_velocity
            };
            let d = p.displacement;
            let cos = (v[0] * d[0] + v[1] * d[1]) / (v[0].hypot(v[1]) * d[0].hypot(d[1]));
            assert!(
                cos >= std::f64::consts::FRAC_1_SQRT_2 - 1e-9,
                "{}: cos {cos:.3}",
                p.name
            );
            assert!(p.keeps_going(), "{}", p.name);
            assert!(
                p.peak_lean(&model) <= params.design_lean_deg.to_radians() + 1e-12,
                "{}",
                p.name
            );
        }
        // The lab task's (3, 2) d, which no rest→rest move covers, is a
        // bend start and a bend stop: (1, 1) d to east, (2, 1) d from it.
        let named = |name: &str| bends.iter().any(|p| p.name == name);
        assert!(named("start_1_1_e") && named("stop_2_1_e"));
        // Stop-and-go has none, and neither has a set with no reach.
        for params in [
            PrimitiveParams {
                repertoire: Repertoire::StopAndGo,
                ..params
            },
            PrimitiveParams {
                bend_reach: 0,
                ..params
            },
        ] {
            assert!(bends_of(&primitive_set(&model, &params)).is_empty());
        }
    }

    #[test]
    fn a_start_forced_to_back_up_does_not_keep_going() {
        let start = |t| {
            Primitive::between_trims(
                "start",
                PrimitiveKind::Maneuver,
                [1.0, 0.0],
                [0.0; 2],
                [1.0, 0.0],
                t,
            )
        };
        // 1 m to 1 m/s in its natural 2 s moves forward throughout; in
        // 4.85 s (the shortest within 6° of lean) it must back up first to
        // end that fast after so short a way.
        assert!(start(2.0).keeps_going());
        assert!(!start(4.85).keeps_going());
    }

    #[test]
    fn net_motions_are_whole_multiples_of_d_in_the_first_quadrant() {
        let (model, params, set) = set();
        for p in &set {
            let end = p.reference(&model, p.duration);
            for (i, end) in end.iter().enumerate() {
                let units = p.displacement[i] / params.d;
                assert!(
                    (units - units.round()).abs() < 1e-12 && units >= 0.0,
                    "{}",
                    p.name
                );
                assert!((end.pos - p.displacement[i]).abs() < 1e-9, "{} axis {i}", p.name);
                assert!((end.vel - p.end_velocity[i]).abs() < 1e-9, "{} axis {i}", p.name);
            }
        }
    }

    #[test]
    fn references_satisfy_the_nonlinear_dynamic_constraint() {
        // The flat construction is exact for the linearised model; on the
        // nonlinear one the residual is the cos φ and sin φ − φ terms, a few
        // per cent of the gravity torque at the largest lean.
        let (model, params, set) = set();
        let bound = 0.02 * model.gravity_stiffness() * params.design_lean_deg.to_radians().sin();
        for p in &set {
            for t in p.sample_times(0.01) {
                for (i, r) in p.reference(&model, t).iter().enumerate() {
                    let res = r.constraint_residual(&model);
                    assert!(
                        res.abs() <= bound,
                        "{} axis {i} t={t}: Θ = {res:.4} N m > {bound:.4}",
                        p.name
                    );
                }
            }
        }
    }

    #[test]
    fn references_are_continuous_inside_a_primitive() {
        let (model, _, set) = set();
        let h = 1e-4;
        for p in &set {
            let mut prev = p.reference(&model, 0.0);
            for t in p.sample_times(h).skip(1) {
                let now = p.reference(&model, t);
                for i in 0..2 {
                    let (a, b) = (prev[i], now[i]);
                    let jumps = [
                        a.pos - b.pos,
                        a.vel - b.vel,
                        a.acc - b.acc,
                        a.lean - b.lean,
                        a.lean_rate - b.lean_rate,
                        a.torque - b.torque,
                    ];
                    assert!(
                        jumps.iter().all(|j| j.abs() < 1e-2),
                        "{} t={t}: {jumps:?}",
                        p.name
                    );
                }
                prev = now;
            }
        }
    }

    #[test]
    fn composable_primitives_meet_with_equal_position_velocity_and_acceleration() {
        let (model, _, set) = set();
        let mut pairs = 0;
        for a in &set {
            for b in set.iter().filter(|b| b.start_velocity == a.end_velocity) {
                let end = a.reference(&model, a.duration);
                let start = b.reference(&model, 0.0);
                for i in 0..2 {
                    let from = [
                        end[i].pos - a.displacement[i],
                        end[i].vel,
                        end[i].acc,
                        end[i].lean,
                    ];
                    let to = [start[i].pos, start[i].vel, start[i].acc, start[i].lean];
                    // Position is compared after moving b to a's end point.
                    for (x, y) in from.iter().zip(&to) {
                        assert!(
                            (x - y).abs() < 1e-9,
                            "{} → {}: {from:?} vs {to:?}",
                            a.name,
                            b.name
                        );
                    }
                }
                // And 1 ms inside both ends the acceleration is still small:
                // no step hides between samples. (The jerk, which a nonic
                // does not pin at the ends, may differ across the junction;
                // it stays below 25 m/s³ here, so 1 ms moves the
                // acceleration by at most 0.025 m/s² on each side.)
                let h = 1e-3;
                let a_in = a.reference(&model, a.duration - h);
                let b_in = b.reference(&model, h);
                for i in 0..2 {
                    let gap = (a_in[i].acc - b_in[i].acc).abs();
                    assert!(gap <= 0.05, "{} → {}: {gap} m/s²", a.name, b.name);
                }
                pairs += 1;
            }
        }
        assert!(pairs > 100, "only {pairs} composable pairs");
    }
}
