//! The service's whole mutable state, synchronous: the robots seen so far and
//! the task registry, which decides when each task starts and keeps its
//! record in the [`Store`]. The async shell feeds it decoded requests, poses,
//! rebuilt routes and timer ticks and publishes what it returns; nothing here
//! touches the network.
//!
//! A task is accepted `running`, `queued` (`start: after_current`: behind the
//! robot's current task and the tasks queued before it) or `scheduled`
//! (`start: {"at": …}`: at that time it starts as `now` would, replacing the
//! current task). It runs until it ends `done`, `failed` or `cancelled`; then
//! the head of the robot's queue starts. After a restart, a task that was
//! running waits `paused` until its route is rebuilt and its robot's poses
//! arrive, then resumes from the robot's actual state, on the leg (goal and
//! loop) it had come to.
//!
//! A task runs only on a live robot: one whose liveliness token has not gone
//! ([`Hub::executor_gone`]) and whose last pose is at most the pose timeout
//! old. A running task whose robot stops being live pauses the same way
//! ([`Hub::pause_silent`] tells a silent robot to balance first), and
//! resumes from the robot's actual state once it is live again.
//!
//! Every change is written to the store before the messages announcing it
//! are returned, and an accept that cannot be written is refused.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use gracenav_proto::{
    ErrorCode, Event, EventKind, PoseUpdate, ProtoError, RobotId, Start, TaskCancel, TaskId, TaskList,
    TaskState, TaskStatus, TaskStatusRequest, TaskSubmit, TaskTimes,
};

use crate::tree::Tree;

use super::clock::Now;
use super::config::{ServiceConfig, FORGET_AFTER};
use super::obstacles::Overlay;
use super::robot::{Ended, Outgoing, Robot};
use super::route::{Leg, Route};
use super::state::Planner;
use super::store::{Store, StoreError, StoredTask};

/// Why a task restored after a restart is paused.
const RESTART_PAUSE: &str = "navd restarted; the task resumes when the robot's poses arrive";

/// Why a task whose robot's liveliness token went is paused.
const OFFLINE_PAUSE: &str = "executor offline";

/// What navd knows of a robot's link, beside its poses.
#[derive(Debug, Clone, Copy, Default)]
struct Link {
    /// When its last valid pose arrived (navd's monotonic clock, [`Now::mono`]).
    heard: Option<f64>,
    /// Its liveliness token went and has not come back.
    offline: bool,
}

/// A task navd knows.
#[derive(Debug)]
struct Task {
    /// What the store holds for it.
    record: StoredTask,
    /// The trees it runs along: the submit's, or rebuilt after a restart.
    /// `None` while being rebuilt and once the task has ended.
    route: Option<Arc<Route>>,
}

impl Task {
    fn state(&self) -> TaskState {
        self.record.status.state
    }

    fn id(&self) -> &TaskId {
        &self.record.status.task
    }

    fn robot(&self) -> &RobotId {
        &self.record.status.robot
    }

    /// The leg to start from: the first, or where it had come to before a
    /// restart.
    fn leg(&self) -> Leg {
        let p = &self.record.status.progress;
        Leg {
            goal_index: p.goal_index,
            loop_index: p.loop_index,
            resting: false,
        }
    }

    /// Waiting to start or resume (not final, not with the robot).
    fn waiting(&self) -> bool {
        matches!(
            self.state(),
            TaskState::Queued | TaskState::Scheduled | TaskState::Paused
        )
    }

    /// A scheduled task whose start time has come.
    fn due(&self, now: Now) -> bool {
        self.state() == TaskState::Scheduled
            && self.record.status.times.start_at.is_none_or(|t| t <= now.posix)
    }
}

/// A robot's pose whose step needs a connector, with a copy of the robot to
/// run it on. A connector costs milliseconds of closed-loop verification:
/// run under the registry's lock (or in the pose callback), it would hold
/// up every other robot's poses, so the step runs on the blocking pool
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
    robot: Robot,
    route: Arc<Route>,
    seq: u64,
    /// Whether the task may start: `not_covered` or `unreachable` refuse it.
    check: Result<(), ProtoError>,
    out: Vec<Outgoing>,
    replaced: Option<Ended>,
}

/// A robot whose step runs off the lock ([`SlowPose`], [`StartJob`]).
#[derive(Debug, Default)]
struct CheckOut {
    /// Something changed the robot since: the step's result is stale.
    void: bool,
    /// The latest pose that arrived since, taken once the step is back.
    waiting: Option<PoseUpdate>,
}

/// Robots and tasks.
#[derive(Debug)]
pub struct Hub {
    robots: HashMap<RobotId, Robot>,
    /// Robots whose pose's step runs off the lock, by id.
    checked_out: HashMap<RobotId, CheckOut>,
    /// Robots heard from or whose token went, by id.
    links: HashMap<RobotId, Link>,
    /// Every known task, oldest first.
    tasks: Vec<Task>,
    /// The number of the next task id, `t<n>`; never one a store has held.
    next_seq: u64,
    store: Store,
    max_finished_tasks: usize,
    max_waiting_tasks: usize,
    max_robots: usize,
    /// Seconds without a pose after which a robot is not live.
    pose_timeout: f64,
}

impl Hub {
    /// The registry of `store`'s tasks. Tasks that were running come back
    /// `paused` (their routes are rebuilt by [`Hub::rebuilt`]); the returned
    /// messages announce that.
    pub fn open(store: Store, config: &ServiceConfig, now: Now) -> Result<(Hub, Vec<Outgoing>), StoreError> {
        let loaded = store.load()?;
        let mut hub = Hub {
            robots: HashMap::new(),
            checked_out: HashMap::new(),
            links: HashMap::new(),
            tasks: loaded
                .tasks
                .into_iter()
                .map(|record| Task { record, route: None })
                .collect(),
            next_seq: loaded.next_seq,
            store,
            max_finished_tasks: config.max_finished_tasks,
            max_waiting_tasks: config.max_waiting_tasks,
            max_robots: config.max_robots,
            pose_timeout: config.pose_timeout,
        };
        let mut out = Vec::new();
        for i in 0..hub.tasks.len() {
            if matches!(hub.tasks[i].state(), TaskState::Running | TaskState::Paused) {
                hub.set_state(i, TaskState::Paused);
                out.push(hub.event(
                    i,
                    now,
                    EventKind::Paused {
                        reason: RESTART_PAUSE.to_owned(),
                    },
                ));
            }
        }
        let waiting = hub.tasks.iter().filter(|t| t.waiting()).count();
        tracing::info!(
            database = hub.store.path(),
            tasks = hub.tasks.len(),
            waiting,
            next = hub.next_seq,
            "task registry loaded"
        );
        Ok((hub, out))
    }

