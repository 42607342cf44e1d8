//! What can go wrong, what navctl's exit status says about it, and what an
//! operator can do next: every refusal carries a hint for its code and the
//! request it answered.

use std::fmt;

use gracenav_proto::{ErrorCode, ProtoError, TaskId, TaskState};

/// Exit status when navd refused the request, or the watched task failed or
/// was cancelled.
pub const EXIT_REFUSED: u8 = 1;
/// Exit status for a usage error: bad arguments, or a file navctl cannot use.
pub const EXIT_USAGE: u8 = 2;
/// Exit status when navd could not be reached (or navctl failed otherwise).
pub const EXIT_UNREACHABLE: u8 = 3;

/// The request a refusal answers; the same code can call for different
/// remedies (`busy` on a submit or on a map put).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Request {
    /// `navctl goal` or `navctl patrol`.
    Submit,
    /// `navctl cancel`.
    Cancel,
    /// `navctl status`, and the lookup `navctl watch` starts with.
    Status,
    /// `navctl map get`.
    MapGet,
    /// `navctl map put`.
    MapPut,
}

/// navd answered with an error: its code and message, and what to do.
#[derive(Debug)]
pub struct Refused {
    /// navd's error.
    pub error: ProtoError,
    /// What to do about it.
    pub hint: String,
}

impl Refused {
    /// A refusal of `request`, with the hint for its code.
    pub fn new(request: Request, error: ProtoError) -> Refused {
        let hint = hint(request, &error).to_owned();
        Refused { error, hint }
    }
}

impl fmt::Display for Refused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "navd refused: {}: {}\n  what to do: {}",
            self.error.code, self.error.message, self.hint
        )
    }
}

impl std::error::Error for Refused {}

/// The task `navctl watch` followed ended without reaching its goals.
#[derive(Debug)]
pub struct TaskEnded {
    /// The task.
    pub task: TaskId,
    /// `failed` or `cancelled`.
    pub state: TaskState,
    /// Why it failed, if it did.
    pub error: Option<ProtoError>,
}

impl fmt::Display for TaskEnded {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.error {
            Some(e) => write!(
                f,
                "task {} failed: {}: {}\n  what to do: {}",
                self.task,
                e.code,
                e.message,
                hint(Request::Submit, e)
            ),
            None => write!(
                f,
                "task {} ended {}\n  what to do: `navctl status --task {}` shows it; submit it again if it is still wanted",
                self.task,
                crate::commands::state_text(self.state),
                self.task
            ),
        }
    }
}

impl std::error::Error for TaskEnded {}

/// A file or argument navctl cannot use, found before anything was sent.
#[derive(Debug)]
pub struct BadInput(pub String);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// The exit status for an error the command returned.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if e.is::<Refused>() || e.is::<TaskEnded>() {
        EXIT_REFUSED
    } else if e.is::<BadInput>() {
        EXIT_USAGE
    } else {
        EXIT_UNREACHABLE
    }
}

/// What an operator can do about a refusal of `request`.
fn hint(request: Request, e: &ProtoError) -> &'static str {
    use ErrorCode as C;
    use Request as R;
    match (e.code, request) {
        (C::OutsideMap, _) => {
            "pick a goal inside the map bounds, which navd's message names; `navctl map get` names the map"
        }
        (C::InObstacle, _) => {
            "pick a free point: obstacles are grown by the robot's radius; `navctl map get --out map.yaml` writes the map"
        }
        (C::NotCovered, _) => {
            "no motion policy comes to rest (or passes at that velocity) there: move the goal away from obstacles \
             and the map's edge, or change its velocity"
        }
        (C::Unreachable, _) => {
            "no chain of policies leads there from where the robot is: pick another goal, or move the robot and retry"
        }
        (C::RobotOffline, _) => {
            "the robot's executor is not running or sends no poses: start it and check it reaches navd under this --prefix"
        }
        (C::UnknownRobot, R::Submit) => {
            "navd has never seen this robot: check --robot and that its executor publishes poses under this --prefix"
        }
        (C::UnknownRobot, _) => "navd has never seen this robot: check --robot; `navctl status` lists every task",
        (C::UnknownTask, _) => "no such task: see `navctl status` for the task ids navd knows",
        (C::TooManyGoals, _) => "give fewer --goal points, or raise max_goals in navd's [limits]",
        (C::BadRequest, R::MapPut) => {
            "fix the map file: the message names the field at fault, or the map leaves no room for a policy; \
             the map in use is unchanged"
        }
        (C::BadRequest, R::MapGet) => "navd has no map: give it one with `navctl map put FILE`",
        (C::BadRequest, _) => "a value is out of range: check the arguments (`navctl help`)",
        (C::Busy, R::Submit) => {
            "navd's limit of waiting (queued, scheduled or paused) tasks is reached: wait, or cancel some \
             (`navctl status`, `navctl cancel ID`)"
        }
        (C::Busy, _) => "navd is busy with conflicting work: retry later",
        (C::SchemaVersion, _) => "navctl and navd speak different protocol versions: use matching releases",
        (C::BadJson | C::NotFinite, _) => {
            "navd could not read navctl's request: a navctl bug or a protocol mismatch; use matching releases"
        }
        (C::Internal, _) => "a fault inside navd: see navd's log",
        (C::TooLarge, _) => {
            "the map is larger than navd's budget for one: split the site, use a coarser resolution, or raise \
             max_map_cells / max_policies in navd's [limits]; the map in use is unchanged"
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(request: Request, code: ErrorCode) -> String {
        Refused::new(request, ProtoError::new(code, "why")).to_string()
    }

    #[test]
    fn refusals_say_what_to_do() {
        let r = refused(Request::Submit, ErrorCode::OutsideMap);
        assert!(
            r.starts_with("navd refused: outside_map: why\n  what to do: pick a goal inside the map bounds")
        );
        assert!(refused(Request::Cancel, ErrorCode::UnknownTask).contains("`navctl status`"));
        assert!(refused(Request::MapPut, ErrorCode::BadRequest).contains("fix the map file"));
        // navd never refuses a map put as busy: a put gets the generic hint.
        assert!(refused(Request::MapPut, ErrorCode::Busy).contains("retry later"));
        assert!(refused(Request::Submit, ErrorCode::Busy).contains("waiting"));
    }

    #[test]
    fn exit_codes_tell_refusals_from_usage_and_reachability() {
        let refusal = anyhow::Error::new(Refused::new(
            Request::Status,
            ProtoError::new(ErrorCode::UnknownTask, "no task t9"),
        ));
        assert_eq!(exit_code(&refusal), EXIT_REFUSED);
        assert_eq!(exit_code(&anyhow::Error::new(BadInput("x".into()))), EXIT_USAGE);
        assert_eq!(exit_code(&anyhow::anyhow!("no navd")), EXIT_UNREACHABLE);
        let ended = TaskEnded {
            task: TaskId::new("t3").unwrap(),
            state: TaskState::Cancelled,
            error: None,
        };
        assert!(
            ended.to_string().starts_with("task t3 ended cancelled"),
            "{ended}"
        );
        assert_eq!(exit_code(&anyhow::Error::new(ended)), EXIT_REFUSED);
    }
}
