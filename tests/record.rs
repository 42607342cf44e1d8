//! `navd record` beside a run, as a user would start it: `navd serve`, a
//! `simbot` and the recorder as separate processes on loopback Zenoh. The
//! file is read back with the `mcap` crate's readers.
//!
//! 1. A run to a goal, the recorder stopped with SIGTERM: a finished file
//!    (summary and footer) whose every channel is a key of the run with its
//!    message's JSON Schema, every message decodes as its schema's message,
//!    and log times never go back on a channel.
//! 2. A recorder killed with SIGKILL: the file reads up to its last chunk,
//!    at most about a second before the kill.
//! 3. `navd serve --record`: navd records its own run on its own session,
//!    and SIGTERM finishes the file. It holds the robot's tree too, drawn
//!    when its task starts and deleted when it ends.
//! 4. `navd serve --foxglove`: a WebSocket client speaking Foxglove's
//!    protocol subscribes and receives the map's grid, the robot's view pose
//!    and its raw pose, and the robot's tree once it is given a goal.
//!
//! Every file also holds the view ([`gracenav::view`]): its channels decode
//! as their Foxglove messages.
//!
//! Each test has its own key prefix and Unix sockets (navd's, the test
//! session's, the recorder's); the live view's WebSocket is on loopback TCP,
//! on a port the OS picked.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use foxglove::messages::SceneUpdate;
use foxglove::Decode;
use gracenav::record::{Playback, Recorded, MESSAGE_ENCODING, SCHEMA_ENCODING};
use gracenav::view::Message as ViewMessage;
use gracenav_proto::Keys;

use support::{NavdProcess, Stage};

/// `navd record` of `stage`'s prefix into `out`, connected to its navd
/// and listening on a socket of its own; returns once it records.
fn recorder(stage: &Stage, out: &Path) -> NavdProcess {
    let mut recorder = NavdProcess::run("record")
        .arg("--out")
        .arg(out)
        .args(["--prefix", stage.keys.prefix()])
        .connect(&stage.sockets.navd())
        .listen(&stage.sockets.endpoint("recorder"))
        .spawn();
    recorder.wait_log("recording", Duration::from_secs(10));
    recorder
}

/// The messages of the file at `path`, each channel's log times checked
/// never to go back and each payload to decode as its schema's message: a
/// key's as its protocol message, a view topic's as its Foxglove message;
/// the count per topic.
fn checked(messages: &[Recorded]) -> BTreeMap<String, u64> {
    let mut last: BTreeMap<String, u64> = BTreeMap::new();
    let mut counts = BTreeMap::new();
    for m in messages {
        let c = &m.channel;
        let schema = c
            .schema
            .as_ref()
            .unwrap_or_else(|| panic!("{} has no schema", c.topic));
        if c.topic.contains("/view/") {
            assert_eq!(
                (c.message_encoding.as_str(), schema.encoding.as_str()),
                (ViewMessage::ENCODING, "protobuf")
            );
            assert_eq!(schema.name, view_schema(&c.topic), "{}", c.topic);
            if let Err(e) = view_decodes(&schema.name, &m.data) {
                panic!("{}: a message that is not {}: {e}", c.topic, schema.name);
            }
        } else {
            assert_eq!(
                (c.message_encoding.as_str(), schema.encoding.as_str()),
                (MESSAGE_ENCODING, SCHEMA_ENCODING)
            );
            let name = schema.name.strip_prefix("gracenav.").expect("a gracenav schema");
            let spec = gracenav_proto::schema::find(name).unwrap_or_else(|| panic!("unknown schema {name}"));
            let data: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
            assert_eq!(data, (spec.schema)(), "{}: the protocol's schema", c.topic);
            if let Err(e) = (spec.check)(&m.data) {
                panic!("{}: a message that is not {name}: {e}", c.topic);
            }
        }
        let previous = last.insert(c.topic.clone(), m.log_time).unwrap_or(0);
        assert!(m.log_time >= previous, "{}: log time went back", c.topic);
        *counts.entry(c.topic.clone()).or_insert(0) += 1;
    }
    counts
}

