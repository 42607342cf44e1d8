//! `navd serve` end to end: the real binary as a child process, a Zenoh peer
//! in the test, and simbot's executor loop ([`SimBot`]) in-process as the
//! robot, following the switches navd sends with the same executor and
//! closed loop that `offline` uses.
//!
//! Each test has its own key prefix and its own Unix sockets, so tests run
//! in parallel without hearing each other.
//!
//! The hostile flood's size and seed come from `HOSTILE_MESSAGES` (600 by
//! default, a smoke run) and `HOSTILE_SEED` (1): the long run is
//! `HOSTILE_MESSAGES=10000 cargo test --release --test serve hostile -- --nocapture`.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::time::{Duration, Instant};

use gracenav::simbot::{Config, SimBot};
use gracenav_proto::{
    decode, ErrorCode, Event, EventKind, Keys, MapData, Reply, RobotId, SwitchStart, TaskList, TaskState,
    TaskStatus,
};
use zenoh::bytes::Encoding;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::Session;

use support::{query, NavdProcess, Sockets};

/// The robot every test drives.
const ROBOT: &str = "bb1";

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
    let sockets = Sockets::new();
    let prefix = format!("test-{}-reach", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = support::session(&sockets.test()).await;
    let mut navd = NavdProcess::serve(&prefix).on(&sockets).spawn();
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
    let sockets = Sockets::new();
    let prefix = format!("test-{}-bad", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = support::session(&sockets.test()).await;
    let mut navd = NavdProcess::serve(&prefix).on(&sockets).spawn();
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
    let sockets = Sockets::new();
    let prefix = format!("test-{}-wire", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = support::session(&sockets.test()).await;
    // A peer's wildcard liveliness token, declared before navd starts: a
    // client that took any token under the prefix for navd would think it
    // up already. wait_ready takes navd's exact key only.
    let _impostor = session
        .liveliness()
        .declare_token(format!("{prefix}/**"))
        .await
        .unwrap();
    let mut navd = NavdProcess::serve(&prefix).on(&sockets).spawn();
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

/// One hostile message of the flood: a query (every reply checked) or a put.
struct Hostile {
    class: &'static str,
    key: String,
    payload: Vec<u8>,
    encoding: Encoding,
    query: bool,
}

/// A seeded hostile message: one of the classes a client on an open network
/// can send, none of which may act (they name a made-up robot, a goal that
/// cannot be served, a task that does not exist, a map that does not parse),
/// so every effect on the legitimate run would be a bug.
fn hostile(rng: &mut rand_chacha::ChaCha8Rng, keys: &Keys, n: usize) -> Hostile {
    use rand::seq::IndexedRandom;
    use rand::Rng;
    let p = keys.prefix();
    let q = |class, key: String, payload: Vec<u8>| Hostile {
        class,
        key,
        payload,
        encoding: Encoding::APPLICATION_JSON,
        query: true,
    };
    let put = |class, key: String, payload: Vec<u8>| Hostile {
        class,
        key,
        payload,
        encoding: Encoding::APPLICATION_JSON,
        query: false,
    };
    let ghost = |goal: &str| format!(r#"{{"schema":2,"robot":"ghost","goal":{goal}}}"#).into_bytes();
    let acting = [
        keys.task_submit(),
        keys.task_cancel(),
        keys.task_status(),
        keys.map_get(),
        keys.map_put(),
    ];
    let ros = |image: &str| {
        format!(
            r#"{{"schema":2,"name":"scan","format":"ros","text":"image: scan.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n","image":"{image}"}}"#
        )
        .into_bytes()
    };
    match rng.random_range(0..16) {
        0 => {
            let len = rng.random_range(0..256);
            let bytes = (0..len).map(|_| rng.random()).collect();
            q("random bytes", acting.choose(rng).unwrap().clone(), bytes)
        }
        1 => {
            let whole = submit(2.0, 2.0);
            let cut = rng.random_range(0..whole.len());
            q(
                "truncated json",
                acting.choose(rng).unwrap().clone(),
                whole[..cut].to_vec(),
            )
        }
        2 => {
            let x = [
                "1e999",
                "-1e999",
                "NaN",
                "\"2\"",
                "null",
                "18446744073709551616",
                "1e308",
                "[]",
                "{}",
            ];
            let goal = format!(r#"{{"kind":"point","x":{},"y":2.0}}"#, x.choose(rng).unwrap());
            q("bad number", keys.task_submit(), submit_raw(&goal))
        }
        3 => {
            let extra = ["1e999", "\"x\"", "[1,2,3]", "{\"a\":{\"b\":null}}"];
            let payload = format!(
                r#"{{"schema":2,"robot":"ghost","goal":{{"kind":"point","x":2.0,"y":2.0}},"start":{{"at":1.0,"extra":{}}},"more":{}}}"#,
                extra.choose(rng).unwrap(),
                extra.choose(rng).unwrap()
            );
            q("unknown fields", keys.task_submit(), payload.into_bytes())
        }
        4 => {
            let schema = ["1.0", "2.0", "99", "-1", "\"2\"", "2.5", "1e999"]
                .choose(rng)
                .unwrap();
            let payload =
                format!(r#"{{"schema":{schema},"robot":"ghost","goal":{{"kind":"point","x":2.0,"y":2.0}}}}"#);
            q(
                "schema",
                acting.choose(rng).unwrap().clone(),
                payload.into_bytes(),
            )
        }
        5 if n.is_multiple_of(50) => {
            // A megabyte value, now and then: navd must not echo it.
            let payload = format!(
                r#"{{"schema":2,"robot":"{}","goal":{{"kind":"point","x":2.0,"y":2.0}}}}"#,
                "x".repeat(1 << 20)
            );
            q(
                "megabyte value",
                acting.choose(rng).unwrap().clone(),
                payload.into_bytes(),
            )
        }
        6 => {
            let depth = rng.random_range(100..20_000);
            let goal = format!("{}{}", "[".repeat(depth), "]".repeat(depth));
            q("deep nesting", keys.task_submit(), submit_raw(&goal))
        }
        7 => {
            let goals = [
                r#"{"kind":"point","x":5.0,"y":1.0}"#.to_owned(),
                r#"{"kind":"point","x":1.25,"y":2.25}"#.to_owned(),
                r#"{"kind":"patrol","goals":[],"loops":1}"#.to_owned(),
                format!(
                    r#"{{"kind":"patrol","goals":[{}],"loops":1}}"#,
                    vec![r#"{"x":2.0,"y":2.0}"#; 5000].join(",")
                ),
                r#"{"kind":"point","x":-1e308,"y":1e308}"#.to_owned(),
            ];
            q(
                "unservable goal",
                keys.task_submit(),
                submit_raw(goals.choose(rng).unwrap()),
            )
        }
        8 => {
            let ids = ["t99999", "../../etc", "t1/**", "", "x".repeat(300).as_str()].map(str::to_owned);
            let payload = format!(r#"{{"schema":2,"task":"{}"}}"#, ids.choose(rng).unwrap());
            q("cancel unknown", keys.task_cancel(), payload.into_bytes())
        }
        9 => {
            let payload = [
                r#"{"schema":2,"robot":"ghost"}"#,
                r#"{"schema":2,"robot":"*"}"#,
                r#"{"schema":2,"task":"t1","robot":"bb1","x":1e999}"#,
                r#"{"schema":2,"task":123}"#,
            ];
            q(
                "status",
                keys.task_status(),
                payload.choose(rng).unwrap().as_bytes().to_vec(),
            )
        }
        10 => {
            let maps = [
                ros("UDUKMCAwCjI1NQo="), // a 0 × 0 PGM
                ros("UDUK!!!!"),
                ros("UDUKMTAwMDAwMCAxMDAwMDAwCjI1NQo="), // 10⁶ × 10⁶ pixels, no data
                br#"{"schema":2,"name":"huge","format":"shapes","text":"name: huge\nbounds: {min: [0, 0], max: [400, 400]}\nfield_resolution: 0.02\n"}"#.to_vec(),
                br#"{"schema":2,"name":"junk","format":"shapes","text":"bounds: [[["}"#.to_vec(),
            ];
            q("bad map put", keys.map_put(), maps.choose(rng).unwrap().clone())
        }
        11 => {
            let encoding = [
                Encoding::TEXT_PLAIN,
                Encoding::APPLICATION_CBOR,
                Encoding::APPLICATION_YAML,
            ]
            .choose(rng)
            .unwrap()
            .clone();
            Hostile {
                encoding,
                ..q(
                    "foreign encoding",
                    acting.choose(rng).unwrap().clone(),
                    ghost(r#"{"kind":"point","x":2.0,"y":2.0}"#),
                )
            }
        }
        12 => {
            let key = [format!("{p}/**"), format!("{p}/task/*"), format!("{p}/map/*")]
                .choose(rng)
                .unwrap()
                .clone();
            q("wildcard key", key, ghost(r#"{"kind":"point","x":2.0,"y":2.0}"#))
        }
        13 => {
            let len = rng.random_range(0..128);
            let bytes = (0..len).map(|_| rng.random()).collect();
            put("bad pose", keys.pose(&RobotId::new(ROBOT).unwrap()), bytes)
        }
        14 => {
            // A made-up robot's pose each: a flood of ids navd must bound.
            let id = RobotId::new(format!("made-up-{n}")).unwrap();
            let pose = br#"{"schema":2,"time":0.0,"state":[1.0,1.0,0.0,0.0],"lean":[0.0,0.0]}"#;
            put("made-up robot", keys.pose(&id), pose.to_vec())
        }
        _ => {
            let len = rng.random_range(0..128);
            let bytes = (0..len).map(|_| rng.random()).collect();
            let key = [
                format!("{p}/obstacles/src{}", n % 300),
                format!("{p}/obstacles/*"),
                format!("{p}/robot/*/pose"),
            ]
            .choose(rng)
            .unwrap()
            .clone();
            put("bad put", key, bytes)
        }
    }
}

fn submit_raw(goal: &str) -> Vec<u8> {
    format!(r#"{{"schema":2,"robot":"{ROBOT}","goal":{goal}}}"#).into_bytes()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_hostile_flood_gets_documented_codes_and_changes_nothing_while_the_robot_arrives() {
    use rand::SeedableRng;
    let count: usize = std::env::var("HOSTILE_MESSAGES").map_or(600, |v| v.parse().unwrap());
    let seed: u64 = std::env::var("HOSTILE_SEED").map_or(1, |v| v.parse().unwrap());
    eprintln!("hostile flood: {count} messages, seed {seed} (HOSTILE_MESSAGES, HOSTILE_SEED replay it)");
    let sockets = Sockets::new();
    let prefix = format!("test-{}-hostile", std::process::id());
    let keys = Keys::new(&prefix).unwrap();
    let session = support::session(&sockets.test()).await;
    let mut navd = NavdProcess::serve(&prefix).on(&sockets).spawn();
    navd.wait_ready(&session, &keys).await;
    let robot = RobotId::new(ROBOT).unwrap();
    let events = session.declare_subscriber(keys.events(&robot)).await.unwrap();
    let bot = spawn_robot(&session, &keys, [0.5, 1.0]);
    support::wait_robot_known(&session, &keys, ROBOT).await;
    let rss_before = navd.rss();
    let legit = submit_reply(&session, &keys, submit(2.0, 2.0))
        .await
        .into_result()
        .unwrap();

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let flood: Vec<Hostile> = (0..count).map(|n| hostile(&mut rng, &keys, n)).collect();
    let started = Instant::now();
    let mut codes: std::collections::BTreeMap<(&str, String), usize> = Default::default();
    let mut unanswered = Vec::new();
    let mut rss_peak = rss_before;
    // Eight at a time, as several clients would.
    for (k, batch) in flood.chunks(8).enumerate() {
        let sent = batch.iter().map(|h| async {
            if !h.query {
                session
                    .put(&h.key, h.payload.clone())
                    .encoding(h.encoding.clone())
                    .await
                    .unwrap();
                return (h.class, Some(vec!["put".to_owned()]));
            }
            let mut got = Vec::new();
            for (on, reply) in replies(&session, &h.key, &h.payload, h.encoding.clone()).await {
                // Only a read (a status, the map) may succeed: none of the
                // flood may act.
                assert!(
                    matches!(reply, Reply::Error(_))
                        || ![keys.task_submit(), keys.task_cancel(), keys.map_put()].contains(&on),
                    "{}: acted on {on}",
                    h.class
                );
                got.push(match reply {
                    // Decoded as ErrorCode: a documented code, else this failed.
                    Reply::Error(e) => {
                        assert!(
                            e.message.len() <= 2000,
                            "{}: a {} byte message",
                            h.class,
                            e.message.len()
                        );
                        serde_json::to_value(e.code).unwrap().as_str().unwrap().to_owned()
                    }
                    Reply::Ok(_) => "ok".to_owned(),
                });
            }
            (h.class, (!got.is_empty()).then_some(got))
        });
        for (class, got) in futures::future::join_all(sent).await {
            match got {
                Some(got) => {
                    for code in got {
                        *codes.entry((class, code)).or_default() += 1;
                    }
                }
                None => unanswered.push(class),
            }
        }
        if k % 32 == 0 {
            rss_peak = rss_peak.max(navd.rss());
            assert!(navd.running(), "navd exited:\n{}", navd.log());
        }
    }
    let flooded = started.elapsed();
    let rss_after = navd.rss();
    rss_peak = rss_peak.max(rss_after);
    eprintln!(
        "{count} hostile messages in {flooded:?}; RSS {} → {} MB (peak {} MB); replies per class and code: {codes:?}",
        rss_before >> 20,
        rss_after >> 20,
        rss_peak >> 20
    );
    assert!(unanswered.is_empty(), "queries never answered: {unanswered:?}");
    assert!(
        rss_peak <= rss_before + (50 << 20),
        "RSS grew from {} to {} MB",
        rss_before >> 20,
        rss_peak >> 20
    );
    for ((class, code), n) in &codes {
        assert_ne!(code, "internal", "{n} {class} answered internal:\n{}", navd.log());
    }
    // Refusals are logged once a second per queryable and code, with a
    // count: not a line each.
    let refused: usize = codes
        .iter()
        .filter(|((_, code), _)| code != "ok" && code != "put")
        .map(|(_, n)| n)
        .sum();
    let lines = navd.log().matches("query refused").count();
    eprintln!("{refused} refusals, {lines} log lines");
    assert!(
        lines >= 1 && lines * 4 <= refused,
        "{lines} lines for {refused} refusals"
    );

    // The robot's task went on to its goal, and navd still serves: a second
    // goal, back to the start, is reached too.
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut second = None;
    let second = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, events.recv_async()).await else {
            panic!(
                "the robot's tasks not done (second {second:?}); navd log:\n{}",
                navd.log()
            );
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        if event.kind != EventKind::Done {
            continue;
        }
        if event.task == legit.task {
            let back = submit_reply(&session, &keys, submit(0.5, 1.0)).await;
            second = Some(back.into_result().unwrap().task);
        } else if Some(&event.task) == second.as_ref() {
            break event.task;
        }
    };
    let list = tasks(&session, &keys).await;
    let ids: Vec<_> = list.tasks.iter().map(|t| (t.task.clone(), t.state)).collect();
    assert_eq!(
        ids,
        [(legit.task, TaskState::Done), (second, TaskState::Done)],
        "only the legitimate tasks"
    );
    assert!(!navd.log().contains("panicked"), "navd log:\n{}", navd.log());
    bot.stop().await.unwrap();
}
