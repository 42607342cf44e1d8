//! The feedback law of a motion policy (the paper's Fig. 2): the primitive's
//! reference lean and feed-forward torque, plus state feedback that steers the
//! ball position through the lean.
//!
//! ```text
//! τ = τ_ref(t) + K (z_ref(t) − z),   z = [x, φ, ẋ, φ̇]
//! ```
//!
//! `K` is the discrete-time LQR gain of the linearised model sampled with a
//! zero-order hold at the control period (the robot runs the law at 500 Hz),
//! from the discrete algebraic Riccati equation solved by structure-preserving
//! doubling. One gain serves every policy, so at every trim condition the gains
//! equal the steady-state gains and policies that meet at a trim state give a
//! continuous control (condition (iii) of gracefully prepares).

use nalgebra::{Matrix1, Matrix4, Matrix5, RowVector4, Vector4};
use serde::{Deserialize, Serialize};

use crate::model::BallbotParams;
use crate::primitive::AxisReference;

/// LQR weights on `z = [x, φ, ẋ, φ̇]` and on `τ`, and the control period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LqrWeights {
    /// Diagonal of Q.
    pub state: [f64; 4],
    /// R.
    pub torque: f64,
    /// Control period (s).
    pub period: f64,
}

impl Default for LqrWeights {
    /// DESIGN §3's starting point was Q = diag(100, 10, 10, 1), R = 1. With it
    /// (and with 400, 10, 40, 1) every policy shorter than about 2 s failed
    /// verification: the funnel norm did not halve by t_f. Position and
    /// velocity weights 20× higher verify all policies down to 1.6 s with
    /// closed-loop leans under 10°; 5× higher again barely speeds the loop
    /// but widens D' (the ball first moves against a correction: the model is
    /// non-minimum phase). `navd palette` shows the result.
    fn default() -> Self {
        LqrWeights {
            state: [2000.0, 10.0, 200.0, 1.0],
            torque: 1.0,
            period: 0.002,
        }
    }
}

/// Why a gain could not be designed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LqrError {
    /// The doubling iteration hit a singular matrix or did not converge.
    #[error("the Riccati iteration did not converge after {0} doublings")]
    NoConvergence(usize),
    /// A weight was negative, zero where it must be positive, or not finite.
    #[error("LQR weights must be finite, Q ⪰ 0 and R > 0 (got {0:?})")]
    BadWeights(LqrWeights),
}

/// The sampled-data linear model `z⁺ = A_d z + B_d τ` over one control period:
/// `exp([[A, B], [0, 0]] h) = [[A_d, B_d], [0, 1]]`.
pub fn discretise(a: &Matrix4<f64>, b: &Vector4<f64>, h: f64) -> (Matrix4<f64>, Vector4<f64>) {
    let mut aug = Matrix5::<f64>::zeros();
    aug.fixed_view_mut::<4, 4>(0, 0).copy_from(&(a * h));
    aug.fixed_view_mut::<4, 1>(0, 4).copy_from(&(b * h));
    let e = aug.exp();
    (
        e.fixed_view::<4, 4>(0, 0).into(),
        e.fixed_view::<4, 1>(0, 4).into(),
    )
}

/// The stabilising solution P of the discrete algebraic Riccati equation
/// `P = AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q`, by the structure-preserving
/// doubling algorithm (quadratic convergence; Chu, Fan, Lin 2005):
///
/// ```text
/// A₀ = A, G₀ = B R⁻¹ Bᵀ, H₀ = Q
/// W = (I + G H)⁻¹;  A ← A W A;  G ← G + A W G Aᵀ;  H ← H + Aᵀ H W A   → H → P
/// ```
pub fn solve_dare(a: &Matrix4<f64>, b: &Vector4<f64>, q: &Matrix4<f64>, r: f64) -> Option<Matrix4<f64>> {
    let (mut ak, mut gk, mut hk) = (*a, b * b.transpose() / r, *q);
    for _ in 0..MAX_DOUBLINGS {
        let w = (Matrix4::identity() + gk * hk).try_inverse()?;
        let a_next = ak * w * ak;
        let g_next = gk + ak * w * gk * ak.transpose();
        let h_next = hk + ak.transpose() * hk * w * ak;
        let change = (h_next - hk).norm() / h_next.norm().max(1.0);
        (ak, gk, hk) = (a_next, g_next, h_next);
        if change < 1e-13 {
            return Some((hk + hk.transpose()) / 2.0);
        }
    }
    None
}

const MAX_DOUBLINGS: usize = 64;

