//! The planar ballbot: its parameters, nonlinear dynamics, integrator and
//! linearisation (DESIGN §2).
//!
//! Each horizontal axis is an independent planar ballbot with configuration
//! `q = [θ, φ]`: `φ` the absolute body lean, `θ` the ball angle relative to the
//! body, so the ball position is `x = r(θ + φ)`. The motor torque `τ` acts on
//! `θ` alone:
//!
//! ```text
//! M(q) q̈ + C(q, q̇) + G(q) = [τ, 0]ᵀ
//! α = I_w + (m_w + m_b) r²,  β = m_b r l,  γ = I_b + m_b l²
//! M = [[α, α + β cos φ], [α + β cos φ, α + γ + 2β cos φ]]
//! C = [−β sin φ φ̇², −β sin φ φ̇²]ᵀ,   G = [0, −m_b g l sin φ]ᵀ
//! ```
//!
//! This module owns those equations and hands on three things: the
//! accelerations (for simulation), the energy (to check the integrator) and the
//! linearisation `(A, B)` about upright rest (for the feedback law), all from
//! the one [`BallbotParams`].

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};

/// Physical parameters of one planar ballbot axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BallbotParams {
    /// Ball radius r (m).
    pub ball_radius: f64,
    /// Ball mass m_w (kg).
    pub ball_mass: f64,
    /// Ball inertia I_w (kg m²).
    pub ball_inertia: f64,
    /// Body mass m_b (kg).
    pub body_mass: f64,
    /// Height of the body's centre of mass above the ball centre, l (m).
    pub body_com_height: f64,
    /// Body inertia about the ball centre's horizontal axis, I_b (kg m²).
    pub body_inertia: f64,
    /// Gravitational acceleration g (m/s²).
    pub gravity: f64,
}

impl BallbotParams {
    /// The CMU ballbot, as used in public CMU simulation code.
    pub const CMU: BallbotParams = BallbotParams {
        ball_radius: 0.105838,
        ball_mass: 2.437,
        ball_inertia: 0.0174,
        body_mass: 51.663,
        body_com_height: 0.69,
        body_inertia: 12.5905,
        gravity: 9.81,
    };

    /// α = I_w + (m_w + m_b) r².
    pub fn alpha(&self) -> f64 {
        self.ball_inertia + (self.ball_mass + self.body_mass) * self.ball_radius.powi(2)
    }

    /// β = m_b r l.
    pub fn beta(&self) -> f64 {
        self.body_mass * self.ball_radius * self.body_com_height
    }

    /// γ = I_b + m_b l².
    pub fn gamma(&self) -> f64 {
        self.body_inertia + self.body_mass * self.body_com_height.powi(2)
    }

    /// m_b g l: the gravity torque per unit sin φ.
    pub fn gravity_stiffness(&self) -> f64 {
        self.body_mass * self.gravity * self.body_com_height
    }

    /// L_f = r(β + γ)/(α + β): the flat output is y = x + L_f φ.
    pub fn flat_length(&self) -> f64 {
        self.ball_radius * (self.beta() + self.gamma()) / (self.alpha() + self.beta())
    }

    /// k = (α + β)/(r m_b g l): on the linearised model the lean is φ = k ÿ.
    pub fn lean_per_accel(&self) -> f64 {
        (self.alpha() + self.beta()) / (self.ball_radius * self.gravity_stiffness())
    }

    /// The mass matrix M(φ).
    pub fn mass_matrix(&self, phi: f64) -> Matrix2<f64> {
        let (a, b, c) = (self.alpha(), self.beta(), self.gamma());
        let off = a + b * phi.cos();
        Matrix2::new(a, off, off, a + c + 2.0 * b * phi.cos())
    }

    /// Kinetic plus potential energy of `state` (J), zero potential at the ball centre.
    pub fn energy(&self, state: &AxisState) -> f64 {
        let qd = Vector2::new(state[2], state[3]);
        let kinetic = 0.5 * qd.dot(&(self.mass_matrix(state[1]) * qd));
        kinetic + self.gravity_stiffness() * state[1].cos()
    }

