//! navd watching its executors, end to end: the real binary as a child
//! process, a Zenoh peer in the test, and the robot on a Zenoh session of
//! its own (so that closing it is the robot going away).
//!
//! 1. A robot's liveliness token goes (its simbot stopped, its session
//!    closed): the running task pauses with `executor offline`; a new
//!    simbot for the same robot id brings it back, and the task resumes
//!    from the state that one reports, to its goal.
//! 2. A robot that keeps its token but sends no pose for the pose timeout
//!    is told to balance (`balancing`) and its task pauses; its poses
//!    coming back resume it.
//!
//! Each test has its own key prefix and Unix sockets, so tests run in
//! parallel without hearing each other.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use gracenav::simbot::{Config, SimBot};
use gracenav_proto::{
    decode, encode, Event, EventKind, Keys, PoseUpdate, Reply, RobotId, SwitchStart, TaskId, TaskList,
    TaskState, TaskStatus,
};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

use support::{query, NavdProcess, Sockets};

/// The robot every test drives, where it starts and where it goes.
const ROBOT: &str = "bb1";
const START: [f64; 2] = [0.5, 1.0];
const GOAL: [f64; 2] = [2.0, 2.0];

type Events = Subscriber<FifoChannelHandler<Sample>>;

fn robot() -> RobotId {
    RobotId::new(ROBOT).unwrap()
}

/// navd on the lab map under `keys` with `extra` flags, on `sockets`,
/// ready to serve.
async fn ready_navd(keys: &Keys, sockets: &Sockets, session: &Session, extra: &[&str]) -> NavdProcess {
    let mut navd = NavdProcess::serve(keys.prefix()).on(sockets).args(extra).spawn();
    navd.wait_ready(session, keys).await;
    navd
}

/// The robot's own session: a peer that connects to navd and listens nowhere.
async fn robot_session(sockets: &Sockets) -> Session {
    support::peer(&sockets.navd()).await
}

/// Submit the point goal; navd must accept it running.
async fn submit(session: &Session, keys: &Keys, navd: &NavdProcess) -> TaskId {
    let payload = format!(
        r#"{{"schema":2,"robot":"{ROBOT}","goal":{{"kind":"point","x":{},"y":{}}}}}"#,
        GOAL[0], GOAL[1]
    );
    let reply: Reply<TaskStatus> = query(
        session,
        &keys.task_submit(),
        payload.into_bytes(),
        Duration::from_secs(5),
    )
    .await
    .expect("navd answers every submit");
    match reply {
        Reply::Ok(status) => {
            assert_eq!(status.state, TaskState::Running);
            status.task
        }
        Reply::Error(e) => panic!("submit refused: {e}; navd log:\n{}", navd.log()),
    }
}