/// The Foxglove schema of a view topic.
fn view_schema(topic: &str) -> &'static str {
    match topic.rsplit('/').next() {
        Some("map") => "foxglove.Grid",
        Some("pose") => "foxglove.PoseInFrame",
        _ => "foxglove.SceneUpdate",
    }
}

/// Whether `data` decodes as the Foxglove message `schema`.
fn view_decodes(schema: &str, data: &[u8]) -> Result<(), String> {
    use foxglove::messages::{Grid, PoseInFrame};
    let decoded = match schema {
        "foxglove.Grid" => Grid::decode(data).map(|_| ()),
        "foxglove.PoseInFrame" => PoseInFrame::decode(data).map(|_| ()),
        "foxglove.SceneUpdate" => SceneUpdate::decode(data).map(|_| ()),
        other => return Err(format!("not a view schema: {other}")),
    };
    decoded.map_err(|e| e.to_string())
}

/// The finished recording at `out` of bb1's run under `keys`, checked
/// ([`checked`]) and holding bb1's poses, switches and events and the map:
/// the file, its messages and their count per topic.
fn finished_run(out: &Path, keys: &Keys) -> (Playback, Vec<Recorded>, BTreeMap<String, u64>) {
    let playback = Playback::open(out).unwrap();
    assert!(playback.finished(), "SIGTERM finishes the file");
    let messages: Vec<Recorded> = playback.messages().map(Result::unwrap).collect();
    let counts = checked(&messages);
    let key = |topic: &str| format!("{}/robot/bb1/{topic}", keys.prefix());
    let view = |topic: &str| format!("{}/view/{topic}", keys.prefix());
    for topic in [
        key("pose"),
        key("switch"),
        key("events"),
        keys.map_get(),
        view("map"),
        view("robots"),
        view("policies"),
        view("robot/bb1/pose"),
    ] {
        assert!(counts.contains_key(&topic), "no {topic} in {counts:?}");
    }
    (playback, messages, counts)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_recorded_run_has_every_key_with_its_schema_and_times_that_never_go_back() {
    let stage = Stage::start("record", "lab.yaml", &[]).await;
    let out = stage.dir.path().join("run.mcap");
    let mut recorder = recorder(&stage, &out);
    let started = Instant::now();
    let bot = stage.robot("bb1", [0.5, 1.0], &[]).await;
    stage.submit(&bot, [2.0, 2.0]).await;
    stage.until_arrived(&[&bot]).await;
    // The arrival's event and a few poses at rest after it.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let status = recorder.terminate();
    let recorded_for = started.elapsed();
    assert!(
        status.success(),
        "navd record exited with {status}: {}",
        recorder.log()
    );

    let (playback, messages, counts) = finished_run(&out, &stage.keys);
    let summary = mcap::Summary::read(&std::fs::read(&out).unwrap())
        .unwrap()
        .expect("a finished file has a summary");
    let key = |topic: &str| format!("{}/robot/bb1/{topic}", stage.keys.prefix());
    assert!(
        counts.keys().all(|t| t.starts_with(stage.keys.prefix())),
        "{counts:?}"
    );
    let stats = summary.stats.expect("statistics in the summary");
    assert_eq!(stats.message_count, messages.len() as u64);
    assert_eq!(summary.channels.len(), counts.len());
    // 100 Hz poses over the run, less the start-up before navd knew the robot.
    let poses = counts[&key("pose")] as f64;
    assert!(
        poses >= 50.0 * recorded_for.as_secs_f64(),
        "{poses} poses in {recorded_for:?}"
    );
    let minutes = recorded_for.as_secs_f64() / 60.0;
    eprintln!(
        "recorded {} messages ({counts:?}) in {} bytes over {recorded_for:?}: {:.0} kB per robot-minute",
        messages.len(),
        playback.len(),
        playback.len() as f64 / minutes / 1e3
    );
    assert!(
        playback.len() as f64 / minutes <= 2e6,
        "the issue's budget is 2 MB per robot-minute"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_killed_recorder_leaves_a_file_read_up_to_its_last_chunk() {
    let stage = Stage::start("record-kill", "lab.yaml", &[]).await;
    let out = stage.dir.path().join("killed.mcap");
    let mut recorder = recorder(&stage, &out);
    // A robot standing still still sends its poses at 100 Hz.
    let _bot = stage.robot("bb1", [0.5, 1.0], &[]).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let killed_at = SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64;
    let status = recorder
        .signal("-KILL")
        .unwrap_or_else(|| panic!("navd record ignored -KILL: {}", recorder.log()));
    assert!(!status.success());

    let playback = Playback::open(&out).unwrap();
    assert!(!playback.finished(), "a killed recorder writes no summary");
    let messages: Vec<Recorded> = playback
        .messages()
        .take_while(Result::is_ok)
        .map(Result::unwrap)
        .collect();
    let counts = checked(&messages);
    let poses = format!("{}/robot/bb1/pose", stage.keys.prefix());
    assert!(counts.get(&poses).is_some_and(|&n| n >= 100), "{counts:?}");
    let last = messages.iter().map(|m| m.log_time).max().unwrap();
    let lost = Duration::from_nanos(killed_at.saturating_sub(last));
    // A chunk is flushed at least every second, and checked every 0.1 s.
    assert!(
        lost < Duration::from_millis(1500),
        "the file ends {lost:?} before the kill"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn navd_serve_records_its_own_run_and_sigterm_finishes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("navd.mcap");
    let flags = ["--record", out.to_str().unwrap()];
    let mut stage = Stage::start("record-serve", "lab.yaml", &flags).await;
    let bot = stage.robot("bb1", [0.5, 1.0], &[]).await;
    stage.submit(&bot, [2.0, 2.0]).await;
    stage.until_arrived(&[&bot]).await;
    let status = stage.navd.terminate();
    assert!(
        status.success(),
        "navd exited with {status}: {}",
        stage.navd.log()
    );

    // navd's own switches and events, heard on its own session, beside
    // the robot's poses and the map it served.
    let (_, messages, _) = finished_run(&out, &stage.keys);
    // And what only navd knows: bb1's tree toward (2, 2), drawn when the
    // task started and taken away when it ended.
    let tree_topic = format!("{}/view/tree", stage.keys.prefix());
    let trees: Vec<SceneUpdate> = messages
        .iter()
        .filter(|m| m.channel.topic == tree_topic)
        .map(|m| SceneUpdate::decode(&m.data[..]).unwrap())
        .collect();
    assert!(trees.len() >= 2, "{} tree frames", trees.len());
    assert_drawn_tree(&trees[0], [2.0, 2.0]);
    let last = trees.last().unwrap();
    assert!(
        last.entities.is_empty() && last.deletions[0].id == "bb1/tree",
        "the tree goes with its task: {last:?}"
    );
    assert!(
        stage.navd.log().contains("recording finished"),
        "{}",
        stage.navd.log()
    );
}

/// The address of navd's Foxglove server, from its log's line
/// `Foxglove live view url=ws://{address}`.
fn foxglove_address(log: &str) -> String {
    let (_, url) = log
        .split_once("ws://")
        .unwrap_or_else(|| panic!("no Foxglove server in navd's log:\n{log}"));
    url.chars()
        .take_while(|c| c.is_ascii_digit() || matches!(c, '.' | ':'))
        .collect()
}

/// `update` draws bb1's tree: ways toward a goal disc at `goal`.
fn assert_drawn_tree(update: &SceneUpdate, goal: [f64; 2]) {
    let e = &update.entities[0];
    assert_eq!(e.id, "bb1/tree");
    assert!(
        e.lines.len() >= 2 && e.lines.iter().all(|l| l.points.len() >= 2),
        "ways of {} lines",
        e.lines.len()
    );
    let at = e.cylinders[0].pose.as_ref().unwrap().position.as_ref().unwrap();
    assert!(
        (at.x - goal[0]).hypot(at.y - goal[1]) < 0.1,
        "goal disc at {at:?}"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn navd_serve_foxglove_serves_the_map_a_robots_pose_and_its_tree_to_a_websocket_client() {
    use foxglove::messages::{Grid, PoseInFrame};
    use futures::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    use tokio_tungstenite::tungstenite::Message as Ws;

    // A WebSocket on loopback TCP: port 0, the one the OS gives navd is in
    // its log.
    let stage = Stage::start("foxglove", "lab.yaml", &["--foxglove", "127.0.0.1:0"]).await;
    let addr = foxglove_address(&stage.navd.log());
    let bot = stage.robot("bb1", [0.5, 1.0], &[]).await;

    let mut request = format!("ws://{addr}").into_client_request().unwrap();
    request
        .headers_mut()
        .insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(request)
        .await
        .unwrap_or_else(|e| panic!("no Foxglove server on {addr}: {e}; {}", stage.navd.log()));
    let p = stage.keys.prefix();
    let wanted = [
        format!("{p}/view/map"),
        format!("{p}/view/robot/bb1/pose"),
        format!("{p}/robot/bb1/pose"),
        format!("{p}/view/tree"),
    ];
    let mut submitted = false;
    // Topic of each subscription id, and what arrived on it.
    let mut subscribed: BTreeMap<u32, String> = BTreeMap::new();
    let mut received: BTreeMap<String, Vec<u8>> = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while received.len() < wanted.len() {
        // A goal once the robot is seen, and with it a tree to draw.
        if !submitted && received.len() == 3 {
            stage.submit(&bot, [2.0, 2.0]).await;
            submitted = true;
        }
        let frame = tokio::time::timeout_at(deadline, ws.next())
            .await
            .unwrap_or_else(|_| {
                panic!(
                    "only {:?} of {wanted:?} arrived; {}",
                    received.keys(),
                    stage.navd.log()
                )
            })
            .expect("the server closed the connection")
            .unwrap();
        match frame {
            Ws::Text(text) => {
                let op: serde_json::Value = serde_json::from_str(&text).unwrap();
                if op["op"] != "advertise" {
                    continue;
                }
                let mut subscriptions = Vec::new();
                for channel in op["channels"].as_array().unwrap() {
                    let topic = channel["topic"].as_str().unwrap();
                    if wanted.iter().any(|w| w == topic) {
                        let id = subscribed.len() as u32 + 1;
                        subscribed.insert(id, topic.to_owned());
                        subscriptions.push(serde_json::json!({"id": id, "channelId": channel["id"]}));
                    }
                }
                if !subscriptions.is_empty() {
                    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": subscriptions});
                    ws.send(Ws::text(subscribe.to_string())).await.unwrap();
                }
            }
            // Opcode 1, a message: subscription id (u32 LE), log time (u64 LE), payload.
            Ws::Binary(bytes) if bytes.first() == Some(&1) && bytes.len() >= 13 => {
                let id = u32::from_le_bytes(bytes[1..5].try_into().unwrap());
                if let Some(topic) = subscribed.get(&id) {
                    received
                        .entry(topic.clone())
                        .or_insert_with(|| bytes[13..].to_vec());
                }
            }
            _ => {}
        }
    }
    let grid = Grid::decode(&received[&wanted[0]][..]).unwrap();
    let cell = grid.cell_size.unwrap();
    assert!(
        f64::from(grid.column_count) * cell.x >= 3.5 && grid.data.contains(&100),
        "the lab's 3.5 m with its obstacles: {} columns of {} m",
        grid.column_count,
        cell.x
    );
    let pose = PoseInFrame::decode(&received[&wanted[1]][..]).unwrap();
    let at = pose.pose.unwrap().position.unwrap();
    assert!((at.x - 0.5).abs() < 0.05 && (at.y - 1.0).abs() < 0.05, "{at:?}");
    let raw: gracenav_proto::PoseUpdate = gracenav_proto::decode(&received[&wanted[2]]).unwrap();
    assert!((raw.state[0] - 0.5).abs() < 0.05, "{raw:?}");
    assert_drawn_tree(
        &SceneUpdate::decode(&received[&wanted[3]][..]).unwrap(),
        [2.0, 2.0],
    );
}
