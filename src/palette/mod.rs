//! The palette Π(Σ): the unique motion policies of the primitive set, each a
//! primitive, a feedback law and a verified funnel (DESIGN §3).
//!
//! Building it is the offline stage: generate Σ(d), drop primitives that are
//! rotations of one already kept (the library places every policy in four
//! orientations), and verify each funnel by closed-loop simulation, in
//! parallel. [`cache`] saves it to a versioned file keyed by a hash of
//! [`PaletteParams`], so a stale file is rebuilt, never silently reused.

pub mod cache;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::feedback::{FeedbackLaw, LqrError, LqrWeights};
use crate::funnel::{self, Funnel, FunnelParams, Verification};
use crate::model::BallbotParams;
use crate::primitive::{primitive_set, Orientation, Primitive, PrimitiveKind, PrimitiveParams, CAPTURE};
use crate::sim::ClosedLoop;

/// Everything a palette is built from; its hash keys the cache.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct PaletteParams {
    /// The robot.
    pub model: BallbotParams,
    /// The primitive set Σ(d).
    pub primitives: PrimitiveParams,
    /// The feedback law's LQR design.
    pub lqr: LqrWeights,
    /// Funnel shape, sizing and verification.
    pub funnel: FunnelParams,
    /// The actuator and the verification integrator.
    pub plant: PlantParams,
}

/// How the closed loop is simulated during verification.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlantParams {
    /// RK4 step (s).
    pub sim_step: f64,
    /// Motor torque limit (N m); the simulated motor saturates there.
    pub torque_limit: f64,
}

impl Default for PlantParams {
    fn default() -> Self {
        PlantParams {
            sim_step: 0.001,
            torque_limit: 40.0,
        }
    }
}

/// A motion policy Φ = (σ(t), feedback law, funnel D(t)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Policy {
    /// The feasible state trajectory σ(t), in the policy's local frame.
    pub primitive: Primitive,
    /// The feedback law.
    pub law: FeedbackLaw,
    /// The verified funnel.
    pub funnel: Funnel,
    /// How the funnel was verified.
    pub verification: Verification,
}

impl Policy {
    /// The policy's name (its primitive's).
    pub fn name(&self) -> &str {
        &self.primitive.name
    }
}

/// The palette: policies in palette order (hold first, then the other trims,
/// then the maneuvers).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Palette {
    /// What it was built from.
    pub params: PaletteParams,
    /// Every unique policy, verified or not.
    pub policies: Vec<Policy>,
}

/// Why a palette could not be built.
#[derive(Debug, thiserror::Error)]
pub enum PaletteError {
    /// The feedback law could not be designed.
    #[error("feedback law: {0}")]
    Lqr(#[from] LqrError),
}

impl Palette {
    /// Build and verify the palette for `params`.
    pub fn build(params: &PaletteParams) -> Result<Palette, PaletteError> {
        let law = FeedbackLaw::lqr(&params.model, &params.lqr)?;
        let closed_loop = ClosedLoop {
            model: params.model,
            law,
            sim_step: params.plant.sim_step,
            torque_limit: params.plant.torque_limit,
        };
        let primitives = unique_up_to_rotation(primitive_set(&params.model, &params.primitives));
        let policies = primitives
            .into_par_iter()
            .map(|primitive| {
                let shape = if primitive.name == CAPTURE {
                    &params.funnel.capture
                } else {
                    &params.funnel.standard
                };
                let (funnel, verification) = funnel::verify(&primitive, &closed_loop, &params.funnel, shape);
                Policy {
                    primitive,
                    law,
                    funnel,
                    verification,
                }
            })
            .collect();
        Ok(Palette {
            params: *params,
            policies,
        })
    }

    /// The closed loop the palette was verified with.
    pub fn closed_loop(&self) -> ClosedLoop {
        ClosedLoop {
            model: self.params.model,
            law: self.policies[0].law,
            sim_step: self.params.plant.sim_step,
            torque_limit: self.params.plant.torque_limit,
        }
    }

