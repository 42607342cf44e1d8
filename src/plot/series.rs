//! Curves over time with one shared y axis, e.g. body angles of a run.

use std::path::Path;

use anyhow::ensure;
use plotters::prelude::*;

use super::frame::{path_element, Frame, Glyph, LegendEntry, SERIES_COLOURS};

/// Canvas of a time-series figure (px): wide, since time runs long.
const CANVAS_PX: (u32, u32) = (1100, 480);
/// Blank space above and below the data, as a fraction of its range.
const Y_PAD_FRACTION: f64 = 0.08;
const STROKE_PX: u32 = 2;

/// One named curve: `[t, value]` samples in time order.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// The legend label.
    pub name: String,
    /// `[t (s), value]` samples.
    pub points: Vec<[f64; 2]>,
}

/// Write `series` against time (s) as an SVG figure at `path`, all on one y
/// axis named `y_desc`, coloured from [`SERIES_COLOURS`] in order.
pub fn time_series(path: &Path, title: &str, y_desc: &str, series: &[Series]) -> anyhow::Result<()> {
    let points = || series.iter().flat_map(|s| s.points.iter());
    ensure!(
        points().next().is_some(),
        "a time-series figure needs at least one sample"
    );
    let range = |i: usize| {
        points().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[i]), hi.max(p[i]))
        })
    };
    let (t0, t1) = range(0);
    let (y0, y1) = range(1);
    // A flat curve still needs a y range to draw in.
    let y_pad = (Y_PAD_FRACTION * (y1 - y0)).max(1e-3);
    let style = |i: usize| SERIES_COLOURS[i % SERIES_COLOURS.len()].stroke_width(STROKE_PX);
    let legend: Vec<LegendEntry> = series
        .iter()
        .enumerate()
        .map(|(i, s)| LegendEntry {
            label: s.name.clone(),
            style: style(i),
            glyph: Glyph::Line,
        })
        .collect();
    let frame = Frame {
        title,
        x_desc: "t (s)",
        y_desc,
        legend: &legend,
    };
    let root = SVGBackend::new(path, CANVAS_PX).into_drawing_area();
    root.fill(&WHITE)?;
    let t_end = if t1 > t0 { t1 } else { t0 + 1.0 };
    let mut chart = frame.draw(&root, t0..t_end, y0 - y_pad..y1 + y_pad)?;
    for (i, s) in series.iter().enumerate() {
        let path = path_element(&chart, &s.points, style(i));
        chart.draw_series([path])?;
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_every_series_and_the_axis_names() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("angles.svg");
        let wave = |name: &str, phase: f64| Series {
            name: name.into(),
            points: (0..=100)
                .map(|k| {
                    let t = k as f64 * 0.05;
                    [t, 5.0 * (t + phase).sin()]
                })
                .collect(),
        };
        let series = [wave("roll", 0.0), wave("pitch", 1.0)];
        time_series(&file, "Body angles", "angle (deg)", &series).unwrap();
        let svg = std::fs::read_to_string(&file).unwrap();
        for text in ["Body angles", "angle (deg)", "t (s)", "roll", "pitch"] {
            assert!(svg.contains(text), "{text} missing");
        }
        let curves = svg
            .lines()
            .filter(|l| l.starts_with("<polyline") && l.contains(&format!("stroke-width=\"{STROKE_PX}\"")))
            .count();
        assert_eq!(curves, series.len());
    }

    #[test]
    fn no_samples_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let empty = [Series {
            name: "none".into(),
            points: vec![],
        }];
        assert!(time_series(&dir.path().join("x.svg"), "t", "y", &empty).is_err());
    }
}
