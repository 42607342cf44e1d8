//! What the pose callback and the service loop share: the [`Hub`] and the
//! [`Planner`] it plans on, behind one lock, and the [`Outbox`] its
//! decisions leave by.
//!
//! Poses take the short way: zenoh's subscriber callback decodes a pose and
//! runs the robot's supervisor on the thread that received it. What it may
//! do there is short: decoding, a supervisor step and queueing what it
//! decided on the robot's lane; the puts happen on the lane's task, after
//! the lock is released. A step that needs a connector (milliseconds of
//! closed-loop verification: a robot pushed off every start domain)
//! leaves the callback and the lock: it runs on the blocking pool, one per
//! core at a time, on a copy of the robot, which the hub takes back after
//! ([`SlowPose`], [`OffLock`]). A goal reached or a task ended on a pose
//! is only issued to the store's journal there: its writer thread commits
//! it, and the robot's lane holds the events announcing it until then.

use std::collections::VecDeque;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use arc_swap::ArcSwap;
use gracenav_proto::{decode_with, Echo, Keys, Limits, PoseUpdate, RobotId, RobotTopic};
use tokio::task::JoinHandle;
use zenoh::sample::Sample;
use zenoh::Session;

use crate::library::Library;
use crate::obstacle::Overlay;
use crate::tree::Tree;

use super::clock::{Clock, Now};
use super::hub::{Hub, Job, SlowPose};
use super::outbox::Outbox;
use super::pose_keys::PoseKeys;
use super::robot::Outgoing;
use super::state::Planner;
use super::throttle::Throttle;

/// The state that decides: the task registry and the planner it plans on
/// (replaced whole by a map put).
pub struct Core {
    /// Robots and tasks.
    pub hub: Hub,
    /// The map, library and graph every decision is made on.
    pub planner: Arc<Planner>,
    /// The obstacles reported, as planned around on `planner`: every
    /// route's trees are repaired for it.
    pub overlay: Arc<Overlay>,
}

/// Counters for logs and for the shutdown summary.
#[derive(Debug, Default)]
pub struct Counters {
    /// Valid poses taken.
    pub poses: AtomicU64,
    /// Poses dropped: an unknown key, or a payload that does not decode.
    pub bad_poses: AtomicU64,
    /// Queries dropped because the loop's queue was full.
    pub dropped_queries: AtomicU64,
    /// Poses dropped because they came from a new robot while navd knew
    /// `max_robots` robots that could not be forgotten.
    pub refused_robots: AtomicU64,
    /// Switches and events dropped because their robot's lane was full.
    pub dropped_messages: AtomicU64,
    /// Obstacle updates dropped because the loop's queue was full.
    pub dropped_obstacle_updates: AtomicU64,
    /// Obstacle updates dropped because they were bad: a key that names no
    /// valid source, a payload that does not decode or validate, or an
    /// update absurd on the map ([`super::obstacles::Board::put`]).
    pub bad_obstacle_updates: AtomicU64,
}

/// The [`Core`] under its lock, with what publishes its decisions.
pub struct Shared {
    locked: Mutex<Locked>,
    /// `core.planner` as the last decision under the lock left it, for
    /// readers that need only the planner (a map get, a submit's route):
    /// they never wait behind the core lock, e.g. behind a burst of poses.
    /// Stored only under the lock, after the decision that set it.
    planner: ArcSwap<Planner>,
    keys: Keys,
    limits: Limits,
    /// What arrived and what was dropped.
    pub counters: Counters,
    /// When a bad pose of each source was last logged.
    bad_pose_logged: Mutex<Throttle>,
    /// When a bad update of each obstacle source was last logged.
    bad_obstacles_logged: Mutex<Throttle>,
    clock: Clock,
    /// Where a robot's work that needs a connector runs.
    pub off_lock: OffLock,
}

impl Shared {
    /// `core`, published to through `session` under `keys`; poses are
    /// decoded within `limits`; decisions are timed on `clock`.
    /// Must be called within a tokio runtime: the robots' lanes run on it.
    pub fn new(core: Core, session: Session, keys: Keys, limits: Limits, clock: Clock) -> Shared {
        let runtime = tokio::runtime::Handle::current();
        let outbox = Outbox::new(
            session.clone(),
            keys.clone(),
            runtime.clone(),
            core.hub.journal().written(),
        );
        let pose_keys = PoseKeys::new(session, keys.clone(), runtime.clone());
        Shared {
            planner: ArcSwap::new(core.planner.clone()),
            locked: Mutex::new(Locked {
                core,
                outbox,
                pose_keys,
            }),
            keys,
            limits,
            counters: Counters::default(),
            bad_pose_logged: Mutex::default(),
            bad_obstacles_logged: Mutex::default(),
            clock,
            off_lock: OffLock::new(runtime),
        }
    }