async fn state_of(session: &Session, keys: &Keys, task: &TaskId) -> TaskState {
    let payload = format!(r#"{{"schema":2,"task":"{task}"}}"#).into_bytes();
    let reply: Reply<TaskList> = query(session, &keys.task_status(), payload, Duration::from_secs(2))
        .await
        .expect("navd answers every status query");
    reply.into_result().expect("the task is known").tasks[0].state
}

/// The next event of `task` matching `wanted` within `within`, and when it
/// arrived; panics naming `what` and the events seen on the way.
async fn wait_event(
    events: &Events,
    task: &TaskId,
    what: &str,
    within: Duration,
    navd: &NavdProcess,
    wanted: impl Fn(&EventKind) -> bool,
) -> (EventKind, Instant) {
    let deadline = Instant::now() + within;
    let mut seen = Vec::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, events.recv_async()).await else {
            panic!(
                "no {what} within {within:?}; saw {seen:?}; navd log:\n{}",
                navd.log()
            );
        };
        let arrived = Instant::now();
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        if event.task == *task && wanted(&event.kind) {
            return (event.kind, arrived);
        }
        seen.push(event.kind);
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_task_pauses_when_its_executor_goes_and_resumes_when_a_new_one_comes_back() {
    let sockets = Sockets::new();
    let keys = Keys::new(&format!("live-{}-offline", std::process::id())).unwrap();
    let session = support::session(&sockets.test()).await;
    let navd = ready_navd(&keys, &sockets, &session, &[]).await;
    let events = session.declare_subscriber(keys.events(&robot())).await.unwrap();

    let first_session = robot_session(&sockets).await;
    let first = SimBot::spawn(first_session.clone(), Config::new(robot(), keys.clone(), START));
    support::wait_robot_known(&session, &keys, ROBOT).await;
    let task = submit(&session, &keys, &navd).await;

    // Under way, then gone: its token with it.
    let deadline = Instant::now() + Duration::from_secs(10);
    while (first.status().state[0] - START[0]).hypot(first.status().state[1] - START[1]) < 0.1 {
        assert!(
            Instant::now() < deadline,
            "the robot did not move; navd log:\n{}",
            navd.log()
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let left = first.stop().await.unwrap().state;
    let gone = Instant::now();
    first_session.close().await.unwrap();
    let (paused, at) = wait_event(&events, &task, "paused", Duration::from_secs(5), &navd, |k| {
        matches!(k, EventKind::Paused { .. } | EventKind::Balancing { .. })
    })
    .await;
    assert_eq!(
        paused,
        EventKind::Paused {
            reason: "executor offline".into()
        }
    );
    let offline_after = at - gone;
    assert_eq!(state_of(&session, &keys, &task).await, TaskState::Paused);

    // The new executor stands at rest at the start, not where navd last saw
    // the first one: the task resumes from the state it reports. (Where the
    // first one stopped, at rest, need not be a state any policy chain to
    // the goal leads from: the library does not cover every rest state.)
    let second_session = robot_session(&sockets).await;
    let back = Instant::now();
    let second = SimBot::spawn(second_session.clone(), Config::new(robot(), keys.clone(), START));
    let (_, resumed) = wait_event(&events, &task, "resumed", Duration::from_secs(5), &navd, |k| {
        matches!(k, EventKind::Resumed)
    })
    .await;
    let resumed_after = resumed - back;
    wait_event(
        &events,
        &task,
        "goal_reached",
        Duration::from_secs(30),
        &navd,
        |k| matches!(k, EventKind::GoalReached { .. }),
    )
    .await;
    let reached = second.status().state;
    let first_switch = second.status().first_switch.expect("the resumed task's switches");
    assert_eq!(first_switch.task, task);
    assert_eq!(
        first_switch.start,
        SwitchStart::Now,
        "a fresh start from the reported state"
    );
    wait_event(&events, &task, "done", Duration::from_secs(5), &navd, |k| {
        matches!(k, EventKind::Done)
    })
    .await;
    second.stop().await.unwrap();
    second_session.close().await.unwrap();

    let error = (reached[0] - GOAL[0]).hypot(reached[1] - GOAL[1]);
    eprintln!(
        "left at ({:.2}, {:.2}); paused {offline_after:?} after the session closed, \
         resumed {resumed_after:?} after the new simbot started; goal {error:.4} m off",
        left[0], left[1]
    );
    assert!(error <= 0.05, "{error:.3} m from the goal at goal_reached");
    assert_eq!(state_of(&session, &keys, &task).await, TaskState::Done);
}

/// A stand-in executor: the robot's liveliness token and, while `sending`,
/// a pose at rest at [`START`] every 10 ms; when it last put one.
struct PosePublisher {
    sending: Arc<AtomicBool>,
    last_put: Arc<Mutex<Instant>>,
    stop: Arc<AtomicBool>,
}

impl PosePublisher {
    async fn spawn(session: Session, keys: &Keys) -> PosePublisher {
        let token = session
            .liveliness()
            .declare_token(keys.robot_alive(&robot()))
            .await
            .unwrap();
        let (sending, stop) = (Arc::new(AtomicBool::new(true)), Arc::new(AtomicBool::new(false)));
        let last_put = Arc::new(Mutex::new(Instant::now()));
        let publisher = PosePublisher {
            sending: sending.clone(),
            last_put: last_put.clone(),
            stop: stop.clone(),
        };
        let key = keys.pose(&robot());
        tokio::spawn(async move {
            let _token = token;
            let mut tick = tokio::time::interval(Duration::from_millis(10));
            let mut t = 0.0;
            while !stop.load(Ordering::Relaxed) {
                tick.tick().await;
                t += 0.01;
                if !sending.load(Ordering::Relaxed) {
                    continue;
                }
                let pose = PoseUpdate {
                    time: t,
                    state: [START[0], START[1], 0.0, 0.0],
                    lean: [0.0, 0.0],
                    executing: None,
                };
                // Stamped before the put: navd cannot have it any earlier.
                *last_put.lock().unwrap() = Instant::now();
                let put = session
                    .put(&key, encode(&pose).unwrap())
                    .encoding(Encoding::APPLICATION_JSON);
                let _ = put.await;
            }
        });
        publisher
    }

    /// Stop sending poses (the token stays); when the last one went.
    async fn pause(&self) -> Instant {
        self.sending.store(false, Ordering::Relaxed);
        // A put under way when the flag turned finishes first.
        tokio::time::sleep(Duration::from_millis(20)).await;
        *self.last_put.lock().unwrap()
    }

    fn resume(&self) {
        self.sending.store(true, Ordering::Relaxed);
    }
}

impl Drop for PosePublisher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robot_without_poses_is_told_to_balance_and_its_task_pauses_until_they_are_back() {
    const POSE_TIMEOUT: f64 = 0.3;
    let sockets = Sockets::new();
    let keys = Keys::new(&format!("live-{}-silent", std::process::id())).unwrap();
    let session = support::session(&sockets.test()).await;
    let timeout = POSE_TIMEOUT.to_string();
    let navd = ready_navd(&keys, &sockets, &session, &["--pose-timeout", &timeout]).await;
    let events = session.declare_subscriber(keys.events(&robot())).await.unwrap();

    let publisher = PosePublisher::spawn(robot_session(&sockets).await, &keys).await;
    support::wait_robot_known(&session, &keys, ROBOT).await;
    let task = submit(&session, &keys, &navd).await;
    wait_event(&events, &task, "started", Duration::from_secs(5), &navd, |k| {
        matches!(k, EventKind::Started)
    })
    .await;

    let last_pose = publisher.pause().await;
    let (balancing, balanced) = wait_event(&events, &task, "balancing", Duration::from_secs(3), &navd, |k| {
        matches!(k, EventKind::Balancing { .. })
    })
    .await;
    let (paused, paused_at) = wait_event(&events, &task, "paused", Duration::from_secs(1), &navd, |k| {
        matches!(k, EventKind::Paused { .. })
    })
    .await;
    assert_eq!(
        balancing,
        EventKind::Balancing {
            state: [START[0], START[1], 0.0, 0.0],
            why: None
        },
        "where the robot last was"
    );
    assert_eq!(
        paused,
        EventKind::Paused {
            reason: "no pose for 0.30 s".into()
        }
    );
    let (to_balance, to_pause) = (balanced - last_pose, paused_at - last_pose);
    assert_eq!(state_of(&session, &keys, &task).await, TaskState::Paused);

    publisher.resume();
    let back = Instant::now();
    let (_, resumed) = wait_event(&events, &task, "resumed", Duration::from_secs(3), &navd, |k| {
        matches!(k, EventKind::Resumed)
    })
    .await;
    assert_eq!(state_of(&session, &keys, &task).await, TaskState::Running);
    eprintln!(
        "last pose → balancing {to_balance:?}, → paused {to_pause:?}; poses back → resumed {:?}",
        resumed - back
    );
    let limit = Duration::from_secs_f64(POSE_TIMEOUT + 0.3);
    assert!(
        to_balance >= Duration::from_secs_f64(POSE_TIMEOUT),
        "balancing {to_balance:?} after the last pose, before the timeout"
    );
    assert!(
        to_pause <= limit,
        "paused {to_pause:?} after the last pose, over {limit:?}"
    );
}
