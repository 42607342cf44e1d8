//! The demo's figures: paths over the map with the funnels run (the
//! paper's Figs. 5, 7 and 8), body angles over time (Figs. 6 and 9) and the
//! speed of a point-to-point run, policy by policy.

use std::path::{Path, PathBuf};

use crate::map::Map;
use crate::plot::{lean_figure, path_figure, time_series, RunTrace, Series};
use crate::simbot::log::LogLine;

use super::scenario::Outcome;

/// The path figures: (file, which scenarios by name prefix, title).
const PATHS: [(&str, &str, &str); 4] = [
    (
        "fig5_point_to_point.svg",
        "point_to_point",
        "Fig. 5 — point to point from four seeded random starts, lab",
    ),
    (
        "fig7_drag.svg",
        "drag",
        "Fig. 7 — dragged mid-run, re-captured, lab",
    ),
    (
        "fig10_person_crossing.svg",
        "crossing",
        "A person walking across the way (their reported track), lab",
    ),
    (
        "fig8_surveillance.svg",
        "surveillance",
        "Fig. 8 — surveillance of four moving goals, lab_patrol",
    ),
];
/// The body-angle figures: (file, which scenario by name, title, whether
/// the title ends with the robot's start, read from its log: the
/// point-to-point starts are drawn at random).
const LEANS: [(&str, &str, &str, bool); 2] = [
    (
        "fig6_body_angles.svg",
        "point_to_point_a",
        "Fig. 6 — body angles, point to point",
        true,
    ),
    (
        "fig9_body_angles_surveillance.svg",
        "surveillance",
        "Fig. 9 — body angles, surveillance",
        false,
    ),
];

/// Write every figure into `dir`; the files written.
pub fn write(outcomes: &[(Outcome, Map)], dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for (file, prefix, title) in PATHS {
        let runs: Vec<&(Outcome, Map)> = outcomes
            .iter()
            .filter(|(o, _)| o.scenario.starts_with(prefix))
            .collect();
        let Some((_, map)) = runs.first() else { continue };
        let switches: Vec<_> = runs.iter().flat_map(|(o, _)| ran(o)).collect();
        let trace = RunTrace {
            title: title.to_owned(),
            map,
            switches: &switches,
            paths: runs
                .iter()
                .map(|(o, _)| o.trace.log.iter().map(|l| [l.state[0], l.state[1]]).collect())
                .collect(),
            goals: runs
                .iter()
                .flat_map(|(o, _)| o.trace.goals.iter().copied())
                .collect(),
            exits: runs
                .iter()
                .flat_map(|(o, _)| o.trace.exits.iter().copied())
                .collect(),
            walkers: runs.iter().filter_map(|(o, _)| o.trace.walker.clone()).collect(),
        };
        let path = dir.join(file);
        path_figure(&trace, &path)?;
        files.push(path);
    }
    for (file, name, title, with_start) in LEANS {
        let Some((o, _)) = outcomes.iter().find(|(o, _)| o.scenario == name) else {
            continue;
        };
        let leans: Vec<(f64, [f64; 2])> = o.trace.log.iter().map(|l| (l.t, l.lean)).collect();
        let title = match o.trace.log.first() {
            Some(first) if with_start => {
                format!("{title} from ({:.2}, {:.2})", first.state[0], first.state[1])
            }
            _ => title.to_owned(),
        };
        let path = dir.join(file);
        lean_figure(&title, &leans, &path)?;
        files.push(path);
    }
    if let Some((o, _)) = outcomes.iter().find(|(o, _)| o.scenario == SPEED.1) {
        let path = dir.join(SPEED.0);
        time_series(&path, SPEED.2, "speed (m/s)", &speed_by_policy(&o.trace.log))?;
        files.push(path);
    }
    Ok(files)
}

/// The speed figure: (file, scenario, title).
const SPEED: (&str, &str, &str) = (
    "fig6_speed.svg",
    "point_to_point_a",
    "Fig. 6 — speed, point to point, a colour for each policy",
);

/// The ball's speed ‖(ẋ, ẏ)‖ over the log, one curve for each switch run
/// (named by its policy; lines with none, balancing in place, are left
/// out): where one curve hands over to the next above zero, the robot went
/// through that junction at speed. The paper's Fig. 6 shows the flow in its
/// body angles, but those are zero at every trim, moving or not.
fn speed_by_policy(log: &[LogLine]) -> Vec<Series> {
    let mut runs: Vec<(u64, Series)> = Vec::new();
    for l in log {
        let (Some(id), Some(policy)) = (l.switch, &l.policy) else {
            continue;
        };
        let point = [l.t, l.state[2].hypot(l.state[3])];
        match runs.last_mut() {
            Some((last, series)) if *last == id => series.points.push(point),
            _ => runs.push((
                id,
                Series {
                    name: policy.clone(),
                    points: vec![point],
                },
            )),
        }
    }
    runs.into_iter().map(|(_, series)| series).collect()
}

/// The switches the robot ran: a switch sent ahead and then dropped by a
/// re-capture never moved it, so it is not drawn.
fn ran(o: &Outcome) -> impl Iterator<Item = gracenav_proto::PolicySwitch> + '_ {
    let ids: std::collections::BTreeSet<u64> = o.trace.log.iter().filter_map(|l| l.switch).collect();
    o.trace
        .switches
        .iter()
        .filter(move |s| ids.contains(&s.switch.0))
        .cloned()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(t: f64, switch: Option<u64>, policy: Option<&str>, speed: f64) -> LogLine {
        LogLine {
            t,
            state: [0.0, 0.0, speed, 0.0],
            reference: [0.0; 4],
            reference_acc: [0.0; 2],
            switch,
            policy: policy.map(str::to_owned),
            lean: [0.0; 2],
            torque: [0.0; 2],
            held: false,
            junctions: Vec::new(),
            events: Vec::new(),
        }
    }

    #[test]
    fn speed_is_cut_at_each_switch_and_leaves_out_balancing() {
        let log = [
            line(0.00, Some(1), Some("connector"), 0.0),
            line(0.01, Some(1), Some("connector"), 0.3),
            line(0.02, None, None, 0.3),
            line(0.03, Some(2), Some("stop_e"), 0.5),
            line(0.04, Some(2), Some("stop_e"), 0.4),
            line(0.05, Some(3), Some("hold"), 0.0),
        ];
        let runs = speed_by_policy(&log);
        let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["connector", "stop_e", "hold"]);
        assert_eq!(runs[1].points, [[0.03, 0.5], [0.04, 0.4]]);
    }
}
