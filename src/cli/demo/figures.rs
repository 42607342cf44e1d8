//! The demo's figures: paths over the map with the funnels run (the
//! paper's Figs. 5, 7 and 8) and body angles over time (Figs. 6 and 9).

use std::path::{Path, PathBuf};

use crate::map::Map;
use crate::plot::{lean_figure, path_figure, RunTrace};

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
    Ok(files)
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