    /// Run `f` on the core and queue the messages it returns on their
    /// robots' lanes before anyone else may decide; `f`'s other result is
    /// returned.
    pub fn act<R>(self: &Arc<Self>, f: impl FnOnce(&mut Core) -> (R, Vec<Outgoing>)) -> R {
        let mut locked = self.lock();
        let Locked { core, outbox, .. } = &mut *locked;
        let (result, out) = f(core);
        self.publish(core, outbox, out);
        result
    }

    /// Forget the robots the hub finds idle ([`Hub::forget_idle`]), close
    /// their lanes and undeclare their pose keys, then pause the tasks of
    /// robots silent for their pose timeout.
    pub fn check_robots(self: &Arc<Self>) {
        let now = self.now();
        let mut locked = self.lock();
        let Locked {
            core,
            outbox,
            pose_keys,
        } = &mut *locked;
        core.hub.forget_idle(now);
        outbox.retain(|robot| core.hub.knows(robot));
        pose_keys.retain(|robot| core.hub.knows(robot));
        let out = core.hub.pause_silent(now);
        self.publish(core, outbox, out);
    }

    /// Publish the planner `core` decided on, if it changed; queue what
    /// `core` decided on its robots' lanes, each message to leave once the
    /// store holds what its robot's tasks last changed; and run what it
    /// checked out off the lock ([`Hub::take_jobs`]).
    fn publish(self: &Arc<Self>, core: &mut Core, outbox: &mut Outbox, out: Vec<Outgoing>) {
        if !Arc::ptr_eq(&self.planner.load(), &core.planner) {
            self.planner.store(core.planner.clone());
        }
        let stamp = |robot: &RobotId| core.hub.write_stamp(robot);
        outbox.send(&core.planner, out, stamp, &self.counters.dropped_messages);
        for job in core.hub.take_jobs() {
            self.run_job(job, core.planner.clone());
        }
    }

    /// Close every robot's lane: the returned tasks end once what the lanes
    /// hold has been put.
    pub fn close_lanes(&self) -> Vec<JoinHandle<()>> {
        self.lock().outbox.close()
    }