/// The state-feedback part of a policy's feedback law.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FeedbackLaw {
    /// Gain K on `z_ref − z`, z = [x, φ, ẋ, φ̇] (N m per unit state).
    pub gains: [f64; 4],
    /// Control period (s): the torque is held between updates.
    pub period: f64,
}

impl FeedbackLaw {
    /// The discrete LQR for `model` with `weights`:
    /// `K = (R + B_dᵀ P B_d)⁻¹ B_dᵀ P A_d`.
    pub fn lqr(model: &BallbotParams, weights: &LqrWeights) -> Result<Self, LqrError> {
        let ok = weights.state.iter().all(|w| w.is_finite() && *w >= 0.0)
            && weights.torque.is_finite()
            && weights.torque > 0.0
            && weights.period.is_finite()
            && weights.period > 0.0;
        if !ok {
            return Err(LqrError::BadWeights(*weights));
        }
        let (a, b) = model.linearise();
        let (ad, bd) = discretise(&a, &b, weights.period);
        let q = Matrix4::from_diagonal(&Vector4::from(weights.state));
        let p = solve_dare(&ad, &bd, &q, weights.torque).ok_or(LqrError::NoConvergence(MAX_DOUBLINGS))?;
        let denom = Matrix1::new(weights.torque) + bd.transpose() * p * bd;
        let k: RowVector4<f64> = (bd.transpose() * p * ad) / denom[(0, 0)];
        Ok(FeedbackLaw {
            gains: [k[0], k[1], k[2], k[3]],
            period: weights.period,
        })
    }

    /// The torque command `τ = τ_ref + K (z_ref − z)` for control state `z`.
    #[inline]
    pub fn torque(&self, reference: &AxisReference, z: &[f64; 4]) -> f64 {
        let r = reference.control_state();
        reference.torque + (0..4).map(|i| self.gains[i] * (r[i] - z[i])).sum::<f64>()
    }

    /// Eigenvalues' largest modulus of the sampled closed loop `A_d − B_d K`
    /// (< 1 means stable).
    pub fn closed_loop_spectral_radius(&self, model: &BallbotParams) -> f64 {
        let (a, b) = model.linearise();
        let (ad, bd) = discretise(&a, &b, self.period);
        let k = RowVector4::from(self.gains);
        (ad - bd * k)
            .complex_eigenvalues()
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn riccati_solution_satisfies_the_equation() {
        let model = BallbotParams::CMU;
        let w = LqrWeights::default();
        let (a, b) = model.linearise();
        let (ad, bd) = discretise(&a, &b, w.period);
        let q = Matrix4::from_diagonal(&Vector4::from(w.state));
        let p = solve_dare(&ad, &bd, &q, w.torque).unwrap();
        let pb = p * bd;
        let gain_term = pb * pb.transpose() * ad / (w.torque + (bd.transpose() * pb)[(0, 0)]);
        let residual = ad.transpose() * p * ad - ad.transpose() * gain_term + q - p;
        assert!(residual.norm() < 1e-6 * p.norm(), "residual {}", residual.norm());
        assert!(
            p.symmetric_eigenvalues().min() > 0.0,
            "P must be positive definite"
        );
    }

    #[test]
    fn lqr_stabilises_the_linearised_model() {
        let model = BallbotParams::CMU;
        let law = FeedbackLaw::lqr(&model, &LqrWeights::default()).unwrap();
        let rho = law.closed_loop_spectral_radius(&model);
        assert!(rho < 1.0, "spectral radius {rho}");
        // Open loop the body falls over: the loop really has work to do.
        let (a, b) = model.linearise();
        let (ad, _) = discretise(&a, &b, law.period);
        let open = ad
            .complex_eigenvalues()
            .iter()
            .map(|e| e.norm())
            .fold(0.0, f64::max);
        assert!(open > 1.0);
    }

    #[test]
    fn discretisation_matches_integration_of_the_continuous_model() {
        let model = BallbotParams::CMU;
        let (a, b) = model.linearise();
        let (ad, bd) = discretise(&a, &b, 0.002);
        let z0 = Vector4::new(0.1, 0.02, -0.05, 0.1);
        let tau = 1.5;
        // Euler with tiny steps on the continuous model.
        let mut z = z0;
        for _ in 0..20_000 {
            z += (a * z + b * tau) * 1e-7;
        }
        assert!((z - (ad * z0 + bd * tau)).norm() < 1e-7);
    }

    #[test]
    fn bad_weights_are_rejected() {
        let model = BallbotParams::CMU;
        let w = LqrWeights {
            torque: 0.0,
            ..LqrWeights::default()
        };
        assert_eq!(FeedbackLaw::lqr(&model, &w), Err(LqrError::BadWeights(w)));
    }
}
