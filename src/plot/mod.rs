//! SVG figures in the style of the paper's.
//!
//! [`PlanFigure`] is an XY figure in metres with equal axis scaling (paths,
//! polygons, circles, markers, a legend); [`time_series`] plots named curves
//! over time. The paper's figures are built from them: Fig. 3
//! ([`palette_figures`]), Fig. 4 ([`tree_figure`]), and the runs' paths and
//! body angles of Figs. 5–9 ([`path_figure`], [`lean_figure`]).
//!
//! Only plotters' `svg_backend` is needed: without its `ttf` or `ab_glyph`
//! features plotters lays text out with a built-in width estimate and the SVG
//! holds `<text>` elements, so no font files or font libraries are read; the
//! viewer renders the text.

mod fig3;
mod fig4;
mod frame;
mod plan;
mod run;
mod series;
mod tube;

pub use fig3::palette_figures;
pub use fig4::tree_figure;
pub use frame::{Glyph, LegendEntry, SERIES_COLOURS};
pub use plan::PlanFigure;
pub use run::{lean_figure, path_figure, RunTrace};
pub use series::{time_series, Series};

/// A written figure's text, after checking that it is a whole SVG document.
#[cfg(test)]
pub(crate) fn read_svg(path: &std::path::Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(
        text.starts_with("<svg") || text.starts_with("<?xml"),
        "{} is not SVG",
        path.display()
    );
    assert!(
        text.trim_end().ends_with("</svg>"),
        "{} is cut short",
        path.display()
    );
    text
}
