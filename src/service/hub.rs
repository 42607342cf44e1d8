//! The service's whole mutable state, synchronous: the robots seen so far and
//! the tasks navd knows. The async shell feeds it decoded requests and poses
//! and publishes what it returns; nothing here touches the network.

use std::collections::HashMap;
use std::sync::Arc;

use gracenav_proto::{
    ErrorCode, Goal, PoseUpdate, ProtoError, RobotId, Start, TaskCancel, TaskId, TaskList, TaskState,
    TaskStatus, TaskStatusRequest, TaskSubmit,
};

use crate::tree::Tree;

use super::robot::{Ended, Outgoing, Robot};
use super::state::Planner;

/// Robots and tasks.
#[derive(Debug)]
pub struct Hub {
    robots: HashMap<RobotId, Robot>,
    /// Every known task, oldest first.
    tasks: Vec<TaskStatus>,
    next_task: u64,
    reference_period: f64,
    max_finished_tasks: usize,
}

impl Hub {
    /// No robots, no tasks.
    pub fn new(reference_period: f64, max_finished_tasks: usize) -> Self {
        Hub {
            robots: HashMap::new(),
            tasks: Vec::new(),
            next_task: 1,
            reference_period,
            max_finished_tasks,
        }
    }

    /// Checks on a submit that need no tree: goals served in this slice,
    /// start modes, a robot that has been seen.
    pub fn precheck(&self, submit: &TaskSubmit, now: f64) -> Result<(), ProtoError> {
        if let Goal::Patrol { .. } = submit.goal {
            return Err(ProtoError::new(
                ErrorCode::BadRequest,
                "patrols are not served yet",
            ));
        }
        let robot = self.robots.get(&submit.robot).ok_or_else(|| {
            ProtoError::new(
                ErrorCode::UnknownRobot,
                format!("no pose has been seen from robot {}", submit.robot),
            )
        })?;
        match submit.start {
            Start::Now => Ok(()),
            Start::At(t) if t <= now => Ok(()),
            Start::At(_) => Err(ProtoError::new(
                ErrorCode::BadRequest,
                "scheduled starts are not served yet",
            )),
            Start::AfterCurrent if robot.running_task().is_none() => Ok(()),
            Start::AfterCurrent => Err(ProtoError::new(
                ErrorCode::BadRequest,
                "queueing behind a running task is not served yet",
            )),
        }
    }

    /// Start a submitted task along `tree`, once the robot's state is known
    /// to lead there. Returns its status and the messages to send.
    pub fn submit(
        &mut self,
        submit: &TaskSubmit,
        tree: Arc<Tree>,
        planner: &Planner,
        now: f64,
    ) -> Result<(TaskStatus, Vec<Outgoing>), ProtoError> {
        self.precheck(submit, now)?;
        let robot = self
            .robots
            .get_mut(&submit.robot)
            .expect("prechecked: the robot is known");
        if let Some(pose) = &robot.last_pose {
            planner.check_start(&tree, &pose.state)?;
        }
        let task = TaskId::new(format!("t{}", self.next_task)).expect("t<n> is a valid id");
        self.next_task += 1;
        let (out, replaced) = robot.start(task.clone(), tree, &planner.library, self.reference_period, now);
        let progress = robot.progress(&planner.library);
        if let Some(ended) = replaced {
            self.ended(ended);
        }
        let status = TaskStatus {
            task,
            robot: submit.robot.clone(),
            state: TaskState::Running,
            progress,
            error: None,
        };
        self.tasks.push(status.clone());
        self.forget_old();
        Ok((status, out))
    }

    /// Cancel a task; an ended task keeps its final status.
    pub fn cancel(
        &mut self,
        cancel: &TaskCancel,
        planner: &Planner,
        now: f64,
    ) -> Result<(TaskStatus, Vec<Outgoing>), ProtoError> {
        let robot_id = self
            .tasks
            .iter()
            .find(|t| t.task == cancel.task)
            .map(|t| t.robot.clone())
            .ok_or_else(|| unknown_task(&cancel.task))?;
        let mut out = Vec::new();
        if let Some(robot) = self.robots.get_mut(&robot_id) {
            if let Some((msgs, ended)) = robot.cancel(&cancel.task, now) {
                out = msgs;
                self.ended(ended);
            }
        }
        let status = self
            .status_of(&cancel.task, planner)
            .ok_or_else(|| unknown_task(&cancel.task))?;
        Ok((status, out))
    }

    /// The tasks a status request matches, oldest first.
    pub fn status(&self, request: &TaskStatusRequest, planner: &Planner) -> Result<TaskList, ProtoError> {
        if let Some(robot) = &request.robot {
            if !self.robots.contains_key(robot) {
                return Err(ProtoError::new(
                    ErrorCode::UnknownRobot,
                    format!("no pose has been seen from robot {robot}"),
                ));
            }
        }
        let tasks: Vec<TaskStatus> = self
            .tasks
            .iter()
            .filter(|t| request.task.as_ref().is_none_or(|id| *id == t.task))
            .filter(|t| request.robot.as_ref().is_none_or(|id| *id == t.robot))
            .filter_map(|t| self.status_of(&t.task, planner))
            .collect();
        if let (Some(id), true) = (&request.task, tasks.is_empty()) {
            return Err(unknown_task(id));
        }
        Ok(TaskList { tasks })
    }

    /// A valid pose from `robot`: the robot becomes known, its supervisor runs.
    pub fn on_pose(
        &mut self,
        robot: RobotId,
        pose: PoseUpdate,
        planner: &Planner,
        now: f64,
    ) -> Vec<Outgoing> {
        let entry = self
            .robots
            .entry(robot.clone())
            .or_insert_with(|| Robot::new(robot));
        let (out, ended) = entry.on_pose(pose, &planner.library, self.reference_period, now);
        if let Some(ended) = ended {
            self.ended(ended);
        }
        out
    }

    fn status_of(&self, task: &TaskId, planner: &Planner) -> Option<TaskStatus> {
        let mut status = self.tasks.iter().find(|t| t.task == *task)?.clone();
        if status.state == TaskState::Running {
            if let Some(robot) = self.robots.get(&status.robot) {
                status.progress = robot.progress(&planner.library);
            }
        }
        Some(status)
    }

    fn ended(&mut self, ended: Ended) {
        if let Some(t) = self.tasks.iter_mut().find(|t| t.task == ended.task) {
            t.state = ended.state;
            t.progress.policies_to_go = None;
            t.progress.time_to_go = None;
        }
    }

    /// Drop the oldest ended tasks beyond the limit; running ones stay.
    fn forget_old(&mut self) {
        let finished = self.tasks.iter().filter(|t| t.state.is_final()).count();
        let mut excess = finished.saturating_sub(self.max_finished_tasks);
        self.tasks.retain(|t| {
            if excess > 0 && t.state.is_final() {
                excess -= 1;
                false
            } else {
                true
            }
        });
    }
}

fn unknown_task(task: &TaskId) -> ProtoError {
    ProtoError::new(ErrorCode::UnknownTask, format!("no task {task}"))
}
