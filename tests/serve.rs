//! `navd serve` end to end: the real binary as a child process, a Zenoh peer
//! in the test, and simbot's executor loop ([`SimBot`]) in-process as the
//! robot, following the switches navd sends with the same executor and
//! closed loop that `offline` uses.
//!
//! Each test has its own key prefix and loopback ports, so tests run in
//! parallel without hearing each other.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::time::{Duration, Instant};

use gracenav_proto::{
    decode, ErrorCode, Event, EventKind, Keys, MapData, Reply, RobotId, SwitchStart, TaskList, TaskState,
    TaskStatus,
};
use gracenav_simbot::{Config, SimBot};
use zenoh::bytes::Encoding;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Session;

use support::{query, Navd};

/// The robot every test drives.
const ROBOT: &str = "bb1";

/// navd's and the test session's ports for test `index` (of three), in the 17000s.
fn ports(index: u16) -> (u16, u16) {
    support::ports(17000, 3, index)
}

/// simbot as the robot, standing at rest at `start`.
fn spawn_robot(session: &Session, keys: &Keys, start: [f64; 2]) -> SimBot {
    SimBot::spawn(
        session.clone(),
        Config::new(RobotId::new(ROBOT).unwrap(), keys.clone(), start),
    )
}

fn submit(x: f64, y: f64) -> Vec<u8> {
    format!(r#"{{"schema":2,"robot":"{ROBOT}","goal":{{"kind":"point","x":{x},"y":{y}}}}}"#).into_bytes()
}

async fn submit_reply(session: &Session, keys: &Keys, payload: Vec<u8>) -> Reply<TaskStatus> {
    query(session, &keys.task_submit(), payload, Duration::from_secs(5))
        .await
        .expect("navd answers every submit")
}

/// Every task navd knows.
async fn tasks(session: &Session, keys: &Keys) -> TaskList {
    let list: Reply<TaskList> = query(
        session,
        &keys.task_status(),
        br#"{"schema":2}"#.to_vec(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    list.into_result().unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn point_goal_is_served_and_the_simulated_robot_reaches_it() {
    let (navd_port, test_port) = ports(0);
    let prefix = format!("test-{}-reach", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = support::session(test_port).await;
    let mut navd = Navd::start(&prefix, navd_port, test_port);
    let started = Instant::now();
    navd.wait_ready(&session, &keys).await;
    let ready = started.elapsed();

    let robot = RobotId::new(ROBOT).unwrap();
    let events = session.declare_subscriber(keys.events(&robot)).await.unwrap();
    let bot = spawn_robot(&session, &keys, [0.5, 1.0]);
    support::wait_robot_known(&session, &keys, ROBOT).await;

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
            break bot.status().state;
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
    let switches = bot.stop().await.unwrap().switches;
    let error = (reached[0] - 2.0).hypot(reached[1] - 2.0);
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

    let list = tasks(&session, &keys).await;
    assert_eq!(list.tasks.len(), 1);
    assert_eq!(list.tasks[0].state, TaskState::Done);
}

#[tokio::test(flavor = "multi_thread")]
async fn bad_inputs_get_their_error_codes_and_change_nothing() {
    let (navd_port, test_port) = ports(1);
    let prefix = format!("test-{}-bad", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = support::session(test_port).await;
    let mut navd = Navd::start(&prefix, navd_port, test_port);
    navd.wait_ready(&session, &keys).await;

    // Before any pose, the robot is unknown.
    let e = submit_reply(&session, &keys, submit(2.0, 2.0))
        .await
        .into_result()
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::UnknownRobot, "{e}");

    // Malformed poses first: dropped, and navd keeps serving the good ones.
    let pose_key = keys.pose(&RobotId::new(ROBOT).unwrap());
    for bad in [
        &b"not json"[..],
        br#"{"schema":2,"time":"soon"}"#,
        br#"{"schema":2,"time":1e999}"#,
    ] {
        session.put(&pose_key, bad.to_vec()).await.unwrap();
    }
    let bot = spawn_robot(&session, &keys, [0.5, 1.0]);
    support::wait_robot_known(&session, &keys, ROBOT).await;

    let cases: [(&str, Vec<u8>, ErrorCode); 8] = [
        (
            "malformed json",
            br#"{"schema":2,"robot":"#.to_vec(),
            ErrorCode::BadJson,
        ),
        (
            "wrong schema version",
            br#"{"schema":99,"robot":"bb1","goal":{"kind":"point","x":2.0,"y":2.0}}"#.to_vec(),
            ErrorCode::SchemaVersion,
        ),
        (
            "overflowing number",
            br#"{"schema":2,"robot":"bb1","goal":{"kind":"point","x":1e999,"y":2.0}}"#.to_vec(),
            ErrorCode::NotFinite,
        ),
        ("outside the map", submit(5.0, 1.0), ErrorCode::OutsideMap),
        ("in an obstacle", submit(1.25, 2.25), ErrorCode::InObstacle),
        // 0.26 m from the wall: the footprint fits, but no approach's outer
        // funnel does.
        ("not covered", submit(0.26, 1.75), ErrorCode::NotCovered),
        (
            "an empty patrol",
            br#"{"schema":2,"robot":"bb1","goal":{"kind":"patrol","goals":[],"loops":1}}"#.to_vec(),
            ErrorCode::BadRequest,
        ),
        (
            "unknown robot",
            br#"{"schema":2,"robot":"ghost","goal":{"kind":"point","x":2.0,"y":2.0}}"#.to_vec(),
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
        br#"{"schema":2,"task":"t99"}"#.to_vec(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    assert_eq!(unknown.into_result().unwrap_err().code, ErrorCode::UnknownTask);

    // Nothing changed: no task, no switch.
    assert!(tasks(&session, &keys).await.tasks.is_empty());
    assert_eq!(bot.status().switches, 0);

    // A good task still works: accepted, and its first switch reaches the robot.
    let status = submit_reply(&session, &keys, submit(2.0, 2.0))
        .await
        .into_result()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let first = loop {
        if let Some(first) = bot.status().first_switch {
            break first;
        }
        assert!(Instant::now() < deadline, "no switch after the good submit");
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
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
        format!(r#"{{"schema":2,"task":"{}"}}"#, status.task).into_bytes(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    assert_eq!(cancelled.into_result().unwrap().state, TaskState::Cancelled);
    bot.stop().await.unwrap();
}

/// Every reply to one query, with the key each came on.
async fn replies(
    session: &Session,
    key: &str,
    payload: &[u8],
    encoding: Encoding,
) -> Vec<(String, Reply<serde_json::Value>)> {
    let replies = session
        .get(key)
        .payload(payload.to_vec())
        .encoding(encoding)
        // Every queryable, each reply kept: what a peer listing the prefix gets.
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(Duration::from_secs(3))
        .await
        .unwrap();
    let mut all = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let sample = reply.result().expect("navd answers errors in the envelope");
        let key = sample.key_expr().as_str().to_owned();
        all.push((key, serde_json::from_slice(&sample.payload().to_bytes()).unwrap()));
    }
    all
}

#[tokio::test(flavor = "multi_thread")]
async fn wildcards_and_foreign_encodings_are_refused_and_change_nothing() {
    let (navd_port, test_port) = ports(2);
    let prefix = format!("test-{}-wire", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = support::session(test_port).await;
    // A peer's wildcard liveliness token, declared before navd starts: a
    // client that took any token under the prefix for navd would think it
    // up already. wait_ready takes navd's exact key only.
    let _impostor = session
        .liveliness()
        .declare_token(format!("{prefix}/**"))
        .await
        .unwrap();
    let mut navd = Navd::start(&prefix, navd_port, test_port);
    navd.wait_ready(&session, &keys).await;
    let bot = spawn_robot(&session, &keys, [0.5, 1.0]);
    support::wait_robot_known(&session, &keys, ROBOT).await;

    // A submit sent to every key under the prefix: the acting queryables
    // (submit, cancel, map put) refuse it by name; the read-only ones may
    // answer, and do not act.
    let all = format!("{prefix}/**");
    let answers = replies(&session, &all, &submit(2.0, 2.0), Encoding::APPLICATION_JSON).await;
    let refused: Vec<&str> = answers
        .iter()
        .filter_map(|(key, r)| match r {
            Reply::Error(e) if e.code == ErrorCode::BadRequest && e.message.contains("exactly") => {
                Some(key.as_str())
            }
            _ => None,
        })
        .collect();
    for acting in [keys.task_submit(), keys.task_cancel(), keys.map_put()] {
        assert!(
            refused.contains(&acting.as_str()),
            "{acting} not refused: {answers:?}"
        );
    }
    let map_put = format!("{prefix}/map/*");
    let answers = replies(
        &session,
        &map_put,
        br#"{"schema":2,"name":"empty","format":"shapes","text":"width: 1\nheight: 1\n"}"#,
        Encoding::APPLICATION_JSON,
    )
    .await;
    assert!(
        answers
            .iter()
            .any(|(k, r)| *k == keys.map_put()
                && matches!(r, Reply::Error(e) if e.code == ErrorCode::BadRequest)),
        "a wildcard map put was not refused: {answers:?}"
    );

    // A submit on the exact key but in an encoding navd does not read.
    for encoding in [Encoding::TEXT_PLAIN, Encoding::APPLICATION_CBOR] {
        let answers = replies(&session, &keys.task_submit(), &submit(2.0, 2.0), encoding.clone()).await;
        match answers.as_slice() {
            [(_, Reply::Error(e))] => {
                assert_eq!(e.code, ErrorCode::BadRequest, "{e}");
                assert!(e.message.contains(&encoding.to_string()), "{e}");
            }
            other => panic!("{encoding}: {other:?}"),
        }
    }
    // A pose in CBOR is dropped and counted, not read as JSON.
    let pose = r#"{"schema":2,"time":0.0,"state":[0.5,1.0,0.0,0.0],"lean":[0.0,0.0]}"#;
    session
        .put(keys.pose(&RobotId::new(ROBOT).unwrap()), pose)
        .encoding(Encoding::APPLICATION_CBOR)
        .await
        .unwrap();

    // Nothing changed: no task, the map is the one navd started with.
    assert!(tasks(&session, &keys).await.tasks.is_empty());
    let map: Reply<MapData> = query(
        &session,
        &keys.map_get(),
        br#"{"schema":2}"#.to_vec(),
        Duration::from_secs(2),
    )
    .await
    .unwrap();
    assert_ne!(map.into_result().unwrap().map.name.as_str(), "empty");
    assert_eq!(bot.status().switches, 0);
    let deadline = Instant::now() + Duration::from_secs(5);
    while !navd.log().contains("application/cbor") {
        assert!(
            Instant::now() < deadline,
            "the CBOR pose was not logged:\n{}",
            navd.log()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    // The exact key in JSON still works.
    let status = submit_reply(&session, &keys, submit(2.0, 2.0))
        .await
        .into_result()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    while bot.status().first_switch.map(|s| s.task) != Some(status.task.clone()) {
        assert!(Instant::now() < deadline, "no switch after the good submit");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    bot.stop().await.unwrap();
}
