//! A routed deployment, end to end: `navd router` as a child process, `navd
//! serve --mode client` connected to it as another, and the simulated robot
//! ([`SimBot`] in-process) and the test each on a client session of the
//! router. Clients listen nowhere and never connect to each other, so every
//! message between navd, the robot and the test goes through the router.
//!
//! 1. A point goal served through a router on plain TCP.
//! 2. A secured site: the router listens on TLS only (certificates made by
//!    the test), lets in only users with their password, and its access
//!    control lets each identity do only its part: navd serves, the robot
//!    puts its own poses and hears its own switches, the operator submits
//!    and reads. A wrong password, plain TCP, the robot's submit, the
//!    operator's spoofed poses and its map put are all refused, while the
//!    robot still reaches its goal untouched.
//!
//! The router listens on loopback TCP (plain, then TLS: what a site runs, and
//! what the second test is about), on a port the OS picked
//! ([`support::free_ports`]); the key prefixes are the tests' own.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use gracenav::simbot::{Config, SimBot};
use gracenav_link::{participant_config, session_config, Mode};
use gracenav_proto::{
    decode, encode, Event, EventKind, Executing, Keys, MapData, MapFile, MapGet, MapName, MapVersion,
    PoseUpdate, Reply, RobotId, SwitchId, TaskList, TaskState, TaskStatus, TaskStatusRequest,
};
use zenoh::Session;

use support::{query, NavdProcess, Process};

const ROBOT: &str = "bb1";
const START: [f64; 2] = [0.5, 1.0];
const GOAL: [f64; 2] = [2.0, 2.0];

/// `navd serve` on the lab under `keys`, a client of the router at
/// `router`, with `extra` flags.
fn navd_client(keys: &Keys, router: &str, extra: &[&str]) -> NavdProcess {
    NavdProcess::serve(keys.prefix())
        .args(["--mode", "client"])
        .connect(router)
        .args(extra)
        .spawn()
}