    /// Run `f` on the core to read it: nothing is decided, so nothing is
    /// published.
    pub fn read<R>(&self, f: impl FnOnce(&Core) -> R) -> R {
        f(&self.lock().core)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Locked> {
        // A panic while holding the lock is a bug, but the registry is
        // still the best record of the tasks: carry on with it.
        self.locked.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The moment it is, on navd's clock.
    pub fn now(&self) -> Now {
        self.clock.now()
    }

    /// The planner as the last decision left it, without the core lock.
    pub fn planner(&self) -> Arc<Planner> {
        self.planner.load_full()
    }

    /// The tree `robot` is on now and the library it is over, for a view
    /// to draw ([`crate::view::View::tree`]).
    pub fn tree_of(&self, robot: &RobotId) -> Option<(Arc<Library>, Arc<Tree>)> {
        self.read(|core| Some((core.planner.library.clone(), core.hub.tree_of(robot)?)))
    }

    /// A sample on a robot's pose key: decoded, then given to the robot's
    /// supervisor. A bad one is dropped, counted and logged.
    pub fn pose(self: &Arc<Self>, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let Some(robot_key) = self.keys.parse_robot_key(key) else {
            return self.bad_pose(&Echo(key), "a key that names no valid robot");
        };
        if robot_key.topic != RobotTopic::Pose {
            return;
        }
        if let Err(e) = super::wire::readable(sample.encoding()) {
            return self.bad_pose(&robot_key.robot, &e.message);
        }
        let pose = match decode_with::<PoseUpdate>(&sample.payload().to_bytes(), &self.limits) {
            Ok(pose) => pose,
            Err(e) => return self.bad_pose(&robot_key.robot, &format!("{}: {}", e.code, e.message)),
        };
        self.counters.poses.fetch_add(1, Ordering::Relaxed);
        let now = self.now();
        let admitted = {
            let mut locked = self.lock();
            let Locked {
                core,
                outbox,
                pose_keys,
            } = &mut *locked;
            core.hub.admits(&robot_key.robot).then(|| {
                pose_keys.heard(&robot_key.robot);
                let (out, slow) = core
                    .hub
                    .on_pose(robot_key.robot.clone(), pose, &core.planner, now);
                self.publish(core, outbox, out);
                slow.map(|s| (s, core.planner.clone()))
            })
        };
        let Some(slow) = admitted else {
            let count = self.counters.refused_robots.fetch_add(1, Ordering::Relaxed) + 1;
            // A flood of new ids logs a line at 1, 2, 4, 8, … drops, not one each.
            if count.is_power_of_two() {
                tracing::warn!(robot = %robot_key.robot, count, "pose from a new robot dropped: navd knows max_robots robots, none idle");
            }
            return;
        };
        if let Some((slow, planner)) = slow {
            self.run_slow(slow, planner);
        }
    }

    /// Run a pose's step that needs a connector off the lock
    /// ([`OffLock`]), on the planner it was checked out on, and hand it
    /// back to the hub; the pose that waited meanwhile may need another.
    pub fn run_slow(self: &Arc<Self>, slow: SlowPose, planner: Arc<Planner>) {
        let robot = slow.robot().clone();
        self.hand_off(
            Urgency::Pose,
            planner,
            move |on| slow.run(on),
            move |hub, done, same, planner, now| match done {
                Ok(done) => hub.checked_in(done, same, planner, now),
                // A bug; the robot must not stay checked out by it.
                Err(_) => {
                    tracing::error!(%robot, "a robot's step panicked; its pose is dropped");
                    hub.release(&robot, planner, now)
                }
            },
        );
    }

    /// Run what the hub checked out ([`Hub::take_jobs`]) off the lock, on
    /// the planner it was checked out on, and hand it back: a waiting
    /// task's start ([`Hub::launched`]), or a cancelled task's stop, as
    /// urgent as a re-capture ([`Hub::stopped`]).
    fn run_job(self: &Arc<Self>, job: Job, planner: Arc<Planner>) {
        match job {
            Job::Start(job) => {
                let (robot, task) = (job.robot().clone(), job.task().clone());
                self.hand_off(
                    Urgency::Start,
                    planner,
                    move |on| job.run(on),
                    move |hub, started, same, planner, now| match started {
                        Ok(started) => hub.launched(started, same, planner, now),
                        Err(_) => {
                            tracing::error!(%robot, %task, "starting a task panicked; it fails");
                            hub.start_panicked(&robot, &task, planner, now)
                        }
                    },
                );
            }
            Job::Stop(job) => {
                let robot = job.robot().clone();
                self.hand_off(
                    Urgency::Pose,
                    planner,
                    move |on| job.run(on),
                    move |hub, stopped, same, planner, now| match stopped {
                        Ok(stopped) => hub.stopped(stopped, same, planner, now),
                        Err(_) => {
                            tracing::error!(%robot, "computing a stop panicked; the robot ends its switches");
                            hub.release(&robot, planner, now)
                        }
                    },
                );
            }
        }
    }

    /// Run `job` off the lock ([`OffLock`]) in turn by `urgency`, on
    /// `planner` (the one it was checked out on), then hand its result (a
    /// panic caught) to `back` under the lock, told whether the core still
    /// plans on that planner; a pose's step `back` leaves runs off the lock
    /// in turn.
    fn hand_off<T: Send + 'static>(
        self: &Arc<Self>,
        urgency: Urgency,
        planner: Arc<Planner>,
        job: impl FnOnce(&Planner) -> T + Send + 'static,
        back: impl FnOnce(&mut Hub, std::thread::Result<T>, bool, &Planner, Now) -> (Vec<Outgoing>, Option<SlowPose>)
            + Send
            + 'static,
    ) {
        let shared = self.clone();
        let on = planner.clone();
        self.off_lock.run(
            urgency,
            move || job(&on),
            move |result| {
                let now = shared.now();
                let again = shared.act(|core| {
                    let same = Arc::ptr_eq(&planner, &core.planner);
                    let (out, again) = back(&mut core.hub, result, same, &core.planner, now);
                    (again.map(|s| (s, core.planner.clone())), out)
                });
                if let Some((slow, planner)) = again {
                    shared.run_slow(slow, planner);
                }
            },
        );
    }

    /// A pose dropped because of `why`, from `source` (its robot, or its
    /// key): counted, and logged once per [`LOG_EVERY`](super::throttle::LOG_EVERY) per source.
    fn bad_pose(&self, source: &dyn std::fmt::Display, why: &str) {
        let source = source.to_string();
        if let Some((count, held_back)) = dropped(&self.counters.bad_poses, &self.bad_pose_logged, &source) {
            tracing::warn!(%source, why, count, held_back, "bad pose dropped");
        }
    }

    /// An obstacle update from `source` dropped because of `why`: counted,
    /// and logged once per [`LOG_EVERY`](super::throttle::LOG_EVERY) per source.
    pub fn bad_obstacles(&self, source: &str, why: &str) {
        let counter = &self.counters.bad_obstacle_updates;
        if let Some((count, held_back)) = dropped(counter, &self.bad_obstacles_logged, source) {
            tracing::warn!(source, why, count, held_back, "bad obstacle update dropped");
        }
    }
}

/// One more drop from `source`, counted on `counter`: `(count, held back)`
/// if `throttle` lets a line about it be logged now.
fn dropped(counter: &AtomicU64, throttle: &Mutex<Throttle>, source: &str) -> Option<(u64, u64)> {
    let count = counter.fetch_add(1, Ordering::Relaxed) + 1;
    let held_back = throttle
        .lock()
        .unwrap_or_else(PoisonError::into_inner)
        .admit(source, Instant::now())?;
    Some((count, held_back))
}

/// What the lock guards.
struct Locked {
    core: Core,
    outbox: Outbox,
    /// The pose keys of the robots the core knows.
    pose_keys: PoseKeys,
}

/// Which of the jobs waiting off the lock runs first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Urgency {
    /// A pose's step ([`SlowPose`]): mostly a robot pushed out of its
    /// funnels, which waits for its re-capture.
    Pose,
    /// A task's start ([`StartJob`](super::hub::StartJob)): its robot
    /// rests, or follows the switches it has, meanwhile. A cancel's stop
    /// ([`Job::Stop`]) counts as a pose's.
    Start,
}

