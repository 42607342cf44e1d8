//! Stable error codes and the error every decode, validation and query
//! failure is reported with.
//!
//! The same [`ProtoError`] is what [`decode`](crate::decode) returns and what
//! an error reply carries, so navd can answer a bad request with the very
//! error its decoder produced.

use std::fmt;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Why a message was rejected or a query failed. The snake_case names are part
/// of the protocol: clients match on them, so they never change meaning.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The payload is not JSON, or does not have the shape of the message
    /// expected on that key (missing field, wrong type, invalid id, unknown
    /// enum value).
    BadJson,
    /// The `schema` field is missing or names a version this side does not speak.
    SchemaVersion,
    /// A number is not finite: a `NaN` or `Infinity` token (not JSON, but
    /// what Python writes), or a literal such as `1e999` that overflows a
    /// 64-bit float.
    NotFinite,
    /// A goal or position lies outside the map's bounds.
    OutsideMap,
    /// A goal lies inside an obstacle (grown by the robot's radius).
    InObstacle,
    /// No motion policy's start domain covers the goal or the robot's state.
    NotCovered,
    /// The goal is covered but no chain of policies leads there from the
    /// robot's current policy.
    Unreachable,
    /// The robot's executor is not alive (no liveliness token, or no recent pose).
    RobotOffline,
    /// A patrol has more goals than the receiver's limit.
    TooManyGoals,
    /// No task with that id is known (never submitted, or forgotten).
    UnknownTask,
    /// No robot with that id has ever been seen.
    UnknownRobot,
    /// Well-formed but not acceptable: a value out of range, a size over a
    /// limit, an unsupported map format, an empty patrol.
    BadRequest,
    /// navd has no room for the request now: a task submit that would wait
    /// (queued or scheduled) while navd's limit of waiting tasks is reached.
    /// Retrying after some tasks have started or ended may succeed.
    Busy,
    /// A fault inside navd; the message says what. Not the client's fault.
    Internal,
    /// A map is larger than navd's budget for one (grid cells or placed
    /// policies); the message names the limit and the map's figure.
    TooLarge,
}

impl ErrorCode {
    /// Every code, in declaration order: for documentation and tests.
    pub const ALL: [ErrorCode; 15] = [
        ErrorCode::BadJson,
        ErrorCode::SchemaVersion,
        ErrorCode::NotFinite,
        ErrorCode::OutsideMap,
        ErrorCode::InObstacle,
        ErrorCode::NotCovered,
        ErrorCode::Unreachable,
        ErrorCode::RobotOffline,
        ErrorCode::TooManyGoals,
        ErrorCode::UnknownTask,
        ErrorCode::UnknownRobot,
        ErrorCode::BadRequest,
        ErrorCode::Busy,
        ErrorCode::Internal,
        ErrorCode::TooLarge,
    ];

    /// The code as it is spelled on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorCode::BadJson => "bad_json",
            ErrorCode::SchemaVersion => "schema_version",
            ErrorCode::NotFinite => "not_finite",
            ErrorCode::OutsideMap => "outside_map",
            ErrorCode::InObstacle => "in_obstacle",
            ErrorCode::NotCovered => "not_covered",
            ErrorCode::Unreachable => "unreachable",
            ErrorCode::RobotOffline => "robot_offline",
            ErrorCode::TooManyGoals => "too_many_goals",
            ErrorCode::UnknownTask => "unknown_task",
            ErrorCode::UnknownRobot => "unknown_robot",
            ErrorCode::BadRequest => "bad_request",
            ErrorCode::Busy => "busy",
            ErrorCode::Internal => "internal",
            ErrorCode::TooLarge => "too_large",
        }
    }
}

impl fmt::Display for ErrorCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A protocol error: a stable [`ErrorCode`] for programs and a message for people.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ProtoError {
    /// What kind of failure, for programs to match on.
    pub code: ErrorCode,
    /// What exactly went wrong, for people; its wording is not part of the protocol.
    pub message: String,
}

impl ProtoError {
    /// An error with `code` and `message`.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        ProtoError {
            code,
            message: message.into(),
        }
    }
}
