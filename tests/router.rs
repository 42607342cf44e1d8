//! A routed deployment, end to end: `navd router` as a child process, `navd
//! serve --mode client` connected to it as another, and the simulated robot
//! ([`SimBot`] in-process) and the test each on a client session of the
//! router. Clients listen nowhere and never connect to each other, so every
//! message between navd, the robot and the test goes through the router.
//!
//! Ports: one loopback port (the router's) in the 26000s, spread by process
//! id like every other test file's; the key prefix is the test's own.

// Its navd launcher knows only peer mode, so this file has its own.
#[allow(dead_code)]
mod support;

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gracenav::service::config::session_config;
use gracenav::service::Mode;
use gracenav_proto::{decode, Event, EventKind, Keys, Reply, RobotId, TaskState, TaskStatus};
use gracenav_simbot::{Config, SimBot};
use zenoh::sample::SampleKind;
use zenoh::Session;

use support::{endpoint, query};

const ROBOT: &str = "bb1";
const START: [f64; 2] = [0.5, 1.0];
const GOAL: [f64; 2] = [2.0, 2.0];

/// A `navd` subcommand as a child process, its stderr in a temporary file,
/// killed when dropped (also when the test panics).
struct Process {
    name: &'static str,
    child: Child,
    log: tempfile::NamedTempFile,
}

impl Process {
    fn start(name: &'static str, args: &[&str]) -> Process {
        let log = tempfile::NamedTempFile::new().unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_navd"))
            .args(args)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(log.reopen().unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Process { name, child, log }
    }

    fn log(&self) -> String {
        let text = std::fs::read_to_string(self.log.path()).unwrap_or_default();
        format!("--- {} log ---\n{text}", self.name)
    }

    /// Panics with its log if it has exited.
    fn assert_running(&mut self) {
        if let Ok(Some(status)) = self.child.try_wait() {
            panic!("{} exited with {status}; {}", self.name, self.log());
        }
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A client session of the router at `port`. A client fails at once while
/// nothing listens there (ZENOH.md), so this retries while the router starts.
async fn client(port: u16, router: &mut Process) -> Session {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let config = session_config(Mode::Client, &[], &[endpoint(port)]).unwrap();
        match zenoh::open(config).await {
            Ok(session) => return session,
            Err(e) => {
                router.assert_running();
                assert!(
                    Instant::now() < deadline,
                    "no router within 10 s: {e}; {}",
                    router.log()
                );
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
        }
    }
}

/// The session talks to the router alone: no peer, one router.
async fn assert_routed(session: &Session, what: &str) {
    let info = session.info();
    assert_eq!(info.peers_zid().await.count(), 0, "{what} has a direct peer");
    assert_eq!(info.routers_zid().await.count(), 1, "{what} is not on one router");
}

/// Until navd's liveliness token shows through the router.
async fn wait_navd(session: &Session, keys: &Keys, navd: &mut Process, router: &Process) {
    let alive = session
        .liveliness()
        .declare_subscriber(keys.navd_alive())
        .history(true)
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(25);
    loop {
        if let Ok(Ok(s)) = tokio::time::timeout(Duration::from_millis(200), alive.recv_async()).await {
            if s.kind() == SampleKind::Put && s.key_expr().as_str() == keys.navd_alive() {
                return;
            }
        }
        navd.assert_running();
        assert!(
            Instant::now() < deadline,
            "navd not seen through the router in 25 s; {}\n{}",
            navd.log(),
            router.log()
        );
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_point_goal_is_served_through_a_router_to_clients_only() {
    let started = Instant::now();
    let port = support::ports(26000, 1, 0).0;
    let router_ep = endpoint(port);
    let keys = Keys::new(&format!("routed-{}", std::process::id())).unwrap();
    let mut router = Process::start("navd router", &["router", "--listen", &router_ep]);
    let session = client(port, &mut router).await;
    let router_up = started.elapsed();

    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab.yaml");
    let map = map.to_str().unwrap();
    let mut navd = Process::start(
        "navd serve",
        &[
            "serve",
            "--prefix",
            keys.prefix(),
            "--map",
            map,
            "--mode",
            "client",
            "--connect",
            &router_ep,
        ],
    );
    wait_navd(&session, &keys, &mut navd, &router).await;
    let navd_up = started.elapsed();

    let robot = RobotId::new(ROBOT).unwrap();
    let events = session.declare_subscriber(keys.events(&robot)).await.unwrap();
    let robot_session = client(port, &mut router).await;
    let bot = SimBot::spawn(
        robot_session.clone(),
        Config::new(robot.clone(), keys.clone(), START),
    );
    support::wait_robot_known(&session, &keys, ROBOT).await;
    assert_routed(&session, "the test's session").await;
    assert_routed(&robot_session, "the robot's session").await;

    let payload = format!(
        r#"{{"schema":2,"robot":"{ROBOT}","goal":{{"kind":"point","x":{},"y":{}}}}}"#,
        GOAL[0], GOAL[1]
    );
    let reply: Reply<TaskStatus> = query(
        &session,
        &keys.task_submit(),
        payload.into_bytes(),
        Duration::from_secs(5),
    )
    .await
    .expect("navd answers the submit through the router");
    let status = match reply {
        Reply::Ok(status) => status,
        Reply::Error(e) => panic!("submit refused: {e}; {}", navd.log()),
    };
    assert_eq!(status.state, TaskState::Running);
    let submitted = Instant::now();

    let deadline = Instant::now() + Duration::from_secs(30);
    let mut kinds = Vec::new();
    let mut reached = None;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, events.recv_async()).await else {
            panic!(
                "no done within 30 s; events {kinds:?}; {}\n{}",
                navd.log(),
                router.log()
            );
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        assert_eq!(event.task, status.task);
        match event.kind {
            EventKind::GoalReached { .. } => reached = Some(bot.status().state),
            EventKind::Done => break,
            EventKind::Failed { .. } | EventKind::Cancelled | EventKind::Paused { .. } => {
                panic!("{:?}; events {kinds:?}; {}", event.kind, navd.log())
            }
            _ => {}
        }
        kinds.push(event.kind);
    }
    let arrival = submitted.elapsed();
    let summary = bot.stop().await.unwrap();
    robot_session.close().await.unwrap();
    let reached = reached.expect("goal_reached before done");
    let error = (reached[0] - GOAL[0]).hypot(reached[1] - GOAL[1]);
    eprintln!(
        "router up {router_up:?}, navd seen {navd_up:?} after start; done {arrival:?} after submit, \
         {error:.4} m off at goal_reached, {} switches",
        summary.switches
    );
    assert!(error <= 0.05, "{error:.3} m from the goal at goal_reached");
    assert!(summary.switches >= 2, "{summary:?}");
    assert!(kinds.iter().any(|k| matches!(k, EventKind::Started)), "{kinds:?}");
    navd.assert_running();
    router.assert_running();
}