/// Where work off the lock runs: tokio's blocking pool, at most one worker
/// per core, each taking the waiting jobs in turn, a pose's before any
/// start ([`Urgency`]). A connector takes milliseconds: a fleet's pushes
/// would otherwise start a blocking thread each, hundreds sharing the same
/// cores, and a burst of goals would hold the re-captures behind it. The
/// jobs waiting are bounded by the robots: each is of a robot checked out,
/// one at a time. Not rayon's pool, although connectors verify on it: a
/// job that ends under the lock may compute a connector there (a submit's
/// start on a robot checked out already), and a rayon worker waiting on
/// that computation's parallel runs would take another job, which would
/// wait for the lock its own thread holds.
pub struct OffLock {
    runtime: tokio::runtime::Handle,
    cores: usize,
    queue: Arc<Mutex<Waiting>>,
}

/// A job with what is done with its result.
type Work = Box<dyn FnOnce() + Send>;

/// The jobs waiting for a worker, and the workers running.
#[derive(Default)]
struct Waiting {
    poses: VecDeque<Work>,
    starts: VecDeque<Work>,
    workers: usize,
}

impl OffLock {
    /// Jobs run on `runtime`'s blocking pool, as many at once as there are
    /// cores.
    pub fn new(runtime: tokio::runtime::Handle) -> OffLock {
        OffLock {
            runtime,
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
            queue: Arc::default(),
        }
    }

    /// Run `job`, then `done` with its result (a panic caught), on one
    /// thread, in turn by `urgency`.
    pub fn run<T>(
        &self,
        urgency: Urgency,
        job: impl FnOnce() -> T + Send + 'static,
        done: impl FnOnce(std::thread::Result<T>) + Send + 'static,
    ) where
        T: Send + 'static,
    {
        let job: Work = Box::new(move || done(catch_unwind(AssertUnwindSafe(job))));
        let mut waiting = self.queue.lock().unwrap_or_else(PoisonError::into_inner);
        match urgency {
            Urgency::Pose => waiting.poses.push_back(job),
            Urgency::Start => waiting.starts.push_back(job),
        }
        if waiting.workers < self.cores {
            waiting.workers += 1;
            let queue = self.queue.clone();
            self.runtime.spawn_blocking(move || work(&queue));
        }
    }
}