    /// Accelerations `[θ̈, φ̈]` under motor torque `tau`, from
    /// `q̈ = M⁻¹([τ, 0] − C − G)` (a 2×2 solve by Cramer's rule).
    #[inline]
    pub fn accelerations(&self, state: &AxisState, tau: f64) -> [f64; 2] {
        let [[tdd], [pdd]] = self.accelerations_lanes(&[state[1]], &[state[3]], &[tau]);
        [tdd, pdd]
    }

    /// [`BallbotParams::accelerations`] of `N` axes side by side, from
    /// their leans `φ`, lean rates `φ̇` and torques (the only parts of the
    /// state they depend on), as `[θ̈, φ̈]` per lane. Each loop runs over
    /// the lanes, which the compiler turns into vector instructions; per
    /// lane the arithmetic is exactly the one-axis one.
    #[inline(always)]
    fn accelerations_lanes<const N: usize>(
        &self,
        lean: &[f64; N],
        lean_rate: &[f64; N],
        tau: &[f64; N],
    ) -> [[f64; N]; 2] {
        let (a, b, c) = (self.alpha(), self.beta(), self.gamma());
        let g = self.gravity_stiffness();
        let (s, co) = lean_sin_cos(lean);
        let mut out = [[0.0; N]; 2];
        for l in 0..N {
            let m01 = a + b * co[l];
            let m11 = a + c + 2.0 * b * co[l];
            let centripetal = b * s[l] * lean_rate[l] * lean_rate[l];
            let rhs0 = tau[l] + centripetal;
            let rhs1 = centripetal + g * s[l];
            let det = a * m11 - m01 * m01;
            out[0][l] = (rhs0 * m11 - m01 * rhs1) / det;
            out[1][l] = (a * rhs1 - m01 * rhs0) / det;
        }
        out
    }

    /// Time derivative of `state` under torque `tau`.
    #[inline]
    pub fn derivative(&self, state: &AxisState, tau: f64) -> AxisState {
        let [tdd, pdd] = self.accelerations(state, tau);
        [state[2], state[3], tdd, pdd]
    }

    /// One classical Runge–Kutta step of length `dt` with `tau` held constant.
    #[inline]
    pub fn rk4_step(&self, state: &AxisState, tau: f64, dt: f64) -> AxisState {
        let [next] = self.rk4_steps(&[*state], &[tau], dt);
        next
    }

    /// [`BallbotParams::rk4_step`] for `N` independent axes at once, lane
    /// `l` under torque `tau[l]`: each lane's arithmetic is exactly the
    /// one-axis step's. Why in lanes: one step is a chain of dependent
    /// evaluations, so a lone axis waits on every one; lanes side by side
    /// fill the vector units and the pipelines (what a verification's many
    /// runs, or a robot's two axes, can use).
    #[inline]
    pub fn rk4_steps<const N: usize>(
        &self,
        states: &[AxisState; N],
        tau: &[f64; N],
        dt: f64,
    ) -> [AxisState; N] {
        // Component-major, z[i][l] = component i of lane l: every loop
        // below runs over the lanes.
        let mut z = [[0.0; N]; 4];
        for (l, state) in states.iter().enumerate() {
            for i in 0..4 {
                z[i][l] = state[i];
            }
        }
        let derivative = |z: &[[f64; N]; 4]| -> [[f64; N]; 4] {
            let [tdd, pdd] = self.accelerations_lanes(&z[1], &z[3], tau);
            [z[2], z[3], tdd, pdd]
        };
        let add = |k: &[[f64; N]; 4], h: f64| -> [[f64; N]; 4] {
            let mut out = z;
            for i in 0..4 {
                for l in 0..N {
                    out[i][l] += h * k[i][l];
                }
            }
            out
        };
        let k1 = derivative(&z);
        let k2 = derivative(&add(&k1, dt / 2.0));
        let k3 = derivative(&add(&k2, dt / 2.0));
        let k4 = derivative(&add(&k3, dt));
        let mut next = *states;
        for (l, state) in next.iter_mut().enumerate() {
            for i in 0..4 {
                state[i] = z[i][l] + dt / 6.0 * (k1[i][l] + 2.0 * k2[i][l] + 2.0 * k3[i][l] + k4[i][l]);
            }
        }
        next
    }

