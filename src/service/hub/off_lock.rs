//! Work on one robot that leaves the registry's lock: a step that needs a
//! connector costs milliseconds of closed-loop verification, and under the
//! lock every other robot's poses would wait behind it (in the pose
//! callback, Zenoh's receive too).
//!
//! The robot is *checked out*: a copy goes to a pool of its own with the
//! work ([`SlowPose`] for a pose, [`StartJob`] for a task that starts at
//! once), and the registry takes the result back. Meanwhile the robot's
//! poses wait (the latest kept) and are taken after, in order. Whatever
//! else changes the robot meanwhile (a task started, cancelled, paused or
//! re-routed: every change goes through `Hub::robot_mut`) voids the work,
//! which is then done again on the robot as it has become.

use std::sync::Arc;

use gracenav_proto::{PoseUpdate, ProtoError, RobotId, TaskId, TaskState, TaskStatus, TaskSubmit};

use crate::route::{Leg, Route};
use crate::service::clock::Now;
use crate::service::robot::{Ended, Outgoing, Robot};
use crate::service::state::Planner;

use super::{task_id, Hub};

/// A robot's pose whose step needs a connector, with a copy of the robot to
/// run it on. A connector costs milliseconds of closed-loop verification:
/// run under the registry's lock (or in the pose callback), it would hold
/// up every other robot's poses, so the step runs on a pool of its own
/// ([`SlowPose::run`]) and comes back through [`Hub::checked_in`].
#[derive(Debug)]
pub struct SlowPose {
    robot: Robot,
    pose: PoseUpdate,
    now: Now,
}

impl SlowPose {
    /// The robot it is of.
    pub fn robot(&self) -> &RobotId {
        self.robot.id()
    }

    /// Run the step, connectors and all, on `planner` (blocking).
    pub fn run(mut self, planner: &Planner) -> SlowDone {
        let (out, ended) = self.robot.on_pose(self.pose.clone(), planner, self.now.posix);
        SlowDone {
            robot: self.robot,
            pose: self.pose,
            out,
            ended,
        }
    }
}

/// A [`SlowPose`] run: the robot as its step left it, and what it decided.
#[derive(Debug)]
pub struct SlowDone {
    robot: Robot,
    pose: PoseUpdate,
    out: Vec<Outgoing>,
    ended: Option<Ended>,
}

/// A task about to start at once, with a copy of its robot to compute the
/// start on ([`Hub::prepare_start`]): checking that the robot's state
/// leads to the goal and entering the tree may each need a connector.
#[derive(Debug)]
pub struct StartJob {
    robot: Robot,
    route: Arc<Route>,
    seq: u64,
    task: TaskId,
    now: Now,
}

impl StartJob {
    /// Check and start the task on the copy, on `planner` (blocking).
    pub fn run(mut self, planner: &Planner) -> Started {
        let leg = Leg::default();
        let check = self.robot.check_start(&self.route, leg, planner);
        let (out, replaced) = match check {
            Ok(()) => self
                .robot
                .start(self.task, self.route.clone(), leg, planner, self.now.posix),
            Err(_) => (Vec::new(), None),
        };
        Started {
            robot: self.robot,
            route: self.route,
            seq: self.seq,
            check,
            out,
            replaced,
        }
    }
}

/// A [`StartJob`] run, for [`Hub::submit_started`].
#[derive(Debug)]
pub struct Started {
    pub(super) robot: Robot,
    route: Arc<Route>,
    pub(super) seq: u64,
    /// Whether the task may start: `not_covered` or `unreachable` refuse it.
    pub(super) check: Result<(), ProtoError>,
    pub(super) out: Vec<Outgoing>,
    pub(super) replaced: Option<Ended>,
}

/// A robot whose step runs off the lock ([`SlowPose`], [`StartJob`]).
#[derive(Debug, Default)]
pub(super) struct CheckOut {
    /// Something changed the robot since: the step's result is stale.
    void: bool,
    /// The latest pose that arrived since, taken once the step is back.
    waiting: Option<PoseUpdate>,
}

impl Hub {
    /// The first half of a [`Hub::submit`] that starts at once on a robot
    /// that has sent a pose: the robot is checked out, and its task's start
    /// is computed off the lock ([`StartJob::run`]); the second half is
    /// [`Hub::submit_started`]. `Ok(None)` when the task waits, or the robot
    /// has no pose yet or is checked out already: then `submit` it.
    pub fn prepare_start(
        &mut self,
        submit: &TaskSubmit,
        route: &Arc<Route>,
        now: Now,
    ) -> Result<Option<StartJob>, ProtoError> {
        self.precheck(submit, now)?;
        if self.initial_state(submit, now) != TaskState::Running
            || self.checked_out.contains_key(&submit.robot)
        {
            return Ok(None);
        }
        let Some(robot) = self.robots.get(&submit.robot).filter(|r| r.last_pose.is_some()) else {
            return Ok(None);
        };
        // The id is the task's if it is accepted, and never used if not.
        let seq = self.next_seq;
        self.next_seq += 1;
        let job = StartJob {
            robot: robot.clone(),
            route: route.clone(),
            seq,
            task: task_id(seq),
            now,
        };
        self.checked_out.insert(submit.robot.clone(), CheckOut::default());
        Ok(Some(job))
    }

