//! The paper's Fig. 3: (a) every policy's motion in position space, (b) one
//! funnel projected onto the XY plane.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::frame::{Glyph, SERIES_COLOURS};
use super::plan::PlanFigure;
use super::tube::{discs_along, draw_tube, Disc, PATH_STEP};
use crate::model::BallbotParams;
use crate::palette::{Palette, Policy};
use crate::primitive::{Primitive, PrimitiveKind};

/// File names of the two figures.
const FIG3A: &str = "fig3a_primitives.svg";
const FIG3B: &str = "fig3b_funnel.svg";
/// The funnel of Fig. 3(b): a turn shows the tube bending.
const FUNNEL_POLICY: &str = "turn90_left_wide";
/// Below this speed (m/s) a trim condition is at rest.
const REST_SPEED: f64 = 1e-9;

/// Trims in greys, drawn wide underneath, so maneuvers along the same line
/// stay visible on top of them.
const TRIM_COLOURS: [RGBColor; 2] = [RGBColor(0x22, 0x22, 0x22), RGBColor(0x99, 0x99, 0x99)];
const TRIM_STROKE: u32 = 6;
const MANEUVER_STROKE: u32 = 2;

/// Fig. 3(b) colours: pale D', darker D inside it, S and G outlines.
pub(super) const OUTER_FILL: RGBColor = RGBColor(0xc6, 0xdb, 0xef);
const NOMINAL_FILL: RGBColor = RGBColor(0x6b, 0xae, 0xd6);
const START_COLOUR: RGBColor = RGBColor(0x1a, 0x9e, 0x3a);
const GOAL_COLOUR: RGBColor = RGBColor(0xd6, 0x27, 0x28);

/// Fig. 3(a) and 3(b) for `palette`, written into `dir`; returns the files written.
pub fn palette_figures(palette: &Palette, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let (a, b) = (dir.join(FIG3A), dir.join(FIG3B));
    primitives_figure(palette).save(&a)?;
    funnel_figure(palette).save(&b)?;
    Ok(vec![a, b])
}

/// What a primitive does, judged from its trim conditions rather than its
/// name, so a renamed or added primitive still lands in the right family.
/// The order is the legend's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Family {
    Hold,
    Cruise,
    /// Rest to rest.
    Move,
    Start,
    Stop,
    /// Moving to moving in the same direction: an S-curve.
    LaneChange,
    /// Moving to moving, the heading turned by this many degrees.
    Turn(u16),
}

impl Family {
    fn of(p: &Primitive) -> Family {
        let moving = |v: [f64; 2]| v[0].hypot(v[1]) > REST_SPEED;
        match (p.kind, moving(p.start_velocity), moving(p.end_velocity)) {
            (PrimitiveKind::Trim, false, _) => Family::Hold,
            (PrimitiveKind::Trim, true, _) => Family::Cruise,
            (PrimitiveKind::Maneuver, false, false) => Family::Move,
            (PrimitiveKind::Maneuver, false, true) => Family::Start,
            (PrimitiveKind::Maneuver, true, false) => Family::Stop,
            (PrimitiveKind::Maneuver, true, true) => match turn_degrees(p.start_velocity, p.end_velocity) {
                0 => Family::LaneChange,
                d => Family::Turn(d),
            },
        }
    }

    fn is_trim(self) -> bool {
        matches!(self, Family::Hold | Family::Cruise)
    }

    fn label(self) -> String {
        match self {
            Family::Hold => "hold (trim), at the origin".into(),
            Family::Cruise => "cruise (trim)".into(),
            Family::Move => "move, rest to rest".into(),
            Family::Start => "start".into(),
            Family::Stop => "stop".into(),
            Family::LaneChange => "S-curve".into(),
            Family::Turn(180) => "U-turn".into(),
            Family::Turn(d) => format!("turn {d}°"),
        }
    }
}

/// The unsigned angle between two headings, to the nearest degree.
fn turn_degrees(a: [f64; 2], b: [f64; 2]) -> u16 {
    let cross = a[0] * b[1] - a[1] * b[0];
    let dot = a[0] * b[0] + a[1] * b[1];
    cross.atan2(dot).abs().to_degrees().round() as u16
}