    /// The linearisation about upright rest in control coordinates
    /// `z = [x, φ, ẋ, φ̇]`, `ż = A z + B τ`.
    ///
    /// Near φ = 0 the Coriolis term is second order and `G ≈ [0, −m_b g l φ]`,
    /// so `q̈ = M(0)⁻¹ ([τ, 0] + [0, m_b g l φ])`; with `ẍ = r(θ̈ + φ̈)` that
    /// gives the rows of A and B below.
    pub fn linearise(&self) -> (Matrix4<f64>, Vector4<f64>) {
        let m_inv = self
            .mass_matrix(0.0)
            .try_inverse()
            .expect("the mass matrix is positive definite");
        let per_lean = m_inv * Vector2::new(0.0, self.gravity_stiffness());
        let per_torque = m_inv * Vector2::new(1.0, 0.0);
        let r = self.ball_radius;
        let a = Matrix4::new(
            0.0,
            0.0,
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
            r * (per_lean[0] + per_lean[1]),
            0.0,
            0.0,
            0.0,
            per_lean[1],
            0.0,
            0.0,
        );
        let b = Vector4::new(0.0, 0.0, r * (per_torque[0] + per_torque[1]), per_torque[1]);
        (a, b)
    }

    /// Control coordinates `z = [x, φ, ẋ, φ̇]` of a configuration state.
    #[inline]
    pub fn to_control(&self, state: &AxisState) -> [f64; 4] {
        let r = self.ball_radius;
        [
            r * (state[0] + state[1]),
            state[1],
            r * (state[2] + state[3]),
            state[3],
        ]
    }

    /// The configuration state with control coordinates `z = [x, φ, ẋ, φ̇]`.
    #[inline]
    pub fn from_control(&self, z: &[f64; 4]) -> AxisState {
        let r = self.ball_radius;
        [z[0] / r - z[1], z[1], z[2] / r - z[3], z[3]]
    }
}

impl Default for BallbotParams {
    fn default() -> Self {
        Self::CMU
    }
}

/// One axis's configuration state `[θ, φ, θ̇, φ̇]`.
pub type AxisState = [f64; 4];

