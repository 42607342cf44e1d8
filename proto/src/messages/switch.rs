//! What the executor follows: whole motion policies on
//! `{p}/robot/{id}/switch`, or their samples one by one on
//! `{p}/robot/{id}/reference`.
//!
//! A switch is self-contained (DESIGN §6): reference, feedback law and funnel
//! travel with it, so an executor needs no copy of navd's library, only this
//! message and its own state estimate.

use std::fmt;

use bytes::Bytes;
use schemars::JsonSchema;
use serde::de::{self, Deserializer, Visitor};
use serde::{Deserialize, Serialize};

use crate::codec::{cannot_encode, check_finite, Message};
use crate::error::ProtoError;
use crate::ids::{RobotId, SwitchId, TaskId};
use crate::messages::open_variants;
use crate::validate::{at_most, ensure, increasing_times, positive, Limits, Validate};

/// navd → executor: run this motion policy.
///
/// The executor follows `reference` with the feedback law from `start` for
/// `duration` seconds. If no next switch is due when `duration` ends, it holds
/// the last sample's position at rest and reports no `executing` switch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PolicySwitch {
    /// The robot that is to run it.
    pub robot: RobotId,
    /// This switch's id (counts up per robot).
    pub switch: SwitchId,
    /// The task it serves.
    pub task: TaskId,
    /// The policy's name in navd's library, for logs and plots.
    pub policy: String,
    /// When to start.
    pub start: SwitchStart,
    /// Where the policy starts in the map frame, σ(0)'s position (m): the
    /// reference's positions are relative to it.
    pub origin: [f64; 2],
    /// The policy's length t_f (s).
    pub duration: f64,
    /// The reference trajectory σ(t), t ∈ [0, duration], in map-frame axes,
    /// its positions relative to `origin`.
    pub reference: Reference,
    /// The state feedback on top of the reference.
    pub feedback: Feedback,
    /// The verified domains around the reference.
    pub funnel: Funnel,
}

/// When a switch takes effect: `"now"` or `{"after": N}`. Unknown fields
/// beside `after` are ignored, as everywhere in the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(transform = open_variants)]
pub enum SwitchStart {
    /// On receipt, abandoning whatever runs (navd re-captured the robot).
    Now,
    /// When switch N's `duration` ends; sent ahead so a nominal run never
    /// waits on the network. Dropped if switch N is not running then.
    After(SwitchId),
}

impl<'de> Deserialize<'de> for SwitchStart {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        /// `{"after": N, …}`: serde's own enum decoding would refuse any
        /// field beside `after`.
        #[derive(Deserialize)]
        struct After {
            after: SwitchId,
        }

        struct StartVisitor;

        impl<'de> Visitor<'de> for StartVisitor {
            type Value = SwitchStart;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("\"now\" or {\"after\": a switch id}")
            }

            fn visit_str<E: de::Error>(self, s: &str) -> Result<SwitchStart, E> {
                match s {
                    "now" => Ok(SwitchStart::Now),
                    _ => Err(E::unknown_variant(s, &["now", "after"])),
                }
            }

            fn visit_map<A: de::MapAccess<'de>>(self, map: A) -> Result<SwitchStart, A::Error> {
                let After { after } = After::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(SwitchStart::After(after))
            }
        }

        d.deserialize_any(StartVisitor)
    }
}

/// The reference, sampled at a fixed period from t = 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Reference {
    /// Spacing of the samples (s); interpolate linearly in between.
    pub period: f64,
    /// The samples, times increasing from 0.
    pub samples: Vec<ReferencePoint>,
}

/// The reference of both axes at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ReferencePoint {
    /// Time since the switch started (s).
    pub t: f64,
    /// The x axis.
    pub x: AxisReference,
    /// The y axis.
    pub y: AxisReference,
}

