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
//! Every change is issued to the store's [`Journal`] before the messages
//! announcing it are returned; the journal writes it off the lock, and a
//! robot's lane holds a message until what it announces is written. An
//! accept waits for its own write, and one that cannot be written is
//! refused.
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

use crate::obstacle::Overlay;
use crate::route::{Leg, Route};
use crate::tree::Tree;

use super::clock::Now;
use super::config::{ServiceConfig, FORGET_AFTER};
use super::robot::{Outgoing, Robot};
use super::state::Planner;
use super::store::{Journal, Store, StoreError, StoredTask};

mod lifecycle;
mod off_lock;

use lifecycle::Connect;
use off_lock::CheckOut;
pub use off_lock::{Job, SlowDone, SlowPose, StartJob, Started, StopJob, Stopped};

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
    /// Robots whose pose's step or task's start runs off the lock, by id.
    checked_out: HashMap<RobotId, CheckOut>,
    /// Work checked out and not yet taken to run ([`Hub::take_jobs`]).
    jobs: Vec<Job>,
    /// Robots heard from or whose token went, by id.
    links: HashMap<RobotId, Link>,
    /// Every known task, oldest first.
    tasks: Vec<Task>,
    /// How many tasks wait (queued, scheduled, paused), by robot: a robot
    /// with none has nothing to start, so its poses need not look through
    /// the tasks. Kept where tasks are added and by [`Hub::transition`].
    waiting: HashMap<RobotId, usize>,
    /// The number of the next task id, `t<n>`; never one a store has held.
    next_seq: u64,
    /// Where its changes are written, off the lock.
    store: Journal,
    /// The number of the last write issued for each robot's tasks
    /// ([`Hub::write_stamp`]).
    stamps: HashMap<RobotId, u64>,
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
        let store = Journal::new(store)?;
        let mut hub = Hub {
            robots: HashMap::new(),
            checked_out: HashMap::new(),
            jobs: Vec::new(),
            links: HashMap::new(),
            tasks: loaded
                .tasks
                .into_iter()
                .map(|record| Task { record, route: None })
                .collect(),
            waiting: HashMap::new(),
            next_seq: loaded.next_seq,
            store,
            stamps: HashMap::new(),
            max_finished_tasks: config.limits.max_finished_tasks,
            max_waiting_tasks: config.limits.max_waiting_tasks,
            max_robots: config.limits.max_robots,
            pose_timeout: config.limits.pose_timeout,
        };
        for i in 0..hub.tasks.len() {
            hub.count_waiting(i, false, hub.tasks[i].waiting());
        }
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

    /// Where the registry's changes are written.
    pub fn journal(&self) -> &Journal {
        &self.store
    }

    /// The stamp for `robot`'s messages decided now: the number of the last
    /// write issued for its tasks (0 for none). A message leaves once that
    /// write is done, so it never announces what the database does not
    /// hold, and waits for no other robot's write.
    pub fn write_stamp(&self, robot: &RobotId) -> u64 {
        self.stamps.get(robot).copied().unwrap_or(0)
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
                        robot.check_start(&route, Leg::default(), planner, None)?;
                    }
                }
            }
        }
        let seq = seq.unwrap_or(self.next_seq);
        let record = self.record(seq, submit, state, now);
        let task = record.status.task.clone();
        // Written before anything is announced: an accepted task survives a
        // crash at any later moment.
        let written = self.store.insert(&record).map_err(|e| {
            tracing::error!(error = %e, "cannot store a task; refused");
            ProtoError::new(
                ErrorCode::Internal,
                format!("the task could not be stored, so it was not accepted: {e}"),
            )
        })?;
        self.stamps.insert(submit.robot.clone(), written);
        self.next_seq = self.next_seq.max(seq + 1);
        self.tasks.push(Task {
            record,
            route: Some(route),
        });
        let i = self.tasks.len() - 1;
        self.count_waiting(i, false, self.tasks[i].waiting());
        let mut out = vec![self.event(i, now, EventKind::Accepted { state })];
        if state == TaskState::Running {
            out.extend(
                self.launch(i, started, Connect::OffLock, planner, now)
                    .unwrap_or_default(),
            );
        }
        self.forget_old();
        let status = self
            .status_of(&task, planner)
            .ok_or_else(|| unknown_task(&task))?;
        Ok((status, out))
    }

    /// Cancel a task, running or waiting; an ended task keeps its final
    /// status. The robot's queue moves on at once: the next task's start is
    /// computed here, connector and all, so that the reply finds it
    /// running. A robot with no task after is sent its stop (a connector,
    /// if it executes a switch) once that is computed off the lock
    /// ([`Hub::stopped`]): the task is cancelled at once.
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
            // With a task to start after, the stop is computed here too: the
            // start waits for it, and the reply for the start. A robot
            // checked out already cannot be checked out again.
            let quick = !self.has_waiting(&robot) && !self.checked_out.contains_key(&robot);
            match self.robot_mut(&robot).and_then(|r| {
                if quick {
                    r.cancel_quick(&cancel.task, planner, now.posix)
                } else {
                    let (out, ended) = r.cancel(&cancel.task, planner, now.posix)?;
                    Some((out, ended, None))
                }
            }) {
                Some((msgs, ended, stop)) => {
                    out = msgs;
                    self.ended(ended, now);
                    if let Some(before) = stop {
                        self.check_out_stop(before, cancel.task.clone(), now);
                    }
                }
                None => {
                    self.finish(i, TaskState::Cancelled, None, now);
                    out.push(self.event(i, now, EventKind::Cancelled));
                }
            }
            out.extend(self.advance_by(&robot, Connect::Here, planner, now));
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
            self.stamps.remove(id);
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
            self.note_progress(&robot_id);
            out.extend(sent);
            if let Some(ended) = ended {
                self.ended(ended, now);
                out.extend(self.advance(&robot_id, planner, now));
            }
        }
        out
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
        self.store.forget(forgotten);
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
