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
    /// The scaled-down copies for narrow places.
    #[serde(default)]
    pub narrow: NarrowParams,
}

/// Scaled-down copies of the palette for places where the full-size funnels
/// do not fit (the paper's future work). Copy k, for 1 ≤ k ≤ `scales`, is
/// every primitive but the capture and the bends scaled in space by 2⁻ᵏ and kept in time
/// ([`Primitive::scaled`]): Σ(d/2ᵏ) at 2⁻ᵏ the speeds, with S (and so G and,
/// about, D') scaled by 2⁻ᵏ. Scaling keeps the error dynamics of the
/// linearised loop, so each copy verifies like its original.
///
/// Scales meet at rest, the one trim state they share, and there the
/// gracefully prepares relation joins them both ways: G of scale k is
/// g·2⁻ᵏ S₀ ⊂ 2⁻ᵏ⁻¹ S₀ = S of scale k + 1 for g ≤ 1/2, and G of a finer
/// scale lies in S of every coarser one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NarrowParams {
    /// Scaled copies (0 = the full-size palette only).
    pub scales: u8,
}

impl NarrowParams {
    /// The factor of scale k: 2⁻ᵏ.
    pub fn factor(scale: u8) -> f64 {
        0.5f64.powi(i32::from(scale))
    }
}

impl Default for NarrowParams {
    fn default() -> Self {
        // d = 0.25 m and 0.125 m: the quarter scale's D' (about 5.5 cm)
        // with the robot's 0.25 m fits wherever the robot can stand
        // (clearance ≥ 0.30 m), the half scale's fills the wall bands.
        NarrowParams { scales: 2 }
    }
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
    /// Its narrow scale k: σ and S are 2⁻ᵏ of the full-size policy's (0 =
    /// full size, and every connector).
    #[serde(default)]
    pub scale: u8,
}

impl Policy {
    /// The policy's name (its primitive's), the same at every scale.
    pub fn name(&self) -> &str {
        &self.primitive.name
    }

