//! Maps: where the robot may be.
//!
//! A [`Map`] owns a map's bounds, its obstacles (as parry shapes) and a
//! precomputed clearance field. It hands on the queries that instantiation
//! (DESIGN §4) and the figures need: [`Map::clearance`], the O(1)
//! conservative distance to the nearest non-free point, for testing millions
//! of funnel projections grown by the robot's radius; [`Map::is_free`] and
//! [`Map::exact_clearance`] for exact checks; [`Map::bounds`];
//! [`Map::version`], the content hash that keys cached trees; and
//! [`Map::obstacle_outlines`] for drawing. A map knows nothing of the robot:
//! callers add its radius.
//!
//! Everything here is pure and synchronous; only [`Map::load`] touches files.
//!
//! # The shapes format (gracenav)
//!
//! A YAML mapping with a `bounds` key:
//!
//! ```yaml
//! name: lab                    # optional, 1–64 of A-Z a-z 0-9 _ -; defaults to the file name
//! bounds: {min: [0.0, 0.0], max: [3.5, 3.5]}   # m, world frame; min < max
//! obstacles:                   # optional; each entry is one of:
//!   - box: {center: [1.25, 2.25], half_extents: [0.2, 0.2]}   # axis-aligned
//!   - circle: {center: [2.75, 1.25], radius: 0.2}
//!   - polygon: {points: [[0.5, 0.5], [1.0, 0.5], [0.75, 1.0]]}
//! field_resolution: 0.02       # optional, m, of the clearance field
//! ```
//!
//! Free space is the open box `bounds` minus the (closed) obstacles;
//! obstacles may overlap each other and the bounds. Polygons need 3 to 1000
//! points, in either winding, and must be simple (no edge crosses or touches
//! another; repeated points and points on a straight edge are dropped);
//! convex or not. Lengths are positive, every number finite and within
//! ±10⁶ m, unknown keys are errors, and the obstacles must leave some free
//! space. `field_resolution` defaults to 0.02 m and is coarsened so the
//! field has at most 4 M cells (0.05 m on a 100 m × 100 m map).
//!
//! # The ROS map_server format
//!
//! A YAML mapping with an `image` key, as written by ROS's map_saver:
//! `image` (a PGM file, relative to the YAML file's directory in
//! [`Map::load`]), `resolution` (m per pixel, positive), `origin` `[x, y,
//! yaw]` (the world pose of the bottom-left corner of the bottom-left pixel;
//! `yaw` must be 0), `negate` (0 or 1), `occupied_thresh` and `free_thresh`
//! (in [0, 1], `free_thresh < occupied_thresh`) and optionally `mode`. Other
//! keys are ignored, as ROS does.
//!
//! Pixel rule: with sample v of maximum V (255 for 8-bit PGM), occupancy
//! p = (V − v) / V, or v / V with `negate: 1`. A cell is occupied if
//! p > occupied_thresh, free if p < free_thresh, unknown otherwise: strict
//! comparisons, exactly as ROS 1's map_server and ROS 2's nav2_map_server
//! code them. Unknown cells are not free. Image row 0 is the top of the map.
//! `mode: trinary` (the default) and `mode: scale` are read alike, since they
//! agree on which cells are free for an image without alpha; `mode: raw` is
//! refused. Images are grayscale PGM (P2 or P5, 8 or 16 bit, maxval 1 to
//! 65535) or PBM of at least one and at most 2²⁴ pixels (4096 × 4096),
//! checked from the header before the pixels are read; colour, alpha, and
//! data shorter than the header declares are refused.
//! `resolution` is at most 100 m and `origin` within ±10⁶ m. Points on a
//! cell's lower or left edge belong to that cell.
//!
//! # Clearance
//!
//! The clearance of a point is its distance to the nearest non-free point:
//! an obstacle, an unknown or occupied cell, or the outside of the bounds.
//! [`Map::clearance`] reads it from a field of per-cell lower bounds (for ROS
//! maps the map's own cells, for shapes maps `field_resolution`): never
//! above the exact value, and never more than one field cell diagonal below
//! it ([`Map::field_cell`]). The field stores the exact clearance at each
//! cell centre minus the cell's half-diagonal. For shapes maps the centre
//! values come from parry's nearest-shape queries; for ROS maps from an
//! exact Euclidean distance transform (see `edt.rs`).
//!
//! # Versions
//!
//! [`Map::version`] is a hex SHA-256: of the YAML file for a shapes map, of
//! the YAML text's length (8 bytes, little-endian), the YAML text and the
//! image for a ROS map, and of a canonical description for a synthetic map.

