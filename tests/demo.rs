//! `navd demo` as the README runs it: every scenario reaches its goal with
//! no collision, and the figures it names are written.

use std::process::Command;

use serde_json::Value;

#[test]
fn the_demo_reaches_every_goal_and_writes_its_figures() {
    let out = tempfile::tempdir().unwrap();
    // navd demo takes navd's loopback TCP port and puts the robots' peer
    // on the next (its endpoints are built from it): two the OS found free.
    let port = gracenav_testkit::free_ports(2);
    let run = Command::new(env!("CARGO_BIN_EXE_navd"))
        .args(["demo", "--json", "--port", &port.to_string(), "--out"])
        .arg(out.path())
        .output()
        .expect("navd runs");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "navd demo failed: {stderr}");
    let summary: Value = serde_json::from_slice(&run.stdout).expect("the summary is JSON");
    let scenarios = summary["scenarios"].as_array().expect("a list of scenarios");
    let names: Vec<&str> = scenarios
        .iter()
        .map(|s| s["scenario"].as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 7, "{names:?}");
    for s in scenarios {
        let name = &s["scenario"];
        assert_eq!(s["reached"], Value::Bool(true), "{name}: {s}");
        assert!(
            s["min_clearance_m"].as_f64().unwrap() >= 0.0,
            "{name} collided: {s}"
        );
        assert!(s["final_error_m"].as_f64().unwrap() <= 0.05, "{name}: {s}");
        assert!(s["max_lean_deg"].as_f64().unwrap() < 12.0, "{name}: {s}");
    }
    let drag = scenarios.iter().find(|s| s["scenario"] == "drag").unwrap();
    assert!(
        drag["recaptures"].as_u64().unwrap() >= 1,
        "the drag was not re-captured: {drag}"
    );
    for fig in [
        "fig5_point_to_point.svg",
        "fig6_body_angles.svg",
        "fig6_speed.svg",
        "fig7_drag.svg",
        "fig8_surveillance.svg",
        "fig9_body_angles_surveillance.svg",
        "fig10_person_crossing.svg",
    ] {
        let text = std::fs::read_to_string(out.path().join(fig)).unwrap_or_else(|e| panic!("{fig}: {e}"));
        assert!(text.trim_end().ends_with("</svg>"), "{fig} is cut short");
    }
}
