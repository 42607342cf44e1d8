//! Figures of a closed-loop run, as the paper's Figs. 5–9 show its
//! experiments: the robot's path over the map with the outer funnels D'(t)
//! of the policy switches it ran (Figs. 5, 7, 8), and its body angles over
//! time (Figs. 6, 9).
//!
//! The funnels are drawn from the switches as they went over the wire,
//! through the executor's own reading of them ([`SwitchPlan`]), so the
//! figure shows what the robot was given, not what navd meant to give.

use std::path::Path;

use gracenav_proto::PolicySwitch;
use plotters::prelude::*;

use super::fig3::OUTER_FILL;
use super::frame::{Glyph, SERIES_COLOURS};
use super::plan::{PlanFigure, OBSTACLE_FILL};
use super::series::{time_series, Series};
use super::tube::{draw_tube, without_covered, Disc, TUBE_SUBSTEPS};
use crate::executor::{Plan, SwitchPlan};
use crate::map::Map;

const PATH_COLOUR: RGBColor = SERIES_COLOURS[0];
const EXIT_COLOUR: RGBColor = SERIES_COLOURS[2];
const GOAL_COLOUR: RGBColor = RGBColor(0xd6, 0x27, 0x28);
const PATH_STROKE: u32 = 3;
const WALKER_COLOUR: RGBColor = SERIES_COLOURS[3];

/// What a path figure shows.
#[derive(Debug, Clone)]
pub struct RunTrace<'a> {
    /// The figure's title.
    pub title: String,
    /// The map the run was planned on.
    pub map: &'a Map,
    /// Every switch the robot received, in order.
    pub switches: &'a [PolicySwitch],
    /// The ball's paths, one per robot, a position every pose period (m).
    pub paths: Vec<Vec<[f64; 2]>>,
    /// Its goals (m).
    pub goals: Vec<[f64; 2]>,
    /// Where it left a funnel (m).
    pub exits: Vec<[f64; 2]>,
    /// People walking about: the positions reported, and their radius (m).
    pub walkers: Vec<(Vec<[f64; 2]>, f64)>,
}

/// The path figure: D'(t) of every switch, the map, the path, its start,
/// goals and domain exits, and any walker's track with its disk every
/// second of it.
pub fn path_figure(trace: &RunTrace<'_>, file: &Path) -> anyhow::Result<()> {
    let mut fig = PlanFigure::new(trace.title.clone());
    for switch in trace.switches {
        draw_tube(
            &mut fig,
            &without_covered(&outer_discs(switch)),
            OUTER_FILL.filled(),
        );
    }
    fig.map(trace.map);
    for path in &trace.paths {
        fig.path(path.clone(), PATH_COLOUR.stroke_width(PATH_STROKE));
        if let Some(&start) = path.first() {
            fig.marker(start, PATH_COLOUR.filled());
        }
    }
    for &exit in &trace.exits {
        fig.marker(exit, EXIT_COLOUR.filled());
    }
    for (track, radius) in &trace.walkers {
        fig.path(track.clone(), WALKER_COLOUR.stroke_width(1));
        // Reported ten times a second: a disk a second.
        for &p in track.iter().step_by(10) {
            fig.circle(p, *radius, WALKER_COLOUR.mix(0.15).filled());
        }
    }
    for &goal in &trace.goals {
        fig.star(goal, GOAL_COLOUR.filled());
    }
    fig.legend("obstacle", OBSTACLE_FILL.filled(), Glyph::Swatch)
        .legend(
            "D'(t) of the switches run, XY projection",
            OUTER_FILL.filled(),
            Glyph::Swatch,
        )
        .legend("ball path", PATH_COLOUR.stroke_width(PATH_STROKE), Glyph::Line)
        .legend("goal", GOAL_COLOUR.filled(), Glyph::Disk);
    if !trace.exits.is_empty() {
        fig.legend("domain exit", EXIT_COLOUR.filled(), Glyph::Disk);
    }
    if !trace.walkers.is_empty() {
        fig.legend(
            "person walking, reported track (a disk a second)",
            WALKER_COLOUR.stroke_width(1),
            Glyph::Line,
        );
    }
    fig.save(file)
}

/// The body angles φ_x, φ_y (deg) against time (s), from `(t, lean)` samples (rad).
pub fn lean_figure(title: &str, leans: &[(f64, [f64; 2])], file: &Path) -> anyhow::Result<()> {
    let axis = |i: usize, name: &str| Series {
        name: name.to_owned(),
        points: leans.iter().map(|(t, l)| [*t, l[i].to_degrees()]).collect(),
    };
    time_series(file, title, "body angle (deg)", &[axis(0, "φx"), axis(1, "φy")])
}

/// Disks of D'(t)'s position radius around the switch's reference, at the
/// tube's samples and [`TUBE_SUBSTEPS`] between each two.
fn outer_discs(switch: &PolicySwitch) -> Vec<Disc> {
    let plan = SwitchPlan::from_switch(switch);
    let outer = &switch.funnel.outer;
    let radius = |t: f64| {
        let k = outer
            .partition_point(|s| s.t <= t)
            .clamp(1, outer.len().max(2) - 1);
        let (a, b) = (&outer[k - 1], outer.get(k).unwrap_or(&outer[k - 1]));
        let u = if b.t > a.t {
            ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        a.pos + u * (b.pos - a.pos)
    };
    let end = outer.last().map_or(0.0, |s| s.t).min(plan.duration());
    let n = outer.len().max(2) * TUBE_SUBSTEPS;
    (0..=n)
        .map(|k| {
            let t = end * k as f64 / n as f64;
            let r = plan.reference(t);
            Disc {
                center: [r[0].pos, r[1].pos],
                radius: radius(t),
            }
        })
        .collect()
}