/// Each family's stroke: trims take greys, maneuvers the colour cycle, both
/// in legend order.
fn family_styles(palette: &Palette) -> Vec<(Family, ShapeStyle)> {
    let mut families: Vec<Family> = palette
        .policies
        .iter()
        .map(|p| Family::of(&p.primitive))
        .collect();
    families.sort();
    families.dedup();
    let (mut trims, mut maneuvers) = (0, 0);
    families
        .into_iter()
        .map(|f| {
            let style = if f.is_trim() {
                trims += 1;
                TRIM_COLOURS[(trims - 1) % TRIM_COLOURS.len()].stroke_width(TRIM_STROKE)
            } else {
                maneuvers += 1;
                SERIES_COLOURS[(maneuvers - 1) % SERIES_COLOURS.len()].stroke_width(MANEUVER_STROKE)
            };
            (f, style)
        })
        .collect()
}

/// σ(t) in position space, from t = 0 to T.
fn reference_path(p: &Primitive, model: &BallbotParams) -> Vec<[f64; 2]> {
    p.sample_times(PATH_STEP).map(|t| position(p, model, t)).collect()
}

fn position(p: &Primitive, model: &BallbotParams, t: f64) -> [f64; 2] {
    let r = p.reference(model, t);
    [r[0].pos, r[1].pos]
}

/// Fig. 3(a): one path per policy, coloured by family, end points marked.
fn primitives_figure(palette: &Palette) -> PlanFigure {
    let model = palette.params.model;
    let styles = family_styles(palette);
    let style_of = |p: &Policy| {
        let f = Family::of(&p.primitive);
        styles
            .iter()
            .find(|(g, _)| *g == f)
            .map(|(_, s)| *s)
            .expect("every family has a style")
    };
    let mut fig = PlanFigure::new(format!(
        "Fig. 3(a): the {} policies in position space, local frames",
        palette.policies.len()
    ));
    // Trims first, underneath (the sort is stable, so palette order otherwise).
    let mut policies: Vec<&Policy> = palette.policies.iter().collect();
    policies.sort_by_key(|p| !Family::of(&p.primitive).is_trim());
    for p in &policies {
        fig.path(reference_path(&p.primitive, &model), style_of(p));
    }
    for p in &policies {
        let end = position(&p.primitive, &model, p.primitive.duration);
        fig.marker(end, style_of(p).color.filled());
    }
    fig.marker([0.0, 0.0], BLACK.stroke_width(2));
    for (f, style) in &styles {
        fig.legend(f.label(), *style, Glyph::Line);
    }
    fig.legend("start (origin)", BLACK.stroke_width(2), Glyph::Disk)
        .legend("end point", BLACK.filled(), Glyph::Disk);
    fig
}

/// The XY projection of a funnel's tubes: the union of disks of the position
/// radius around the reference, from the funnel's first sample to its last.
#[derive(Debug, Clone, PartialEq)]
struct Tubes {
    outer: Vec<Disc>,
    nominal: Vec<Disc>,
}

impl Tubes {
    fn of(policy: &Policy, model: &BallbotParams) -> Tubes {
        let f = &policy.funnel;
        let center = |t| position(&policy.primitive, model, t);
        Tubes {
            outer: discs_along(f, center, |t| f.outer_radii(t)[0]),
            nominal: discs_along(f, center, |t| f.nominal_radii(t)[0]),
        }
    }
}

/// The policy Fig. 3(b) shows: [`FUNNEL_POLICY`], else the first turn, else
/// the first policy, so a changed palette still plots.
fn funnel_policy(palette: &Palette) -> &Policy {
    palette
        .get(FUNNEL_POLICY)
        .or_else(|| {
            palette
                .policies
                .iter()
                .find(|p| matches!(Family::of(&p.primitive), Family::Turn(_)))
        })
        .unwrap_or(&palette.policies[0])
}

