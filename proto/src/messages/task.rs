//! Tasks: what clients ask navd to do, and what navd says about it
//! (`{p}/task/submit`, `{p}/task/cancel`, `{p}/task/status`).

use std::borrow::Cow;
use std::fmt;

use schemars::{json_schema, JsonSchema, Schema, SchemaGenerator};
use serde::de::{self, Deserializer, Visitor};
use serde::ser::Serializer;
use serde::{Deserialize, Serialize};

use crate::codec::Message;
use crate::error::{ErrorCode, ProtoError};
use crate::ids::{RobotId, TaskId};
use crate::messages::{open_variants, whole_number};
use crate::validate::{ensure, Limits, Validate};

/// Client → navd on `{p}/task/submit`: give a robot a task. The reply is the
/// new task's [`TaskStatus`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TaskSubmit {
    /// The robot that is to carry out the task.
    pub robot: RobotId,
    /// Where to go.
    pub goal: Goal,
    /// What the single-goal tree minimises; `fastest` if absent.
    #[serde(default)]
    pub optimality: Optimality,
    /// When to start; `now` if absent.
    #[serde(default)]
    pub start: Start,
}

/// A task's destination(s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Goal {
    /// Come to rest at a point.
    Point {
        /// Goal x in the map frame (m).
        x: f64,
        /// Goal y in the map frame (m).
        y: f64,
    },
    /// Surveillance: pass through moving goals in order, then start over.
    Patrol {
        /// The goals, in order; at least one.
        goals: Vec<MovingGoal>,
        /// How many times to run through `goals`.
        loops: Loops,
    },
}

/// A goal position state: a place to pass through at a given velocity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct MovingGoal {
    /// x in the map frame (m).
    pub x: f64,
    /// y in the map frame (m).
    pub y: f64,
    /// Velocity along x when passing (m/s).
    pub vx: f64,
    /// Velocity along y when passing (m/s).
    pub vy: f64,
}

impl From<[f64; 4]> for MovingGoal {
    /// `[x, y, vx, vy]`.
    fn from([x, y, vx, vy]: [f64; 4]) -> Self {
        MovingGoal { x, y, vx, vy }
    }
}

/// How often a patrol runs: a count (JSON integer ≥ 1) or `"forever"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Loops {
    /// This many times.
    Count(u32),
    /// Until cancelled.
    Forever,
}

impl Serialize for Loops {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Loops::Count(n) => s.serialize_u32(*n),
            Loops::Forever => s.serialize_str("forever"),
        }
    }
}

impl<'de> Deserialize<'de> for Loops {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct LoopsVisitor;

        impl Visitor<'_> for LoopsVisitor {
            type Value = Loops;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a whole number of loops (1, 2, …; 1.0 too) or \"forever\"")
            }

            fn visit_u64<E: de::Error>(self, n: u64) -> Result<Loops, E> {
                u32::try_from(n)
                    .map(Loops::Count)
                    .map_err(|_| E::invalid_value(de::Unexpected::Unsigned(n), &self))
            }

            fn visit_i64<E: de::Error>(self, n: i64) -> Result<Loops, E> {
                u64::try_from(n)
                    .map_err(|_| E::invalid_value(de::Unexpected::Signed(n), &self))
                    .and_then(|n| self.visit_u64(n))
            }

            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Loops, E> {
                // JSON Schema's integers include 1.0, so a client's JSON
                // library may well write one.
                whole_number(v, u32::MAX.into())
                    .map(|n| Loops::Count(n as u32))
                    .ok_or_else(|| E::invalid_value(de::Unexpected::Float(v), &self))
            }

            fn visit_str<E: de::Error>(self, s: &str) -> Result<Loops, E> {
                match s {
                    "forever" => Ok(Loops::Forever),
                    _ => Err(E::invalid_value(de::Unexpected::Str(s), &self)),
                }
            }
        }

        d.deserialize_any(LoopsVisitor)
    }
}

impl JsonSchema for Loops {
    fn schema_name() -> Cow<'static, str> {
        "Loops".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "description": "How often a patrol runs: a count, or \"forever\" (until cancelled).",
            "oneOf": [
                { "type": "integer", "minimum": 1, "maximum": u32::MAX },
                { "const": "forever" }
            ]
        })
    }
}

/// What "best" means for the single-goal tree.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Optimality {
    /// Least time to the goal (the paper's choice).
    #[default]
    Fastest,
    /// Least path length to the goal.
    Shortest,
}

/// When a task starts: `"now"`, `"after_current"` or `{"at": t}`. Unknown
/// fields beside `at` are ignored, as everywhere in the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
#[schemars(transform = open_variants)]
pub enum Start {
    /// At once, replacing the robot's current task (which ends `cancelled`).
    #[default]
    Now,
    /// When the robot's last queued task ends (state `queued` until then).
    AfterCurrent,
    /// At a UTC time, as POSIX seconds since 1970-01-01T00:00:00Z (s); state
    /// `scheduled` until then, then as `now`. A time in the past (negative
    /// ones included) means now.
    At(f64),
}

impl<'de> Deserialize<'de> for Start {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        const VARIANTS: &[&str] = &["now", "after_current", "at"];

        /// `{"at": t, …}`: serde's own enum decoding would refuse any field
        /// beside `at`.
        #[derive(Deserialize)]
        struct At {
            at: f64,
        }

        struct StartVisitor;

        impl<'de> Visitor<'de> for StartVisitor {
            type Value = Start;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("\"now\", \"after_current\" or {\"at\": POSIX seconds}")
            }

