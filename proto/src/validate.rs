//! What a well-typed message must still satisfy: sizes against configurable
//! [`Limits`], signs, orderings, consistency between fields.
//!
//! The types already enforce shapes and ids, and the decoder rejects
//! non-finite numbers; [`Validate`] covers the rest, so a receiver that got a
//! message from [`decode`](crate::decode) can use it without re-checking.

use crate::error::{ErrorCode, ProtoError};

/// Size limits a receiver enforces. Each bounds memory or navd's work per
/// request; raise them in the receiver's configuration, not per message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest payload accepted before parsing (bytes).
    pub max_payload_bytes: usize,
    /// Most goals in one patrol: each goal costs navd a single-goal tree.
    pub max_goals: usize,
    /// Most reference samples in one policy switch.
    pub max_reference_samples: usize,
    /// Most outer-tube samples in one policy switch's funnel.
    pub max_tube_samples: usize,
    /// Largest map: its text plus its decoded image (bytes).
    pub max_map_bytes: usize,
}

impl Default for Limits {
    /// Generous for the paper's scenarios: a patrol of 4 goals, policies of a
    /// few seconds sampled at the 2 ms control period (a 40 s policy is
    /// 20 000 samples), a 600 × 300 px ROS map of about 180 kB.
    fn default() -> Self {
        Limits {
            max_payload_bytes: 32 << 20,
            max_goals: 64,
            max_reference_samples: 20_000,
            max_tube_samples: 20_000,
            max_map_bytes: 16 << 20,
        }
    }
}

/// The checks of one message type beyond its shape.
pub trait Validate {
    /// `Ok` if the message makes sense under `limits`; otherwise the
    /// [`ProtoError`] a reply would carry (`bad_request`, `too_many_goals`).
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError>;
}

/// `Ok` if `ok`, else a `bad_request` with the message `why` builds.
pub(crate) fn ensure(ok: bool, why: impl FnOnce() -> String) -> Result<(), ProtoError> {
    if ok {
        Ok(())
    } else {
        Err(ProtoError::new(ErrorCode::BadRequest, why()))
    }
}

/// `Ok` if `value > 0`.
pub(crate) fn positive(name: &str, value: f64) -> Result<(), ProtoError> {
    ensure(value > 0.0, || format!("{name} must be positive, got {value}"))
}

/// `Ok` if `len` items are at most `max`.
pub(crate) fn at_most(name: &str, len: usize, max: usize) -> Result<(), ProtoError> {
    ensure(len <= max, || {
        format!("{len} {name}, more than the limit of {max}")
    })
}

/// `Ok` if every time in `times` is later than the one before and none is negative.
pub(crate) fn increasing_times(name: &str, times: impl Iterator<Item = f64>) -> Result<(), ProtoError> {
    let mut last = None;
    for (i, t) in times.enumerate() {
        ensure(t >= 0.0, || format!("{name}[{i}].t is negative ({t} s)"))?;
        if let Some(prev) = last {
            ensure(t > prev, || {
                format!("{name}[{i}].t = {t} s does not follow {prev} s")
            })?;
        }
        last = Some(t);
    }
    Ok(())
}