/// A worker: the waiting jobs, poses first, until there are none.
fn work(queue: &Mutex<Waiting>) {
    loop {
        let job = {
            let mut waiting = queue.lock().unwrap_or_else(PoisonError::into_inner);
            match waiting.poses.pop_front().or_else(|| waiting.starts.pop_front()) {
                Some(job) => job,
                None => {
                    waiting.workers -= 1;
                    return;
                }
            }
        };
        // `done` catches nothing: a panic there is a bug, and the worker's
        // count must still come down, or the queue would stall.
        if catch_unwind(AssertUnwindSafe(job)).is_err() {
            tracing::error!("a job's hand-back off the lock panicked");
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc;
    use std::time::Duration;

    use super::*;
    use crate::service::config::ServiceConfig;
    use crate::service::state::tests::planner_on;
    use crate::service::store::Store;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_planner_is_read_while_a_decision_holds_the_core_lock_and_a_new_one_is_seen_after() {
        let dir = tempfile::tempdir().unwrap();
        let config = ServiceConfig::default();
        let clock = Clock::default();
        let (hub, _) = Hub::open(
            Store::open(&dir.path().join("tasks.db")).unwrap(),
            &config,
            clock.now(),
        )
        .unwrap();
        let (first, second) = (Arc::new(planner_on("lab.yaml")), Arc::new(planner_on("lab.yaml")));
        let core = Core {
            hub,
            planner: first.clone(),
            overlay: Overlay::none(),
        };
        // Listening and connecting nowhere: nothing it puts leaves it.
        let session =
            zenoh::open(gracenav_link::session_config(gracenav_link::Mode::Peer, &[], &[]).unwrap())
                .await
                .unwrap();
        let keys = Keys::new("shared-planner-test").unwrap();
        let shared = Arc::new(Shared::new(core, session, keys, Limits::default(), clock));
        let (deciding_tx, deciding) = mpsc::channel::<()>();
        let (release, held) = mpsc::channel::<()>();
        let holder = {
            let (shared, second) = (shared.clone(), second.clone());
            std::thread::spawn(move || {
                shared.act(|core| {
                    deciding_tx.send(()).unwrap();
                    held.recv().unwrap();
                    core.planner = second;
                    ((), Vec::new())
                })
            })
        };
        deciding.recv_timeout(Duration::from_secs(10)).unwrap();
        // The lock is held: a reader of the planner alone does not wait.
        let (read_tx, read) = mpsc::channel();
        let reader = shared.clone();
        std::thread::spawn(move || read_tx.send(reader.planner()).unwrap());
        let seen = read
            .recv_timeout(Duration::from_secs(10))
            .expect("planner() waited for the core lock");
        assert!(Arc::ptr_eq(&seen, &first), "a planner no decision made");
        release.send(()).unwrap();
        holder.join().unwrap();
        assert!(
            Arc::ptr_eq(&shared.planner(), &second),
            "the decision's planner is not published"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn poses_waiting_off_the_lock_run_before_starts_and_each_kind_in_turn() {
        let pool = OffLock {
            runtime: tokio::runtime::Handle::current(),
            cores: 1,
            queue: Arc::default(),
        };
        let (release, held) = mpsc::channel::<()>();
        let (ran_tx, ran) = mpsc::channel::<&str>();
        let busy = ran_tx.clone();
        let (working, at_work) = mpsc::channel::<()>();
        // The one worker is busy while the others queue up.
        pool.run(
            Urgency::Start,
            move || {
                working.send(()).unwrap();
                held.recv().unwrap()
            },
            move |_| busy.send("busy").unwrap(),
        );
        at_work.recv_timeout(std::time::Duration::from_secs(10)).unwrap();
        for name in ["start 1", "pose 1", "start 2", "pose 2"] {
            let urgency = if name.starts_with("pose") {
                Urgency::Pose
            } else {
                Urgency::Start
            };
            let tx = ran_tx.clone();
            pool.run(urgency, || (), move |_| tx.send(name).unwrap());
        }
        // A job that panics is handed back its panic, and the queue goes on.
        let tx = ran_tx.clone();
        pool.run(
            Urgency::Start,
            || panic!("a bug"),
            move |r| tx.send(if r.is_err() { "panicked" } else { "?" }).unwrap(),
        );
        release.send(()).unwrap();
        let order: Vec<&str> = (0..6)
            .map(|_| ran.recv_timeout(std::time::Duration::from_secs(10)).unwrap())
            .collect();
        assert_eq!(
            order,
            ["busy", "pose 1", "pose 2", "start 1", "start 2", "panicked"]
        );
    }
}
