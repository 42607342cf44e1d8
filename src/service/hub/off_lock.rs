//! Work on one robot that leaves the registry's lock: a step that needs a
//! connector costs milliseconds of closed-loop verification, and under the
//! lock every other robot's poses would wait behind it (in the pose
//! callback, Zenoh's receive too).
//!
//! The robot is *checked out*: a copy goes to a pool of its own with the
//! work ([`SlowPose`] for a pose, [`StartJob`] for a task that starts: at
//! once when submitted, or when its turn comes), and the registry takes
//! the result back. Meanwhile the robot's
//! poses wait (the latest kept) and are taken after, in order. Whatever
//! else changes the robot meanwhile (a task started, cancelled, paused or
//! re-routed: every change goes through `Hub::robot_mut`) voids the work,
//! which is then done again on the robot as it has become.

use std::sync::Arc;

use gracenav_proto::{ErrorCode, PoseUpdate, ProtoError, RobotId, TaskId, TaskState, TaskStatus, TaskSubmit};

use crate::route::{Leg, Route};
use crate::service::clock::Now;
use crate::service::robot::{Ended, Outgoing, Robot};
use crate::service::state::Planner;

use super::{task_id, Connect, Hub};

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

/// A task about to start, with a copy of its robot to compute the start
/// on: checking that the robot's state leads to the goal and entering the
/// tree may each need a connector. A submit that starts at once
/// ([`Hub::prepare_start`]) or a waiting task whose turn has come
/// ([`Hub::launch`]).
#[derive(Debug)]
pub struct StartJob {
    robot: Robot,
    route: Arc<Route>,
    leg: Leg,
    seq: u64,
    task: TaskId,
    now: Now,
}

impl StartJob {
    /// The robot it is of.
    pub fn robot(&self) -> &RobotId {
        self.robot.id()
    }

    /// The task it starts.
    pub fn task(&self) -> &TaskId {
        &self.task
    }

    /// Check and start the task on the copy, on `planner` (blocking).
    pub fn run(mut self, planner: &Planner) -> Started {
        let leg = self.leg;
        let check = self.robot.check_start(&self.route, leg, planner, None);
        let (out, replaced) = match check {
            Ok(()) => self.robot.start(
                self.task.clone(),
                self.route.clone(),
                leg,
                planner,
                self.now.posix,
            ),
            Err(_) => (Vec::new(), None),
        };
        Started {
            robot: self.robot,
            route: self.route,
            seq: self.seq,
            task: self.task,
            check,
            out,
            replaced,
        }
    }
}

/// A [`StartJob`] run, for [`Hub::submit_started`] or [`Hub::launched`].
#[derive(Debug)]
pub struct Started {
    pub(super) robot: Robot,
    route: Arc<Route>,
    pub(super) seq: u64,
    task: TaskId,
    /// Whether the task may start: `not_covered` or `unreachable` refuse it.
    pub(super) check: Result<(), ProtoError>,
    pub(super) out: Vec<Outgoing>,
    pub(super) replaced: Option<Ended>,
}

/// A cancelled task's stop, to be computed on a copy of its robot as it
/// was before the cancel ([`Robot::cancel_quick`]): a stopping connector
/// from where the robot is.
#[derive(Debug)]
pub struct StopJob {
    robot: Robot,
    task: TaskId,
    now: Now,
}

impl StopJob {
    /// The robot it is of.
    pub fn robot(&self) -> &RobotId {
        self.robot.id()
    }

    /// Cancel the task on the copy, stop and all, on `planner` (blocking).
    pub fn run(mut self, planner: &Planner) -> Stopped {
        let stop = match self.robot.cancel(&self.task, planner, self.now.posix) {
            // Its events were sent when the task was cancelled.
            Some((out, _)) => out
                .into_iter()
                .filter(|o| matches!(o, Outgoing::Switch(_)))
                .collect(),
            None => Vec::new(),
        };
        Stopped {
            robot: self.robot,
            stop,
        }
    }
}

/// A [`StopJob`] run, for [`Hub::stopped`]: the robot with its task
/// cancelled, and the stopping switch (none where none verified).
#[derive(Debug)]
pub struct Stopped {
    robot: Robot,
    stop: Vec<Outgoing>,
}

/// Work checked out to run off the lock ([`Hub::take_jobs`]).
#[derive(Debug)]
pub enum Job {
    /// A waiting task's start.
    Start(StartJob),
    /// A cancelled task's stop.
    Stop(StopJob),
}