/// One axis's reference: a state of the planar ballbot model (DESIGN §2)
/// consistent with its dynamics, plus the feed-forward torque.
///
/// Written with single precision (about 7 significant digits: 0.1 µm on a
/// position relative to a switch's origin), which halves a switch's size
/// against full precision and is far below what a robot can track.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct AxisReference {
    /// Ball position (m): relative to the switch's `origin` in a
    /// [`PolicySwitch`], in the map frame in a [`ReferenceSample`].
    #[serde(serialize_with = "single")]
    pub pos: f64,
    /// Ball velocity (m/s).
    #[serde(serialize_with = "single")]
    pub vel: f64,
    /// Ball acceleration (m/s²).
    #[serde(serialize_with = "single")]
    pub acc: f64,
    /// Ball jerk (m/s³).
    #[serde(serialize_with = "single")]
    pub jerk: f64,
    /// Body lean φ, positive towards +axis (rad).
    #[serde(serialize_with = "single")]
    pub lean: f64,
    /// Lean rate φ̇ (rad/s).
    #[serde(serialize_with = "single")]
    pub lean_rate: f64,
    /// Feed-forward motor torque τ (N m).
    #[serde(serialize_with = "single")]
    pub torque: f64,
}

/// `v` written as the shortest decimal that reads back as the same `f32`.
fn single<S: serde::Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f32(*v as f32)
}

/// The members of a [`PolicySwitch`] that depend only on the policy and its
/// orientation, not on where it is placed or for whom: encoded once and
/// reused for every switch to such a policy ([`encode_switch`]), so that a
/// re-capture costs a copy of bytes, not an encoding of a hundred kilobytes.
/// Shared, not copied, by every [`SwitchPayload`] made of it.
#[derive(Debug, Clone, PartialEq)]
pub struct EncodedBody(Bytes);

#[derive(Serialize)]
struct Body<'a> {
    duration: f64,
    reference: &'a Reference,
    feedback: &'a Feedback,
    funnel: &'a Funnel,
}

impl EncodedBody {
    /// Encode `duration`, `reference`, `feedback` and `funnel` (reference
    /// positions relative to the policy's start).
    pub fn new(
        duration: f64,
        reference: &Reference,
        feedback: &Feedback,
        funnel: &Funnel,
    ) -> Result<EncodedBody, ProtoError> {
        let body = Body {
            duration,
            reference,
            feedback,
            funnel,
        };
        check_finite(&body)?;
        let bytes = serde_json::to_vec(&body).map_err(cannot_encode)?;
        // The members and the closing brace: `{…}` → `…}`, to follow the
        // header's members.
        Ok(EncodedBody(Bytes::from(bytes).slice(1..)))
    }

    /// Its size (bytes).
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Whether it is empty (never, for a body built by [`EncodedBody::new`]).
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// The members of a [`PolicySwitch`] that change from switch to switch.
#[derive(Debug, Clone, Serialize)]
pub struct SwitchHeader<'a> {
    /// The robot that is to run it.
    pub robot: &'a RobotId,
    /// This switch's id.
    pub switch: SwitchId,
    /// The task it serves.
    pub task: &'a TaskId,
    /// The policy's name.
    pub policy: &'a str,
    /// When to start.
    pub start: SwitchStart,
    /// Where the policy starts in the map frame (m).
    pub origin: [f64; 2],
}

/// A [`PolicySwitch`] payload in two parts, `head` then `body`: the same
/// bytes a client decodes as one. The body is shared with the
/// [`EncodedBody`] it came from, so a sender that can send the parts as
/// they are (a Zenoh payload of two slices) copies only the head.
#[derive(Debug, Clone, PartialEq)]
pub struct SwitchPayload {
    /// `{"schema":2,` and the header's members, then `,`.
    pub head: Vec<u8>,
    /// The body's members and the closing `}`.
    pub body: Bytes,
}

impl SwitchPayload {
    /// The whole payload in one buffer.
    pub fn to_vec(&self) -> Vec<u8> {
        [self.head.as_slice(), &self.body].concat()
    }

    /// Its size (bytes).
    pub fn len(&self) -> usize {
        self.head.len() + self.body.len()
    }

    /// Whether it is empty (never, for a payload of [`encode_switch`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The payload of the [`PolicySwitch`] made of `header` and `body`, written
/// without re-encoding or copying `body`.
pub fn encode_switch(header: &SwitchHeader<'_>, body: &EncodedBody) -> Result<SwitchPayload, ProtoError> {
    check_finite(header)?;
    #[derive(Serialize)]
    struct Versioned<'a> {
        schema: u64,
        #[serde(flatten)]
        header: &'a SwitchHeader<'a>,
    }
    let head = Versioned {
        schema: crate::SCHEMA_VERSION,
        header,
    };
    let mut bytes = serde_json::to_vec(&head).map_err(cannot_encode)?;
    // `{…}` → `{…,`: the body's members follow.
    bytes.pop();
    bytes.push(b',');
    Ok(SwitchPayload {
        head: bytes,
        body: body.0.clone(),
    })
}