/// `(sin φ, cos φ)` of `N` leans side by side, each: for |φ| ≤ π/4 (every lean a balancing
/// robot survives) the Taylor series to φ¹⁷ and φ¹⁶, whose truncation
/// error there is below 10⁻¹⁸ (|φ|¹⁹/19! and |φ|¹⁸/18!), so the result is
/// within rounding of the library's; beyond, the library's `sin_cos`.
///
/// Why not the library's throughout: the simulations that verify every
/// policy spend most of their time here, and a fixed polynomial has no
/// argument reduction, table or branch, so it runs over lanes in vector
/// instructions ([`BallbotParams::rk4_steps`]).
#[inline(always)]
fn lean_sin_cos<const N: usize>(phi: &[f64; N]) -> ([f64; N], [f64; N]) {
    // 1/k! for k = 0..=17.
    const INV_FACT: [f64; 18] = {
        let mut f = [1.0; 18];
        let mut k = 1;
        while k < 18 {
            f[k] = f[k - 1] / k as f64;
            k += 1;
        }
        f
    };
    let (mut sin, mut cos) = ([0.0; N], [0.0; N]);
    for l in 0..N {
        let x2 = phi[l] * phi[l];
        let (mut s, mut c) = (INV_FACT[17], INV_FACT[16]);
        for k in (1..8).rev() {
            s = INV_FACT[2 * k + 1] - x2 * s;
            c = INV_FACT[2 * k] - x2 * c;
        }
        sin[l] = (1.0 - x2 * s) * phi[l];
        cos[l] = 1.0 - x2 * c;
    }
    // A separate pass, so that the one above has no branch.
    for l in 0..N {
        if phi[l].abs() > std::f64::consts::FRAC_PI_4 {
            (sin[l], cos[l]) = phi[l].sin_cos();
        }
    }
    (sin, cos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unforced_frictionless_model_conserves_energy() {
        let p = BallbotParams::CMU;
        // A large swing: the body falls from 0.3 rad with the ball free to roll.
        let mut s: AxisState = [0.0, 0.3, 0.5, 0.0];
        let e0 = p.energy(&s);
        let dt = 1e-3;
        let mut worst: f64 = 0.0;
        for _ in 0..10_000 {
            s = p.rk4_step(&s, 0.0, dt);
            worst = worst.max(((p.energy(&s) - e0) / e0).abs());
        }
        assert!(worst < 1e-6, "relative energy drift {worst:e}");
        assert!(s[1].abs() > 0.3, "the body must really have moved: φ = {}", s[1]);
    }

    #[test]
    fn a_lean_sin_cos_is_the_librarys_within_rounding() {
        // Every 10⁻⁶ rad over the polynomial's range, both signs, and past it.
        let worst = (-1_000_000..=1_000_000)
            .map(|k| k as f64 * 1e-6 * std::f64::consts::FRAC_PI_4 * 1.2)
            .map(|phi| {
                let ([s], [c]) = lean_sin_cos(&[phi]);
                let (s0, c0) = phi.sin_cos();
                ((s - s0).abs() / f64::EPSILON).max((c - c0).abs() / f64::EPSILON)
            })
            .fold(0.0, f64::max);
        assert!(worst <= 1.0, "{worst} ε from the library's");
    }

    fn control_derivative(p: &BallbotParams, z: &[f64; 4], tau: f64) -> Vector4<f64> {
        let s = p.from_control(z);
        let d = p.derivative(&s, tau);
        let r = p.ball_radius;
        Vector4::new(z[2], z[3], r * (d[2] + d[3]), d[3])
    }

    #[test]
    fn linearisation_matches_finite_differences_of_nonlinear_model() {
        let p = BallbotParams::CMU;
        let (a, b) = p.linearise();
        let h = 1e-6;
        for j in 0..4 {
            let mut zp = [0.0; 4];
            let mut zm = [0.0; 4];
            zp[j] = h;
            zm[j] = -h;
            let col = (control_derivative(&p, &zp, 0.0) - control_derivative(&p, &zm, 0.0)) / (2.0 * h);
            for i in 0..4 {
                assert!(
                    (col[i] - a[(i, j)]).abs() < 1e-5 * (1.0 + a[(i, j)].abs()),
                    "A[{i},{j}]"
                );
            }
        }
        let zero = [0.0; 4];
        let col = (control_derivative(&p, &zero, h) - control_derivative(&p, &zero, -h)) / (2.0 * h);
        for i in 0..4 {
            assert!((col[i] - b[i]).abs() < 1e-5 * (1.0 + b[i].abs()), "B[{i}]");
        }
    }

    #[test]
    fn flat_output_constants_match_design_figures() {
        let p = BallbotParams::CMU;
        assert!(
            (p.flat_length() - 0.986).abs() < 0.005,
            "L_f = {}",
            p.flat_length()
        );
        assert!(
            (p.lean_per_accel() - 0.119).abs() < 0.002,
            "k = {}",
            p.lean_per_accel()
        );
    }

    #[test]
    fn control_coordinates_round_trip() {
        let p = BallbotParams::CMU;
        let s = [1.0, -0.1, 0.3, 0.2];
        let back = p.from_control(&p.to_control(&s));
        for i in 0..4 {
            assert!((back[i] - s[i]).abs() < 1e-12);
        }
    }
}
