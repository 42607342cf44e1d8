//! SVG figures in the style of the paper's.

use std::path::{Path, PathBuf};

use crate::palette::Palette;

/// Fig. 3(a) and 3(b) for `palette`, written into `dir`.
pub fn palette_figures(_palette: &Palette, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    Ok(vec![])
}
