//! navd's task database across restarts, end to end: the real binary as a
//! child process on a database file in a temporary directory, SIGKILLed
//! (`Child::kill`) and started again on the same file, a Zenoh peer in the
//! test, and a robot that stands still and publishes its pose at 100 Hz
//! (enough for a task to be running: navd sends its first switches and
//! waits for the robot to execute them).
//!
//! Each test has its own key prefix and Unix sockets, so tests run in
//! parallel without hearing each other. The restarted navd listens on the
//! killed one's socket: zenoh takes over a socket whose owner is gone (its
//! lock file's lock went with the process).

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use gracenav::cli::surveillance_patrol;
use gracenav_proto::{
    decode, encode, Event, EventKind, Keys, Loops, PolicySwitch, PoseUpdate, Reply, RobotId, TaskId,
    TaskList, TaskState, TaskStatus,
};
use zenoh::bytes::Encoding;
use zenoh::Session;

use support::{NavdProcess, Sockets};

/// The robot every test drives.
const ROBOT: &str = "bb1";
/// The point-goal tests: the lab map, the robot standing at (0.5, 1).
const LAB: Site = Site {
    map: "lab.yaml",
    at: [0.5, 1.0],
};
/// The patrol test: the surveillance map, the robot standing where the
/// paper's surveillance run starts.
const LAB_PATROL: Site = Site {
    map: "lab_patrol.yaml",
    at: [0.75, 0.75],
};
/// A point goal (2, 2).
const POINT: &str = r#"{"kind":"point","x":2.0,"y":2.0}"#;

/// A map (of `maps/`) and where the robot stands on it.
#[derive(Clone, Copy)]
struct Site {
    map: &'static str,
    at: [f64; 2],
}

/// SIGKILL, as the OOM killer or a power switch would: no shutdown code
/// runs; its log.
async fn killed(mut navd: NavdProcess) -> String {
    navd.kill().await;
    navd.log()
}

/// A test's world: its keys, session, database and robot.
struct World {
    site: Site,
    keys: Keys,
    session: Session,
    db: tempfile::TempDir,
    sockets: Sockets,
    stop: Arc<AtomicBool>,
}

impl World {
    async fn new(name: &str, site: Site) -> World {
        let sockets = Sockets::new();
        let keys = Keys::new(&format!("test-{}-{name}", std::process::id())).unwrap();
        let session = support::session(&sockets.test()).await;
        let stop = Arc::new(AtomicBool::new(false));
        stand_still(session.clone(), keys.clone(), site.at, stop.clone());
        World {
            site,
            keys,
            session,
            db: tempfile::tempdir().unwrap(),
            sockets,
            stop,
        }
    }

    /// Start navd (the first or the restarted one) on the world's
    /// database and wait until it serves.
    async fn navd(&self) -> NavdProcess {
        let mut navd = NavdProcess::serve(self.keys.prefix())
            .map(self.site.map)
            .on(&self.sockets)
            .arg("--db")
            .arg(self.db.path().join("navd.sqlite"))
            .spawn();
        navd.wait_ready(&self.session, &self.keys).await;
        navd
    }

    async fn query<T>(&self, key: &str, payload: String) -> Reply<T>
    where
        Reply<T>: gracenav_proto::Message,
    {
        gracenav_link::query(&self.session, key, payload.into_bytes(), Duration::from_secs(5))
            .await
            .expect("every reply navd sends decodes")
            .expect("navd answers every query")
    }

