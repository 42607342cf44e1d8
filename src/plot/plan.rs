//! Figures in the plane with metric axes and equal scaling: one metre is the
//! same length along x and y, so turns look like turns and disks like disks.

use std::f64::consts::TAU;
use std::ops::Range;
use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;

use crate::map::Map;

use super::frame::{path_element, star_px, Chart, Frame, Glyph, LegendEntry, MARKER_PX, STAR_PX};

/// Largest plotting area (px); the data's aspect decides which side reaches it.
const MAX_PLOT_PX: (f64, f64) = (760.0, 680.0);
/// Smallest side of the plotting area (px), for very long, thin data.
const MIN_PLOT_PX: f64 = 240.0;
/// Blank space around the data: a fraction of its larger side, at least this (m).
const PAD_FRACTION: f64 = 0.06;
const MIN_PAD_M: f64 = 0.1;
/// Vertices of a circle drawn as a polygon; at figure scales the facets
/// stray from the circle by well under a pixel.
const CIRCLE_VERTICES: usize = 64;
/// Obstacles, in every figure over a map.
pub(super) const OBSTACLE_FILL: RGBColor = RGBColor(0x9a, 0x9a, 0x9a);
/// The map's bounds (px).
const BOUNDS_STROKE: u32 = 2;

/// An XY figure in metres with equal axis scaling, a title and a legend.
///
/// Add shapes in drawing order (later ones on top), then [`PlanFigure::save`];
/// the axes cover every shape.
#[derive(Debug, Clone)]
pub struct PlanFigure {
    title: String,
    layers: Vec<Layer>,
    legend: Vec<LegendEntry>,
}

#[derive(Debug, Clone)]
enum Shape {
    /// Open, often densely sampled: simplified when drawn.
    Path(Vec<[f64; 2]>),
    /// Closed, drawn vertex by vertex as given: polygons have few vertices
    /// and a circle's lie on it.
    Outline(Vec<[f64; 2]>),
    Polygon(Vec<[f64; 2]>),
    Marker([f64; 2]),
    Star([f64; 2]),
}

#[derive(Debug, Clone)]
struct Layer {
    shape: Shape,
    style: ShapeStyle,
}

impl PlanFigure {
    /// The map's bounds and obstacles.
    pub fn map(&mut self, map: &Map) -> &mut Self {
        let [min, max] = map.bounds();
        self.polygon(
            vec![min, [max[0], min[1]], max, [min[0], max[1]]],
            BLACK.stroke_width(BOUNDS_STROKE),
        );
        for outline in map.obstacle_outlines() {
            self.polygon(outline, OBSTACLE_FILL.filled());
        }
        self
    }

    /// An empty figure with this title.
    pub fn new(title: impl Into<String>) -> Self {
        PlanFigure {
            title: title.into(),
            layers: Vec::new(),
            legend: Vec::new(),
        }
    }

    /// A polyline through `points` (m), stroked with `style`.
    pub fn path(&mut self, points: Vec<[f64; 2]>, style: ShapeStyle) -> &mut Self {
        self.push(Shape::Path(points), style)
    }

    /// A polygon with vertices `points` (m): filled if `style` is, else its
    /// closed outline.
    pub fn polygon(&mut self, mut points: Vec<[f64; 2]>, style: ShapeStyle) -> &mut Self {
        if style.filled {
            return self.push(Shape::Polygon(points), style);
        }
        if let Some(&first) = points.first() {
            points.push(first);
        }
        self.push(Shape::Outline(points), style)
    }

    /// A circle of `radius` (m) around `center`: a disk if `style` is filled,
    /// else its outline.
    pub fn circle(&mut self, center: [f64; 2], radius: f64, style: ShapeStyle) -> &mut Self {
        let vertices = (0..CIRCLE_VERTICES)
            .map(|i| {
                let a = TAU * i as f64 / CIRCLE_VERTICES as f64;
                [center[0] + radius * a.cos(), center[1] + radius * a.sin()]
            })
            .collect();
        self.polygon(vertices, style)
    }

    /// A marker dot at `point`, a few pixels wide whatever the scale.
    pub fn marker(&mut self, point: [f64; 2], style: ShapeStyle) -> &mut Self {
        self.push(Shape::Marker(point), style)
    }

    /// A five-pointed star at `point`, about twice a marker dot's size
    /// whatever the scale: a goal.
    pub fn star(&mut self, point: [f64; 2], style: ShapeStyle) -> &mut Self {
        self.push(Shape::Star(point), style)
    }

    /// A legend row.
    pub fn legend(&mut self, label: impl Into<String>, style: ShapeStyle, glyph: Glyph) -> &mut Self {
        self.legend.push(LegendEntry {
            label: label.into(),
            style,
            glyph,
        });
        self
    }

    /// Write the figure as SVG to `path`, sizing the canvas to the data.
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
        let extent = Extent::of(self.points())
            .context("a figure needs at least one shape")?
            .padded();
        let frame = Frame {
            title: &self.title,
            x_desc: "x (m)",
            y_desc: "y (m)",
            legend: &self.legend,
        };
        // The canvas is the frame around exactly the plotting area we want,
        // so the ranges below give both axes the same metres per pixel.
        let plot = extent.plot_px();
        let chrome = frame.chrome_px()?;
        let root = SVGBackend::new(path, (plot.0 + chrome.0, plot.1 + chrome.1)).into_drawing_area();
        root.fill(&WHITE)?;
        let (x, y) = extent.equal_aspect(plot);
        let mut chart = frame.draw(&root, x, y)?;
        for layer in &self.layers {
            layer.draw(&mut chart)?;
        }
        root.present()?;
        Ok(())
    }

    fn push(&mut self, shape: Shape, style: ShapeStyle) -> &mut Self {
        self.layers.push(Layer { shape, style });
        self
    }

    fn points(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.layers
            .iter()
            .flat_map(|l| match &l.shape {
                Shape::Path(p) | Shape::Outline(p) | Shape::Polygon(p) => p.as_slice(),
                Shape::Marker(p) | Shape::Star(p) => std::slice::from_ref(p),
            })
            .copied()
    }
}