    /// Tasks that wait without a route (restored from the store): the shell
    /// rebuilds each from its submit and hands it to [`Hub::rebuilt`].
    pub fn unplanned(&self) -> Vec<(TaskId, TaskSubmit)> {
        self.tasks
            .iter()
            .filter(|t| t.waiting() && t.route.is_none())
            .map(|t| (t.id().clone(), t.record.submit.clone()))
            .collect()
    }

    /// A restored task's route, or why it can no longer be built (the map
    /// changed, say): the task then fails.
    pub fn rebuilt(
        &mut self,
        task: &TaskId,
        route: Result<Route, ProtoError>,
        planner: &Planner,
        now: Now,
    ) -> Vec<Outgoing> {
        let Some(i) = self.index(task).filter(|&i| self.tasks[i].waiting()) else {
            return Vec::new(); // cancelled meanwhile
        };
        let mut out = Vec::new();
        match route {
            Ok(route) => self.tasks[i].route = Some(Arc::new(route)),
            Err(e) => {
                tracing::warn!(%task, code = %e.code, message = e.message, "a restored task cannot be planned");
                out.push(self.fail(i, e, now));
            }
        }
        let robot = self.tasks[i].robot().clone();
        out.extend(self.advance(&robot, planner, now));
        out
    }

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

    /// Checks on a submit that need no tree: a robot that has been seen and
    /// is live if the task would start now, room for one more waiting task.
    pub fn precheck(&self, submit: &TaskSubmit, now: Now) -> Result<(), ProtoError> {
        if !self.robots.contains_key(&submit.robot) {
            return Err(unknown_robot(&submit.robot));
        }
        let starts = self.initial_state(submit, now) == TaskState::Running;
        if starts {
            self.check_live(&submit.robot, now)?;
        }
        let waiting = self.tasks.iter().filter(|t| t.waiting()).count();
        if !starts && waiting >= self.max_waiting_tasks {
            return Err(ProtoError::new(
                ErrorCode::Busy,
                format!(
                    "{waiting} tasks are already waiting to start, navd's limit is {}",
                    self.max_waiting_tasks
                ),
            ));
        }
        Ok(())
    }

    /// Accept a submitted task along `route`: store it, then start it now or
    /// leave it queued or scheduled. A task that starts now must lead from
    /// the robot's state to the goal. Returns its status and the messages
    /// to send.
    pub fn submit(
        &mut self,
        submit: &TaskSubmit,
        route: Arc<Route>,
        planner: &Planner,
        now: Now,
    ) -> Result<(TaskStatus, Vec<Outgoing>), ProtoError> {
        self.accept(submit, route, None, None, planner, now)
    }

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

    /// [`Hub::submit`], under id number `seq` if one was reserved for it,
    /// with the start computed off the lock if there is one.
    fn accept(
        &mut self,
        submit: &TaskSubmit,
        route: Arc<Route>,
        seq: Option<u64>,
        started: Option<Started>,
        planner: &Planner,
        now: Now,
    ) -> Result<(TaskStatus, Vec<Outgoing>), ProtoError> {
        self.precheck(submit, now)?;
        let state = self.initial_state(submit, now);
        let started = started.filter(|_| state == TaskState::Running);
        if state == TaskState::Running {
            match &started {
                Some(s) => s.check.clone()?,
                None => {
                    if let Some(robot) = self.robots.get(&submit.robot) {
                        robot.check_start(&route, Leg::default(), planner)?;
                    }
                }
            }
        }
        let seq = seq.unwrap_or(self.next_seq);
        let record = self.record(seq, submit, state, now);
        let task = record.status.task.clone();
        // Written before anything is announced: an accepted task survives a
        // crash at any later moment.
        self.store.insert(&record).map_err(|e| {
            tracing::error!(error = %e, "cannot store a task; refused");
            ProtoError::new(
                ErrorCode::Internal,
                format!("the task could not be stored, so it was not accepted: {e}"),
            )
        })?;
        self.next_seq = self.next_seq.max(seq + 1);
        self.tasks.push(Task {
            record,
            route: Some(route),
        });
        let i = self.tasks.len() - 1;
        let mut out = vec![self.event(i, now, EventKind::Accepted { state })];
        if state == TaskState::Running {
            out.extend(self.launch(i, started, planner, now).unwrap_or_default());
        }
        self.forget_old();
        let status = self
            .status_of(&task, planner)
            .ok_or_else(|| unknown_task(&task))?;
        Ok((status, out))
    }

    /// Cancel a task, running or waiting; an ended task keeps its final
    /// status. The robot's queue moves on.
    pub fn cancel(
        &mut self,
        cancel: &TaskCancel,
        planner: &Planner,
        now: Now,
    ) -> Result<(TaskStatus, Vec<Outgoing>), ProtoError> {
        let i = self
            .index(&cancel.task)
            .ok_or_else(|| unknown_task(&cancel.task))?;
        let mut out = Vec::new();
        if !self.tasks[i].state().is_final() {
            let robot = self.tasks[i].robot().clone();
            match self
                .robot_mut(&robot)
                .and_then(|r| r.cancel(&cancel.task, planner, now.posix))
            {
                Some((msgs, ended)) => {
                    out = msgs;
                    self.ended(ended, now);
                }
                None => {
                    self.finish(i, TaskState::Cancelled, None, now);
                    out.push(self.event(i, now, EventKind::Cancelled));
                }
            }
            out.extend(self.advance(&robot, planner, now));
        }
        let status = self
            .status_of(&cancel.task, planner)
            .ok_or_else(|| unknown_task(&cancel.task))?;
        Ok((status, out))
    }

    /// The tasks a status request matches, oldest first.
    pub fn status(&self, request: &TaskStatusRequest, planner: &Planner) -> Result<TaskList, ProtoError> {
        if let Some(robot) = &request.robot {
            // A robot with tasks is known even before its poses come back
            // after a restart.
            if !self.robots.contains_key(robot) && !self.tasks.iter().any(|t| t.robot() == robot) {
                return Err(unknown_robot(robot));
            }
        }
        let tasks: Vec<TaskStatus> = self
            .tasks
            .iter()
            .filter(|t| request.task.as_ref().is_none_or(|id| id == t.id()))
            .filter(|t| request.robot.as_ref().is_none_or(|id| id == t.robot()))
            .filter_map(|t| self.status_of(t.id(), planner))
            .collect();
        if let (Some(id), true) = (&request.task, tasks.is_empty()) {
            return Err(unknown_task(id));
        }
        Ok(TaskList { tasks })
    }

    /// Whether a pose from `robot` may be taken: a known robot's always; a
    /// new one's while fewer than `max_robots` are known. Idle robots make
    /// room when [`Hub::forget_idle`] runs on the service's pose check, not
    /// here: in a flood of new ids this runs on every pose, under the lock.
    pub fn admits(&self, robot: &RobotId) -> bool {
        self.robots.contains_key(robot) || self.robots.len() < self.max_robots
    }