    /// Every task navd knows, oldest first.
    async fn tasks(&self) -> Vec<TaskStatus> {
        let reply: Reply<TaskList> = self
            .query(&self.keys.task_status(), r#"{"schema":2}"#.into())
            .await;
        reply.into_result().expect("status of all tasks").tasks
    }

    async fn task(&self, task: &TaskId) -> TaskStatus {
        let payload = format!(r#"{{"schema":2,"task":"{task}"}}"#);
        let reply: Reply<TaskList> = self.query(&self.keys.task_status(), payload).await;
        let mut list = reply.into_result().expect("the task is known").tasks;
        assert_eq!(list.len(), 1);
        list.remove(0)
    }

    /// Submit `goal` with `start` (both JSON); navd must accept it.
    async fn submit(&self, goal: &str, start: &str, navd: &NavdProcess) -> TaskStatus {
        let payload = format!(r#"{{"schema":2,"robot":"{ROBOT}","goal":{goal},"start":{start}}}"#);
        match self.query(&self.keys.task_submit(), payload).await {
            Reply::Ok(status) => status,
            Reply::Error(e) => panic!("submit refused: {e}; navd log:\n{}", navd.log()),
        }
    }

    async fn cancel(&self, task: &TaskId) -> TaskStatus {
        let payload = format!(r#"{{"schema":2,"task":"{task}"}}"#);
        let reply: Reply<TaskStatus> = self.query(&self.keys.task_cancel(), payload).await;
        reply.into_result().expect("the task is known")
    }

    /// Wait until navd has seen the robot's poses.
    async fn wait_robot_known(&self) {
        let robot = RobotId::new(ROBOT).unwrap();
        gracenav_link::wait_robot_known(&self.session, &self.keys, &robot, Duration::from_secs(5))
            .await
            .unwrap();
    }

    /// Poll `task` until it is in `state`; the time it was first seen so.
    async fn wait_state(
        &self,
        task: &TaskId,
        state: TaskState,
        within: Duration,
        navd: &NavdProcess,
    ) -> Instant {
        let deadline = Instant::now() + within;
        loop {
            let status = self.task(task).await;
            if status.state == state {
                return Instant::now();
            }
            assert!(
                Instant::now() < deadline,
                "{task} is {:?}, not {state:?}, after {within:?}; navd log:\n{}",
                status.state,
                navd.log()
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

impl Drop for World {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Publish the pose of a robot standing still at `at`, at 100 Hz, until
/// `stop`.
fn stand_still(session: Session, keys: Keys, at: [f64; 2], stop: Arc<AtomicBool>) {
    tokio::spawn(async move {
        let key = keys.pose(&RobotId::new(ROBOT).unwrap());
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        let mut t = 0.0;
        while !stop.load(Ordering::Relaxed) {
            tick.tick().await;
            let pose = PoseUpdate {
                time: t,
                state: [at[0], at[1], 0.0, 0.0],
                lean: [0.0, 0.0],
                executing: None,
            };
            let _ = session
                .put(&key, encode(&pose).unwrap())
                .encoding(Encoding::APPLICATION_JSON)
                .await;
            t += 0.01;
        }
    });
}

fn posix_now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// Wait for an event of `task` matching `kind`.
async fn wait_event(
    events: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    task: &TaskId,
    what: &str,
    matches: impl Fn(&EventKind) -> bool,
) -> Event {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut seen = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, events.recv_async()).await else {
            panic!("no {what} event for {task} within 10 s; saw {seen:?}");
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        if event.task == *task && matches(&event.kind) {
            return event;
        }
        seen.push((event.task, event.kind));
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_running_task_survives_sigkill_and_resumes_under_its_id() {
    let started = Instant::now();
    let world = World::new("resume", LAB).await;
    let robot = RobotId::new(ROBOT).unwrap();
    let navd = world.navd().await;
    world.wait_robot_known().await;
    let running = world.submit(POINT, r#""now""#, &navd).await;
    assert_eq!(running.state, TaskState::Running);

    let log = killed(navd).await;
    let switches = world
        .session
        .declare_subscriber(world.keys.switch(&robot))
        .await
        .unwrap();
    let events = world
        .session
        .declare_subscriber(world.keys.events(&robot))
        .await
        .unwrap();
    let navd = world.navd().await;

    // Still known, and running again once the robot's poses reach the new navd.
    world
        .wait_state(&running.task, TaskState::Running, Duration::from_secs(10), &navd)
        .await;
    wait_event(&events, &running.task, "resumed", |k| {
        matches!(k, EventKind::Resumed)
    })
    .await;
    let deadline = Instant::now() + Duration::from_secs(5);
    let switch = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, switches.recv_async()).await else {
            panic!("no switch after the restart; navd log:\n{}", navd.log());
        };
        let switch: PolicySwitch = decode(&sample.payload().to_bytes()).unwrap();
        if switch.task == running.task {
            break switch;
        }
    };
    assert_eq!(switch.robot, robot);

    // A new task gets a new id, and replaces the resumed one.
    let next = world.submit(POINT, r#""now""#, &navd).await;
    assert_ne!(next.task, running.task, "task ids are not reused after a restart");
    let tasks = world.tasks().await;
    let states: Vec<(String, TaskState)> = tasks.iter().map(|t| (t.task.to_string(), t.state)).collect();
    assert_eq!(
        states,
        [
            (running.task.to_string(), TaskState::Cancelled),
            (next.task.to_string(), TaskState::Running)
        ],
        "first navd's log:\n{log}"
    );
    eprintln!("resume after SIGKILL: {:?} in all", started.elapsed());
}

#[tokio::test(flavor = "multi_thread")]
async fn a_scheduled_patrol_survives_a_restart_and_starts_at_its_time() {
    let world = World::new("scheduled", LAB_PATROL).await;
    let t0 = Instant::now();
    let navd = world.navd().await;
    let ready = t0.elapsed();
    world.wait_robot_known().await;

    // Far enough ahead that navd is killed and back before the start.
    let lead = 3.0 + 2.0 * ready.as_secs_f64();
    let at = posix_now() + lead;
    let patrol = serde_json::to_string(&surveillance_patrol(Loops::Count(2))).unwrap();
    let scheduled = world.submit(&patrol, &format!(r#"{{"at":{at}}}"#), &navd).await;
    assert_eq!(scheduled.state, TaskState::Scheduled);

    killed(navd).await;
    let navd = world.navd().await;
    let status = world.task(&scheduled.task).await;
    assert!(
        posix_now() < at,
        "the restart took too long for this test to mean anything"
    );
    assert_eq!(status.state, TaskState::Scheduled, "navd log:\n{}", navd.log());

    world
        .wait_state(
            &scheduled.task,
            TaskState::Running,
            Duration::from_secs_f64(lead + 5.0),
            &navd,
        )
        .await;
    let late = posix_now() - at;
    eprintln!("scheduled {lead:.1} s ahead (navd ready in {ready:?}); running {late:+.3} s from its time");
    assert!(late >= 0.0, "started {late:.3} s early");
    assert!(late < 1.0, "started {late:.3} s late");
}

#[tokio::test(flavor = "multi_thread")]
async fn queued_tasks_survive_a_restart_and_start_when_the_current_one_ends() {
    let world = World::new("queued", LAB).await;
    let navd = world.navd().await;
    world.wait_robot_known().await;
    let first = world.submit(POINT, r#""now""#, &navd).await;
    let second = world.submit(POINT, r#""after_current""#, &navd).await;
    let third = world.submit(POINT, r#""after_current""#, &navd).await;
    assert_eq!(
        [first.state, second.state, third.state],
        [TaskState::Running, TaskState::Queued, TaskState::Queued]
    );

    killed(navd).await;
    let navd = world.navd().await;
    world
        .wait_state(&first.task, TaskState::Running, Duration::from_secs(10), &navd)
        .await;
    let states: Vec<TaskState> = world.tasks().await.iter().map(|t| t.state).collect();
    assert_eq!(
        states,
        [TaskState::Running, TaskState::Queued, TaskState::Queued],
        "the queue is restored in order behind the resumed task"
    );

    // A queued task cancelled never runs; the current one cancelled lets the
    // next in the queue start.
    assert_eq!(world.cancel(&third.task).await.state, TaskState::Cancelled);
    assert_eq!(world.cancel(&first.task).await.state, TaskState::Cancelled);
    assert_eq!(world.task(&second.task).await.state, TaskState::Running);
    assert_eq!(world.task(&third.task).await.state, TaskState::Cancelled);
}
