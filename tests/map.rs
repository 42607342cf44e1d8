//! Map get and put against the real navd: a put during a task swaps the
//! library under a moving robot, which is planned again and still arrives;
//! a robot standing off the library's lattice when a map is put reaches a
//! new goal off the lattice too; a bad put changes nothing.
//!
//! Each test has its own key prefix and Unix sockets (see `support`).

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use gracenav::library::LibraryParams;
use gracenav::map::standable::{self, Standable};
use gracenav::map::Map;
use gracenav::simbot::{Config, SimBot};
use gracenav_proto::{
    encode, EventKind, Keys, MapData, MapFile, MapFormat, MapName, MapVersion, Reply, RobotId, TaskState,
    TaskStatus,
};
use zenoh::Session;

use support::{
    arrival_faults, assert_no_faults, clearance_faults, ends_task, next_event, query, NavdProcess, Sockets,
};

const ROBOT: &str = "bb1";

/// The lab with its round obstacle moved out of the way of the run to (2, 2).
const MOVED: &str = "name: lab_moved\nbounds: {min: [0.0, 0.0], max: [3.5, 3.5]}\nobstacles:\n  - box: {center: [1.25, 2.25], half_extents: [0.2, 0.2]}\n  - circle: {center: [3.0, 0.5], radius: 0.2}\n";

fn shapes(name: &str, text: &str) -> MapFile {
    MapFile::shapes(MapName::new(name).unwrap(), text)
}

async fn start(prefix: &str) -> (Session, Keys, NavdProcess, Sockets) {
    let sockets = Sockets::new();
    let keys = Keys::new(prefix).unwrap();
    let session = support::session(&sockets.test()).await;
    let mut navd = NavdProcess::serve(prefix).on(&sockets).spawn();
    navd.wait_ready(&session, &keys).await;
    (session, keys, navd, sockets)
}

async fn map_get(session: &Session, keys: &Keys) -> MapData {
    let r: Reply<MapData> = query(
        session,
        &keys.map_get(),
        br#"{"schema":2}"#.to_vec(),
        Duration::from_secs(5),
    )
    .await
    .expect("navd answers map get");
    r.into_result().expect("map get succeeds")
}

async fn map_put(session: &Session, keys: &Keys, file: &MapFile) -> Reply<MapVersion> {
    query(
        session,
        &keys.map_put(),
        encode(file).unwrap(),
        Duration::from_secs(20),
    )
    .await
    .expect("navd answers map put")
}

