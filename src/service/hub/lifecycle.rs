//! When each task starts, pauses and ends: the lifecycle's side of the
//! [`Hub`]. A task waits (`queued`, `scheduled`, `paused`) until its robot
//! is live and its turn has come ([`Hub::advance`], [`Hub::start_due`]),
//! starts from the robot's actual state ([`Hub::launch`]), pauses when its
//! robot stops being live ([`Hub::pause_silent`], [`Hub::executor_gone`])
//! and ends `done`, `failed` or `cancelled`; every change of its state goes
//! through [`Hub::transition`], along [`TaskState::may_become`].

use std::collections::HashSet;

use gracenav_proto::{ErrorCode, EventKind, ProtoError, RobotId, Start, TaskState, TaskSubmit};

use super::super::clock::Now;
use super::super::robot::{Ended, Outgoing, Robot};
use super::super::state::Planner;
use super::off_lock::Started;
use super::{Hub, Link, Task, OFFLINE_PAUSE};

/// Where a waiting task's start that needs a connector is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Connect {
    /// Off the lock, the robot checked out ([`Hub::take_jobs`]): a pose's
    /// step, a token back, a start time come, a route rebuilt.
    OffLock,
    /// Here, under the lock: a cancel, whose reply has always found the
    /// next task of the queue running.
    Here,
}

impl Hub {
    /// The map was replaced: every task still to run is planned again
    /// ([`Hub::unplanned`], then [`Hub::rebuilt`]). A running one pauses:
    /// its robot follows the self-contained switches it has, and the task
    /// resumes from wherever the robot is once its new route is built.
    pub fn map_changed(&mut self, now: Now) -> Vec<Outgoing> {
        let mut out = Vec::new();
        for i in 0..self.tasks.len() {
            if self.tasks[i].state().is_final() {
                continue;
            }
            self.tasks[i].route = None;
            if self.tasks[i].state() == TaskState::Running {
                out.push(self.pause(i, "the map was replaced: planning again".to_owned(), now));
            }
        }
        out
    }

    /// `robot`'s liveliness token went (its executor ended, or the link
    /// dropped): its running task pauses, and no task of it starts until the
    /// token is back and a pose has arrived since it went.
    pub fn executor_gone(&mut self, robot: &RobotId, now: Now) -> Vec<Outgoing> {
        // The poses before are the old executor's, not a sign of the new one.
        *self.links.entry(robot.clone()).or_default() = Link {
            heard: None,
            offline: true,
        };
        tracing::info!(%robot, "executor offline");
        match self.running_index(robot) {
            Some(i) => vec![self.pause(i, OFFLINE_PAUSE.to_owned(), now)],
            None => Vec::new(),
        }
    }

    /// `robot`'s liveliness token is there (again): with a pose since it
    /// went, its paused task resumes at once, else on its next pose.
    pub fn executor_back(&mut self, robot: &RobotId, planner: &Planner, now: Now) -> Vec<Outgoing> {
        match self.links.get_mut(robot) {
            Some(link) if link.offline => link.offline = false,
            // Already known live (or never seen): nothing changes.
            _ => return Vec::new(),
        }
        tracing::info!(%robot, "executor back online");
        self.advance(robot, planner, now)
    }

    /// Robots running a task that sent no pose for longer than the pose
    /// timeout are told to balance in place where they last were
    /// (`balancing`), and their tasks pause; the next pose resumes them.
    pub fn pause_silent(&mut self, now: Now) -> Vec<Outgoing> {
        let silent: Vec<(usize, [f64; 4])> = self
            .robots
            .iter()
            .filter(|(id, _)| !self.heard_within(id, now))
            .filter_map(|(_, r)| {
                let i = self.index(r.running_task()?)?;
                Some((i, r.last_pose.as_ref()?.state))
            })
            .collect();
        let reason = format!("no pose for {:.2} s", self.pose_timeout);
        let mut out = Vec::new();
        for (i, state) in silent {
            tracing::info!(task = %self.tasks[i].id(), robot = %self.tasks[i].robot(), "robot silent");
            out.push(self.event(i, now, EventKind::Balancing { state, why: None }));
            out.push(self.pause(i, reason.clone(), now));
        }
        out
    }

    /// When the next scheduled task is due (POSIX s), if one is later than
    /// `now`. Due tasks that still wait (for a route, for poses) start when
    /// those arrive, not on a timer.
    pub fn next_start(&self, now: Now) -> Option<f64> {
        self.tasks
            .iter()
            .filter(|t| t.state() == TaskState::Scheduled)
            .filter_map(|t| t.record.status.times.start_at)
            .filter(|&at| at > now.posix)
            .min_by(f64::total_cmp)
    }

