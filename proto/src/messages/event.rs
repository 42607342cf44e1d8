//! What happens to a task: `{p}/robot/{id}/events`.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::codec::Message;
use crate::error::{ErrorCode, ProtoError};
use crate::ids::{RobotId, SwitchId, TaskId};
use crate::messages::task::TaskState;
use crate::validate::{ensure, Limits, Validate};

/// The most obstacles a [`Rerouted`](EventKind::Rerouted) or
/// [`Blocked`](EventKind::Blocked) event names; any others involved go
/// unnamed.
pub const MAX_LISTED_OBSTACLES: usize = 16;

/// navd → clients: one thing that happened to a robot's task. The kind and
/// its own fields sit beside the common ones:
/// `{"schema":2,"robot":"bb1","task":"t1","time":…,"kind":"switch","switch":3,…}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Event {
    /// The robot.
    pub robot: RobotId,
    /// The task the event belongs to.
    pub task: TaskId,
    /// When navd saw it happen, as POSIX seconds of navd's UTC clock (s).
    pub time: f64,
    /// What happened.
    #[serde(flatten)]
    pub kind: EventKind,
}

/// The kinds of event, tagged by `"kind"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EventKind {
    /// navd took the task.
    Accepted {
        /// `running`, `queued` or `scheduled`.
        state: TaskState,
    },
    /// The task began running: its first policy goes out.
    Started,
    /// navd sent the robot a new policy along the tree.
    Switch {
        /// The switch's id.
        switch: SwitchId,
        /// The policy's name.
        policy: String,
        /// Policies left to the current goal after this one.
        policies_to_go: u32,
        /// Time left to the current goal along the tree (s).
        time_to_go: f64,
    },
    /// The robot reached a goal.
    GoalReached {
        /// The goal's index (0 for a point goal).
        goal_index: u32,
        /// The patrol loop it was reached in, from 0.
        loop_index: u32,
    },
    /// A patrol finished a pass through its goals.
    LoopDone {
        /// The loop just completed, from 0.
        loop_index: u32,
    },
    /// The state left the outer funnel D'(t) of the running policy (a push, a drag).
    DomainExit {
        /// The switch that was running.
        switch: SwitchId,
        /// The position state when it left, `[x, y, ẋ, ẏ]` (m, m/s).
        state: [f64; 4],
    },
    /// After a domain exit, a policy whose start domain holds the state took over.
    Recaptured {
        /// The new switch.
        switch: SwitchId,
        /// Its policy's name.
        policy: String,
        /// Time left to the current goal from there (s).
        time_to_go: f64,
    },
    /// No policy's start domain holds the state and no connector from it
    /// verified (or the robot went silent): the robot balances in place
    /// while navd keeps trying.
    Balancing {
        /// The position state, `[x, y, ẋ, ẏ]` (m, m/s).
        state: [f64; 4],
        /// Why no connector was sent, for people; absent when none was tried.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        why: Option<String>,
    },
    /// Obstacles (`{p}/obstacles/…`) changed the tree: navd sent the robot a
    /// new switch to go around them, or to go on once a way they blocked
    /// reopened.
    Rerouted {
        /// The new switch.
        switch: SwitchId,
        /// Its policy's name.
        policy: String,
        /// Time left to the current goal from there, around the obstacles (s).
        time_to_go: f64,
        /// The obstacles involved, each as `"{source}/{id}"`; at most 16
        /// ([`MAX_LISTED_OBSTACLES`]) are named.
        obstacles: Vec<String>,
    },
    /// Obstacles block every way to the goal: the robot is brought to rest
    /// (a stopping policy) and waits there. navd re-routes it by itself
    /// (`rerouted`) when a way opens.
    Blocked {
        /// The obstacles that block the way, each as `"{source}/{id}"`; at
        /// most 16 ([`MAX_LISTED_OBSTACLES`]) are named.
        obstacles: Vec<String>,
    },
    /// navd suspended the task.
    Paused {
        /// Why, for people (e.g. "executor offline").
        reason: String,
    },
    /// The task runs again after a pause.
    Resumed,
    /// Every goal reached; the task is over.
    Done,
    /// The task was given up.
    Failed {
        /// Why, for programs (`unreachable`, `robot_offline`, `internal`, …).
        code: ErrorCode,
        /// Why, for people.
        message: String,
    },
    /// The task was cancelled, or replaced by a task started `now`.
    Cancelled,
}

impl Validate for Event {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        match &self.kind {
            EventKind::Rerouted { obstacles, .. } | EventKind::Blocked { obstacles } => {
                ensure(obstacles.len() <= MAX_LISTED_OBSTACLES, || {
                    format!(
                        "the event names {} obstacles, more than the {MAX_LISTED_OBSTACLES} an event lists",
                        obstacles.len()
                    )
                })
            }
            _ => Ok(()),
        }
    }
}

impl Message for Event {}
