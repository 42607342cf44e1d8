//! The chrome every figure shares: a title, two labelled axes and a legend
//! column to the right of the plot, so the legend never hides data.

use std::ops::Range;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// A qualitative colour cycle for curves and families (Tableau 10 without its
/// grey, which is kept for trims; its yellow comes last because it is the
/// hardest to see on white).
pub const SERIES_COLOURS: [RGBColor; 9] = [
    RGBColor(0x4e, 0x79, 0xa7),
    RGBColor(0xf2, 0x8e, 0x2b),
    RGBColor(0xe1, 0x57, 0x59),
    RGBColor(0x76, 0xb7, 0xb2),
    RGBColor(0x59, 0xa1, 0x4f),
    RGBColor(0xb0, 0x7a, 0xa1),
    RGBColor(0x9c, 0x75, 0x5f),
    RGBColor(0xff, 0x9d, 0xa7),
    RGBColor(0xed, 0xc9, 0x48),
];

/// How a legend entry shows its style.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Glyph {
    /// A short line of the style's colour and width: paths and curves.
    Line,
    /// A rectangle in the style (filled or outlined): areas and tubes.
    Swatch,
    /// A small circle in the style (filled or outlined): markers and disks.
    Disk,
    /// A five-pointed star in the style: goals.
    Star,
}

/// One row of a figure's legend.
#[derive(Debug, Clone)]
pub struct LegendEntry {
    /// The text.
    pub label: String,
    /// The style of what it names.
    pub style: ShapeStyle,
    /// How the style is shown.
    pub glyph: Glyph,
}

/// Font sizes in plotters units (the SVG backend writes `size / 1.24` px).
const TITLE_FONT: u32 = 26;
const AXIS_DESC_FONT: u32 = 20;
const TICK_FONT: u32 = 17;
const LEGEND_FONT: u32 = 18;

/// Space around the chart and for the tick labels and axis names (px).
const MARGIN: u32 = 16;
const X_LABEL_AREA: u32 = 56;
const Y_LABEL_AREA: u32 = 72;
/// Roughly one tick label per this many pixels of axis.
const TICK_SPACING_PX: u32 = 80;

/// Legend geometry (px): glyph width, gap to the text, row height, radius of
/// a disk glyph, and padding on both sides of the column.
const SWATCH_W: i32 = 30;
const SWATCH_GAP: i32 = 10;
const LEGEND_ROW: i32 = 28;
pub(super) const MARKER_PX: i32 = 5;
const LEGEND_PAD: i32 = 14;

/// How far (px) a drawn path may stray from its samples. Plotters rounds
/// vertices to whole pixels, so a densely sampled path would zigzag by a
/// pixel; keeping only the vertices the shape needs (long chords where it is
/// straight) leaves rounding little to bend. Looser, curves show facets:
/// at 0.1 px a chord across a 200 px radius is ~13 px, bending by ~4°,
/// about what rounding its ends does anyway.
const PATH_TOLERANCE_PX: f64 = 0.1;

/// The chart type every figure draws into.
pub(super) type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// What surrounds the plotting area.
pub(super) struct Frame<'a> {
    pub title: &'a str,
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    pub legend: &'a [LegendEntry],
}