/// A robot whose step runs off the lock ([`SlowPose`], [`StartJob`],
/// [`StopJob`]).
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
            leg: Leg::default(),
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
        let (result, out) = match self.accept(submit, route, Some(seq), started, planner, now) {
            Ok((status, out)) => (Ok(status), out),
            Err(e) => (Err(e), Vec::new()),
        };
        let (out, slow) = self.back_in(submit.robot.clone(), out, check_out.waiting, true, planner, now);
        (result, out, slow)
    }

    /// A [`StartJob`] of a waiting task run (checked out by
    /// [`Hub::launch`]): the task starts as the job started it, or fails or
    /// waits as its check says, unless something changed meanwhile: the
    /// robot (a cancel, another task), the task's turn or its route (new
    /// obstacles), or `planner` is not the one it ran on. Then whatever of
    /// the robot's tasks may start is started again on the robot as it is
    /// now. The robot's pose that waited is taken after.
    pub fn launched(
        &mut self,
        started: Started,
        same_planner: bool,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        let id = started.robot.id().clone();
        let Some(check_out) = self.checked_out.remove(&id) else {
            return (Vec::new(), None);
        };
        let current = self.index(&started.task).filter(|&i| {
            !check_out.void
                && same_planner
                && self.next_to_launch(&id, now) == Some(i)
                && self.tasks[i]
                    .route
                    .as_ref()
                    .is_some_and(|r| Arc::ptr_eq(r, &started.route))
        });
        let Some(i) = current else {
            return self.back_in(id, Vec::new(), check_out.waiting, true, planner, now);
        };
        match self.launch(i, Some(started), Connect::OffLock, planner, now) {
            Some(out) => self.back_in(id, out, check_out.waiting, true, planner, now),
            // It waits for its robot to end its switches: the next pose
            // tries again, not this job at once.
            None => self.back_in(id, Vec::new(), check_out.waiting, false, planner, now),
        }
    }

    /// A [`StartJob`] of a waiting task panicked: a bug, so the task fails
    /// rather than be tried again on every pose, and the robot goes back in
    /// as it was.
    pub fn start_panicked(
        &mut self,
        robot: &RobotId,
        task: &TaskId,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        let waiting = self.checked_out.remove(robot).and_then(|c| c.waiting);
        let mut out = Vec::new();
        if let Some(i) = self.index(task).filter(|&i| self.tasks[i].waiting()) {
            let error = ProtoError::new(
                ErrorCode::Internal,
                "navd failed while starting the task (a bug: its log says more); submit it again",
            );
            out.push(self.fail(i, error, now));
        }
        self.back_in(robot.clone(), out, waiting, true, planner, now)
    }

    /// A [`StopJob`] run: its stop is sent, and the robot goes back in as
    /// the job left it, unless something changed the robot meanwhile (a
    /// task started) or `planner` is not the one it ran on: then the stop
    /// is dropped, a stop being no longer what the robot needs. Then
    /// whatever of its tasks may start does, and the pose that waited is
    /// taken.
    pub fn stopped(
        &mut self,
        done: Stopped,
        same_planner: bool,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        let id = done.robot.id().clone();
        let Some(check_out) = self.checked_out.remove(&id) else {
            return (Vec::new(), None);
        };
        let mut out = Vec::new();
        if !check_out.void && same_planner && self.robots.contains_key(&id) {
            self.robots.insert(id.clone(), done.robot);
            out = done.stop;
        }
        self.back_in(id, out, check_out.waiting, true, planner, now)
    }

    /// What is to run off the lock: the starts [`Hub::launch`] and the
    /// stops [`Hub::cancel`] checked out since this was last asked. Each
    /// comes back through [`Hub::launched`] or [`Hub::stopped`].
    pub fn take_jobs(&mut self) -> Vec<Job> {
        std::mem::take(&mut self.jobs)
    }

    /// Check `before`'s robot out to compute the stop of its cancelled
    /// `task` on `before`, the robot as it was ([`Hub::take_jobs`]).
    pub(super) fn check_out_stop(&mut self, before: Robot, task: TaskId, now: Now) {
        self.checked_out.insert(before.id().clone(), CheckOut::default());
        self.jobs.push(Job::Stop(StopJob {
            robot: before,
            task,
            now,
        }));
    }

    /// Check task `i`'s robot out to start it off the lock
    /// ([`Hub::take_jobs`]).
    pub(super) fn check_out_start(&mut self, i: usize, now: Now) {
        let task = &self.tasks[i];
        let (Some(robot), Some(route)) = (self.robots.get(task.robot()), &task.route) else {
            return;
        };
        self.jobs.push(Job::Start(StartJob {
            robot: robot.clone(),
            route: route.clone(),
            leg: task.leg(),
            seq: task.record.seq,
            task: task.id().clone(),
            now,
        }));
        self.checked_out.insert(task.robot().clone(), CheckOut::default());
    }

    /// `robot` is back from off the lock, with `out` decided: if `advance`,
    /// whatever of its tasks may start now does, then the pose that waited
    /// is taken. Either may check it out again; the pose then waits on.
    fn back_in(
        &mut self,
        robot: RobotId,
        mut out: Vec<Outgoing>,
        waiting: Option<PoseUpdate>,
        advance: bool,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        if advance {
            out.extend(self.advance(&robot, planner, now));
        }
        match (self.checked_out.get_mut(&robot), waiting) {
            (Some(check_out), waiting @ Some(_)) => {
                check_out.waiting = waiting;
                (out, None)
            }
            (None, Some(pose)) => {
                let (more, slow) = self.on_pose(robot, pose, planner, now);
                out.extend(more);
                (out, slow)
            }
            (_, None) => (out, None),
        }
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
        let (out, again) = if check_out.void || !same_planner {
            self.on_pose(id.clone(), done.pose, planner, now)
        } else {
            self.robots.insert(id.clone(), done.robot);
            (self.took_pose(&id, done.out, done.ended, planner, now), None)
        };
        if let Some(again) = again {
            if let Some(c) = self.checked_out.get_mut(&id) {
                c.waiting = check_out.waiting;
            }
            return (out, Some(again));
        }
        self.back_in(id, out, check_out.waiting, true, planner, now)
    }

    /// Take `robot` back in as it was when it was checked out (what ran off
    /// the lock failed), then the pose that waited.
    pub fn release(
        &mut self,
        robot: &RobotId,
        planner: &Planner,
        now: Now,
    ) -> (Vec<Outgoing>, Option<SlowPose>) {
        let waiting = self.checked_out.remove(robot).and_then(|c| c.waiting);
        self.back_in(robot.clone(), Vec::new(), waiting, true, planner, now)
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