/// `tcp/127.0.0.1:{port}`.
fn tcp(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A client session of the router at `endpoint`. A client fails at once
/// while nothing listens there (ZENOH.md), so this retries while the router
/// starts.
async fn client(endpoint: &str, router: &mut Process) -> Session {
    client_with(router, || {
        session_config(Mode::Client, &[], &[endpoint.to_owned()]).unwrap()
    })
    .await
}

/// navd's and the router's logs, for failure messages.
fn logs(navd: &Process, router: &Process) -> String {
    format!(
        "--- navd serve log ---\n{}\n--- navd router log ---\n{}",
        navd.log(),
        router.log()
    )
}

/// A client session of `router` made with `config`, retried while the
/// router starts.
async fn client_with(router: &mut Process, config: impl Fn() -> zenoh::Config) -> Session {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match zenoh::open(config()).await {
            Ok(session) => return session,
            Err(e) => {
                router.assert_running();
                assert!(
                    Instant::now() < deadline,
                    "no router within 10 s: {e}; its log:\n{}",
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

/// The events of `task` on `events` until it is done, and the robot's
/// state at goal_reached; panics on a failure, cancel or pause, or after
/// 30 s.
async fn until_done(
    events: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    task: &gracenav_proto::TaskId,
    bot: &SimBot,
    navd: &Process,
    router: &Process,
) -> (Vec<EventKind>, gracenav::sim::PositionState) {
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut kinds = Vec::new();
    let mut reached = None;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, events.recv_async()).await else {
            panic!("no done within 30 s; events {kinds:?}; {}", logs(navd, router));
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        assert_eq!(&event.task, task);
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
    (kinds, reached.expect("goal_reached before done"))
}

#[tokio::test(flavor = "multi_thread")]
async fn a_point_goal_is_served_through_a_router_to_clients_only() {
    let started = Instant::now();
    let router_ep = tcp(support::free_ports(1));
    let keys = Keys::new(&format!("routed-{}", std::process::id())).unwrap();
    let mut router = NavdProcess::run("router").listen(&router_ep).spawn();
    let session = client(&router_ep, &mut router).await;
    let router_up = started.elapsed();

    let mut navd = navd_client(&keys, &router_ep, &[]);
    navd.wait_ready(&session, &keys).await;
    let navd_up = started.elapsed();

    let robot = RobotId::new(ROBOT).unwrap();
    let events = session.declare_subscriber(keys.events(&robot)).await.unwrap();
    let robot_session = client(&router_ep, &mut router).await;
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

    let (kinds, reached) = until_done(&events, &status.task, &bot, &navd, &router).await;
    let arrival = submitted.elapsed();
    let summary = bot.stop().await.unwrap();
    robot_session.close().await.unwrap();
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

/// The routed site's secrets, made fresh in `dir`: a CA, the router's
/// certificate for 127.0.0.1 signed by it, and a password per user.
struct Site {
    dir: tempfile::TempDir,
    keys: Keys,
    port: u16,
    /// Each user's password, made up for this run.
    passwords: Vec<(&'static str, String)>,
}

/// Who may join the secured site, each with its own password.
const USERS: [&str; 3] = ["navd", "bb1", "operator"];

impl Site {
    fn new(port: u16) -> Site {
        use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair};
        let dir = tempfile::tempdir().unwrap();
        let mut ca = CertificateParams::new(Vec::<String>::new()).unwrap();
        ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        ca.distinguished_name
            .push(DnType::CommonName, "gracenav test site CA");
        let ca_key = KeyPair::generate().unwrap();
        let ca_cert = ca.self_signed(&ca_key).unwrap();
        let issuer = Issuer::new(ca, ca_key);
        let mut router =
            CertificateParams::new(vec!["127.0.0.1".to_owned(), "localhost".to_owned()]).unwrap();
        router.distinguished_name.push(DnType::CommonName, "router.site");
        let router_key = KeyPair::generate().unwrap();
        let router_cert = router.signed_by(&router_key, &issuer).unwrap();
        let write = |name: &str, text: String| std::fs::write(dir.path().join(name), text).unwrap();
        write("ca.pem", ca_cert.pem());
        write("router.pem", router_cert.pem());
        write("router.key", router_key.serialize_pem());
        let salt = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        let passwords = USERS
            .map(|u| (u, format!("{u}-{:x}", salt ^ u128::from(std::process::id()))))
            .to_vec();
        write(
            "users.txt",
            passwords.iter().map(|(u, pw)| format!("{u}:{pw}\n")).collect(),
        );
        let keys = Keys::new(&format!("site-{}", std::process::id())).unwrap();
        Site {
            dir,
            keys,
            port,
            passwords,
        }
    }

    fn path(&self, name: &str) -> String {
        self.dir.path().join(name).to_str().unwrap().to_owned()
    }

    fn endpoint(&self) -> String {
        format!("tls/127.0.0.1:{}", self.port)
    }

    /// The site's Zenoh file `name` from `docs/site/` as the README gives
    /// it, made this run's: its paths in the temporary folder, its keys
    /// under the test's prefix, the router on loopback, the passwords made
    /// up for the run. Written into the folder; its path.
    fn file(&self, name: &str) -> String {
        let docs = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/site").join(name);
        let mut text = std::fs::read_to_string(&docs)
            .unwrap()
            .replace("/etc/gracenav/", &format!("{}/", self.dir.path().display()))
            .replace("\"gracenav/", &format!("\"{}/", self.keys.prefix()))
            .replace("tls/0.0.0.0:7448", &self.endpoint());
        for (user, password) in &self.passwords {
            text = text.replace(&format!("CHANGE-ME-{user}"), password);
        }
        let path = self.path(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    /// A client session's configuration for `user`, from its file.
    fn client(&self, user: &str) -> zenoh::Config {
        let file = self.file(&format!("{user}.json5"));
        participant_config(Some(Path::new(&file)), Mode::Client, &[], &[self.endpoint()]).unwrap()
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_secured_site_refuses_the_unauthorised_and_still_serves_the_robot() {
    let site = Site::new(support::free_ports(1));
    let keys = &site.keys;
    let router_file = site.file("router.json5");
    let mut router = NavdProcess::run("router")
        .args(["--zenoh-config", &router_file])
        .spawn();
    let operator = client_with(&mut router, || site.client("operator")).await;
    let navd_file = site.file("navd.json5");
    let mut navd = navd_client(keys, &site.endpoint(), &["--zenoh-config", &navd_file]);
    navd.wait_ready(&operator, keys).await;

    // At the door: a wrong password, and plain TCP to the TLS port.
    let mut wrong = site.client("operator");
    wrong
        .insert_json5("transport/auth/usrpwd/password", "\"not-the-password\"")
        .unwrap();
    let wrong = zenoh::open(wrong).await;
    assert!(wrong.is_err(), "a wrong password got in");
    let tcp = tcp(site.port);
    let plain = tokio::time::timeout(
        Duration::from_secs(15),
        zenoh::open(session_config(Mode::Client, &[], &[tcp]).unwrap()),
    )
    .await;
    assert!(!matches!(plain, Ok(Ok(_))), "plain TCP got in");

    let robot = RobotId::new(ROBOT).unwrap();
    let robot_session = client_with(&mut router, || site.client(ROBOT)).await;
    let bot = SimBot::spawn(
        robot_session.clone(),
        Config::new(robot.clone(), keys.clone(), START),
    );
    support::wait_robot_known(&operator, keys, ROBOT).await;

    // Inside, each identity only its part: the robot may not submit, the
    // operator may not put the map. Neither query reaches navd, so none is
    // answered, and nothing changes.
    let submit = format!(
        r#"{{"schema":2,"robot":"{ROBOT}","goal":{{"kind":"point","x":{},"y":{}}}}}"#,
        GOAL[0], GOAL[1]
    );
    let short = Duration::from_secs(2);
    let by_robot: Option<Reply<TaskStatus>> = query(
        &robot_session,
        &keys.task_submit(),
        submit.clone().into_bytes(),
        short,
    )
    .await;
    assert!(
        by_robot.is_none(),
        "the robot's submit was answered: {by_robot:?}"
    );
    let lab = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab.yaml")).unwrap();
    let put = MapFile::shapes(MapName::new("elsewhere").unwrap(), lab.replace("3.5", "3.4"));
    let map_put: Option<Reply<MapVersion>> =
        query(&operator, &keys.map_put(), encode(&put).unwrap(), short).await;
    assert!(
        map_put.is_none(),
        "the operator's map put was answered: {map_put:?}"
    );
    let status = TaskStatusRequest {
        task: None,
        robot: Some(robot.clone()),
    };
    let tasks: Option<Reply<TaskList>> =
        query(&operator, &keys.task_status(), encode(&status).unwrap(), short).await;
    match tasks {
        Some(Reply::Ok(list)) => assert!(list.tasks.is_empty(), "{list:?}"),
        other => panic!("the operator's status query: {other:?}; {}", navd.log()),
    }
    let map_get: Option<Reply<MapData>> =
        query(&operator, &keys.map_get(), encode(&MapGet {}).unwrap(), short).await;
    match map_get {
        Some(Reply::Ok(data)) => assert_eq!(data.map.name.as_str(), "lab", "the map is navd's own"),
        other => panic!("the operator's map get: {other:?}"),
    }

    // The operator's goal, while it spoofs the robot's poses (far off, in a
    // corner) and a made-up robot's, at 100 Hz.
    let events = operator.declare_subscriber(keys.events(&robot)).await.unwrap();
    let reply: Option<Reply<TaskStatus>> = query(
        &operator,
        &keys.task_submit(),
        submit.into_bytes(),
        Duration::from_secs(5),
    )
    .await;
    let status = match reply {
        Some(Reply::Ok(status)) => status,
        other => panic!("the operator's submit: {other:?}; {}", navd.log()),
    };
    let ghost = RobotId::new("ghost").unwrap();
    let spoofed = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(0));
    let spoofing = tokio::spawn({
        let (operator, keys, spoofed) = (operator.clone(), keys.clone(), spoofed.clone());
        let (robot, ghost) = (robot.clone(), ghost.clone());
        async move {
            // Claiming each of the first switches in turn: navd judges a
            // pose against the switch it says it runs.
            for k in (1..=4).cycle() {
                let pose = encode(&PoseUpdate {
                    time: 0.0,
                    state: [3.2, 0.3, 0.0, 0.0],
                    lean: [0.0, 0.0],
                    executing: Some(Executing {
                        switch: SwitchId(k),
                        elapsed: 0.1,
                    }),
                })
                .unwrap();
                for r in [&robot, &ghost] {
                    if operator.put(keys.pose(r), pose.clone()).await.is_ok() {
                        spoofed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    });
    let (kinds, reached) = until_done(&events, &status.task, &bot, &navd, &router).await;
    spoofing.abort();
    let spoofed = spoofed.load(std::sync::atomic::Ordering::Relaxed);
    assert!(spoofed >= 100, "only {spoofed} spoofed poses went out");
    assert!(
        !kinds.iter().any(|k| matches!(
            k,
            EventKind::DomainExit { .. } | EventKind::Recaptured { .. } | EventKind::Balancing { .. }
        )),
        "navd heard a spoofed pose: {kinds:?}"
    );
    let ghost_known = gracenav_link::robot_status(&operator, keys, &ghost)
        .await
        .unwrap();
    assert!(
        !matches!(ghost_known, Some(Reply::Ok(_))),
        "navd knows the made-up robot: {ghost_known:?}"
    );
    let error = (reached[0] - GOAL[0]).hypot(reached[1] - GOAL[1]);
    assert!(error <= 0.05, "{error:.3} m from the goal at goal_reached");
    bot.stop().await.unwrap();
    navd.assert_running();
    router.assert_running();
}