    /// The second half of a submit begun by [`Hub::prepare_start`]: accept
    /// it with the start computed for it, unless the robot changed
    /// meanwhile or the start is `stale` (another planner, new obstacles):
    /// then as [`Hub::submit`] would. Then the robot's pose that waited is
    /// taken, which may check it out again.
    pub fn submit_started(
        &mut self,
        submit: &TaskSubmit,
        started: Started,
        stale: bool,
        planner: &Planner,
        now: Now,
    ) -> (Result<TaskStatus, ProtoError>, Vec<Outgoing>, Option<SlowPose>) {
        let check_out = self.checked_out.remove(&submit.robot).unwrap_or_default();
        let (route, seq) = (started.route.clone(), started.seq);
        let started = (!stale && !check_out.void).then_some(started);
        let (result, mut out) = match self.accept(submit, route, Some(seq), started, planner, now) {
            Ok((status, out)) => (Ok(status), out),
            Err(e) => (Err(e), Vec::new()),
        };
        let Some(waiting) = check_out.waiting else {
            return (result, out, None);
        };
        let (more, slow) = self.on_pose(submit.robot.clone(), waiting, planner, now);
        out.extend(more);
        (result, out, slow)
    }

    /// A valid pose from `robot`: the robot becomes known, its supervisor
    /// runs, and if it has become idle its next task starts. A pose whose
    /// step needs a connector is not taken here: the robot is checked out
    /// and the step comes back as a [`SlowPose`] to run off the lock and
    /// hand back to [`Hub::checked_in`]; poses that arrive meanwhile wait,
    /// the latest kept.
    pub fn on_pose(
        &mut self,
        robot: RobotId,
        pose: PoseUpdate,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        // Before anything starts on this pose: it makes the robot live.
        self.links.entry(robot.clone()).or_default().heard = Some(now.mono);
        if let Some(out) = self.checked_out.get_mut(&robot) {
            out.waiting = Some(pose);
            return (Vec::new(), None);
        }
        let entry = self
            .robots
            .entry(robot.clone())
            .or_insert_with(|| Robot::new(robot.clone()));
        match entry.on_pose_quick(&pose, planner, now.posix) {
            Some((out, ended)) => (self.took_pose(&robot, out, ended, planner, now), None),
            None => {
                let slow = SlowPose {
                    robot: entry.clone(),
                    pose,
                    now,
                };
                self.checked_out.insert(robot, CheckOut::default());
                (Vec::new(), Some(slow))
            }
        }
    }

    /// A [`SlowPose`] run: its robot goes back in as the step left it,
    /// unless something changed the robot meanwhile (a task started or
    /// was cancelled, paused or re-routed), or `planner` is not the one it
    /// ran on: then the step is run again on the robot as it is now. The
    /// pose that waited is taken next; either may check the robot out
    /// again.
    pub fn checked_in(
        &mut self,
        done: SlowDone,
        same_planner: bool,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        let id = done.robot.id().clone();
        let Some(check_out) = self.checked_out.remove(&id) else {
            return (Vec::new(), None);
        };
        if !self.robots.contains_key(&id) {
            return (Vec::new(), None);
        }
        let (mut out, again) = if check_out.void || !same_planner {
            self.on_pose(id.clone(), done.pose, planner, now)
        } else {
            self.robots.insert(id.clone(), done.robot);
            (self.took_pose(&id, done.out, done.ended, planner, now), None)
        };
        match (again, check_out.waiting) {
            (Some(again), waiting) => {
                if let Some(c) = self.checked_out.get_mut(&id) {
                    c.waiting = waiting;
                }
                (out, Some(again))
            }
            (None, Some(waiting)) => {
                let (more, again) = self.on_pose(id, waiting, planner, now);
                out.extend(more);
                (out, again)
            }
            (None, None) => (out, None),
        }
    }

    /// Take `robot` back in as it was when it was checked out (what ran off
    /// the lock failed), then the pose that waited.
    pub fn release(
        &mut self,
        robot: &RobotId,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        match self.checked_out.remove(robot).and_then(|c| c.waiting) {
            Some(waiting) => self.on_pose(robot.clone(), waiting, planner, now),
            None => (Vec::new(), None),
        }
    }

    /// What a pose's step decided, taken into the registry: progress,
    /// an ended task, and the next task of a robot left idle.
    fn took_pose(
        &mut self,
        robot: &RobotId,
        mut out: Vec<Outgoing>,
        ended: Option<Ended>,
        planner: &Planner,
        now: Now,
    ) -> Vec<Outgoing> {
        let idle = self.robots.get(robot).is_none_or(|r| r.running_task().is_none());
        self.note_progress(robot);
        if let Some(ended) = ended {
            self.ended(ended, now);
        }
        if idle {
            out.extend(self.advance(robot, planner, now));
        }
        out
    }

    /// `robot`, to be changed: work of its that runs off the lock
    /// ([`SlowPose`], [`StartJob`]) is void, and is done again once it is
    /// back.
    pub(super) fn robot_mut(&mut self, robot: &RobotId) -> Option<&mut Robot> {
        if let Some(out) = self.checked_out.get_mut(robot) {
            out.void = true;
        }
        self.robots.get_mut(robot)
    }
}
