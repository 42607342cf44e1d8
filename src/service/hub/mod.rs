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
//!
//! Work on one robot that may compute a connector (a pose that needs a
//! re-capture off every start domain, a task that starts at once) leaves
//! the lock: [`off_lock`] checks the robot out and takes the result back.

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use gracenav_proto::{
    ErrorCode, Event, EventKind, ProtoError, RobotId, Start, TaskCancel, TaskId, TaskList, TaskState,
    TaskStatus, TaskStatusRequest, TaskSubmit, TaskTimes,
};

use crate::tree::Tree;

use super::clock::Now;
use super::config::{ServiceConfig, FORGET_AFTER};
use super::obstacles::Overlay;
use super::robot::{Ended, Outgoing, Robot};
use super::route::{Leg, Route};
use super::state::Planner;
use super::store::{Store, StoreError, StoredTask};

mod off_lock;

use off_lock::CheckOut;
pub use off_lock::{SlowDone, SlowPose, StartJob, Started};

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
            max_finished_tasks: config.limits.max_finished_tasks,
            max_waiting_tasks: config.limits.max_waiting_tasks,
            max_robots: config.limits.max_robots,
            pose_timeout: config.limits.pose_timeout,
        };
        let mut out = Vec::new();
        for i in 0..hub.tasks.len() {
            if matches!(hub.tasks[i].state(), TaskState::Running | TaskState::Paused) {
                hub.transition(i, TaskState::Paused, |_| {});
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
    fn pause(&mut self, i: usize, reason: String, now: Now) -> Outgoing {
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
    fn transition(&mut self, i: usize, next: TaskState, change: impl FnOnce(&mut Task)) -> bool {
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
        change(&mut self.tasks[i]);
        self.tasks[i].record.status.state = next;
        self.save(i);
        true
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
mod tests;