    /// The distinct trim velocities at which policies start or end, in all
    /// four orientations: the velocity half of every trim state.
    pub fn trim_velocities(&self) -> Vec<[f64; 2]> {
        let mut out: Vec<[f64; 2]> = Vec::new();
        for p in &self.policies {
            for o in Orientation::ALL {
                for v in [
                    o.rotate(p.primitive.start_velocity),
                    o.rotate(p.primitive.end_velocity),
                ] {
                    if !out.iter().any(|w| same(*w, v)) {
                        out.push(v);
                    }
                }
            }
        }
        out
    }

    /// The index of `v` in `velocities` (as from [`Palette::trim_velocities`]).
    pub fn trim_velocity_index(velocities: &[[f64; 2]], v: [f64; 2]) -> Option<usize> {
        velocities.iter().position(|w| same(*w, v))
    }

    /// A policy by name.
    pub fn get(&self, name: &str) -> Option<&Policy> {
        self.policies.iter().find(|p| p.name() == name)
    }

    /// One summary row per policy, for reports.
    pub fn summaries(&self) -> Vec<PolicySummary> {
        self.policies
            .iter()
            .map(|p| PolicySummary::of(p, &self.params.model))
            .collect()
    }
}

/// Keep the first of every set of primitives that are rotations of each other.
fn unique_up_to_rotation(set: Vec<Primitive>) -> Vec<Primitive> {
    let mut kept: Vec<Primitive> = Vec::with_capacity(set.len());
    for p in set {
        let duplicate = kept.iter().any(|k| {
            Orientation::ALL.iter().any(|o| {
                same(o.rotate(k.displacement), p.displacement)
                    && same(o.rotate(k.start_velocity), p.start_velocity)
                    && same(o.rotate(k.end_velocity), p.end_velocity)
                    && (k.duration - p.duration).abs() < 1e-9
            })
        });
        if !duplicate {
            kept.push(p);
        }
    }
    kept
}

fn same(a: [f64; 2], b: [f64; 2]) -> bool {
    (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9
}

/// A palette row as `navd palette` reports it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicySummary {
    /// Policy name.
    pub name: String,
    /// "trim" or "maneuver".
    pub kind: PrimitiveKind,
    /// Net motion along x (m).
    pub dx: f64,
    /// Net motion along y (m).
    pub dy: f64,
    /// Duration t_f (s).
    pub duration_s: f64,
    /// Trim velocity at the start [vx, vy] (m/s).
    pub start_velocity: [f64; 2],
    /// Trim velocity at the end [vx, vy] (m/s).
    pub end_velocity: [f64; 2],
    /// Peak lean of the reference (deg).
    pub max_lean_deg: f64,
    /// Peak feed-forward torque of the reference (N m).
    pub max_torque_nm: f64,
    /// Whether the funnel verified.
    pub verified: bool,
    /// Closed-loop simulations behind the verdict.
    pub verified_samples: usize,
    /// ρ_p of S (m).
    pub start_pos_radius_m: f64,
    /// ρ_v of S (m/s).
    pub start_vel_radius_mps: f64,
    /// Position radius of G (m).
    pub goal_pos_radius_m: f64,
    /// Velocity radius of G (m/s).
    pub goal_vel_radius_mps: f64,
    /// Largest position radius of D' (m).
    pub outer_pos_radius_m: f64,
    /// Peak closed-loop lean over the verification set (deg).
    pub closed_loop_lean_deg: f64,
    /// Peak closed-loop torque over the verification set (N m).
    pub closed_loop_torque_nm: f64,
    /// Why it was shrunk or rejected.
    pub reason: Option<String>,
}

impl PolicySummary {
    fn of(p: &Policy, model: &BallbotParams) -> Self {
        let (f, pr, v) = (&p.funnel, &p.primitive, &p.verification);
        PolicySummary {
            name: pr.name.clone(),
            kind: pr.kind,
            dx: pr.displacement[0],
            dy: pr.displacement[1],
            duration_s: pr.duration,
            start_velocity: pr.start_velocity,
            end_velocity: pr.end_velocity,
            max_lean_deg: pr.peak_lean(model).to_degrees(),
            max_torque_nm: pr.peak_torque(model),
            verified: v.verified,
            verified_samples: v.samples,
            start_pos_radius_m: f.pos_radius,
            start_vel_radius_mps: f.vel_radius,
            goal_pos_radius_m: f.pos_radius * f.goal_ratio,
            goal_vel_radius_mps: f.vel_radius * f.goal_ratio,
            outer_pos_radius_m: f.outer_pos_radius(),
            closed_loop_lean_deg: v.peak_lean_deg,
            closed_loop_torque_nm: v.peak_torque,
            reason: v.reason.clone(),
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::sync::OnceLock;

    use super::*;

    /// The default palette, built once for all tests of the crate.
    pub(crate) fn palette() -> &'static Palette {
        static PALETTE: OnceLock<Palette> = OnceLock::new();
        PALETTE.get_or_init(|| Palette::build(&PaletteParams::default()).unwrap())
    }

    #[test]
    fn default_palette_is_fully_verified_within_lean_limits() {
        let p = palette();
        assert!(
            (30..=60).contains(&p.policies.len()),
            "{} policies",
            p.policies.len()
        );
        for row in p.summaries() {
            assert!(row.verified, "{}: {:?}", row.name, row.reason);
            assert!(row.max_lean_deg <= 8.0, "{}: {:.2}°", row.name, row.max_lean_deg);
            assert!(row.closed_loop_lean_deg <= p.params.funnel.lean_limit_deg);
            let (surface, interior) = p.params.funnel.verify_samples;
            assert!(surface >= 64 && interior > 0);
            assert!(row.verified_samples >= surface + interior);
            assert!(row.goal_pos_radius_m < row.start_pos_radius_m);
            assert!(row.outer_pos_radius_m >= row.start_pos_radius_m);
        }
    }

    #[test]
    fn palette_holds_no_two_policies_that_are_rotations_of_each_other() {
        let p = palette();
        let unique = unique_up_to_rotation(p.policies.iter().map(|x| x.primitive.clone()).collect());
        assert_eq!(unique.len(), p.policies.len());
        // And the filter does drop a rotated copy.
        let mut with_copy: Vec<Primitive> = p.policies.iter().map(|x| x.primitive.clone()).collect();
        let mut rotated = with_copy[5].clone();
        let o = Orientation(1);
        rotated.displacement = o.rotate(rotated.displacement);
        rotated.start_velocity = o.rotate(rotated.start_velocity);
        rotated.end_velocity = o.rotate(rotated.end_velocity);
        with_copy.push(rotated);
        assert_eq!(unique_up_to_rotation(with_copy).len(), p.policies.len());
    }

    #[test]
    fn a_policy_too_short_to_converge_fails_verification_with_a_reason() {
        let p = palette();
        let cl = p.closed_loop();
        let model = p.params.model;
        // A 1 s cruise: the loop cannot halve the funnel norm in that time.
        let short = Primitive::between_trims(
            "cruise_1s",
            PrimitiveKind::Trim,
            [0.5, 0.0],
            [0.5, 0.0],
            [0.5, 0.0],
            1.0,
        );
        let (_, v) = funnel::verify(&short, &cl, &p.params.funnel, &p.params.funnel.standard);
        assert!(!v.verified);
        let reason = v.reason.unwrap();
        assert!(
            reason.contains("rejected") && reason.contains("outside G"),
            "{reason}"
        );
        assert!(short.peak_lean(&model) == 0.0);
    }

    #[test]
    fn verification_is_deterministic() {
        let p = palette();
        let cl = p.closed_loop();
        let policy = p.get("turn90_left_wide").unwrap();
        let (f, v) = funnel::verify(
            &policy.primitive,
            &cl,
            &p.params.funnel,
            &p.params.funnel.standard,
        );
        assert_eq!(f, policy.funnel);
        assert_eq!(v, policy.verification);
    }

    #[test]
    fn verified_funnels_hold_fresh_start_states_from_another_seed() {
        // Independent of the sets that sized and verified D': new start states
        // in S must stay in D'(t) and end in G.
        let p = palette();
        let cl = p.closed_loop();
        let mut params = p.params.funnel;
        params.seed ^= 0xdead_beef;
        for name in ["move_2_1", "turn45_left", "u_turn_left"] {
            let policy = p.get(name).unwrap();
            let (_, v) = funnel::verify(&policy.primitive, &cl, &params, &params.standard);
            assert!(v.verified, "{name}: {:?}", v.reason);
        }
    }
}