    /// The name with the scale, for reports and switches: `hold`, `hold/4`.
    pub fn label(&self) -> String {
        match self.scale {
            0 => self.primitive.name.clone(),
            k => format!("{}/{}", self.primitive.name, 1u32 << k),
        }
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

/// The primitive set the narrow scales copy: `params` without the bends
/// (with them the lab's library grows by two thirds, 75,792 policies
/// instead of 45,944 with 3 d bends, for the few routes that bend at speed
/// in a band) and without the fast tier (where a narrow scale is placed
/// there is no room to get up to speed).
fn narrow_set(params: &PrimitiveParams) -> PrimitiveParams {
    PrimitiveParams {
        bend_reach: 0,
        fast_speed: 0.0,
        ..*params
    }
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
        let narrow = unique_up_to_rotation(primitive_set(&params.model, &narrow_set(&params.primitives)));
        let scaled = (1..=params.narrow.scales).flat_map(|scale| {
            narrow
                .iter()
                .filter(|p| p.name != CAPTURE)
                .map(move |p| (scale, p.scaled(NarrowParams::factor(scale))))
        });
        let all: Vec<(u8, Primitive)> = primitives.iter().cloned().map(|p| (0, p)).chain(scaled).collect();
        let policies = all
            .into_par_iter()
            .map(|(scale, primitive)| {
                let shape = if primitive.name == CAPTURE {
                    params.funnel.capture
                } else {
                    params.funnel.standard.scaled(NarrowParams::factor(scale))
                };
                let (funnel, verification) = funnel::verify(&primitive, &closed_loop, &params.funnel, &shape);
                Policy {
                    primitive,
                    law,
                    funnel,
                    verification,
                    scale,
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
            name: p.label(),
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
        let full = p.policies.iter().filter(|x| x.scale == 0).count();
        assert!((50..=100).contains(&full), "{full} full-size policies");
        // Every narrow scale holds every full-size policy but the capture,
        // the bends and the fast tier.
        let scales = usize::from(p.params.narrow.scales);
        assert!(scales >= 1);
        let narrow = unique_up_to_rotation(primitive_set(&p.params.model, &narrow_set(&p.params.primitives)))
            .len()
            - 1;
        assert!(narrow < full - 1);
        assert_eq!(p.policies.len(), full + scales * narrow);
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
        // Within a scale: the holds of two scales are the same primitive.
        for k in 0..=p.params.narrow.scales {
            let of_scale: Vec<Primitive> = p
                .policies
                .iter()
                .filter(|x| x.scale == k)
                .map(|x| x.primitive.clone())
                .collect();
            assert_eq!(
                unique_up_to_rotation(of_scale.clone()).len(),
                of_scale.len(),
                "scale {k}"
            );
        }
        // And the filter does drop a rotated copy.
        let mut with_copy: Vec<Primitive> = p
            .policies
            .iter()
            .filter(|x| x.scale == 0)
            .map(|x| x.primitive.clone())
            .collect();
        let full = with_copy.len();
        let mut rotated = with_copy[5].clone();
        let o = Orientation(1);
        rotated.displacement = o.rotate(rotated.displacement);
        rotated.start_velocity = o.rotate(rotated.start_velocity);
        rotated.end_velocity = o.rotate(rotated.end_velocity);
        with_copy.push(rotated);
        assert_eq!(unique_up_to_rotation(with_copy).len(), full);
    }

    #[test]
    fn each_narrow_policy_is_its_full_size_original_scaled_and_verifies_as_well() {
        let p = palette();
        let model = p.params.model;
        for policy in p.policies.iter().filter(|x| x.scale > 0) {
            let k = NarrowParams::factor(policy.scale);
            let original = p
                .policies
                .iter()
                .find(|x| x.scale == 0 && x.name() == policy.name())
                .expect("a full-size original");
            let (a, b) = (&policy.primitive, &original.primitive);
            assert_eq!(a.duration, b.duration, "{}", policy.label());
            for t in a.sample_times(0.1) {
                let (ra, rb) = (a.reference(&model, t), b.reference(&model, t));
                for i in 0..2 {
                    assert!(
                        (ra[i].pos - k * rb[i].pos).abs() < 1e-9,
                        "{} pos at {t}",
                        policy.label()
                    );
                    assert!(
                        (ra[i].vel - k * rb[i].vel).abs() < 1e-9,
                        "{} vel at {t}",
                        policy.label()
                    );
                    // Lean is k times the original's on the linearised model,
                    // so within a rounding of it on the nonlinear one.
                    assert!(
                        (ra[i].lean - k * rb[i].lean).abs() < 1e-6,
                        "{} lean at {t}",
                        policy.label()
                    );
                }
            }
            assert!(
                policy.verification.verified,
                "{}: {:?}",
                policy.label(),
                policy.verification.reason
            );
            // S is 2⁻ᵏ of the full-size shape (shrunk or not), never larger.
            let full = p.params.funnel.standard;
            assert!(policy.funnel.pos_radius <= k * full.start_pos_radius + 1e-12);
            assert!(policy.funnel.vel_radius <= k * full.start_vel_radius + 1e-12);
            assert!(policy.funnel.outer_pos_radius() <= k * original.funnel.outer_pos_radius() * 1.2);
        }
    }

    #[test]
    fn the_scales_join_at_rest_both_ways_and_one_step_at_a_time_downwards() {
        let p = palette();
        let hold = |k: u8| {
            p.policies
                .iter()
                .find(|x| x.scale == k && x.name() == crate::primitive::HOLD)
                .expect("a hold at every scale")
        };
        for k in 0..p.params.narrow.scales {
            let (coarse, fine) = (hold(k), hold(k + 1));
            assert!(
                crate::graph::prepares_at_trim(p, coarse, fine),
                "hold/{k} ⪰ hold/{}",
                k + 1
            );
            assert!(
                crate::graph::prepares_at_trim(p, fine, coarse),
                "hold/{} ⪰ hold/{k}",
                k + 1
            );
        }
        // Two scales down at once, G is twice S: not a graceful junction.
        if p.params.narrow.scales >= 2 {
            assert!(!crate::graph::prepares_at_trim(p, hold(0), hold(2)));
        }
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