impl Layer {
    fn draw<DB: DrawingBackend>(
        &self,
        chart: &mut Chart<'_, DB>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let tuple = |p: &[f64; 2]| (p[0], p[1]);
        match &self.shape {
            Shape::Path(p) => {
                let path = path_element(chart, p, self.style);
                chart.draw_series([path])
            }
            Shape::Outline(p) => chart.draw_series([PathElement::new(
                p.iter().map(tuple).collect::<Vec<_>>(),
                self.style,
            )]),
            Shape::Polygon(p) => {
                chart.draw_series([Polygon::new(p.iter().map(tuple).collect::<Vec<_>>(), self.style)])
            }
            Shape::Marker(p) => chart.draw_series([Circle::new(tuple(p), MARKER_PX, self.style)]),
            Shape::Star(p) => chart.draw_series([
                EmptyElement::at(tuple(p)) + Polygon::new(star_px((0, 0), STAR_PX), self.style)
            ]),
        }
        .map(|_| ())
    }
}

/// The bounding box of a figure's data (m).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Extent {
    min: [f64; 2],
    max: [f64; 2],
}

impl Extent {
    fn of(points: impl Iterator<Item = [f64; 2]>) -> Option<Self> {
        points.fold(None, |e: Option<Extent>, p| {
            let e = e.unwrap_or(Extent { min: p, max: p });
            Some(Extent {
                min: [e.min[0].min(p[0]), e.min[1].min(p[1])],
                max: [e.max[0].max(p[0]), e.max[1].max(p[1])],
            })
        })
    }

    fn span(&self) -> [f64; 2] {
        [self.max[0] - self.min[0], self.max[1] - self.min[1]]
    }

    /// Grown on every side so shapes do not touch the axes.
    fn padded(self) -> Self {
        let [w, h] = self.span();
        let pad = (PAD_FRACTION * w.max(h)).max(MIN_PAD_M);
        Extent {
            min: self.min.map(|v| v - pad),
            max: self.max.map(|v| v + pad),
        }
    }

    /// The plotting area (px) that shows this extent at the largest equal
    /// scale within [`MAX_PLOT_PX`].
    fn plot_px(&self) -> (u32, u32) {
        let [w, h] = self.span();
        let scale = (MAX_PLOT_PX.0 / w).min(MAX_PLOT_PX.1 / h);
        let side = |m: f64| (m * scale).max(MIN_PLOT_PX).round() as u32;
        (side(w), side(h))
    }

    /// Axis ranges around this extent with the aspect of a `px` plotting
    /// area: the tighter axis is widened about its centre.
    fn equal_aspect(&self, px: (u32, u32)) -> (Range<f64>, Range<f64>) {
        let [w, h] = self.span();
        let (pw, ph) = (f64::from(px.0), f64::from(px.1));
        let m_per_px = (w / pw).max(h / ph);
        let around = |i: usize, half: f64| {
            let c = 0.5 * (self.min[i] + self.max[i]);
            c - half..c + half
        };
        (around(0, 0.5 * pw * m_per_px), around(1, 0.5 * ph * m_per_px))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pixel size of the first SVG `<polygon>` in `svg`.
    fn polygon_px(svg: &str) -> (i64, i64) {
        let tag = svg.find("<polygon").expect("a polygon");
        let start = tag + svg[tag..].find("points=\"").unwrap() + "points=\"".len();
        let end = start + svg[start..].find('"').unwrap();
        let xy: Vec<(i64, i64)> = svg[start..end]
            .split_whitespace()
            .map(|p| {
                let (x, y) = p.split_once(',').unwrap();
                (x.parse().unwrap(), y.parse().unwrap())
            })
            .collect();
        let span =
            |f: fn(&(i64, i64)) -> i64| xy.iter().map(f).max().unwrap() - xy.iter().map(f).min().unwrap();
        (span(|p| p.0), span(|p| p.1))
    }

    #[test]
    fn a_square_obstacle_stays_square_on_wide_data() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("square.svg");
        let mut fig = PlanFigure::new("Equal aspect");
        fig.polygon(vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], RED.filled())
            .path(vec![[0.0, 0.0], [4.0, 0.3]], BLUE.stroke_width(2))
            .legend("obstacle", RED.filled(), Glyph::Swatch);
        fig.save(&file).unwrap();
        let svg = std::fs::read_to_string(&file).unwrap();
        let (w, h) = polygon_px(&svg);
        assert!(w > 50 && (w - h).abs() <= 1, "square drawn {w} x {h} px");
        assert!(svg.contains("obstacle"));
    }

    #[test]
    fn a_single_point_still_gets_axes() {
        let e = Extent::of([[1.0, 2.0]].into_iter()).unwrap().padded();
        let (x, y) = e.equal_aspect(e.plot_px());
        assert!(x.contains(&1.0) && y.contains(&2.0) && x.end - x.start > 0.1);
    }

    #[test]
    fn an_empty_figure_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        assert!(PlanFigure::new("nothing")
            .save(&dir.path().join("x.svg"))
            .is_err());
    }
}
