//! `navctl watch` against the real navd and a simulated robot that moves
//! (simbot, in-process): a goal, and a second one queued after it; one
//! watcher follows the robot's running task in plain lines, another the
//! queued task as JSON lines, and both exit 0 when their task is done.

#[allow(dead_code)]
mod support;

use std::time::Duration;

use gracenav::simbot::{Config, SimBot};
use gracenav_proto::{Keys, RobotId};
use support::{await_stderr, peer, stderr, stdout, text, wait, Navd};

/// Two trips across the lab, with room for a slow machine.
const TRIPS: Duration = Duration::from_secs(90);

#[tokio::test(flavor = "multi_thread")]
async fn watch_follows_a_task_and_a_queued_one_to_done() {
    let prefix = format!("navctl-watch-{}", std::process::id());
    let mut navd = Navd::start(&prefix).await;
    let session = peer(&navd.endpoint).await;
    let keys = Keys::new(&prefix).unwrap();
    let bot = SimBot::spawn(
        session.clone(),
        Config::new(RobotId::new("bb1").unwrap(), keys, [0.5, 1.0]),
    );
    navd.until_ok(&["status", "--robot", "bb1"], Duration::from_secs(10));

    let out = navd.navctl(&["goal", "2", "2"]);
    assert!(out.status.success(), "{}", text(&out));
    let first = stdout(&out).trim().to_owned();
    let out = navd.navctl(&["goal", "1", "1", "--after-current"]);
    assert!(out.status.success(), "{}", text(&out));
    let second = stdout(&out).trim().to_owned();
    assert!(
        stderr(&out).contains(&format!("{second} is queued")),
        "{}",
        text(&out)
    );

    let mut running = navd.spawn_navctl(&["watch", "--robot", "bb1"]);
    let running_err = await_stderr(&mut running, &format!("following {first} of bb1"));
    let mut queued = navd.spawn_navctl(&["--json", "watch", "--task", &second]);
    let queued_err = await_stderr(&mut queued, &format!("following {second} of bb1 (queued)"));

    // The running task in plain lines, one per event, ending done.
    let out = wait(running, TRIPS);
    let err = running_err.join().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}\n{err}", text(&out));
    let lines = stdout(&out);
    assert!(lines.contains(&format!("bb1 {first} switch switch=")), "{lines}");
    assert!(
        lines.contains("policies_to_go=") && lines.contains("time_to_go="),
        "{lines}"
    );
    assert!(
        lines.trim_end().ends_with(&format!("bb1 {first} done")),
        "{lines}"
    );

    // The queued one as JSON lines: it starts after the first, and is done.
    let out = wait(queued, TRIPS);
    let err = queued_err.join().unwrap();
    assert_eq!(out.status.code(), Some(0), "{}\n{err}", text(&out));
    let events: Vec<serde_json::Value> = stdout(&out)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}")))
        .collect();
    assert!(events.iter().all(|e| e["task"] == second.as_str()), "{events:?}");
    let kinds: Vec<&str> = events.iter().filter_map(|e| e["kind"].as_str()).collect();
    assert!(
        kinds.contains(&"started") && kinds.contains(&"switch"),
        "{kinds:?}"
    );
    assert_eq!(kinds.last(), Some(&"done"), "{kinds:?}");

    let summary = bot.stop().await.unwrap();
    let [x, y, ..] = summary.state;
    assert!((x - 1.0).hypot(y - 1.0) < 0.1, "bb1 ended at ({x:.2}, {y:.2})");
    let _ = session.close().await;
}