            fn visit_str<E: de::Error>(self, s: &str) -> Result<Start, E> {
                match s {
                    "now" => Ok(Start::Now),
                    "after_current" => Ok(Start::AfterCurrent),
                    _ => Err(E::unknown_variant(s, VARIANTS)),
                }
            }

            fn visit_map<A: de::MapAccess<'de>>(self, map: A) -> Result<Start, A::Error> {
                let At { at } = At::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(Start::At(at))
            }
        }

        d.deserialize_any(StartVisitor)
    }
}

/// Client → navd on `{p}/task/cancel`: stop a task (running, queued or
/// scheduled). The reply is its final [`TaskStatus`]; a running robot comes
/// to rest where it is.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct TaskCancel {
    /// The task to stop.
    pub task: TaskId,
}

/// Client → navd on `{p}/task/status`: which tasks to report. Both fields
/// filter; with neither, every task navd knows. The reply is a [`TaskList`].
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct TaskStatusRequest {
    /// Only this task.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task: Option<TaskId>,
    /// Only this robot's tasks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<RobotId>,
}

/// The tasks a status request matched, oldest first.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct TaskList {
    /// One status per task.
    pub tasks: Vec<TaskStatus>,
}

/// Where a task stands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TaskStatus {
    /// The task.
    pub task: TaskId,
    /// Its robot.
    pub robot: RobotId,
    /// Its state.
    pub state: TaskState,
    /// How far it has come.
    pub progress: Progress,
    /// When it was accepted, is to start, started and ended.
    pub times: TaskTimes,
    /// Why it failed; present only when `state` is `failed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ProtoError>,
}

/// When things happened to a task: POSIX seconds on navd's clock.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct TaskTimes {
    /// When navd accepted it.
    pub accepted: f64,
    /// When it is to start: present for a `start: {"at": …}` task; a time
    /// that was already past when navd accepted it shows as `accepted`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_at: Option<f64>,
    /// When it first ran; absent while it waits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started: Option<f64>,
    /// When it reached `done`, `failed` or `cancelled`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ended: Option<f64>,
}

/// A task's life: `queued`/`scheduled` → `running` ⇄ `paused` → `done`,
/// `failed` or `cancelled`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum TaskState {
    /// Waiting for the robot's earlier tasks to end (`start: after_current`).
    Queued,
    /// Waiting for its start time (`start: {"at": …}`).
    Scheduled,
    /// The robot is executing it.
    Running,
    /// Suspended by navd (e.g. the executor went offline); resumes by itself.
    Paused,
    /// Every goal reached (a point goal: at rest in the goal's domain).
    Done,
    /// Given up; the status's `error` says why.
    Failed,
    /// Cancelled by a client, or replaced by a task started `now`.
    Cancelled,
}

impl TaskState {
    /// Whether the task has ended for good.
    pub fn is_final(self) -> bool {
        matches!(self, TaskState::Done | TaskState::Failed | TaskState::Cancelled)
    }

    /// Whether a task in this state may go to `next`: the lifecycle's
    /// transitions, the only ones navd makes.
    ///
    /// | from | to |
    /// | --- | --- |
    /// | `queued`, `scheduled` | `running`, `cancelled`, `failed` |
    /// | `running` | `paused`, `done`, `cancelled`, `failed` |
    /// | `paused` | `running`, `paused` (paused again, for a new reason: navd restarted), `cancelled`, `failed` |
    /// | `done`, `failed`, `cancelled` | none |
    pub fn may_become(self, next: TaskState) -> bool {
        use TaskState::*;
        match self {
            Queued | Scheduled => matches!(next, Running | Cancelled | Failed),
            Running => matches!(next, Paused | Done | Cancelled | Failed),
            Paused => matches!(next, Running | Paused | Cancelled | Failed),
            Done | Failed | Cancelled => false,
        }
    }
}

/// How far a task has come.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Progress {
    /// Index of the goal being approached (0 for a point goal).
    pub goal_index: u32,
    /// Index of the patrol loop being run, from 0 (0 for a point goal).
    pub loop_index: u32,
    /// Policies left along the single-goal tree to the current goal; absent
    /// while the task is not running.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policies_to_go: Option<u32>,
    /// Time left to the current goal along the tree (s): the sum of the
    /// durations of the policies to go, whatever the optimality; absent while
    /// the task is not running.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_to_go: Option<f64>,
}

impl Validate for TaskSubmit {
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        if let Goal::Patrol { goals, loops } = &self.goal {
            ensure(!goals.is_empty(), || "a patrol needs at least one goal".into())?;
            if goals.len() > limits.max_goals {
                return Err(ProtoError::new(
                    ErrorCode::TooManyGoals,
                    format!(
                        "{} goals, more than the limit of {}",
                        goals.len(),
                        limits.max_goals
                    ),
                ));
            }
            ensure(*loops != Loops::Count(0), || "loops must be at least 1".into())?;
        }
        Ok(())
    }
}

impl Validate for TaskCancel {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        Ok(())
    }
}

impl Validate for TaskStatusRequest {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        Ok(())
    }
}

impl Validate for TaskStatus {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        ensure(self.error.is_none() || self.state == TaskState::Failed, || {
            format!("task {} has an error but is {:?}", self.task, self.state)
        })?;
        match self.progress.time_to_go {
            Some(t) => ensure(t >= 0.0, || format!("progress.time_to_go is negative ({t})")),
            None => Ok(()),
        }
    }
}

impl Validate for TaskList {
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        self.tasks.iter().try_for_each(|t| t.validate(limits))
    }
}

impl Message for TaskSubmit {}
impl Message for TaskCancel {}
impl Message for TaskStatusRequest {}
