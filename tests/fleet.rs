//! `navd fleet-bench`'s smoke run: a few synthetic robots against a navd
//! process for a few seconds, every figure of the report present and sane.
//! The benchmark itself (10 to 1000 robots) is run by hand; see README.

use std::process::Command;

use serde_json::Value;

/// `navd fleet-bench --json` with `args`: its report and its stderr (navd's
/// log). It takes the first of two loopback TCP ports (navd's, its own)
/// for its one fleet size: two the OS found free.
fn fleet_bench(args: &[&str]) -> (Value, String) {
    let port = gracenav_testkit::free_ports(2);
    let run = Command::new(env!("CARGO_BIN_EXE_navd"))
        .arg("fleet-bench")
        .args(args)
        .args(["--json", "--port", &port.to_string()])
        .output()
        .expect("navd runs");
    let stderr = String::from_utf8_lossy(&run.stderr).into_owned();
    assert!(run.status.success(), "navd fleet-bench failed: {stderr}");
    let rows = serde_json::from_slice(&run.stdout).expect("the report is JSON");
    (rows, stderr)
}

#[test]
fn a_small_fleet_is_served_every_push_answered_and_its_report_is_complete() {
    let (rows, _) = fleet_bench(&["--robots", "4", "--seconds", "4"]);
    let [row] = rows.as_array().expect("one row per fleet size").as_slice() else {
        panic!("one fleet size, one row: {rows}");
    };
    assert_eq!(row["robots"], 4, "{row}");
    // 4 robots at 100 Hz for about 4 s, on a busy machine.
    let poses = row["poses_sent_per_s"].as_f64().unwrap();
    assert!((200.0..=410.0).contains(&poses), "{row}");
    assert!(row["navd_cores"].as_f64().unwrap() > 0.0, "{row}");
    assert!(row["navd_peak_rss_mb"].as_f64().unwrap() > 1.0, "{row}");
    assert!(
        row["switches"].as_u64().unwrap() > 0,
        "navd sent no switch: {row}"
    );
    assert_eq!(row["submits_refused"], 0, "{row}");
    assert_eq!(row["pushes_unanswered"], 0, "{row}");
    if row["pushes"].as_u64().unwrap() > 0 {
        assert!(row["push_to_switch_ms"]["p50"].as_f64().unwrap() > 0.0, "{row}");
    }
    assert!(row["status_ms"]["p50"].as_f64().unwrap() > 0.0, "{row}");
}

/// The flood's smoke run: poses under more made-up ids than navd keeps
/// robots (`max_robots`, 4096 by default), beside a small fleet. navd
/// drops what it cannot keep, never pauses the fleet's tasks, and its CPU
/// comes back to the fleet's own within the window.
#[test]
fn a_pose_flood_under_made_up_ids_pauses_no_task_and_navd_settles() {
    let (rows, stderr) = fleet_bench(&["--robots", "2", "--seconds", "6", "--flood-ids", "20000"]);
    let row = &rows[0];
    let flood = &row["flood"];
    assert_eq!(flood["ids"], 20000, "{row}");
    assert!(!flood["cores_after"].as_array().unwrap().is_empty(), "{row}");
    assert!(
        flood["settled_after_s"].as_f64().is_some(),
        "navd's CPU did not settle: {row}"
    );
    assert_eq!(row["paused"], 0, "a fleet task paused under the flood: {row}");
    assert_eq!(row["submits_refused"], 0, "{row}");
    assert!(
        stderr.contains("pose from a new robot dropped"),
        "navd should drop the ids beyond max_robots, and say so: {stderr}"
    );
}