impl Frame<'_> {
    /// Draw the title, axes and legend on `root`; return the chart to draw
    /// the data into.
    pub fn draw<'a, DB: DrawingBackend>(
        &self,
        root: &'a DrawingArea<DB, Shift>,
        x: Range<f64>,
        y: Range<f64>,
    ) -> Result<Chart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
        let body = root.titled(self.title, ("sans-serif", TITLE_FONT))?;
        let (w, _) = body.dim_in_pixel();
        let (chart_area, legend_area) = body.split_horizontally(w.saturating_sub(self.legend_width()));
        let mut chart = ChartBuilder::on(&chart_area)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(x, y)?;
        let (pw, ph) = chart.plotting_area().dim_in_pixel();
        chart
            .configure_mesh()
            .x_desc(self.x_desc)
            .y_desc(self.y_desc)
            .x_labels(tick_count(pw))
            .y_labels(tick_count(ph))
            .max_light_lines(4)
            .bold_line_style(BLACK.mix(0.15))
            .light_line_style(BLACK.mix(0.05))
            .label_style(("sans-serif", TICK_FONT))
            .axis_desc_style(("sans-serif", AXIS_DESC_FONT))
            .draw()?;
        draw_legend(&legend_area, self.legend)?;
        Ok(chart)
    }

    /// The pixels the frame takes around a plotting area: lay it out on a
    /// throwaway canvas and see what is left, so a figure can size its canvas
    /// for the plotting area it wants without repeating plotters' layout.
    pub fn chrome_px(&self) -> anyhow::Result<(u32, u32)> {
        const PROBE: (u32, u32) = (2000, 2000);
        let mut sink = String::new();
        let root = SVGBackend::with_string(&mut sink, PROBE).into_drawing_area();
        let chart = self.draw(&root, 0.0..1.0, 0.0..1.0)?;
        let (pw, ph) = chart.plotting_area().dim_in_pixel();
        Ok((PROBE.0 - pw, PROBE.1 - ph))
    }

    /// Width of the legend column: the widest label (as plotters estimates
    /// it, which is what its layout uses too) plus the glyph and padding.
    fn legend_width(&self) -> u32 {
        if self.legend.is_empty() {
            return 0;
        }
        let font = ("sans-serif", LEGEND_FONT).into_font();
        let text = self
            .legend
            .iter()
            .filter_map(|e| font.box_size(&e.label).ok())
            .map(|(w, _)| w)
            .max()
            .unwrap_or(0);
        text + (SWATCH_W + SWATCH_GAP + 2 * LEGEND_PAD) as u32
    }
}

/// A polyline through `points` (chart coordinates), simplified to within
/// [`PATH_TOLERANCE_PX`] on screen.
pub(super) fn path_element<DB: DrawingBackend>(
    chart: &Chart<'_, DB>,
    points: &[[f64; 2]],
    style: ShapeStyle,
) -> PathElement<(f64, f64)> {
    let to_px = screen_map(chart);
    let px: Vec<[f64; 2]> = points.iter().map(to_px).collect();
    let vertices = points
        .iter()
        .zip(simplified(&px, PATH_TOLERANCE_PX))
        .filter(|(_, keep)| *keep)
        .map(|(p, _)| (p[0], p[1]));
    PathElement::new(vertices.collect::<Vec<_>>(), style)
}

/// The chart's coordinate-to-pixel map before rounding, from where it puts
/// two far-apart corners (so their rounding is spread over the whole axis).
fn screen_map<DB: DrawingBackend>(chart: &Chart<'_, DB>) -> impl Fn(&[f64; 2]) -> [f64; 2] {
    let (x, y) = (chart.x_range(), chart.y_range());
    let (a, b) = (
        chart.backend_coord(&(x.start, y.start)),
        chart.backend_coord(&(x.end, y.end)),
    );
    let sx = f64::from(b.0 - a.0) / (x.end - x.start);
    let sy = f64::from(b.1 - a.1) / (y.end - y.start);
    move |p| {
        [
            f64::from(a.0) + (p[0] - x.start) * sx,
            f64::from(a.1) + (p[1] - y.start) * sy,
        ]
    }
}

/// Ramer–Douglas–Peucker: which of `points` to keep so the polyline through
/// them stays within `tol` of every point. Distances are to segments, not
/// lines, so a path that backs up and goes on keeps its turning point.
fn simplified(points: &[[f64; 2]], tol: f64) -> Vec<bool> {
    let mut keep = vec![false; points.len()];
    let Some(last) = points.len().checked_sub(1) else {
        return keep;
    };
    keep[0] = true;
    keep[last] = true;
    let mut spans = vec![(0, last)];
    while let Some((a, b)) = spans.pop() {
        let farthest = (a + 1..b)
            .map(|i| (i, segment_distance(points[i], points[a], points[b])))
            .max_by(|u, v| u.1.total_cmp(&v.1));
        if let Some((i, _)) = farthest.filter(|&(_, d)| d > tol) {
            keep[i] = true;
            spans.extend([(a, i), (i, b)]);
        }
    }
    keep
}

