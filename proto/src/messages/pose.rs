//! What the executor reports: `{p}/robot/{id}/pose`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;
use crate::error::ProtoError;
use crate::ids::SwitchId;
use crate::validate::{ensure, Limits, Validate};

/// Executor → navd, about 100 Hz: the robot's state and what it is executing.
/// The robot is the `{id}` of the key.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PoseUpdate {
    /// When the state was measured, on the executor's monotonic clock (s).
    /// Only differences matter; it need not agree with navd's clock.
    pub time: f64,
    /// Position state of the ball `[x, y, ẋ, ẏ]` in the map frame (m, m/s).
    pub state: [f64; 4],
    /// Body lean `[φx, φy]` (rad): the planar lean of the x and y axes of the
    /// model, positive when the top of the body leans towards +x (a rotation
    /// about +y), resp. +y (a rotation about −x). The same convention as the
    /// `lean` of each axis of a reference sample.
    pub lean: [f64; 2],
    /// The policy switch being executed; absent while the executor holds no
    /// policy (before the first switch, after the last one ended).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub executing: Option<Executing>,
}

/// Which switch the executor is running, and for how long.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Executing {
    /// The switch's id.
    pub switch: SwitchId,
    /// Time since the switch started (s): the policy's own time `t`.
    pub elapsed: f64,
}

impl Validate for PoseUpdate {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        match &self.executing {
            Some(e) => ensure(e.elapsed >= 0.0, || {
                format!("executing.elapsed is negative ({} s)", e.elapsed)
            }),
            None => Ok(()),
        }
    }
}

impl Message for PoseUpdate {}
