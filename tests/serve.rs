//! `navd serve` end to end: the real binary as a child process, a Zenoh peer
//! in the test, and a simulated ballbot that follows the switches navd sends
//! with the same executor and closed loop that `offline` uses.
//!
//! Each test has its own key prefix and loopback ports, so tests run in
//! parallel without hearing each other.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use gracenav::executor::{balance_reference, Executor, Plan};
use gracenav::feedback::FeedbackLaw;
use gracenav::palette::PaletteParams;
use gracenav::primitive::AxisReference;
use gracenav::sim::{Ballbot, ClosedLoop, PositionState};
use gracenav::supervisor::StartWhen;
use gracenav_proto::{
    decode, encode, ErrorCode, Event, EventKind, Executing, Keys, PolicySwitch, PoseUpdate, ReferencePoint,
    Reply, RobotId, SwitchStart, TaskList, TaskState, TaskStatus,
};
use zenoh::bytes::Encoding;
use zenoh::Session;

/// The robot every test drives.
const ROBOT: &str = "bb1";

/// navd as a child process, killed when dropped (also when a test panics).
struct Navd {
    child: Child,
    log: tempfile::NamedTempFile,
}

impl Navd {
    fn start(prefix: &str, listen: u16, connect: u16) -> Navd {
        let log = tempfile::NamedTempFile::new().unwrap();
        let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab.yaml");
        let child = Command::new(env!("CARGO_BIN_EXE_navd"))
            .args(["serve", "--prefix", prefix, "--map"])
            .arg(map)
            .args(["--listen", &format!("tcp/127.0.0.1:{listen}")])
            .args(["--connect", &format!("tcp/127.0.0.1:{connect}")])
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(log.reopen().unwrap())
            .spawn()
            .expect("cannot start navd");
        Navd { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }
}

impl Drop for Navd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Two loopback ports for test `index`: navd's and the test session's.
/// Spread by process id so concurrent runs of this binary do not collide.
fn ports(index: u16) -> (u16, u16) {
    let base = 17000 + (std::process::id() % 240) as u16 * 4 + index * 2;
    (base, base + 1)
}

/// The test's peer: listens on its own port (navd connects to it at once),
/// multicast scouting off.
async fn session(listen: u16) -> Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", r#""peer""#).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", &format!(r#"["tcp/127.0.0.1:{listen}"]"#))
        .unwrap();
    zenoh::open(c).await.unwrap()
}

/// One query, its one reply decoded; `None` if nothing answered in time.
async fn query<T>(session: &Session, key: &str, payload: Vec<u8>, timeout: Duration) -> Option<Reply<T>>
where
    Reply<T>: gracenav_proto::Message,
{
    gracenav::service::query(session, key, payload, timeout)
        .await
        .expect("navd answers errors in the envelope, and every reply it sends decodes")
}

/// Poll status until navd answers: it is then loaded and serving.
async fn wait_ready(session: &Session, keys: &Keys, navd: &mut Navd) {
    let deadline = Instant::now() + Duration::from_secs(25);
    loop {
        let r: Option<Reply<TaskList>> = query(
            session,
            &keys.task_status(),
            br#"{"schema":1}"#.to_vec(),
            Duration::from_millis(300),
        )
        .await;
        if r.is_some() {
            return;
        }
        if let Ok(Some(status)) = navd.child.try_wait() {
            panic!(
                "navd exited with {status} before serving; its log:\n{}",
                navd.log()
            );
        }
        if Instant::now() > deadline {
            panic!(
                "navd did not answer a status query within 25 s; its log:\n{}",
                navd.log()
            );
        }
    }
}

/// A switch as something the executor follows: linear between samples.
#[derive(Debug, Clone)]
struct SwitchPlan {
    duration: f64,
    samples: Vec<ReferencePoint>,
}

impl Plan for SwitchPlan {
    fn duration(&self) -> f64 {
        self.duration
    }