    /// The tree `robot` is on now, toward its running task's goal.
    pub fn tree_of(&self, robot: &RobotId) -> Option<Arc<Tree>> {
        self.robots.get(robot)?.tree().cloned()
    }

    /// Whether `robot` is known: it has been heard from, or holds a task.
    pub fn knows(&self, robot: &RobotId) -> bool {
        self.robots.contains_key(robot) || self.links.contains_key(robot)
    }

    /// Forget robots that hold no task (running, queued, scheduled or
    /// paused) and have not been heard from for [`FORGET_AFTER`] s: their
    /// supervisor and link go, their finished tasks' records stay. A robot
    /// that comes back is new again; its executor's switch ids carry on as
    /// after a restart.
    pub fn forget_idle(&mut self, now: Now) {
        let busy: HashSet<&RobotId> = self
            .tasks
            .iter()
            .filter(|t| !t.state().is_final())
            .map(Task::robot)
            .collect();
        let stale = |link: Option<&Link>| {
            link.and_then(|l| l.heard)
                .is_none_or(|h| now.mono - h > FORGET_AFTER)
        };
        let forgotten: Vec<RobotId> = self
            .robots
            .keys()
            .chain(self.links.keys())
            .filter(|id| !busy.contains(id) && stale(self.links.get(*id)))
            .cloned()
            .collect();
        for id in &forgotten {
            self.robots.remove(id);
            self.links.remove(id);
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
        self.note_progress(robot, &out, planner);
        if let Some(ended) = ended {
            self.ended(ended, now);
        }
        if idle {
            out.extend(self.advance(robot, planner, now));
        }
        out
    }

    /// Every task that has a route, with it: what new obstacles concern.
    pub fn routes(&self) -> Vec<(TaskId, Arc<Route>)> {
        self.tasks
            .iter()
            .filter_map(|t| Some((t.id().clone(), t.route.clone()?)))
            .collect()
    }

    /// Plan among `overlay`'s obstacles from now on. `repaired` holds, by
    /// task, a route as [`Hub::routes`] gave it and that route repaired for
    /// `overlay`; a task whose route is another by now (accepted or rebuilt
    /// since) has its own repaired here. Running robots go on along their
    /// new routes at once ([`Robot::reroute`]).
    pub fn reroute(
        &mut self,
        overlay: &Arc<Overlay>,
        mut repaired: HashMap<TaskId, (Arc<Route>, Arc<Route>)>,
        planner: &Planner,
        now: Now,
    ) -> Vec<Outgoing> {
        let mut out = Vec::new();
        for i in 0..self.tasks.len() {
            let Some(route) = self.tasks[i].route.clone() else {
                continue;
            };
            let new = match repaired.remove(self.tasks[i].id()) {
                Some((old, new)) if Arc::ptr_eq(&old, &route) => new,
                _ => Arc::new(planner.repaired(&route, overlay.clone())),
            };
            self.tasks[i].route = Some(new.clone());
            let task = self.tasks[i].id().clone();
            let robot_id = self.tasks[i].robot().clone();
            let Some(robot) = self
                .robot_mut(&robot_id)
                .filter(|r| r.running_task() == Some(&task))
            else {
                continue;
            };
            let (sent, ended) = robot.reroute(new, planner, now.posix);
            self.note_progress(&robot_id, &sent, planner);
            out.extend(sent);
            if let Some(ended) = ended {
                self.ended(ended, now);
                out.extend(self.advance(&robot_id, planner, now));
            }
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
    fn initial_state(&self, submit: &TaskSubmit, now: Now) -> TaskState {
        match submit.start {
            Start::Now => TaskState::Running,
            Start::At(t) if t <= now.posix => TaskState::Running,
            Start::At(_) => TaskState::Scheduled,
            Start::AfterCurrent if self.idle(&submit.robot) => TaskState::Running,
            Start::AfterCurrent => TaskState::Queued,
        }
    }

    /// The robot runs nothing and nothing of its waits to resume or queues.
    fn idle(&self, robot: &RobotId) -> bool {
        self.robots.get(robot).is_none_or(|r| r.running_task().is_none())
            && !self
                .tasks
                .iter()
                .any(|t| t.robot() == robot && matches!(t.state(), TaskState::Paused | TaskState::Queued))
    }

    /// The record of a new task, under id number `seq`.
    fn record(&self, seq: u64, submit: &TaskSubmit, state: TaskState, now: Now) -> StoredTask {
        StoredTask {
            seq,
            submit: submit.clone(),
            status: TaskStatus {
                task: task_id(seq),
                robot: submit.robot.clone(),
                state,
                progress: Default::default(),
                times: TaskTimes {
                    accepted: now.posix,
                    // A time in the past means now (proto/README.md), so
                    // that is when it is to start: a negative or stale time
                    // is not shown as if it were.
                    start_at: match submit.start {
                        Start::At(t) => Some(t.max(now.posix)),
                        _ => None,
                    },
                    started: None,
                    ended: None,
                },
                error: None,
            },
        }
    }

    /// Start whatever of `robot`'s tasks may start now, in turn.
    fn advance(&mut self, robot: &RobotId, planner: &Planner, now: Now) -> Vec<Outgoing> {
        let mut out = Vec::new();
        // Each launch leaves its task running or failed, so none is picked
        // twice; a launch that cannot act stops the loop.
        while let Some(i) = self.next_to_launch(robot, now) {
            match self.launch(i, None, planner, now) {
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
    fn next_to_launch(&self, robot: &RobotId, now: Now) -> Option<usize> {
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
    /// on this robot as it is, its check passed).
    /// It starts from its stored leg, from the robot's actual state; a task
    /// whose goal that state no longer leads to fails. A paused task whose
    /// robot still executes a switch waits instead: the robot follows the
    /// self-contained switches it had (after a map put, say), between the
    /// new library's funnels or in ones that lead elsewhere, and comes to
    /// rest where the last one ends; each pose tries again, and once the
    /// robot holds no switch the task starts or fails. `None` if the task
    /// has no route, its robot is not live, or it waits so.
    fn launch(
        &mut self,
        i: usize,
        started: Option<Started>,
        planner: &Planner,
        now: Now,
    ) -> Option<Vec<Outgoing>> {
        if self.check_live(self.tasks[i].robot(), now).is_err() {
            return None;
        }
        let route = self.tasks[i].route.clone()?;
        let (task, leg) = (self.tasks[i].id().clone(), self.tasks[i].leg());
        let paused = self.tasks[i].state() == TaskState::Paused;
        let robot_id = self.tasks[i].robot().clone();
        let robot = self.robot_mut(&robot_id)?;
        let (started, replaced) = match started {
            Some(s) => {
                *robot = s.robot;
                (s.out, s.replaced)
            }
            None => {
                let executing = robot.last_pose.as_ref()?.executing.is_some();
                match robot.check_start(&route, leg, planner) {
                    Ok(()) => {}
                    Err(e) if paused && executing => {
                        tracing::debug!(%task, code = %e.code, message = e.message, "a paused task waits for its robot to end its switches");
                        return None;
                    }
                    Err(e) => {
                        tracing::info!(%task, code = %e.code, message = e.message, "a waiting task cannot start");
                        return Some(vec![self.fail(i, e, now)]);
                    }
                }
                robot.start(task.clone(), route, leg, planner, now.posix)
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
        self.tasks[i].record.status.times.started.get_or_insert(now.posix);
        self.set_state(i, TaskState::Running);
        tracing::info!(%task, from = ?was, "task running");
        Some(out)
    }

    /// Pause running task `i`, saying why: its robot's supervisor goes, and
    /// the leg it had come to is kept, so that the task resumes there.
    fn pause(&mut self, i: usize, reason: String, now: Now) -> Outgoing {
        let robot = self.tasks[i].robot().clone();
        if let Some(leg) = self.robot_mut(&robot).and_then(Robot::suspend) {
            let progress = &mut self.tasks[i].record.status.progress;
            progress.goal_index = leg.goal_index;
            progress.loop_index = leg.loop_index;
        }
        self.set_state(i, TaskState::Paused);
        tracing::info!(task = %self.tasks[i].id(), reason, "task paused");
        self.event(i, now, EventKind::Paused { reason })
    }

    /// `robot`, to be changed: a step of its that runs off the lock
    /// ([`SlowPose`]) is void, and runs again once it is back.
    fn robot_mut(&mut self, robot: &RobotId) -> Option<&mut Robot> {
        if let Some(out) = self.checked_out.get_mut(robot) {
            out.void = true;
        }
        self.robots.get_mut(robot)
    }

    /// The index of the task `robot` runs.
    fn running_index(&self, robot: &RobotId) -> Option<usize> {
        self.index(self.robots.get(robot)?.running_task()?)
    }

    /// A pose from `robot` arrived at most the pose timeout before `now`.
    fn heard_within(&self, robot: &RobotId, now: Now) -> bool {
        self.links
            .get(robot)
            .and_then(|l| l.heard)
            .is_some_and(|t| now.mono - t <= self.pose_timeout)
    }

    /// `Ok` if a task may run on `robot` now: its token has not gone and
    /// its last pose is recent; else `robot_offline` saying which.
    fn check_live(&self, robot: &RobotId, now: Now) -> Result<(), ProtoError> {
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
    fn replace_paused(&mut self, i: usize, now: Now) -> Vec<Outgoing> {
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

    /// A goal reached or a loop done moves the running task's stored
    /// progress, so a restart resumes from there.
    fn note_progress(&mut self, robot: &RobotId, out: &[Outgoing], planner: &Planner) {
        let moved = out.iter().any(|m| {
            matches!(
                m,
                Outgoing::Event(Event {
                    kind: EventKind::GoalReached { .. } | EventKind::LoopDone { .. },
                    ..
                })
            )
        });
        if !moved {
            return;
        }
        // A task that ended with that goal is recorded by `ended`.
        let Some(r) = self.robots.get(robot) else { return };
        let Some(i) = r.running_task().and_then(|task| self.index(task)) else {
            return;
        };
        let now = r.progress(&planner.library);
        let progress = &mut self.tasks[i].record.status.progress;
        progress.goal_index = now.goal_index;
        progress.loop_index = now.loop_index;
        self.save(i);
    }

    /// A task the robot ended (`done`, `cancelled`, replaced).
    fn ended(&mut self, ended: Ended, now: Now) {
        if let Some(i) = self.index(&ended.task) {
            self.finish(i, ended.state, None, now);
        }
    }

    /// Task `i` failed with `error`; the `failed` event.
    fn fail(&mut self, i: usize, error: ProtoError, now: Now) -> Outgoing {
        let kind = EventKind::Failed {
            code: error.code,
            message: error.message.clone(),
        };
        self.finish(i, TaskState::Failed, Some(error), now);
        self.event(i, now, kind)
    }

    /// Put task `i` in its final `state`.
    fn finish(&mut self, i: usize, state: TaskState, error: Option<ProtoError>, now: Now) {
        let task = &mut self.tasks[i];
        task.route = None;
        task.record.status.times.ended = Some(now.posix);
        task.record.status.error = error;
        task.record.status.progress.policies_to_go = None;
        task.record.status.progress.time_to_go = None;
        self.set_state(i, state);
    }

    fn set_state(&mut self, i: usize, state: TaskState) {
        self.tasks[i].record.status.state = state;
        self.save(i);
    }

    /// Write task `i`'s record. A failed write is logged, not undone: the
    /// robot has already moved on, and memory stays the truth for this run.
    fn save(&self, i: usize) {
        if let Err(e) = self.store.update(&self.tasks[i].record) {
            tracing::error!(task = %self.tasks[i].id(), error = %e, "cannot store a task's change");
        }
    }

    fn index(&self, task: &TaskId) -> Option<usize> {
        self.tasks.iter().position(|t| t.id() == task)
    }

    fn status_of(&self, task: &TaskId, planner: &Planner) -> Option<TaskStatus> {
        let mut status = self.tasks[self.index(task)?].record.status.clone();
        if status.state == TaskState::Running {
            if let Some(robot) = self.robots.get(&status.robot) {
                status.progress = robot.progress(&planner.library);
            }
        }
        Some(status)
    }

    fn event(&self, i: usize, now: Now, kind: EventKind) -> Outgoing {
        Outgoing::Event(Event {
            robot: self.tasks[i].robot().clone(),
            task: self.tasks[i].id().clone(),
            time: now.posix,
            kind,
        })
    }

    /// Drop the oldest ended tasks beyond the limit, from memory and store;
    /// running and waiting ones stay.
    fn forget_old(&mut self) {
        let finished = self.tasks.iter().filter(|t| t.state().is_final()).count();
        let mut excess = finished.saturating_sub(self.max_finished_tasks);
        if excess == 0 {
            return;
        }
        let mut forgotten = Vec::new();
        self.tasks.retain(|t| {
            if excess > 0 && t.state().is_final() {
                excess -= 1;
                forgotten.push(t.id().clone());
                false
            } else {
                true
            }
        });
        if let Err(e) = self.store.forget(&forgotten) {
            tracing::error!(error = %e, "cannot delete forgotten tasks from the store");
        }
    }
}

/// The id of task number `seq`.
fn task_id(seq: u64) -> TaskId {
    TaskId::new(format!("t{seq}")).expect("t<n> is a valid id")
}

fn unknown_task(task: &TaskId) -> ProtoError {
    ProtoError::new(ErrorCode::UnknownTask, format!("no task {task}"))
}

fn unknown_robot(robot: &RobotId) -> ProtoError {
    ProtoError::new(
        ErrorCode::UnknownRobot,
        format!("no pose has been seen from robot {robot}"),
    )
}

#[cfg(test)]
mod tests {
    use std::sync::OnceLock;

    use gracenav_proto::{decode, Executing, Optimality, SwitchId};

    use super::*;
    use crate::palette::tests::palette;

    fn planner() -> &'static Planner {
        static PLANNER: OnceLock<Planner> = OnceLock::new();
        PLANNER.get_or_init(|| {
            Planner::open(
                std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab.yaml")),
                Arc::new(palette().clone()),
                16,
                0.01,
                Default::default(),
            )
            .unwrap()
        })
    }

    fn robot() -> RobotId {
        RobotId::new("bb1").unwrap()
    }

    /// `t` on both clocks, as when the wall clock runs true.
    fn at(t: f64) -> Now {
        Now { posix: t, mono: t }
    }

    /// The robot standing still where every test's goal is reachable from.
    fn pose() -> PoseUpdate {
        PoseUpdate {
            time: 0.0,
            state: [0.5, 1.0, 0.0, 0.0],
            lean: [0.0, 0.0],
            executing: None,
        }
    }

    fn submit(start: &str) -> TaskSubmit {
        let json = format!(
            r#"{{"schema":2,"robot":"bb1","goal":{{"kind":"point","x":2.0,"y":2.0}},"start":{start}}}"#
        );
        decode(json.as_bytes()).unwrap()
    }

    fn route(submit: &TaskSubmit) -> Arc<Route> {
        Arc::new(planner().route(&submit.goal, Optimality::Fastest).unwrap())
    }

    /// A configuration whose pose timeout outlasts every test's clock, for
    /// the tests that do not send a pose each time they move it.
    fn patient() -> ServiceConfig {
        ServiceConfig {
            pose_timeout: 60.0,
            ..Default::default()
        }
    }

    fn open(store: Store, config: &ServiceConfig) -> (Hub, Vec<Outgoing>) {
        Hub::open(store, config, at(100.0)).unwrap()
    }

    /// A hub on `store` that has seen the robot.
    fn hub_with_robot(store: Store, config: &ServiceConfig) -> Hub {
        let (mut hub, _) = open(store, config);
        take(&mut hub, robot(), pose(), at(100.0));
        hub
    }

    /// `pose` from `robot`, taken as navd takes it: a step that needs a
    /// connector is run (here, at once) and checked back in.
    fn take(hub: &mut Hub, robot: RobotId, pose: PoseUpdate, now: Now) -> Vec<Outgoing> {
        let (mut out, mut slow) = hub.on_pose(robot, pose, planner(), now);
        while let Some(s) = slow.take() {
            let (more, again) = hub.checked_in(s.run(planner()), true, planner(), now);
            out.extend(more);
            slow = again;
        }
        out
    }

    fn accept(hub: &mut Hub, start: &str, now: f64) -> (TaskStatus, Vec<Outgoing>) {
        let s = submit(start);
        hub.submit(&s, route(&s), planner(), at(now)).unwrap()
    }

    fn states(hub: &Hub) -> Vec<(String, TaskState)> {
        let list = hub.status(&TaskStatusRequest::default(), planner()).unwrap();
        list.tasks
            .into_iter()
            .map(|t| (t.task.to_string(), t.state))
            .collect()
    }

    fn kinds(out: &[Outgoing]) -> Vec<(String, EventKind)> {
        out.iter()
            .filter_map(|m| match m {
                Outgoing::Event(e) => Some((e.task.to_string(), e.kind.clone())),
                _ => None,
            })
            .collect()
    }

    fn s(task: &str, state: TaskState) -> (String, TaskState) {
        (task.to_owned(), state)
    }

    #[test]
    fn a_start_time_in_the_past_starts_now_and_says_so() {
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        for at in ["-5.0", "50.0", "100.0"] {
            let (status, _) = accept(&mut hub, &format!(r#"{{"at":{at}}}"#), 100.0);
            assert_eq!(status.state, TaskState::Running, "at {at}");
            assert_eq!(status.times.start_at, Some(100.0), "at {at}");
        }
        let (status, _) = accept(&mut hub, r#"{"at":150.0}"#, 100.0);
        assert_eq!(
            (status.state, status.times.start_at),
            (TaskState::Scheduled, Some(150.0))
        );
    }

    #[test]
    fn queued_tasks_wait_their_turn_and_a_scheduled_one_takes_over_at_its_time() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        let (first, _) = accept(&mut hub, r#""now""#, 100.0);
        let (second, out) = accept(&mut hub, r#""after_current""#, 100.0);
        assert_eq!(
            kinds(&out),
            [("t2".into(), EventKind::Accepted { state: Queued })]
        );
        accept(&mut hub, r#"{"at":110.0}"#, 100.0);
        accept(&mut hub, r#""after_current""#, 100.0);
        assert_eq!(
            states(&hub),
            [
                s("t1", Running),
                s("t2", Queued),
                s("t3", Scheduled),
                s("t4", Queued)
            ]
        );
        assert_eq!(hub.next_start(at(100.0)), Some(110.0));

        let (status, out) = hub
            .cancel(&TaskCancel { task: first.task }, planner(), at(101.0))
            .unwrap();
        assert_eq!(status.state, Cancelled);
        let events = kinds(&out);
        assert!(
            events.contains(&("t1".into(), EventKind::Cancelled)),
            "{events:?}"
        );
        assert!(events.contains(&("t2".into(), EventKind::Started)), "{events:?}");
        assert!(
            !events
                .iter()
                .any(|(_, k)| matches!(k, EventKind::Accepted { .. })),
            "{events:?}"
        );
        assert_eq!(
            states(&hub),
            [
                s("t1", Cancelled),
                s("t2", Running),
                s("t3", Scheduled),
                s("t4", Queued)
            ]
        );

        assert!(hub.start_due(planner(), at(109.9)).is_empty(), "not yet");
        hub.start_due(planner(), at(110.0));
        assert_eq!(
            states(&hub),
            [
                s("t1", Cancelled),
                s("t2", Cancelled),
                s("t3", Running),
                s("t4", Queued)
            ]
        );
        assert_eq!(hub.next_start(at(110.0)), None);
        hub.cancel(&TaskCancel { task: second.task }, planner(), at(111.0))
            .unwrap();
        assert_eq!(
            states(&hub)[1],
            s("t2", Cancelled),
            "an ended task keeps its final state"
        );
    }

    #[test]
    fn a_restart_pauses_running_tasks_until_route_and_poses_are_back() {
        use TaskState::*;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        let config = patient();
        {
            let mut hub = hub_with_robot(Store::open(&path).unwrap(), &config);
            accept(&mut hub, r#""now""#, 100.0);
            accept(&mut hub, r#""after_current""#, 100.0);
        }
        let (mut hub, out) = open(Store::open(&path).unwrap(), &config);
        assert!(
            matches!(kinds(&out)[..], [(ref t, EventKind::Paused { .. })] if t == "t1"),
            "{out:?}"
        );
        assert_eq!(states(&hub), [s("t1", Paused), s("t2", Queued)]);
        let unplanned = hub.unplanned();
        assert_eq!(unplanned.len(), 2);

        // The route alone is not enough: the robot has not been heard from.
        let (task, submit) = unplanned[0].clone();
        assert!(hub
            .rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(101.0))
            .is_empty());
        assert_eq!(states(&hub)[0], s("t1", Paused));
        let out = take(&mut hub, robot(), pose(), at(102.0));
        let events = kinds(&out);
        assert_eq!(events[0], ("t1".into(), EventKind::Resumed), "{events:?}");
        assert_eq!(states(&hub), [s("t1", Running), s("t2", Queued)]);

        let (next, _) = accept(&mut hub, r#""now""#, 103.0);
        assert_eq!(next.task.as_str(), "t3", "ids go on from the stored ones");
    }

    #[test]
    fn a_task_started_now_replaces_a_paused_one_and_a_failed_rebuild_fails_the_task() {
        use TaskState::*;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        let config = patient();
        {
            let mut hub = hub_with_robot(Store::open(&path).unwrap(), &config);
            accept(&mut hub, r#""now""#, 100.0);
            accept(&mut hub, r#""after_current""#, 100.0);
        }
        let (mut hub, _) = open(Store::open(&path).unwrap(), &config);
        // Poses are back before the paused task's route.
        take(&mut hub, robot(), pose(), at(101.0));
        let (_, out) = accept(&mut hub, r#""now""#, 102.0);
        assert!(
            kinds(&out).contains(&("t1".into(), EventKind::Cancelled)),
            "{out:?}"
        );
        assert_eq!(
            states(&hub),
            [s("t1", Cancelled), s("t2", Queued), s("t3", Running)]
        );

        let lost = ProtoError::new(ErrorCode::InObstacle, "the map changed");
        let out = hub.rebuilt(&TaskId::new("t2").unwrap(), Err(lost), planner(), at(103.0));
        assert!(
            matches!(&kinds(&out)[..], [(t, EventKind::Failed { code: ErrorCode::InObstacle, .. })] if t == "t2"),
            "{out:?}"
        );
        let t2 = hub.status(
            &TaskStatusRequest {
                task: Some(TaskId::new("t2").unwrap()),
                robot: None,
            },
            planner(),
        );
        assert_eq!(
            t2.unwrap().tasks[0].error.as_ref().unwrap().code,
            ErrorCode::InObstacle
        );

        // And all of it is in the store.
        drop(hub);
        let (hub, _) = open(Store::open(&path).unwrap(), &config);
        assert_eq!(
            states(&hub),
            [s("t1", Cancelled), s("t2", Failed), s("t3", Paused)]
        );
    }

    #[test]
    fn a_task_paused_by_a_map_put_resumes_from_its_moving_robot_through_a_connector() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        accept(&mut hub, r#""now""#, 100.0);
        hub.map_changed(at(100.1));
        assert_eq!(states(&hub), [s("t1", Paused)]);
        // Between funnels on the switches it had: in no start domain.
        let moving = PoseUpdate {
            state: [0.5, 1.0, 0.0, -0.37],
            executing: Some(Executing {
                switch: SwitchId(2),
                elapsed: 0.4,
            }),
            ..pose()
        };
        assert!(planner()
            .library
            .start_domains_containing(&moving.state)
            .is_empty());
        take(&mut hub, robot(), moving.clone(), at(100.2));
        let (task, submit) = hub.unplanned().remove(0);
        let out = hub.rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(100.3));
        assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
        let switch = out
            .iter()
            .find_map(|o| match o {
                Outgoing::Switch(order) => Some(order),
                _ => None,
            })
            .expect("a switch");
        assert!(
            matches!(switch.step, crate::supervisor::Step::Connector(_)),
            "{switch:?}"
        );
        assert_eq!(switch.when, crate::supervisor::StartWhen::Now);
        assert_eq!(states(&hub), [s("t1", Running)]);
    }

    #[test]
    fn a_paused_task_waits_while_its_robot_ends_its_switches_where_no_connector_serves_it() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        accept(&mut hub, r#""now""#, 100.0);
        hub.map_changed(at(100.1));
        // Heading for the wall at 1.5 m/s, 1 m from it: nothing stops it in time.
        let fast = PoseUpdate {
            state: [0.5, 1.0, 0.0, -1.5],
            executing: Some(Executing {
                switch: SwitchId(2),
                elapsed: 0.4,
            }),
            ..pose()
        };
        take(&mut hub, robot(), fast.clone(), at(100.2));
        let (task, submit) = hub.unplanned().remove(0);
        let out = hub.rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(100.3));
        assert!(kinds(&out).is_empty(), "{out:?}");
        assert_eq!(states(&hub), [s("t1", Paused)]);
        let out = take(&mut hub, robot(), pose(), at(100.5));
        assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
        assert_eq!(states(&hub), [s("t1", Running)]);
    }

    #[test]
    fn a_paused_task_fails_once_its_robot_holds_no_switch_where_nothing_leads_to_the_goal() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        accept(&mut hub, r#""now""#, 100.0);
        hub.map_changed(at(100.1));
        // Its switches over, heading for the wall faster than anything stops it.
        let stranded = PoseUpdate {
            state: [0.5, 1.0, 0.0, -1.5],
            ..pose()
        };
        take(&mut hub, robot(), stranded, at(100.2));
        let (task, submit) = hub.unplanned().remove(0);
        let out = hub.rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(100.3));
        assert!(
            matches!(
                &kinds(&out)[..],
                [(
                    _,
                    EventKind::Failed {
                        code: ErrorCode::NotCovered,
                        ..
                    }
                )]
            ),
            "{out:?}"
        );
        assert_eq!(states(&hub), [s("t1", Failed)]);
    }

    #[test]
    fn robots_beyond_max_robots_are_refused_until_idle_ones_are_forgotten_and_a_busy_one_never_is() {
        let config = ServiceConfig {
            max_robots: 2,
            ..patient()
        };
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &config);
        accept(&mut hub, r#"{"at":10000.0}"#, 100.0); // bb1 holds a scheduled task
        let (bb2, bb3) = (RobotId::new("bb2").unwrap(), RobotId::new("bb3").unwrap());
        assert!(hub.admits(&bb2));
        take(&mut hub, bb2.clone(), pose(), at(100.0));
        // Full, and nobody idle long enough: the new robot is refused, the
        // known ones are still taken.
        hub.forget_idle(at(100.0 + FORGET_AFTER));
        assert!(!hub.admits(&bb3));
        assert!(hub.admits(&robot()) && hub.admits(&bb2));
        // bb2 has been silent past FORGET_AFTER with no task: the pose
        // check forgets it, bb1 (with its task) stays, and bb3 is taken.
        let later = 101.0 + FORGET_AFTER;
        hub.forget_idle(at(later));
        assert!(hub.admits(&bb3));
        take(&mut hub, bb3.clone(), pose(), at(later));
        let by = |r: &RobotId| TaskStatusRequest {
            task: None,
            robot: Some(r.clone()),
        };
        assert_eq!(
            hub.status(&by(&bb2), planner()).unwrap_err().code,
            ErrorCode::UnknownRobot
        );
        assert_eq!(hub.status(&by(&robot()), planner()).unwrap().tasks.len(), 1);
        hub.forget_idle(at(later + 10.0 * FORGET_AFTER));
        assert_eq!(hub.status(&by(&robot()), planner()).unwrap().tasks.len(), 1);
        assert!(hub.robots.contains_key(&robot()) && !hub.robots.contains_key(&bb3));
    }

    #[test]
    fn waiting_tasks_are_bounded_and_status_knows_a_restored_robot() {
        let config = ServiceConfig {
            max_waiting_tasks: 1,
            ..patient()
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("navd.sqlite");
        {
            let mut hub = hub_with_robot(Store::open(&path).unwrap(), &config);
            accept(&mut hub, r#"{"at":200.0}"#, 100.0);
            let s = submit(r#"{"at":300.0}"#);
            let e = hub.submit(&s, route(&s), planner(), at(100.0)).unwrap_err();
            assert_eq!(e.code, ErrorCode::Busy, "{e}");
            accept(&mut hub, r#""now""#, 100.0);
        }
        let (hub, _) = open(Store::open(&path).unwrap(), &config);
        let by_robot = TaskStatusRequest {
            task: None,
            robot: Some(robot()),
        };
        assert_eq!(hub.status(&by_robot, planner()).unwrap().tasks.len(), 2);
        let e = hub.precheck(&submit(r#""now""#), at(100.0)).unwrap_err();
        assert_eq!(
            e.code,
            ErrorCode::UnknownRobot,
            "a submit still needs the robot's pose"
        );
    }

    #[test]
    fn an_executor_gone_offline_pauses_its_task_until_its_token_and_a_pose_are_back() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &ServiceConfig::default());
        accept(&mut hub, r#""now""#, 100.0);
        let out = hub.executor_gone(&robot(), at(100.1));
        assert_eq!(
            kinds(&out),
            [(
                "t1".into(),
                EventKind::Paused {
                    reason: "executor offline".into()
                }
            )]
        );
        assert_eq!(states(&hub), [s("t1", Paused)]);

        // Poses without the token resume nothing.
        assert!(kinds(&take(&mut hub, robot(), pose(), at(100.2))).is_empty());
        assert_eq!(states(&hub), [s("t1", Paused)]);
        let e = hub.precheck(&submit(r#""now""#), at(100.2)).unwrap_err();
        assert_eq!(e.code, ErrorCode::RobotOffline, "{e}");

        // The token back, with a pose since it went: at once.
        let out = hub.executor_back(&robot(), planner(), at(100.3));
        assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
        assert!(out.iter().any(|m| matches!(m, Outgoing::Switch(_))), "{out:?}");
        assert_eq!(states(&hub), [s("t1", Running)]);
        assert!(
            hub.executor_back(&robot(), planner(), at(100.35)).is_empty(),
            "once"
        );

        // The token back with only the old executor's poses: on the next.
        hub.executor_gone(&robot(), at(100.4));
        assert!(hub.executor_back(&robot(), planner(), at(100.45)).is_empty());
        assert_eq!(states(&hub), [s("t1", Paused)]);
        let out = take(&mut hub, robot(), pose(), at(100.5));
        assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
    }

    #[test]
    fn a_silent_robot_is_told_to_balance_its_task_pauses_and_its_next_pose_resumes_it() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &ServiceConfig::default());
        accept(&mut hub, r#""now""#, 100.0);
        assert!(hub.pause_silent(at(100.5)).is_empty(), "0.5 s is still in time");
        let out = hub.pause_silent(at(100.6));
        assert_eq!(
            kinds(&out),
            [
                (
                    "t1".into(),
                    EventKind::Balancing {
                        state: pose().state,
                        why: None
                    }
                ),
                (
                    "t1".into(),
                    EventKind::Paused {
                        reason: "no pose for 0.50 s".into()
                    }
                ),
            ]
        );
        assert!(hub.pause_silent(at(100.7)).is_empty(), "paused once");
        let e = hub.precheck(&submit(r#""now""#), at(100.7)).unwrap_err();
        assert_eq!(e.code, ErrorCode::RobotOffline, "{e}");
        // A queued task waits for the robot rather than being refused.
        let (queued, _) = accept(&mut hub, r#""after_current""#, 100.7);
        assert_eq!(queued.state, Queued);

        let out = take(&mut hub, robot(), pose(), at(100.8));
        assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
        assert_eq!(states(&hub), [s("t1", Running), s("t2", Queued)]);
    }

    /// The wall clock steps (NTP) while a robot sends its poses: liveness
    /// is measured on the monotonic clock, so neither a step forward
    /// pauses its task nor a step back keeps a silent robot live.
    /// The robot pushed off every start domain while it runs its task's
    /// first switch.
    fn pushed() -> PoseUpdate {
        PoseUpdate {
            time: 0.4,
            state: [0.5, 1.0, 0.0, -0.37],
            executing: Some(Executing {
                switch: SwitchId(1),
                elapsed: 0.4,
            }),
            ..pose()
        }
    }

    #[test]
    fn a_pose_that_needs_a_connector_leaves_the_lock_and_comes_back_as_if_taken_at_once() {
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        accept(&mut hub, r#""now""#, 100.0);
        assert!(planner()
            .library
            .start_domains_containing(&pushed().state)
            .is_empty());
        // What the robot's step decides when it is run where it arrives.
        // Two candidates serve this push equally well: the same one must
        // win each time (connector ranking once followed a hash map's
        // order, and this failed).
        let mut at_once = hub.robots[&robot()].clone();
        let (expected, _) = at_once.on_pose(pushed(), planner(), 100.4);
        assert!(
            expected.iter().any(|o| matches!(o, Outgoing::Switch(order) if matches!(order.step, crate::supervisor::Step::Connector(_)))),
            "{expected:?}"
        );

        let (out, slow) = hub.on_pose(robot(), pushed(), planner(), at(100.4));
        assert!(out.is_empty(), "{out:?}");
        let slow = slow.expect("the re-capture needs a connector: checked out");
        // A pose meanwhile waits for the step; it still makes the robot live.
        let later = PoseUpdate {
            time: 0.41,
            ..pushed()
        };
        let (out, again) = hub.on_pose(robot(), later.clone(), planner(), at(100.41));
        assert!(out.is_empty() && again.is_none(), "{out:?}");
        assert!(hub.check_live(&robot(), at(100.41)).is_ok());

        let (out, again) = hub.checked_in(slow.run(planner()), true, planner(), at(100.42));
        assert_eq!(
            out[..expected.len()],
            expected[..],
            "the step's decisions, in order"
        );
        assert!(
            again.is_none(),
            "the connector holds the pose that waited: {out:?}"
        );
        // Then the pose that waited was taken, on the connector.
        assert_eq!(hub.robots[&robot()].last_pose.as_ref(), Some(&later));
        assert!(hub.checked_out.is_empty());
    }

    #[test]
    fn a_step_run_off_the_lock_is_void_if_the_robot_changed_meanwhile_and_runs_again_on_it() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        accept(&mut hub, r#""now""#, 100.0);
        let (_, slow) = hub.on_pose(robot(), pushed(), planner(), at(100.4));
        let slow = slow.expect("checked out");
        // Cancelled while the connector is computed: the robot ends its task.
        let cancel = TaskCancel {
            task: TaskId::new("t1").unwrap(),
        };
        let (status, _) = hub.cancel(&cancel, planner(), at(100.41)).unwrap();
        assert_eq!(status.state, Cancelled);

        let (out, again) = hub.checked_in(slow.run(planner()), true, planner(), at(100.42));
        // The connector for the cancelled task is not sent: the pose ran
        // again on the robot as the cancel left it, which runs nothing.
        assert!(out.is_empty() && again.is_none(), "{out:?}");
        assert_eq!(states(&hub), [s("t1", Cancelled)]);
        assert!(hub.robots[&robot()].running_task().is_none());
        assert_eq!(hub.robots[&robot()].last_pose.as_ref(), Some(&pushed()));
    }

    /// `submit` prepared, started off the lock while `meanwhile` runs on the
    /// hub, and accepted, as navd's loop does it.
    fn submit_off_the_lock(
        hub: &mut Hub,
        submit: &TaskSubmit,
        now: f64,
        meanwhile: impl FnOnce(&mut Hub),
    ) -> (Result<TaskStatus, ProtoError>, Vec<Outgoing>) {
        let job = hub
            .prepare_start(submit, &route(submit), at(now))
            .unwrap()
            .expect("starts at once on a robot with a pose");
        let started = job.run(planner());
        meanwhile(hub);
        let (result, out, slow) = hub.submit_started(submit, started, false, planner(), at(now));
        assert!(slow.is_none());
        (result, out)
    }

    #[test]
    fn a_task_started_off_the_lock_is_accepted_as_if_started_under_it_and_its_robots_poses_wait() {
        let s = submit(r#""now""#);
        let mut under = hub_with_robot(Store::in_memory().unwrap(), &patient());
        let (expected, expected_out) = under.submit(&s, route(&s), planner(), at(100.0)).unwrap();
        assert!(
            expected_out.iter().any(|o| matches!(o, Outgoing::Switch(_))),
            "{expected_out:?}"
        );

        let mut off = hub_with_robot(Store::in_memory().unwrap(), &patient());
        let later = PoseUpdate { time: 0.01, ..pose() };
        let (status, out) = submit_off_the_lock(&mut off, &s, 100.0, |hub| {
            let (out, slow) = hub.on_pose(robot(), later.clone(), planner(), at(100.0));
            assert!(
                out.is_empty() && slow.is_none(),
                "a pose waits while the start is computed"
            );
        });
        assert_eq!(status.unwrap(), expected);
        assert_eq!(out[..expected_out.len()], expected_out[..]);
        assert_eq!(
            off.robots[&robot()].last_pose.as_ref(),
            Some(&later),
            "then it is taken"
        );
        assert!(off.checked_out.is_empty());
        assert_eq!(states(&off), states(&under));
    }

    #[test]
    fn a_start_off_the_lock_refuses_what_the_lock_would_and_a_change_meanwhile_makes_it_start_again() {
        use TaskState::*;
        // Heading for the wall faster than anything stops it: not covered.
        let stranded = PoseUpdate {
            state: [0.5, 1.0, 0.0, -1.5],
            ..pose()
        };
        let now = submit(r#""now""#);
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
        take(&mut hub, robot(), stranded.clone(), at(100.0));
        let refused = hub.submit(&now, route(&now), planner(), at(100.0)).unwrap_err();
        assert_eq!(refused.code, ErrorCode::NotCovered);
        let (result, out) = submit_off_the_lock(&mut hub, &now, 100.0, |_| {});
        assert_eq!(result.unwrap_err(), refused);
        assert!(out.is_empty() && hub.checked_out.is_empty() && states(&hub).is_empty());

        // A task started under the lock while another's start is computed
        // voids that start: it is computed again, on the robot that runs
        // the other task, and replaces it.
        take(&mut hub, robot(), pose(), at(100.1));
        let (result, _) = submit_off_the_lock(&mut hub, &now, 100.2, |hub| {
            assert!(hub
                .prepare_start(&now, &route(&now), at(100.2))
                .unwrap()
                .is_none());
            hub.submit(&now, route(&now), planner(), at(100.2)).unwrap();
        });
        let status = result.unwrap();
        assert_eq!(status.state, Running);
        assert_eq!(hub.robots[&robot()].running_task(), Some(&status.task));
        assert_eq!(states(&hub), [s("t3", Cancelled), s("t2", Running)]);
    }

    #[test]
    fn a_step_of_the_wall_clock_neither_pauses_a_live_robot_nor_keeps_a_silent_one_live() {
        use TaskState::*;
        let mut hub = hub_with_robot(Store::in_memory().unwrap(), &ServiceConfig::default());
        accept(&mut hub, r#""now""#, 100.0);
        let stepped = |posix: f64, mono: f64| Now { posix, mono };
        // 0.2 s later the wall clock is 30 s ahead: the robot spoke 0.2 s ago.
        assert!(hub.pause_silent(stepped(130.2, 100.2)).is_empty());
        assert!(hub.precheck(&submit(r#""now""#), stepped(130.2, 100.2)).is_ok());
        take(&mut hub, robot(), pose(), stepped(130.3, 100.3));
        // Then 30 s back: 1 s of silence on the monotonic clock, though the
        // wall clock says the last pose is from the future.
        let out = hub.pause_silent(stepped(101.3, 101.3));
        assert_eq!(kinds(&out).len(), 2, "{out:?}");
        assert_eq!(states(&hub), [s("t1", Paused)]);
        let e = hub
            .precheck(&submit(r#""now""#), stepped(101.3, 101.3))
            .unwrap_err();
        assert_eq!(e.code, ErrorCode::RobotOffline, "{e}");
        assert!(e.message.contains("for 1.00 s"), "{e}");
    }
}