/// Distance from `p` to the segment `a`–`b`.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (ab, ap) = ([b[0] - a[0], b[1] - a[1]], [p[0] - a[0], p[1] - a[1]]);
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    let u = if len2 > 0.0 {
        ((ap[0] * ab[0] + ap[1] * ab[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (ap[0] - u * ab[0]).hypot(ap[1] - u * ab[1])
}

fn tick_count(px: u32) -> usize {
    (px / TICK_SPACING_PX).max(3) as usize
}

/// The legend rows, top-aligned with the plotting area.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[LegendEntry],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let text =
        TextStyle::from(("sans-serif", LEGEND_FONT).into_font()).pos(Pos::new(HPos::Left, VPos::Center));
    let x0 = LEGEND_PAD;
    for (i, entry) in entries.iter().enumerate() {
        let y = MARGIN as i32 + LEGEND_ROW / 2 + i as i32 * LEGEND_ROW;
        draw_glyph(area, entry, (x0, y))?;
        area.draw_text(&entry.label, &text, (x0 + SWATCH_W + SWATCH_GAP, y))?;
    }
    Ok(())
}

/// One glyph, its left edge at `x` and centred on `y`.
fn draw_glyph<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entry: &LegendEntry,
    (x, y): (i32, i32),
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let style = entry.style;
    match entry.glyph {
        // A rectangle as tall as the stroke is wide, rather than a path, so
        // the only paths in a figure are its data.
        Glyph::Line => {
            let half = (style.stroke_width as i32).max(1) / 2;
            let corners = [(x, y - half), (x + SWATCH_W, y + half.max(1))];
            area.draw(&Rectangle::new(corners, style.color.filled()))
        }
        Glyph::Swatch => area.draw(&Rectangle::new([(x, y - 8), (x + SWATCH_W, y + 8)], style)),
        Glyph::Disk => area.draw(&Circle::new((x + SWATCH_W / 2, y), MARKER_PX + 1, style)),
        Glyph::Star => area.draw(&Polygon::new(star_px((x + SWATCH_W / 2, y), STAR_PX), style)),
    }
}

/// Outer radius of a star marker (px).
pub(super) const STAR_PX: i32 = 11;
/// Inner over outer radius of a star: the classic pentagram's.
const STAR_INNER: f64 = 0.382;

/// The ten vertices (px) of a five-pointed star of outer radius `r` around
/// `c`, pointing up (backend y grows downwards).
pub(super) fn star_px(c: (i32, i32), r: i32) -> Vec<(i32, i32)> {
    (0..10)
        .map(|k| {
            let a = std::f64::consts::PI * (0.5 + f64::from(k) / 5.0);
            let rk = f64::from(r) * if k % 2 == 0 { 1.0 } else { STAR_INNER };
            (
                c.0 + (rk * a.cos()).round() as i32,
                c.1 - (rk * a.sin()).round() as i32,
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simplifying_keeps_corners_and_drops_straight_samples() {
        // Out along x and back halfway: the turning point at 10 must stay.
        let path: Vec<[f64; 2]> = (0..=10)
            .chain((5..10).rev())
            .map(|i| [f64::from(i), 0.0])
            .collect();
        let kept: Vec<[f64; 2]> = path
            .iter()
            .zip(simplified(&path, 0.25))
            .filter(|(_, k)| *k)
            .map(|(p, _)| *p)
            .collect();
        assert_eq!(kept, vec![[0.0, 0.0], [10.0, 0.0], [5.0, 0.0]]);
        // A point 1 off the chord stays at tolerance 0.5, not at 2.
        let bump = [[0.0, 0.0], [5.0, 1.0], [10.0, 0.0]];
        assert_eq!(simplified(&bump, 0.5), vec![true, true, true]);
        assert_eq!(simplified(&bump, 2.0), vec![true, false, true]);
        assert_eq!(simplified(&[[1.0, 1.0]; 4], 0.1), vec![true, false, false, true]);
        assert!(simplified(&[], 0.1).is_empty());
    }
}