    /// Start the scheduled tasks whose time has come.
    pub fn start_due(&mut self, planner: &Planner, now: Now) -> Vec<Outgoing> {
        let robots: HashSet<RobotId> = self
            .tasks
            .iter()
            .filter(|t| t.due(now))
            .map(|t| t.robot().clone())
            .collect();
        robots
            .iter()
            .flat_map(|robot| self.advance(robot, planner, now))
            .collect()
    }

    /// What a submit becomes at once: running, or waiting its turn.
    pub(super) fn initial_state(&self, submit: &TaskSubmit, now: Now) -> TaskState {
        match submit.start {
            Start::Now => TaskState::Running,
            Start::At(t) if t <= now.posix => TaskState::Running,
            Start::At(_) => TaskState::Scheduled,
            Start::AfterCurrent if self.idle(&submit.robot) => TaskState::Running,
            Start::AfterCurrent => TaskState::Queued,
        }
    }

    /// The robot runs nothing and nothing of its waits to resume or queues.
    pub(super) fn idle(&self, robot: &RobotId) -> bool {
        self.robots.get(robot).is_none_or(|r| r.running_task().is_none())
            && !self
                .tasks
                .iter()
                .any(|t| t.robot() == robot && matches!(t.state(), TaskState::Paused | TaskState::Queued))
    }

    /// Start whatever of `robot`'s tasks may start now, in turn; a start
    /// that needs a connector off the lock ([`Hub::launch`]).
    pub(super) fn advance(&mut self, robot: &RobotId, planner: &Planner, now: Now) -> Vec<Outgoing> {
        self.advance_by(robot, Connect::OffLock, planner, now)
    }

    /// [`Hub::advance`], computing a connector `connect` says where.
    pub(super) fn advance_by(
        &mut self,
        robot: &RobotId,
        connect: Connect,
        planner: &Planner,
        now: Now,
    ) -> Vec<Outgoing> {
        let mut out = Vec::new();
        // Each launch leaves its task running or failed, so none is picked
        // twice; a launch that cannot act stops the loop.
        while let Some(i) = self.next_to_launch(robot, now) {
            match self.launch(i, None, connect, planner, now) {
                Some(msgs) => out.extend(msgs),
                None => break,
            }
        }
        out
    }

    /// The task of `robot` to start now, if it is ready (has its route, and
    /// the robot has sent a pose): a due scheduled task, the earliest first,
    /// even over a running one; else, if the robot is idle, its paused task
    /// or the head of its queue.
    pub(super) fn next_to_launch(&self, robot: &RobotId, now: Now) -> Option<usize> {
        if !self.has_waiting(robot) {
            return None;
        }
        let running = self.robots.get(robot)?.running_task().is_some();
        let mine = |t: &Task| t.robot() == robot;
        let due = (0..self.tasks.len())
            .filter(|&i| mine(&self.tasks[i]) && self.tasks[i].due(now))
            .min_by(|&a, &b| {
                let at = |i: usize| {
                    self.tasks[i]
                        .record
                        .status
                        .times
                        .start_at
                        .unwrap_or(f64::NEG_INFINITY)
                };
                at(a).total_cmp(&at(b))
            });
        let next = match due {
            Some(i) => Some(i),
            None if running => None,
            None => self
                .tasks
                .iter()
                .position(|t| mine(t) && t.state() == TaskState::Paused)
                .or_else(|| {
                    self.tasks
                        .iter()
                        .position(|t| mine(t) && t.state() == TaskState::Queued)
                }),
        }?;
        // The one whose turn it is waits for its route rather than let a
        // later one overtake it.
        self.tasks[next].route.is_some().then_some(next)
    }