    fn reference(&self, t: f64) -> [AxisReference; 2] {
        let s = &self.samples;
        let i = s.partition_point(|p| p.t <= t).clamp(1, s.len().max(2) - 1);
        let (a, b) = if s.len() == 1 {
            (&s[0], &s[0])
        } else {
            (&s[i - 1], &s[i])
        };
        let u = if b.t > a.t {
            ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mix = |p: &gracenav_proto::AxisReference, q: &gracenav_proto::AxisReference| AxisReference {
            pos: p.pos + u * (q.pos - p.pos),
            vel: p.vel + u * (q.vel - p.vel),
            acc: p.acc + u * (q.acc - p.acc),
            jerk: p.jerk + u * (q.jerk - p.jerk),
            lean: p.lean + u * (q.lean - p.lean),
            lean_rate: p.lean_rate + u * (q.lean_rate - p.lean_rate),
            lean_acc: 0.0,
            torque: p.torque + u * (q.torque - p.torque),
        };
        [mix(&a.x, &b.x), mix(&a.y, &b.y)]
    }
}

/// The simulated robot's shared view, for the test to read.
#[derive(Debug, Default)]
struct Shared {
    state: PositionState,
    switches: Vec<PolicySwitch>,
}

/// Run the simulated ballbot from `start` at rest: 100 Hz poses, simulated
/// time in step with real time, switches followed as they arrive. With
/// `bad_pose`, a malformed pose goes out first.
fn spawn_robot(
    session: Session,
    keys: Keys,
    start: [f64; 2],
    bad_pose: bool,
) -> (Arc<Mutex<Shared>>, Arc<AtomicBool>, tokio::task::JoinHandle<()>) {
    let shared = Arc::new(Mutex::new(Shared::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let (sh, st) = (shared.clone(), stop.clone());
    let handle = tokio::spawn(async move {
        let robot = RobotId::new(ROBOT).unwrap();
        let switches = session.declare_subscriber(keys.switch(&robot)).await.unwrap();
        let pose_key = keys.pose(&robot);
        if bad_pose {
            for bad in [
                &b"not json"[..],
                br#"{"schema":1,"time":"soon"}"#,
                br#"{"schema":1,"time":1e999}"#,
            ] {
                session.put(&pose_key, bad.to_vec()).await.unwrap();
            }
        }
        let params = PaletteParams::default();
        let mut cl = ClosedLoop {
            model: params.model,
            law: FeedbackLaw {
                gains: [0.0; 4],
                period: 0.002,
            },
            sim_step: params.plant.sim_step,
            torque_limit: params.plant.torque_limit,
        };
        let mut have_law = false;
        let mut robot_sim = Ballbot::upright(&cl.model, &[start[0], start[1], 0.0, 0.0]);
        let mut executor: Executor<SwitchPlan> = Executor::default();
        let pose_period = 0.01;
        let mut tick = tokio::time::interval(Duration::from_secs_f64(pose_period));
        let mut t = 0.0;
        while !st.load(Ordering::Relaxed) {
            tick.tick().await;
            while let Ok(Some(sample)) = switches.try_recv() {
                let s: PolicySwitch = decode(&sample.payload().to_bytes()).expect("navd's switch decodes");
                cl.law = FeedbackLaw {
                    gains: s.feedback.gains,
                    period: s.feedback.period,
                };
                have_law = true;
                let when = match s.start {
                    SwitchStart::Now => StartWhen::Now,
                    SwitchStart::After(n) => StartWhen::After(n.0),
                };
                let plan = SwitchPlan {
                    duration: s.duration,
                    samples: s.reference.samples.clone(),
                };
                executor.accept(s.switch.0, when, plan, t);
                sh.lock().unwrap().switches.push(s);
            }
            let state = robot_sim.position_state(&cl.model);
            sh.lock().unwrap().state = state;
            let pose = PoseUpdate {
                time: t,
                state,
                lean: robot_sim.lean(),
                executing: executor.executing(t).map(|(id, elapsed)| Executing {
                    switch: gracenav_proto::SwitchId(id),
                    elapsed,
                }),
            };
            session
                .put(&pose_key, encode(&pose).unwrap())
                .encoding(Encoding::APPLICATION_JSON)
                .await
                .unwrap();
            // Before the first switch the robot stands still: nothing to integrate.
            if have_law {
                let periods = (pose_period / cl.law.period).round() as usize;
                for k in 0..periods {
                    let tc = t + k as f64 * cl.law.period;
                    let reference = executor.reference(tc).unwrap_or_else(|| {
                        let s = robot_sim.position_state(&cl.model);
                        balance_reference([s[0], s[1]])
                    });
                    let (torque, _) = cl.control(&robot_sim, &reference);
                    for _ in 0..cl.substeps() {
                        robot_sim.step(&cl.model, torque, cl.sim_step);
                    }
                }
            }
            t += pose_period;
        }
    });
    (shared, stop, handle)
}

fn submit(x: f64, y: f64) -> Vec<u8> {
    format!(r#"{{"schema":1,"robot":"{ROBOT}","goal":{{"kind":"point","x":{x},"y":{y}}}}}"#).into_bytes()
}

async fn submit_reply(session: &Session, keys: &Keys, payload: Vec<u8>) -> Reply<TaskStatus> {
    query(session, &keys.task_submit(), payload, Duration::from_secs(5))
        .await
        .expect("navd answers every submit")
}

/// Wait until navd knows the robot (its status for the robot answers ok).
async fn wait_robot_known(session: &Session, keys: &Keys) {
    let deadline = Instant::now() + Duration::from_secs(5);
    let payload = format!(r#"{{"schema":1,"robot":"{ROBOT}"}}"#).into_bytes();
    loop {
        let r: Option<Reply<TaskList>> = query(
            session,
            &keys.task_status(),
            payload.clone(),
            Duration::from_secs(1),
        )
        .await;
        if let Some(Reply::Ok(_)) = r {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "navd never saw the robot's poses: {r:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn point_goal_is_served_and_the_simulated_robot_reaches_it() {
    let (navd_port, test_port) = ports(0);
    let prefix = format!("test-{}-reach", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = session(test_port).await;
    let mut navd = Navd::start(&prefix, navd_port, test_port);
    let started = Instant::now();
    wait_ready(&session, &keys, &mut navd).await;
    let ready = started.elapsed();

    let robot = RobotId::new(ROBOT).unwrap();
    let events = session.declare_subscriber(keys.events(&robot)).await.unwrap();
    let (shared, stop, handle) = spawn_robot(session.clone(), keys.clone(), [0.5, 1.0], false);
    wait_robot_known(&session, &keys).await;

    let status = match submit_reply(&session, &keys, submit(2.0, 2.0)).await {
        Reply::Ok(s) => s,
        Reply::Error(e) => panic!("submit refused: {e}; navd log:\n{}", navd.log()),
    };
    assert_eq!(status.state, TaskState::Running);
    let submitted = Instant::now();

    let deadline = Instant::now() + Duration::from_secs(25);
    let mut kinds = Vec::new();
    let reached = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let sample = tokio::time::timeout(left, events.recv_async()).await;
        let Ok(Ok(sample)) = sample else {
            panic!(
                "no goal_reached within 25 s; events {kinds:?}; navd log:\n{}",
                navd.log()
            );
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        assert_eq!(event.task, status.task);
        if let EventKind::GoalReached { .. } = event.kind {
            break shared.lock().unwrap().state;
        }
        assert!(
            !matches!(
                event.kind,
                EventKind::DomainExit { .. } | EventKind::Balancing { .. }
            ),
            "a nominal run leaves no funnel: {:?}",
            event.kind
        );
        kinds.push(event.kind);
    };
    let arrival = submitted.elapsed();
    stop.store(true, Ordering::Relaxed);
    handle.await.unwrap();
    let error = (reached[0] - 2.0).hypot(reached[1] - 2.0);
    let switches = shared.lock().unwrap().switches.len();
    eprintln!(
        "navd ready after {ready:?}; goal reached {arrival:?} after submit, {error:.4} m off, {switches} switches"
    );
    assert!(error <= 0.05, "{error:.3} m from the goal at goal_reached");
    assert!(
        matches!(kinds.first(), Some(EventKind::Accepted { .. })),
        "{kinds:?}"
    );
    assert!(kinds.iter().any(|k| matches!(k, EventKind::Started)), "{kinds:?}");
    assert!(switches >= 2);

    let list: Reply<TaskList> = query(
        &session,
        &keys.task_status(),
        br#"{"schema":1}"#.to_vec(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    let list = list.into_result().unwrap();
    assert_eq!(list.tasks.len(), 1);
    assert_eq!(list.tasks[0].state, TaskState::Done);
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_inputs_get_their_error_codes_and_change_nothing() {
    let (navd_port, test_port) = ports(1);
    let prefix = format!("test-{}-bad", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = session(test_port).await;
    let mut navd = Navd::start(&prefix, navd_port, test_port);
    wait_ready(&session, &keys, &mut navd).await;

    // Before any pose, the robot is unknown.
    let e = submit_reply(&session, &keys, submit(2.0, 2.0))
        .await
        .into_result()
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::UnknownRobot, "{e}");

    // Malformed poses first: dropped, and navd keeps serving the good ones.
    let (shared, stop, handle) = spawn_robot(session.clone(), keys.clone(), [0.5, 1.0], true);
    wait_robot_known(&session, &keys).await;

    let cases: [(&str, Vec<u8>, ErrorCode); 8] = [
        ("malformed json", br#"{"schema":1,"robot":"#.to_vec(), ErrorCode::BadJson),
        (
            "wrong schema version",
            br#"{"schema":2,"robot":"bb1","goal":{"kind":"point","x":2.0,"y":2.0}}"#.to_vec(),
            ErrorCode::SchemaVersion,
        ),
        (
            "overflowing number",
            br#"{"schema":1,"robot":"bb1","goal":{"kind":"point","x":1e999,"y":2.0}}"#.to_vec(),
            ErrorCode::NotFinite,
        ),
        ("outside the map", submit(5.0, 1.0), ErrorCode::OutsideMap),
        ("in an obstacle", submit(1.25, 2.25), ErrorCode::InObstacle),
        ("not covered", submit(2.06, 2.06), ErrorCode::NotCovered),
        (
            "a patrol",
            br#"{"schema":1,"robot":"bb1","goal":{"kind":"patrol","goals":[{"x":1.0,"y":1.0,"vx":0.5,"vy":0.0}],"loops":1}}"#
                .to_vec(),
            ErrorCode::BadRequest,
        ),
        (
            "unknown robot",
            br#"{"schema":1,"robot":"ghost","goal":{"kind":"point","x":2.0,"y":2.0}}"#.to_vec(),
            ErrorCode::UnknownRobot,
        ),
    ];
    for (what, payload, code) in cases {
        match submit_reply(&session, &keys, payload).await {
            Reply::Error(e) => assert_eq!(e.code, code, "{what}: {e}"),
            Reply::Ok(s) => panic!("{what}: accepted as {s:?}"),
        }
    }
    let unknown: Reply<TaskStatus> = query(
        &session,
        &keys.task_cancel(),
        br#"{"schema":1,"task":"t99"}"#.to_vec(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    assert_eq!(unknown.into_result().unwrap_err().code, ErrorCode::UnknownTask);

    // Nothing changed: no task, no switch.
    let list: Reply<TaskList> = query(
        &session,
        &keys.task_status(),
        br#"{"schema":1}"#.to_vec(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    assert!(list.into_result().unwrap().tasks.is_empty());
    assert!(shared.lock().unwrap().switches.is_empty());

    // A good task still works: accepted, and its first switch reaches the robot.
    let status = submit_reply(&session, &keys, submit(2.0, 2.0))
        .await
        .into_result()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    while shared.lock().unwrap().switches.is_empty() {
        assert!(Instant::now() < deadline, "no switch after the good submit");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let first = shared.lock().unwrap().switches[0].clone();
    assert_eq!(first.task, status.task);
    assert_eq!(first.start, SwitchStart::Now);
    assert!(
        navd.log().contains("bad pose dropped"),
        "navd log:\n{}",
        navd.log()
    );

    // Cancel it: its final status comes back.
    let cancelled: Reply<TaskStatus> = query(
        &session,
        &keys.task_cancel(),
        format!(r#"{{"schema":1,"task":"{}"}}"#, status.task).into_bytes(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    assert_eq!(cancelled.into_result().unwrap().state, TaskState::Cancelled);
    stop.store(true, Ordering::Relaxed);
    handle.await.unwrap();
}
