//! Scheduled tasks through navctl against the real navd: `goal --at` is
//! `scheduled` in `status`, `watch` follows it while it waits, and `cancel`
//! ends it (and the watch, with exit status 1). A robot standing still is
//! enough: nothing runs.

#[allow(dead_code)]
mod support;

use std::time::Duration;

use support::{await_stderr, idle_robot, stderr, stdout, text, wait, Navd};

#[tokio::test(flavor = "multi_thread")]
async fn a_scheduled_goal_is_listed_watched_and_cancelled() {
    let prefix = format!("navctl-sched-{}", std::process::id());
    let mut navd = Navd::start(&prefix).await;
    let (session, robot) = idle_robot(&prefix, &navd.endpoint).await;
    navd.until_ok(&["status", "--robot", "bb1"], Duration::from_secs(5));

    // Nothing to follow yet: a usage error that says what to do.
    let out = navd.navctl(&["watch", "--robot", "bb1"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        stderr(&out).contains("navctl goal X Y --robot bb1"),
        "{}",
        text(&out)
    );

    // A time without a zone is refused before anything is sent.
    let out = navd.navctl(&["goal", "2", "2", "--at", "2026-12-14T18:00:00"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(stderr(&out).contains("Z (UTC)"), "{}", text(&out));

    // In an hour: scheduled, and navctl says when it starts.
    let out = navd.navctl(&["goal", "2", "2", "--at", "+1h"]);
    assert!(out.status.success(), "{}", text(&out));
    let task = stdout(&out).trim().to_owned();
    assert!(
        stderr(&out).contains(&format!("{task} is scheduled: it starts at "))
            && stderr(&out).contains("(in "),
        "{}",
        text(&out)
    );
    let out = navd.navctl(&["status", "--robot", "bb1"]);
    let row = stdout(&out)
        .lines()
        .find(|l| l.starts_with(&format!("{task} ")))
        .map(str::to_owned);
    assert!(
        row.as_deref().is_some_and(|r| r.contains(" scheduled ")),
        "{}",
        text(&out)
    );

    // Followed while it waits; cancelled, it ends the watch with status 1.
    let mut watcher = navd.spawn_navctl(&["watch", "--task", &task]);
    let watch_err = await_stderr(&mut watcher, &format!("following {task} of bb1 (scheduled)"));
    let out = navd.navctl(&["cancel", &task]);
    assert_eq!(
        stdout(&out).trim(),
        format!("{task} is cancelled"),
        "{}",
        text(&out)
    );
    let watched = wait(watcher, Duration::from_secs(10));
    let watch_err = watch_err.join().unwrap();
    assert_eq!(watched.status.code(), Some(1), "{}\n{watch_err}", text(&watched));
    assert!(
        stdout(&watched)
            .trim_end()
            .ends_with(&format!("bb1 {task} cancelled")),
        "{}",
        text(&watched)
    );
    assert!(
        watch_err.contains(&format!("task {task} ended cancelled")) && watch_err.contains("what to do"),
        "{watch_err}"
    );

    let out = navd.navctl(&["--json", "status", "--task", &task]);
    let reply: serde_json::Value = serde_json::from_slice(&out.stdout).expect("--json prints JSON");
    assert_eq!(reply["ok"]["tasks"][0]["state"], "cancelled", "{}", text(&out));

    // An unknown task: the refusal points at `navctl status`.
    let out = navd.navctl(&["watch", "--task", "t999"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(stderr(&out).contains("see `navctl status`"), "{}", text(&out));

    robot.abort();
    let _ = session.close().await;
}