    /// Start task `i` on its robot: every `Robot::start` goes through here,
    /// or its result computed off the lock (`started`, from [`StartJob::run`]
    /// on this robot as it is).
    /// It starts from its stored leg, from the robot's actual state; a task
    /// whose goal that state no longer leads to fails. A paused task whose
    /// robot still executes a switch waits instead: the robot follows the
    /// self-contained switches it had (after a map put, say), between the
    /// new library's funnels or in ones that lead elsewhere, and comes to
    /// rest where the last one ends; each pose tries again, and once the
    /// robot holds no switch the task starts or fails. `None` if the task
    /// has no route, its robot is not live, or it waits so.
    ///
    /// With [`Connect::OffLock`], a waiting task whose start needs a
    /// connector starts off the lock: its robot is checked out with a
    /// [`StartJob`] ([`Hub::take_jobs`]), and the task starts when the job
    /// is back ([`Hub::launched`]); so it does while its robot is checked
    /// out for other work. `None` then too.
    pub(super) fn launch(
        &mut self,
        i: usize,
        started: Option<Started>,
        connect: Connect,
        planner: &Planner,
        now: Now,
    ) -> Option<Vec<Outgoing>> {
        if self.check_live(self.tasks[i].robot(), now).is_err() {
            return None;
        }
        let route = self.tasks[i].route.clone()?;
        let (task, leg) = (self.tasks[i].id().clone(), self.tasks[i].leg());
        let paused = self.tasks[i].state() == TaskState::Paused;
        let waiting = self.tasks[i].waiting();
        let robot_id = self.tasks[i].robot().clone();
        let off_lock = started.is_none() && waiting && connect == Connect::OffLock;
        if off_lock && self.checked_out.contains_key(&robot_id) {
            return None;
        }
        let robot = self.robot_mut(&robot_id)?;
        let executing = robot.last_pose.as_ref()?.executing.is_some();
        let result = match started {
            Some(s) => s.check.map(|()| {
                *robot = s.robot;
                (s.out, s.replaced)
            }),
            // Accepted running: its start was checked before it was.
            None if !waiting => Ok(robot.start(task.clone(), route, leg, planner, now.posix)),
            None if !off_lock => robot
                .check_start(&route, leg, planner, None)
                .map(|()| robot.start(task.clone(), route, leg, planner, now.posix)),
            None => match robot.start_quick(task.clone(), route, leg, planner, now.posix) {
                Some(result) => result,
                None => {
                    self.check_out_start(i, now);
                    return None;
                }
            },
        };
        let (started, replaced) = match result {
            Ok(started) => started,
            Err(e) if paused && executing => {
                tracing::debug!(%task, code = %e.code, message = e.message, "a paused task waits for its robot to end its switches");
                return None;
            }
            Err(e) => {
                tracing::info!(%task, code = %e.code, message = e.message, "a waiting task cannot start");
                return Some(vec![self.fail(i, e, now)]);
            }
        };
        let mut out = Vec::new();
        if paused {
            out.push(self.event(i, now, EventKind::Resumed));
        }
        out.extend(started);
        if let Some(ended) = replaced {
            self.ended(ended, now);
        }
        out.extend(self.replace_paused(i, now));
        let was = self.tasks[i].state();
        let start = |task: &mut Task| {
            task.record.status.times.started.get_or_insert(now.posix);
        };
        if was == TaskState::Running {
            // Accepted running: it starts now, in the state it has.
            start(&mut self.tasks[i]);
            self.save(i);
        } else {
            self.transition(i, TaskState::Running, start);
        }
        tracing::info!(%task, from = ?was, "task running");
        Some(out)
    }

    /// Pause running task `i`, saying why: its robot's supervisor goes, and
    /// the leg it had come to is kept, so that the task resumes there.
    pub(super) fn pause(&mut self, i: usize, reason: String, now: Now) -> Outgoing {
        let robot = self.tasks[i].robot().clone();
        if let Some(leg) = self.robot_mut(&robot).and_then(Robot::suspend) {
            let progress = &mut self.tasks[i].record.status.progress;
            progress.goal_index = leg.goal_index;
            progress.loop_index = leg.loop_index;
        }
        self.transition(i, TaskState::Paused, |_| {});
        tracing::info!(task = %self.tasks[i].id(), reason, "task paused");
        self.event(i, now, EventKind::Paused { reason })
    }

    /// The index of the task `robot` runs.
    pub(super) fn running_index(&self, robot: &RobotId) -> Option<usize> {
        self.index(self.robots.get(robot)?.running_task()?)
    }

    /// A pose from `robot` arrived at most the pose timeout before `now`.
    pub(super) fn heard_within(&self, robot: &RobotId, now: Now) -> bool {
        self.links
            .get(robot)
            .and_then(|l| l.heard)
            .is_some_and(|t| now.mono - t <= self.pose_timeout)
    }

    /// `Ok` if a task may run on `robot` now: its token has not gone and
    /// its last pose is recent; else `robot_offline` saying which.
    pub(super) fn check_live(&self, robot: &RobotId, now: Now) -> Result<(), ProtoError> {
        let link = self.links.get(robot).copied().unwrap_or_default();
        let why = if link.offline {
            format!("robot {robot}'s executor is offline: its liveliness token is gone")
        } else if !self.heard_within(robot, now) {
            let silent = link.heard.map_or(f64::INFINITY, |t| now.mono - t);
            format!("no pose from robot {robot} for {silent:.2} s")
        } else {
            return Ok(());
        };
        Err(ProtoError::new(ErrorCode::RobotOffline, why))
    }