/// Fig. 3(b): D' under D (both drawn as unions of opaque disks, so each tube
/// reads as one area), S and G outlined, the reference on top.
fn funnel_figure(palette: &Palette) -> PlanFigure {
    let model = palette.params.model;
    let policy = funnel_policy(palette);
    let f = &policy.funnel;
    let tubes = Tubes::of(policy, &model);
    let start = position(&policy.primitive, &model, 0.0);
    let goal = position(&policy.primitive, &model, policy.primitive.duration);
    let mut fig = PlanFigure::new(format!("Fig. 3(b): funnel of {}, XY projection", policy.name()));
    for (discs, fill) in [(&tubes.outer, OUTER_FILL), (&tubes.nominal, NOMINAL_FILL)] {
        draw_tube(&mut fig, discs, fill.filled());
    }
    let (s_style, g_style) = (START_COLOUR.stroke_width(3), GOAL_COLOUR.stroke_width(3));
    fig.circle(start, f.pos_radius, s_style)
        .circle(goal, f.pos_radius * f.goal_ratio, g_style)
        .path(reference_path(&policy.primitive, &model), BLACK.stroke_width(2))
        .legend("reference path", BLACK.stroke_width(2), Glyph::Line)
        .legend("D'(t), outer tube", OUTER_FILL.filled(), Glyph::Swatch)
        .legend("D(t), nominal tube", NOMINAL_FILL.filled(), Glyph::Swatch)
        .legend(format!("S, radius {:.2} m", f.pos_radius), s_style, Glyph::Disk)
        .legend(
            format!("G, radius {:.2} m", f.pos_radius * f.goal_ratio),
            g_style,
            Glyph::Disk,
        );
    fig
}

#[cfg(test)]
mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::palette::PaletteParams;
    use crate::plot::read_svg;
    use crate::plot::tube::TUBE_SUBSTEPS;

    /// One palette for every test: building it is the slow part.
    fn palette() -> &'static Palette {
        static PALETTE: OnceLock<Palette> = OnceLock::new();
        PALETTE.get_or_init(|| Palette::build(&PaletteParams::default()).expect("the default palette builds"))
    }

    #[test]
    fn writes_both_figures_as_svg_with_their_titles() {
        let dir = tempfile::tempdir().unwrap();
        let files = palette_figures(palette(), dir.path()).unwrap();
        assert_eq!(files, vec![dir.path().join(FIG3A), dir.path().join(FIG3B)]);
        assert!(read_svg(&files[0]).contains("Fig. 3(a): the"));
        assert!(read_svg(&files[1]).contains("Fig. 3(b): funnel of turn90_left_wide"));
    }

    #[test]
    fn fig3a_draws_one_path_per_policy() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join(FIG3A);
        primitives_figure(palette()).save(&file).unwrap();
        // Plotters draws the axes and ticks as 1 px polylines and the mesh
        // as lines; the legend glyphs are rectangles and circles. So the
        // wider polylines are the data.
        let paths = read_svg(&file)
            .lines()
            .filter(|l| l.starts_with("<polyline") && !l.contains("stroke-width=\"1\""))
            .count();
        assert_eq!(paths, palette().policies.len());
    }

    #[test]
    fn the_outer_tube_holds_the_nominal_one() {
        let p = funnel_policy(palette());
        let tubes = Tubes::of(p, &palette().params.model);
        assert_eq!(
            tubes.outer.len(),
            (p.funnel.nominal.len() - 1) * TUBE_SUBSTEPS + 1
        );
        for (o, n) in tubes.outer.iter().zip(&tubes.nominal) {
            // Concentric, so D_k ⊂ D'_k, and the unions nest too.
            assert_eq!(o.center, n.center);
            assert!(o.radius > n.radius, "D' {} <= D {}", o.radius, n.radius);
        }
        let first = tubes.nominal[0];
        assert!(first.radius >= p.funnel.pos_radius - 1e-9, "D(0) must hold S");
    }

    #[test]
    fn families_follow_the_trim_conditions() {
        let m = |v0: [f64; 2], v1: [f64; 2]| {
            Family::of(&Primitive::between_trims(
                "p",
                PrimitiveKind::Maneuver,
                [1.0, 1.0],
                v0,
                v1,
                2.0,
            ))
        };
        let (e, n, ne, w) = ([0.5, 0.0], [0.0, 0.5], [0.35, 0.35], [-0.5, 0.0]);
        assert_eq!(m([0.0; 2], [0.0; 2]), Family::Move);
        assert_eq!(m([0.0; 2], e), Family::Start);
        assert_eq!(m(e, [0.0; 2]), Family::Stop);
        assert_eq!(m(e, e), Family::LaneChange);
        assert_eq!(m(e, n), Family::Turn(90));
        assert_eq!(m(ne, n), Family::Turn(45));
        assert_eq!(m(e, w), Family::Turn(180));
        assert_eq!(Family::Turn(180).label(), "U-turn");
    }
}
