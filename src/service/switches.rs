//! Library nodes as policy switches on the wire.
//!
//! A switch is self-contained (DESIGN §6): its reference, feedback law and
//! funnel travel with it. All three depend only on the palette policy and
//! its orientation, with the reference's positions relative to where the
//! policy starts, so the [`SwitchEncoder`] encodes each such body once when
//! the library is loaded. A switch is then a short header spliced before
//! those bytes: a re-capture costs a copy, not the encoding of hundreds of
//! reference samples, which is what keeps navd's share of the pose → switch
//! latency small.

use gracenav_proto::{
    encode_switch, AxisReference, EncodedBody, Feedback, Funnel, ProtoError, Radii, Reference,
    ReferencePoint, RobotId, SwitchHeader, SwitchId, SwitchPayload, SwitchStart, TaskId, TubeSample,
};
use rayon::prelude::*;

use crate::library::Library;
use crate::palette::Policy;
use crate::primitive::Orientation;
use crate::supervisor::{StartWhen, Step};

/// The encoded bodies of every (palette policy, orientation) the library uses.
#[derive(Debug)]
pub struct SwitchEncoder {
    /// Indexed by `palette × 4 + orientation`.
    bodies: Vec<Option<EncodedBody>>,
    period: f64,
}

impl SwitchEncoder {
    /// Encode, in parallel, the body of every (palette policy, orientation)
    /// placed in `library`, with reference samples `period` apart.
    pub fn new(library: &Library, period: f64) -> Result<SwitchEncoder, ProtoError> {
        let slots = library.palette.policies.len() * Orientation::ALL.len();
        let mut representative = vec![None; slots];
        for (id, placed) in library.placements().enumerate() {
            representative[slot(placed.palette, placed.orientation)].get_or_insert(id as u32);
        }
        let bodies = representative
            .into_par_iter()
            .map(|node| {
                node.map(|n| {
                    let origin = library.placed(n).origin;
                    body(library.policy(n), |t| library.reference(n, t), origin, period)
                })
                .transpose()
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(SwitchEncoder { bodies, period })
    }

    /// Spacing of the reference samples (s).
    pub fn period(&self) -> f64 {
        self.period
    }

    /// Bytes held by the encoded bodies.
    pub fn bytes(&self) -> usize {
        self.bodies.iter().flatten().map(EncodedBody::len).sum()
    }

    /// The payload of switch `id` for `robot` running `step`: a library
    /// node's body is spliced from the encoded ones, a connector's (made
    /// for this robot alone) is encoded here.
    pub fn encode(
        &self,
        library: &Library,
        robot: &RobotId,
        task: &TaskId,
        id: SwitchId,
        step: &Step,
        when: StartWhen,
    ) -> Result<SwitchPayload, ProtoError> {
        let start = match when {
            StartWhen::Now => SwitchStart::Now,
            StartWhen::After(n) => SwitchStart::After(SwitchId(n)),
        };
        match step {
            Step::Node(node) => {
                let placed = library.placed(*node);
                let body = self.bodies[slot(placed.palette, placed.orientation)]
                    .as_ref()
                    .expect("every placed (policy, orientation) has a body");
                let label = library.policy(*node).label();
                let header = SwitchHeader {
                    robot,
                    switch: id,
                    task,
                    policy: &label,
                    start,
                    origin: placed.origin,
                };
                encode_switch(&header, body)
            }
            Step::Connector(c) => {
                let model = library.palette.params.model;
                let body = body(&c.policy, |t| c.reference(&model, t), c.origin, self.period)?;
                let header = SwitchHeader {
                    robot,
                    switch: id,
                    task,
                    policy: c.policy.name(),
                    start,
                    origin: c.origin,
                };
                encode_switch(&header, &body)
            }
        }
    }
}

fn slot(palette: u16, orientation: Orientation) -> usize {
    palette as usize * Orientation::ALL.len()
        + Orientation::ALL
            .iter()
            .position(|&o| o == orientation)
            .unwrap_or(0)
}

/// A policy's body: its world reference (`reference`) sampled every
/// `period` over [0, duration] (the last sample exactly at the duration),
/// positions relative to `origin`, where it starts; its feedback law; its
/// funnel with the outer tube at the funnel's own sample step.
fn body(
    policy: &Policy,
    reference: impl Fn(f64) -> [crate::primitive::AxisReference; 2],
    origin: [f64; 2],
    period: f64,
) -> Result<EncodedBody, ProtoError> {
    let duration = policy.primitive.duration;
    // The tolerance keeps a duration that is a whole number of periods from
    // getting a second, nearly coincident last sample.
    let intervals = ((duration / period) - 1e-9).ceil().max(1.0) as usize;
    let samples = (0..intervals)
        .map(|k| k as f64 * period)
        .chain(std::iter::once(duration))
        .map(|t| {
            let r = reference(t);
            let axis = |i: usize| AxisReference {
                pos: r[i].pos - origin[i],
                vel: r[i].vel,
                acc: r[i].acc,
                jerk: r[i].jerk,
                lean: r[i].lean,
                lean_rate: r[i].lean_rate,
                torque: r[i].torque,
            };
            ReferencePoint {
                t,
                x: axis(0),
                y: axis(1),
            }
        })
        .collect();
    let f = &policy.funnel;
    let outer = f
        .outer
        .iter()
        .enumerate()
        .map(|(k, r)| TubeSample {
            t: k as f64 * f.step,
            pos: r[0],
            vel: r[1],
        })
        .collect();
    EncodedBody::new(
        duration,
        &Reference { period, samples },
        &Feedback {
            gains: policy.law.gains,
            period: policy.law.period,
        },
        &Funnel {
            start: Radii {
                pos: f.pos_radius,
                vel: f.vel_radius,
            },
            goal_ratio: f.goal_ratio,
            outer,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::library::tests::lab_library;
    use gracenav_proto::{decode, PolicySwitch};

    fn switch_of(encoder: &SwitchEncoder, node: u32) -> PolicySwitch {
        let (robot, task) = (RobotId::new("bb1").unwrap(), TaskId::new("t1").unwrap());
        let bytes = encoder
            .encode(
                lab_library(),
                &robot,
                &task,
                SwitchId(7),
                &Step::Node(node),
                StartWhen::After(6),
            )
            .unwrap();
        decode(&bytes.to_vec()).unwrap()
    }

    #[test]
    fn a_switch_carries_its_nodes_world_reference_from_its_origin() {
        let lib = lab_library();
        let encoder = SwitchEncoder::new(lib, 0.01).unwrap();
        // Nodes that share a body but stand elsewhere, in every orientation.
        for node in (0..lib.len() as u32).step_by(97) {
            let s = switch_of(&encoder, node);
            assert_eq!(s.policy, lib.policy(node).label());
            assert_eq!(s.start, SwitchStart::After(SwitchId(6)));
            assert_eq!(s.duration, lib.policy(node).primitive.duration);
            let last = s.reference.samples.last().unwrap();
            assert_eq!(last.t, s.duration);
            for p in [
                &s.reference.samples[0],
                &s.reference.samples[17 % s.reference.samples.len()],
                last,
            ] {
                let want = lib.reference(node, p.t);
                let got = [s.origin[0] + p.x.pos, s.origin[1] + p.y.pos];
                for i in 0..2 {
                    assert!(
                        (got[i] - want[i].pos).abs() < 1e-6,
                        "node {node} t {}: {got:?}",
                        p.t
                    );
                }
                assert!((p.x.vel - want[0].vel).abs() < 1e-6 && (p.y.lean - want[1].lean).abs() < 1e-6);
            }
            assert_eq!(s.funnel.goal_ratio, lib.policy(node).funnel.goal_ratio);
        }
    }

    #[test]
    fn an_executor_interpolating_the_default_samples_stays_within_a_millimetre() {
        use crate::executor::{Plan, SwitchPlan};
        let lib = lab_library();
        let period = crate::service::ServiceConfig::default().reference_period;
        let encoder = SwitchEncoder::new(lib, period).unwrap();
        let mut worst: f64 = 0.0;
        for node in (0..lib.len() as u32).step_by(13) {
            let plan = SwitchPlan::from_switch(&switch_of(&encoder, node));
            let t_f = lib.policy(node).primitive.duration;
            for k in 0..(t_f / 0.007) as usize {
                let t = k as f64 * 0.007;
                let (got, want) = (plan.reference(t), lib.reference(node, t));
                for i in 0..2 {
                    worst = worst.max((got[i].pos - want[i].pos).abs());
                }
            }
        }
        eprintln!(
            "worst position error between {period} s samples: {:.3} mm",
            worst * 1e3
        );
        assert!(worst < 1e-3, "{worst}");
    }

    #[test]
    fn every_placed_policy_can_be_encoded() {
        let lib = lab_library();
        let encoder = SwitchEncoder::new(lib, 0.01).unwrap();
        let (robot, task) = (RobotId::new("bb1").unwrap(), TaskId::new("t1").unwrap());
        for node in 0..lib.len() as u32 {
            assert!(encoder
                .encode(lib, &robot, &task, SwitchId(1), &Step::Node(node), StartWhen::Now)
                .is_ok());
        }
        assert!(encoder.bytes() > 0);
    }
}