/// The state feedback of a policy, the same for both axes:
/// `τ = τ_ref + Σ gains[i] · (z_ref[i] − z[i])` with `z = [x, φ, ẋ, φ̇]` of
/// the axis, recomputed every `period` and held in between.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Feedback {
    /// The gains on `[x, φ, ẋ, φ̇]` (N m/m, N m/rad, N m s/m, N m s/rad).
    pub gains: [f64; 4],
    /// Control period (s): 0.002 on the ballbot.
    pub period: f64,
}

/// A policy's funnel over the position state error `e = s − σ(t)`,
/// `s = [x, y, ẋ, ẏ]`, with `e_p` its position and `e_v` its velocity part:
///
/// - start domain S: `|e_p|²/pos² + |e_v|²/vel² ≤ 1` with the `start` radii;
/// - goal domain G = `goal_ratio` · S;
/// - outer tube D'(t): `|e_p|²/pos(t)² + |e_v|²/vel(t)² ≤ 1`, radii
///   interpolated linearly between `outer` samples.
///
/// Leaving D'(t) is a domain exit: navd re-captures the robot with another policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Funnel {
    /// Radii of the start domain S.
    pub start: Radii,
    /// Scale of the goal domain G relative to S, in (0, 1].
    pub goal_ratio: f64,
    /// Samples of the outer tube D'(t), times increasing from 0.
    pub outer: Vec<TubeSample>,
}

/// Radii of an ellipsoidal domain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Radii {
    /// Position radius (m).
    pub pos: f64,
    /// Velocity radius (m/s).
    pub vel: f64,
}

/// The outer tube's radii at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TubeSample {
    /// Time since the switch started (s).
    pub t: f64,
    /// Position radius (m).
    pub pos: f64,
    /// Velocity radius (m/s).
    pub vel: f64,
}

/// navd → executor, at navd's configured rate: one sample of the running
/// switch's reference, for executors that take samples rather than whole
/// policies (and so need no interpolation). Feedback gains and the funnel
/// come from the switch itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ReferenceSample {
    /// The robot it is for.
    pub robot: RobotId,
    /// The switch it samples.
    pub switch: SwitchId,
    /// The sample: time since the switch started and both axes.
    #[serde(flatten)]
    pub point: ReferencePoint,
}

impl Validate for PolicySwitch {
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        positive("duration", self.duration)?;
        ensure(self.origin.iter().all(|v| v.is_finite()), || {
            "origin is not finite".into()
        })?;
        positive("reference.period", self.reference.period)?;
        positive("feedback.period", self.feedback.period)?;
        let samples = &self.reference.samples;
        ensure(!samples.is_empty(), || "reference.samples is empty".into())?;
        at_most("reference samples", samples.len(), limits.max_reference_samples)?;
        increasing_times("reference.samples", samples.iter().map(|s| s.t))?;
        self.funnel.validate(limits)
    }
}

impl Validate for Funnel {
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        positive("funnel.start.pos", self.start.pos)?;
        positive("funnel.start.vel", self.start.vel)?;
        ensure(self.goal_ratio > 0.0 && self.goal_ratio <= 1.0, || {
            format!("funnel.goal_ratio must be in (0, 1], got {}", self.goal_ratio)
        })?;
        ensure(!self.outer.is_empty(), || "funnel.outer is empty".into())?;
        at_most("outer tube samples", self.outer.len(), limits.max_tube_samples)?;
        increasing_times("funnel.outer", self.outer.iter().map(|s| s.t))?;
        self.outer.iter().enumerate().try_for_each(|(i, s)| {
            ensure(s.pos > 0.0 && s.vel > 0.0, || {
                format!("funnel.outer[{i}] radii must be positive")
            })
        })
    }
}

impl Validate for ReferenceSample {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        ensure(self.point.t >= 0.0, || {
            format!("t is negative ({} s)", self.point.t)
        })
    }
}

impl Message for PolicySwitch {}
impl Message for ReferenceSample {}