mod edt;
mod field;
mod geometry;
mod ros;
mod shapes;
pub mod standable;
mod synthetic;
mod yaml;

use std::fmt;
use std::path::Path;

use parry2d_f64::math::Pose;
use parry2d_f64::shape::SharedShape;
use serde::de::IgnoredAny;
use serde::Deserialize;
use sha2::{Digest, Sha256};

use field::{Field, Tiling};
use geometry::{bounds_clearance, Obstacles};
use ros::{Cell, Grid};
use shapes::Solid;

/// The default resolution (m) of a shapes map's clearance field.
pub const DEFAULT_FIELD_RESOLUTION: f64 = 0.02;

/// A map: bounds, obstacles and a precomputed clearance field. See the
/// [module doc](self) for the file formats and the clearance bound.
#[derive(Clone)]
pub struct Map {
    name: String,
    version: String,
    bounds: [[f64; 2]; 2],
    obstacles: Obstacles,
    /// The occupancy grid of a ROS map, which decides [`Map::is_free`].
    grid: Option<Grid>,
    outlines: Vec<Vec<[f64; 2]>>,
    field: Field,
}

/// Why a map could not be read. Every message names the file, and the field
/// when one is at fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MapError {
    /// The map file itself could not be read.
    #[error("{file}: cannot read the map file: {source}")]
    Read {
        /// The map file.
        file: String,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The image that a ROS map names could not be read.
    #[error("{file}: field `image`: cannot read `{image}`: {source}")]
    ReadImage {
        /// The map file.
        file: String,
        /// The image's path as resolved.
        image: String,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The text is not YAML, or not a mapping of the format's keys and types.
    #[error("{file}: {}{message}", field.as_ref().map(|f| format!("field `{f}`: ")).unwrap_or_default())]
    Yaml {
        /// The map file.
        file: String,
        /// The path of the field being read, when the parser knew it (a
        /// missing or unknown field is named in the message instead).
        field: Option<String>,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A field has a value the format does not allow.
    #[error("{file}: field `{field}`: {message}")]
    Invalid {
        /// The map file.
        file: String,
        /// The field at fault, e.g. `resolution` or `obstacles[2].circle.radius`.
        field: String,
        /// What is wrong, with the value found.
        message: String,
    },
}

/// Why [`Map::from_parts`] refused a map.
#[derive(Debug, thiserror::Error)]
pub enum PartsError {
    /// The map does not parse.
    #[error(transparent)]
    Bad(#[from] MapError),
    /// Its grid has more cells than the caller allows.
    #[error("map {name} has {cells:.0} grid cells, more than the limit of {limit}")]
    TooLarge {
        /// The map's name (its source's).
        name: String,
        /// Cells of its grid ([`Map::grid_cells`]).
        cells: f64,
        /// The limit.
        limit: usize,
    },
}

/// A map file as read: its YAML text and, for a ROS map, its image's bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapSource {
    /// The YAML text.
    pub text: String,
    /// The ROS map's image file, as bytes.
    pub image: Option<Vec<u8>>,
}

/// Just enough of a document to tell the two formats apart.
#[derive(Deserialize)]
struct Probe {
    image: Option<IgnoredAny>,
    bounds: Option<IgnoredAny>,
}

impl Map {
    /// Reads a YAML file: ROS map_server format (has `image:`), or gracenav's
    /// shapes format (has `bounds:`). A ROS map's image is read relative to
    /// the YAML file's directory (or from its absolute path), as ROS does, so
    /// a file from an untrusted source may name any readable file: for maps
    /// received over the network, call [`Map::from_ros`] with the bytes.
    /// File names in errors are `path` as given.
    pub fn load(path: &Path) -> Result<Map, MapError> {
        Map::load_with_source(path).map(|(map, _)| map)
    }

    /// Like [`Map::load`], with the file as read, so that the map can be
    /// handed on as it is (navd's map get).
    pub fn load_with_source(path: &Path) -> Result<(Map, MapSource), MapError> {
        let source = Map::read_source(path)?;
        let file = path.display().to_string();
        let map = match &source.image {
            Some(image) => Map::from_ros(&file, &source.text, image)?,
            None => Map::from_shapes_yaml(&file, &source.text)?,
        };
        Ok((map, source))
    }

    /// The map file at `path` as read, nothing built yet: its text and, for
    /// a ROS map, its image (see [`Map::load`]), for [`Map::from_parts`].
    pub fn read_source(path: &Path) -> Result<MapSource, MapError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| MapError::Read {
            file: file.clone(),
            source,
        })?;
        let probe: Probe = yaml::parse(&file, &text)?;
        match (probe.image, probe.bounds) {
            (None, Some(_)) => Ok(MapSource { text, image: None }),
            (Some(_), None) => {
                let name = ros::image_name(&file, &text)?;
                let image = path.parent().unwrap_or(Path::new("")).join(name);
                let bytes = std::fs::read(&image).map_err(|source| MapError::ReadImage {
                    file: file.clone(),
                    image: image.display().to_string(),
                    source,
                })?;
                Ok(MapSource { text, image: Some(bytes) })
            }
            (image, _) => Err(MapError::Invalid {
                file,
                field: "image".to_owned(),
                message: format!(
                    "{}: a map file has either `image` (ROS map_server format) or `bounds` (gracenav shapes format)",
                    if image.is_some() { "found both `image` and `bounds`" } else { "missing" }
                ),
            }),
        }
    }

    /// A map received as its parts, as navd's map put and map get carry
    /// it: a ROS map's YAML `text` and its `image`'s bytes, or a shapes
    /// map's YAML `text` (`image` `None`); `source` names it in errors.
    /// One whose grid ([`Map::grid_cells`]) has more than `max_cells` cells
    /// is refused: a shapes map before its clearance field is computed (a
    /// three-line file may describe a 400 m square), a ROS map once its
    /// image is read (its pixels came in its bytes).
    pub fn from_parts(
        source: &str,
        text: &str,
        image: Option<&[u8]>,
        max_cells: usize,
    ) -> Result<Map, PartsError> {
        let within = |cells: f64| {
            if cells <= max_cells as f64 {
                Ok(())
            } else {
                Err(PartsError::TooLarge {
                    name: source.to_owned(),
                    cells,
                    limit: max_cells,
                })
            }
        };
        match image {
            Some(image) => {
                let map = Map::from_ros(source, text, image)?;
                within(map.grid_cells(text)?)?;
                Ok(map)
            }
            None => {
                within(Map::shapes_cells(source, text)?)?;
                Ok(Map::from_shapes_yaml(source, text)?)
            }
        }
    }

    /// Parses gracenav's shapes format (see the [module doc](self)).
    /// `source` is the file name used in error messages, and the default name.
    pub fn from_shapes_yaml(source: &str, text: &str) -> Result<Map, MapError> {
        let doc = shapes::parse(source, text)?;
        let name = doc.name.unwrap_or_else(|| default_name(source));
        let resolution = doc.field_resolution.unwrap_or(DEFAULT_FIELD_RESOLUTION);
        let map = Map::with_solid(
            name,
            sha256_hex(text.as_bytes()),
            doc.bounds,
            doc.solid,
            resolution,
        );
        if !map.field.has_free_centre() {
            return Err(MapError::Invalid {
                file: source.to_owned(),
                field: "obstacles".to_owned(),
                message: format!(
                    "leave no free space inside `bounds` (no free point on the {:?} m field grid)",
                    map.field.cell()
                ),
            });
        }
        Ok(map)
    }

    /// How many cells a shapes map's grid has, from its text alone (before
    /// its field is computed): the bounds' area over the field resolution
    /// squared. A budget check, so that a few bytes describing a huge site
    /// are refused before any work.
    pub fn shapes_cells(source: &str, text: &str) -> Result<f64, MapError> {
        let doc = shapes::parse(source, text)?;
        let r = doc.field_resolution.unwrap_or(DEFAULT_FIELD_RESOLUTION);
        let [lo, hi] = doc.bounds;
        Ok((hi[0] - lo[0]) * (hi[1] - lo[1]) / (r * r))
    }

    /// How many cells the map's grid has: a ROS map's pixels; for a shapes
    /// map, [`Map::shapes_cells`] of `text`, the YAML it was read from.
    pub fn grid_cells(&self, text: &str) -> Result<f64, MapError> {
        match &self.grid {
            Some(grid) => Ok(grid.width as f64 * grid.height as f64),
            None => Map::shapes_cells(&self.name, text),
        }
    }

    /// Parses the ROS map_server format (see the [module doc](self)) from the
    /// YAML text and the bytes of the image it names. `source` is the file
    /// name used in error messages, and the map's name.
    pub fn from_ros(source: &str, yaml_text: &str, image_bytes: &[u8]) -> Result<Map, MapError> {
        let grid = ros::parse(source, yaml_text, image_bytes)?;
        let mut hasher = Sha256::new();
        hasher.update((yaml_text.len() as u64).to_le_bytes());
        hasher.update(yaml_text);
        hasher.update(image_bytes);
        let version = format!("{:x}", hasher.finalize());
        Ok(Map::with_grid(default_name(source), version, grid))
    }

    /// A synthetic map for benchmarks: a `size` × `size` m square (corner at
    /// the origin) with `obstacles` axis-aligned boxes and discs placed by a
    /// seeded RNG, so the same arguments give the same map on any machine.
    /// Obstacle sizes scale with the mean spacing `size / √obstacles`, and
    /// they cover at most about an eighth of the square. The field has the
    /// default resolution, coarsened to 4 M cells (0.05 m at 100 m).
    ///
    /// # Panics
    ///
    /// If `size` is not a positive finite number of at most 10⁶ m.
    pub fn synthetic(size: f64, obstacles: usize, seed: u64) -> Map {
        assert!(
            size.is_finite() && size > 0.0 && size <= 1e6,
            "synthetic map size must be in (0, 1e6] m, got {size}"
        );
        let description = synthetic::description(size, obstacles, seed);
        Map::with_solid(
            format!("synthetic-{size}m-{obstacles}-{seed}"),
            sha256_hex(description.as_bytes()),
            [[0.0, 0.0], [size, size]],
            synthetic::solid(size, obstacles, seed),
            DEFAULT_FIELD_RESOLUTION,
        )
    }

    /// A map of shapes; computes the field from parry's nearest-shape
    /// queries, each pruned by the clearance bound from the previous centre.
    fn with_solid(
        name: String,
        version: String,
        bounds: [[f64; 2]; 2],
        solid: Solid,
        resolution: f64,
    ) -> Map {
        let obstacles = Obstacles::new(solid.parts);
        let field = Field::from_exact(Tiling::fit(bounds, resolution), |c, upper| {
            let limit = bounds_clearance(&bounds, c).min(upper);
            obstacles.distance_within(c, limit).unwrap_or(limit)
        });
        Map {
            name,
            version,
            bounds,
            obstacles,
            grid: None,
            outlines: solid.outlines,
            field,
        }
    }

    /// A map of an occupancy grid; the field is its distance transform.
    fn with_grid(name: String, version: String, grid: Grid) -> Map {
        let blocked: Vec<bool> = grid.cells.iter().map(|&c| c != Cell::Free).collect();
        let mut metres = edt::distance_to_blocked(&edt::Blocked {
            width: grid.width,
            height: grid.height,
            cells: &blocked,
        });
        metres.iter_mut().for_each(|d| *d *= grid.resolution);
        let tiling = Tiling {
            min: grid.origin,
            cells: [grid.width, grid.height],
            cell: [grid.resolution; 2],
        };
        let rects = grid.blocked_rectangles();
        let corners: Vec<[[f64; 2]; 2]> = rects.iter().map(|&r| grid.rect_corners(r)).collect();
        let parts = corners
            .iter()
            .map(|[lo, hi]| {
                let pose = Pose::translation(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]));
                (
                    pose,
                    SharedShape::cuboid(0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1])),
                )
            })
            .collect();
        Map {
            name,
            version,
            bounds: grid.bounds(),
            obstacles: Obstacles::new(parts),
            outlines: corners
                .iter()
                .map(|[lo, hi]| geometry::box_outline(*lo, *hi))
                .collect(),
            grid: Some(grid),
            field: Field::from_distances(tiling, &metres),
        }
    }

    /// The map's name: the `name` field of a shapes file, else the file's
    /// stem (`lab` for `maps/lab.yaml`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// [min, max] corners of the map (m, world frame).
    pub fn bounds(&self) -> [[f64; 2]; 2] {
        self.bounds
    }

    /// Stable content hash (hex SHA-256 of the source bytes, or of a
    /// canonical description for synthetic maps; see the [module doc](self)).
    pub fn version(&self) -> &str {
        &self.version
    }

    /// A lower bound on the distance from `p` to the nearest non-free point
    /// (obstacle, unknown or occupied cell, or outside the bounds), read from
    /// the precomputed field in O(1): never above [`Map::exact_clearance`],
    /// never more than the diagonal of [`Map::field_cell`] below it, and
    /// ≤ 0 wherever `p` is not free. Outside the bounds it is negative (−∞
    /// for a non-finite `p`).
    #[inline]
    pub fn clearance(&self, p: [f64; 2]) -> f64 {
        self.field.lookup(p)
    }

    /// The exact distance from `p` to the nearest obstacle (or non-free
    /// cell) or the bounds' edge, from parry shapes: slower than
    /// [`Map::clearance`], for tests and independent checks. It is 0 in an
    /// obstacle and negative outside the bounds (minus the overshoot along
    /// the worse axis; −∞ for a non-finite `p`).
    pub fn exact_clearance(&self, p: [f64; 2]) -> f64 {
        if !(p[0].is_finite() && p[1].is_finite()) {
            return f64::NEG_INFINITY;
        }
        let to_bounds = bounds_clearance(&self.bounds, p);
        if to_bounds <= 0.0 {
            return to_bounds;
        }
        self.obstacles.distance_within(p, to_bounds).unwrap_or(to_bounds)
    }

    /// Exact: `p` strictly inside the bounds and in no obstacle; for ROS maps,
    /// in a free cell (cells are half-open, so the lower and left edges of a
    /// free cell are free).
    pub fn is_free(&self, p: [f64; 2]) -> bool {
        match &self.grid {
            Some(grid) => grid.cell_at(p) == Some(Cell::Free),
            None => bounds_clearance(&self.bounds, p) > 0.0 && !self.obstacles.contains(p),
        }
    }

    /// A hex SHA-256 of the map's geometry alone: its bounds, its obstacle
    /// outlines and its clearance field (tiling and every cell's value,
    /// which for a ROS map determines its grid). Two maps with the same
    /// geometry place the same library, with the same node ids, whatever
    /// their names, comments or key order: a map put that changes only
    /// those need not disturb a running task. [`Map::version`] changes with
    /// every byte of the file instead.
    pub fn geometry(&self) -> String {
        let mut h = Sha256::new();
        for v in self.bounds.iter().flatten() {
            h.update(v.to_le_bytes());
        }
        for outline in &self.outlines {
            h.update((outline.len() as u64).to_le_bytes());
            for v in outline.iter().flatten() {
                h.update(v.to_le_bytes());
            }
        }
        self.field.hash_into(&mut h);
        format!("{:x}", h.finalize())
    }

    /// Obstacle outlines as closed polygons (last vertex joins the first) in
    /// world metres, counter-clockwise, for drawing. Circles are 64-gons; a
    /// ROS map's non-free cells come merged into rectangles.
    pub fn obstacle_outlines(&self) -> Vec<Vec<[f64; 2]>> {
        self.outlines.clone()
    }

    /// The clearance field's cell size (m) along x and y: [`Map::clearance`]
    /// is within this cell's diagonal of [`Map::exact_clearance`].
    pub fn field_cell(&self) -> [f64; 2] {
        self.field.cell()
    }
}

impl fmt::Debug for Map {
    /// A summary: the field and the obstacles are far too large to print.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Map")
            .field("name", &self.name)
            .field("version", &self.version)
            .field("bounds", &self.bounds)
            .field("obstacle_parts", &self.obstacles.parts())
            .field("field_cell", &self.field.cell())
            .finish_non_exhaustive()
    }
}

fn default_name(source: &str) -> String {
    Path::new(source)
        .file_stem()
        .map_or_else(|| "map".to_owned(), |s| s.to_string_lossy().into_owned())
}

fn sha256_hex(bytes: &[u8]) -> String {
    format!("{:x}", Sha256::digest(bytes))
}

#[cfg(test)]
mod tests;
