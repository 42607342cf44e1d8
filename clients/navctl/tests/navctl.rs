//! `navctl` against the real `navd serve`: navd as a child process on its own
//! Unix socket and key prefix, a stand-in robot publishing idle poses, and
//! navctl run as the binary an operator would run.

#[allow(dead_code)]
mod support;

use std::time::{Duration, Instant};

use support::{idle_robot, navctl, text, Navd, Sockets};

#[tokio::test(flavor = "multi_thread")]
async fn navctl_talks_to_navd() {
    let prefix = format!("navctl-{}", std::process::id());
    let mut navd = Navd::start(&prefix).await;

    // Status answers (once navd has loaded), as navd's JSON envelope.
    let out = navd.until_ok(&["--json", "status"], Duration::from_secs(20));
    let reply: serde_json::Value = serde_json::from_slice(&out.stdout).expect("--json prints JSON");
    assert!(reply["ok"]["tasks"].is_array(), "{}", text(&out));

    // Before any pose, navd does not know the robot: refused, with a hint.
    let out = navctl(&prefix, &navd.endpoint, &["goal", "2", "2"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown_robot"),
        "{}",
        text(&out)
    );

    let (session, robot) = idle_robot(&prefix, &navd.endpoint).await;
    navd.until_ok(&["status", "--robot", "bb1"], Duration::from_secs(5));

    // A goal outside the map is refused with its code, and navctl fails.
    let out = navctl(&prefix, &navd.endpoint, &["goal", "5", "1"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("outside_map"), "{}", text(&out));
    // navd's message names the bounds; navctl parses no map.
    assert!(
        stderr.contains("x in [0.00, 3.50] and y in [0.00, 3.50] m")
            && stderr.contains("what to do: pick a goal inside the map bounds"),
        "{}",
        text(&out)
    );

    // A patrol through a moving goal no policy passes on the lab map: the
    // refusal names the goal and the code.
    let out = navctl(
        &prefix,
        &navd.endpoint,
        &["patrol", "--robot", "bb1", "--goal", "1,1,0.5,0"],
    );
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("goal 0"), "{}", text(&out));
    assert!(
        stderr.contains("not_covered") || stderr.contains("unreachable"),
        "{}",
        text(&out)
    );

    // Cancelling an unknown task names the code.
    let out = navctl(&prefix, &navd.endpoint, &["cancel", "t999"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown_task"),
        "{}",
        text(&out)
    );

    robot.abort();
    let _ = session.close().await;
}

#[test]
fn without_navd_navctl_fails_fast_and_says_why() {
    // A socket nothing listens on.
    let sockets = Sockets::new();
    let dead = sockets.endpoint("nobody");
    let start = Instant::now();
    let out = navctl("nobody-home", &dead, &["--timeout", "1", "status"]);
    let took = start.elapsed();
    assert_ne!(out.status.code(), Some(0), "{}", text(&out));
    assert!(took < Duration::from_secs(3), "took {took:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no navd answered on nobody-home/task/status within 1s"),
        "{}",
        text(&out)
    );
    assert!(
        stderr.contains("--prefix nobody-home") && stderr.contains("--connect"),
        "{}",
        text(&out)
    );

    // A client with nothing at its endpoint fails at once, and says what to do.
    let out = navctl("nobody-home", &dead, &["--mode", "client", "status"]);
    assert_ne!(out.status.code(), Some(0), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("client mode") && stderr.contains("--mode peer"),
        "{}",
        text(&out)
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn a_peers_wildcard_token_is_not_navd() {
    // A peer's token on every key under the prefix matches navctl's
    // subscription to navd's token; only navd's exact key may count.
    let sockets = Sockets::new();
    let impostor = support::session(&sockets.endpoint("impostor")).await;
    let _token = impostor.liveliness().declare_token("impostor/**").await.unwrap();
    let out = tokio::task::spawn_blocking(move || {
        navctl(
            "impostor",
            &sockets.endpoint("impostor"),
            &["--timeout", "1", "status"],
        )
    })
    .await
    .unwrap();
    assert_ne!(out.status.code(), Some(0), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("no navd answered"), "{}", text(&out));
    impostor.close().await.unwrap();
}