/// Submit a point goal, retrying while navd has not yet seen the robot.
async fn submit(session: &Session, keys: &Keys, x: f64, y: f64) -> TaskStatus {
    let payload = format!(r#"{{"schema":2,"robot":"{ROBOT}","goal":{{"kind":"point","x":{x},"y":{y}}}}}"#);
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let r: Reply<TaskStatus> = query(
            session,
            &keys.task_submit(),
            payload.clone().into_bytes(),
            Duration::from_secs(5),
        )
        .await
        .expect("navd answers every submit");
        match r {
            Reply::Ok(status) => return status,
            Reply::Error(e) if Instant::now() < deadline => {
                eprintln!("submit not yet accepted: {e}");
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            Reply::Error(e) => panic!("submit refused: {e}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_map_put_during_a_task_replans_it_and_the_robot_still_arrives() {
    let prefix = format!("test-{}-map-swap", std::process::id());
    let (session, keys, navd, _sockets) = start(&prefix).await;
    let before = map_get(&session, &keys).await;
    assert_eq!(before.map.name.as_str(), "lab");
    assert_eq!(before.map.format, MapFormat::Shapes);
    assert!(before.map.text.contains("circle"), "{}", before.map.text);

    let robot = RobotId::new(ROBOT).unwrap();
    let events = session.declare_subscriber(keys.events(&robot)).await.unwrap();
    let bot = SimBot::spawn(session.clone(), Config::new(robot, keys.clone(), [0.5, 1.0]));
    let task = submit(&session, &keys, 2.0, 2.0).await;
    assert_eq!(task.state, TaskState::Running);

    let mut kinds = Vec::new();
    let (mut same_done, mut put_done) = (None, false);
    let deadline = Instant::now() + Duration::from_secs(40);
    loop {
        let event = next_event(&events, deadline, &navd, || {
            format!("the task did not end within 40 s; events {kinds:?}")
        })
        .await;
        // The same room with a comment and another name, at the first
        // switch: nothing changes for the task.
        if same_done.is_none() && matches!(event.kind, EventKind::Switch { .. }) {
            let text = format!("# the same room, annotated\n{}", before.map.text);
            let version = map_put(&session, &keys, &shapes("lab_annotated", &text)).await;
            let version = version
                .into_result()
                .unwrap_or_else(|e| panic!("put refused: {e}"));
            assert_ne!(version.version, before.version);
            same_done = Some(kinds.len());
        }
        // The map goes in under the moving robot, at its second policy.
        if !put_done && matches!(event.kind, EventKind::Switch { .. }) && kinds.len() >= 3 {
            let version = map_put(&session, &keys, &shapes("lab_moved", MOVED)).await;
            let version = version
                .into_result()
                .unwrap_or_else(|e| panic!("put refused: {e}"));
            assert_ne!(version.version, before.version);
            assert_eq!(version.name.as_str(), "lab_moved");
            put_done = true;
        }
        let end = ends_task(&event.kind);
        kinds.push(event.kind);
        if end {
            break;
        }
    }
    assert!(put_done, "no switch to put the map at: {kinds:?}");
    let after_put = kinds
        .iter()
        .position(|k| matches!(k, EventKind::Paused { reason } if reason.contains("map")));
    let paused = after_put.unwrap_or_else(|| panic!("no paused event for the map: {kinds:?}"));
    assert!(
        same_done.is_some(),
        "no switch to put the annotated map at: {kinds:?}"
    );
    assert_eq!(
        kinds
            .iter()
            .filter(|k| matches!(k, EventKind::Paused { .. }))
            .count(),
        1,
        "only the moved map pauses the task, not the annotated one: {kinds:?}"
    );
    let rest = &kinds[paused..];
    assert!(rest.iter().any(|k| matches!(k, EventKind::Resumed)), "{kinds:?}");
    assert!(
        rest.iter().any(|k| matches!(k, EventKind::GoalReached { .. })),
        "{kinds:?}"
    );
    assert_eq!(kinds.last(), Some(&EventKind::Done), "{kinds:?}");
    let state = bot.stop().await.unwrap().state;
    let error = (state[0] - 2.0).hypot(state[1] - 2.0);
    assert!(error <= 0.05, "{error:.3} m from the goal");

    let after = map_get(&session, &keys).await;
    assert_eq!(after.map.text, MOVED);
    assert_ne!(after.version, before.version);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_bad_map_put_is_refused_and_changes_nothing() {
    let prefix = format!("test-{}-map-bad", std::process::id());
    let (session, keys, _navd, _sockets) = start(&prefix).await;
    let before = map_get(&session, &keys).await;
    let no_free_space = "name: full\nbounds: {min: [0.0, 0.0], max: [1.0, 1.0]}\nobstacles:\n  - box: {center: [0.5, 0.5], half_extents: [0.6, 0.6]}\n";
    let with_image = MapFile {
        image: Some(gracenav_proto::Base64Bytes(vec![1, 2, 3])),
        ..shapes("lab", MOVED)
    };
    let no_image = MapFile {
        format: MapFormat::Ros,
        ..shapes("lab", MOVED)
    };
    let ros = |image: &[u8]| {
        MapFile::ros(
            MapName::new("scan").unwrap(),
            "image: scan.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
            image.to_vec(),
        )
    };
    let huge_value = shapes(
        "lab",
        &MOVED.replace("min: [0.0, 0.0]", &format!("min: {}", "n".repeat(1 << 20))),
    );
    for (what, file) in [
        ("not yaml", shapes("junk", "bounds: [[[")),
        ("no free space", shapes("full", no_free_space)),
        ("a shapes map with an image", with_image),
        ("a ros map without its image", no_image),
        // Once a panic in a worker thread, answered `internal`.
        ("a 0 × 0 PGM", ros(b"P5\n0 0\n255\n")),
        ("a truncated PGM", ros(b"P5\n4 4\n255\n\xfe\xfe")),
        ("a PGM with maxval 0", ros(b"P5\n1 1\n0\n\x00")),
        ("a PGM of 10⁶ × 10⁶ pixels", ros(b"P5\n1000000 1000000\n255\n")),
        ("a YAML value of 1 MB", huge_value),
    ] {
        match map_put(&session, &keys, &file).await {
            Reply::Error(e) => {
                assert_eq!(e.code, gracenav_proto::ErrorCode::BadRequest, "{what}: {e}");
                assert!(!e.message.is_empty(), "{what}: {e}");
                assert!(e.message.len() < 1000, "{what}: {} bytes", e.message.len());
            }
            Reply::Ok(v) => panic!("{what} was accepted as {v:?}"),
        }
    }
    // Raw payloads: what a typed client cannot write.
    let ros_text = serde_json::to_string(&ros(b"").text).unwrap();
    for (what, payload, code) in [
        (
            "an image that is not base64",
            format!(r#"{{"schema":2,"name":"scan","format":"ros","text":{ros_text},"image":"UDUK!!!!"}}"#),
            gracenav_proto::ErrorCode::BadRequest,
        ),
        (
            "an image with a line break",
            format!(r#"{{"schema":2,"name":"scan","format":"ros","text":{ros_text},"image":"UDUK\nMCAw"}}"#),
            gracenav_proto::ErrorCode::BadRequest,
        ),
        (
            "a format of 1 MB",
            format!(
                r#"{{"schema":2,"name":"scan","format":"{}","text":"x"}}"#,
                "f".repeat(1 << 20)
            ),
            gracenav_proto::ErrorCode::BadJson,
        ),
    ] {
        let r: Reply<MapVersion> = query(
            &session,
            &keys.map_put(),
            payload.into_bytes(),
            Duration::from_secs(5),
        )
        .await
        .unwrap();
        match r {
            Reply::Error(e) => {
                assert_eq!(e.code, code, "{what}: {e}");
                assert!(e.message.len() < 1000, "{what}: {} bytes", e.message.len());
            }
            Reply::Ok(v) => panic!("{what} was accepted as {v:?}"),
        }
    }
    // A few bytes describing a 400 m square: once 17 GB within a minute.
    let huge_site = shapes("huge", "bounds: {min: [0, 0], max: [400, 400]}\nobstacles: []\n");
    match map_put(&session, &keys, &huge_site).await {
        Reply::Error(e) => {
            assert_eq!(e.code, gracenav_proto::ErrorCode::TooLarge, "{e}");
            assert!(e.message.contains("max_map_cells"), "{e}");
        }
        Reply::Ok(v) => panic!("a 400 m square was accepted as {v:?}"),
    }
    let r: Reply<MapVersion> = query(
        &session,
        &keys.map_put(),
        b"{not json".to_vec(),
        Duration::from_secs(5),
    )
    .await
    .unwrap();
    assert!(
        matches!(r, Reply::Error(ref e) if e.code == gracenav_proto::ErrorCode::BadJson),
        "{r:?}"
    );
    assert_eq!(map_get(&session, &keys).await, before);
}

/// The finest grid the library places policies on (m): d = 0.5 m halved
/// twice (`LibraryParams::max_rounds`).
const LATTICE: f64 = 0.125;

/// How far `v` is from the nearest multiple of [`LATTICE`] (m).
fn off_lattice(v: f64) -> f64 {
    let r = v.rem_euclid(LATTICE);
    r.min(LATTICE - r)
}

/// The seed of this run's draw: `GRACENAV_SEED`, or a fixed one.
fn seed(default: u64) -> u64 {
    std::env::var("GRACENAV_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robot_left_off_the_lattice_by_a_map_put_reaches_a_new_goal() {
    let lab = Map::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab.yaml")).unwrap();
    let moved = Map::from_shapes_yaml("lab_moved", MOVED).unwrap();
    let radius = LibraryParams::default().robot_radius;
    let (on_lab, on_moved) = (
        Standable::new(&lab, radius, standable::MARGIN),
        Standable::new(&moved, radius, standable::MARGIN),
    );
    // The first of the seeded random pairs servable on the new map whose
    // start is standable on the old one too (where the robot first stands),
    // both ends off the lattice by 3 cm or more in both coordinates, and at
    // least 1 m apart.
    let seed = seed(5);
    let off = |p: [f64; 2]| off_lattice(p[0]) >= 0.03 && off_lattice(p[1]) >= 0.03;
    let (from, goal) = on_moved
        .sample_pairs(&moved, 100, seed)
        .into_iter()
        .find(|&(s, g)| {
            on_lab.is_standable(&lab, s) && off(s) && off(g) && (s[0] - g[0]).hypot(s[1] - g[1]) >= 1.0
        })
        .unwrap_or_else(|| panic!("seed {seed}: no off-lattice pair drawn"));
    eprintln!(
        "seed {seed} (GRACENAV_SEED replays it): start ({:.3}, {:.3}), goal ({:.3}, {:.3})",
        from[0], from[1], goal[0], goal[1]
    );
    assert!(on_moved.is_servable(&moved, from, goal));

    let prefix = format!("test-{}-map-off-lattice", std::process::id());
    let (session, keys, navd, _sockets) = start(&prefix).await;
    let robot = RobotId::new(ROBOT).unwrap();
    let events = session.declare_subscriber(keys.events(&robot)).await.unwrap();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("bb1.jsonl");
    let bot = SimBot::spawn(
        session.clone(),
        Config {
            log: Some(log.clone()),
            ..Config::new(robot, keys.clone(), from)
        },
    );
    support::wait_robot_known(&session, &keys, ROBOT).await;

    // The map goes in while the robot stands there with no task.
    let version = map_put(&session, &keys, &shapes("lab_moved", MOVED))
        .await
        .into_result()
        .unwrap_or_else(|e| panic!("put refused: {e}"));
    assert_eq!(version.name.as_str(), "lab_moved");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = bot.status();
    let s = before.state;
    let drift = (s[0] - from[0]).hypot(s[1] - from[1]);
    assert!(
        drift <= 0.02 && s[2].hypot(s[3]) <= 0.02 && before.switches == 0,
        "the robot did not stand at rest at its start with no task: {before:?}"
    );

    let task = submit(&session, &keys, goal[0], goal[1]).await;
    assert_eq!(task.state, TaskState::Running);
    let kinds = support::task_events(&events, Duration::from_secs(40), &navd, &format!("seed {seed}")).await;
    let summary = bot.stop().await.unwrap();
    assert_eq!(
        kinds.last(),
        Some(&EventKind::Done),
        "seed {seed}: events {kinds:?}; navd log:\n{}",
        navd.log()
    );
    assert!(
        kinds.iter().any(|k| matches!(k, EventKind::GoalReached { .. })),
        "{kinds:?}"
    );
    assert!(summary.switches > 0, "{summary:?}");
    // Where it ended and how slowly; its footprint on the new map from the
    // submit on.
    let lines = gracenav::simbot::log::read(&log).unwrap();
    let task_lines: Vec<_> = lines.into_iter().filter(|l| l.t >= before.time).collect();
    let who = format!("off-lattice seed {seed}");
    let mut faults = arrival_faults(&who, ROBOT, from, goal, &task_lines);
    faults.extend(clearance_faults(&who, ROBOT, &moved, &task_lines));
    let s = summary.state;
    let error = (s[0] - goal[0]).hypot(s[1] - goal[1]);
    if error > 0.05 {
        faults.push(format!("{who}: {error:.3} m from the goal at the end"));
    }
    if !faults.is_empty() {
        eprintln!("events {kinds:?}; navd log:\n{}", navd.log());
    }
    assert_no_faults(&faults);
}