    /// Task `i` starts over its robot's paused task (restored after a
    /// restart, waiting for poses), which is replaced like a running one.
    pub(super) fn replace_paused(&mut self, i: usize, now: Now) -> Vec<Outgoing> {
        let robot = self.tasks[i].robot().clone();
        let paused: Vec<usize> = (0..self.tasks.len())
            .filter(|&j| j != i && self.tasks[j].robot() == &robot)
            .filter(|&j| self.tasks[j].state() == TaskState::Paused)
            .collect();
        paused
            .into_iter()
            .map(|j| {
                self.finish(j, TaskState::Cancelled, None, now);
                self.event(j, now, EventKind::Cancelled)
            })
            .collect()
    }

    /// Record the progress of `robot`'s running task if its last step
    /// brought it to a new leg, a goal reached or a loop done
    /// ([`Robot::moved_on`]), so that a restart resumes from there; a task
    /// that ended with that goal is recorded by [`Hub::ended`].
    pub(super) fn note_progress(&mut self, robot: &RobotId) {
        let Some(r) = self.robots.get_mut(robot) else {
            return;
        };
        let Some(leg) = r.moved_on() else { return };
        let Some(i) = r.running_task().cloned().and_then(|task| self.index(&task)) else {
            return;
        };
        let progress = &mut self.tasks[i].record.status.progress;
        progress.goal_index = leg.goal_index;
        progress.loop_index = leg.loop_index;
        self.save(i);
    }

    /// A task the robot ended (`done`, `cancelled`, replaced).
    pub(super) fn ended(&mut self, ended: Ended, now: Now) {
        if let Some(i) = self.index(&ended.task) {
            self.finish(i, ended.state, None, now);
        }
    }

    /// Task `i` failed with `error`; the `failed` event.
    pub(super) fn fail(&mut self, i: usize, error: ProtoError, now: Now) -> Outgoing {
        let kind = EventKind::Failed {
            code: error.code,
            message: error.message.clone(),
        };
        self.finish(i, TaskState::Failed, Some(error), now);
        self.event(i, now, kind)
    }

    /// Put task `i` in its final `state`.
    pub(super) fn finish(&mut self, i: usize, state: TaskState, error: Option<ProtoError>, now: Now) {
        self.transition(i, state, |task| {
            task.route = None;
            task.record.status.times.ended = Some(now.posix);
            task.record.status.error = error;
            task.record.status.progress.policies_to_go = None;
            task.record.status.progress.time_to_go = None;
        });
    }

    /// Move task `i` to `next`, with what changes with it, and store it:
    /// the only writer of a task's state, and only along the lifecycle
    /// ([`TaskState::may_become`]). Any other move would be a bug here: it
    /// is refused and logged (in debug builds, a panic, so tests find it).
    pub(super) fn transition(&mut self, i: usize, next: TaskState, change: impl FnOnce(&mut Task)) -> bool {
        let from = self.tasks[i].state();
        debug_assert!(
            from.may_become(next),
            "task {}: {from:?} → {next:?}",
            self.tasks[i].id()
        );
        if !from.may_become(next) {
            tracing::error!(task = %self.tasks[i].id(), ?from, to = ?next, "a task may not make this transition; refused");
            return false;
        }
        let was_waiting = self.tasks[i].waiting();
        change(&mut self.tasks[i]);
        self.tasks[i].record.status.state = next;
        self.count_waiting(i, was_waiting, self.tasks[i].waiting());
        self.save(i);
        true
    }

    /// Keep [`Hub::waiting`] for task `i`, which waited (`was`) and waits
    /// now (`is`).
    pub(super) fn count_waiting(&mut self, i: usize, was: bool, is: bool) {
        let robot = self.tasks[i].robot();
        match (was, is) {
            (false, true) => *self.waiting.entry(robot.clone()).or_default() += 1,
            (true, false) => {
                if let Some(n) = self.waiting.get_mut(robot) {
                    *n -= 1;
                    if *n == 0 {
                        self.waiting.remove(robot);
                    }
                }
            }
            _ => {}
        }
    }

    /// Whether `robot` has a task waiting; checked against the tasks
    /// themselves in debug builds, so that every test checks the count.
    pub(super) fn has_waiting(&self, robot: &RobotId) -> bool {
        let counted = self.waiting.get(robot).copied().unwrap_or(0);
        debug_assert_eq!(
            counted,
            self.tasks
                .iter()
                .filter(|t| t.robot() == robot && t.waiting())
                .count(),
            "{robot}'s waiting tasks miscounted"
        );
        counted > 0
    }

    /// Issue the write of task `i`'s record
    /// ([`Journal::update`](super::super::store::Journal::update)), done off
    /// the lock: its robot's messages from now on leave after it
    /// ([`Hub::write_stamp`]).
    pub(super) fn save(&mut self, i: usize) {
        let n = self.store.update(&self.tasks[i].record);
        self.stamps.insert(self.tasks[i].robot().clone(), n);
    }
}
