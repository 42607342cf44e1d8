//! The ROS map_server format (documented in the [module doc](super)): the
//! YAML keys, the PGM image and the pixel rule, into a grid of cells.

use std::fmt;
use std::io::Cursor;

use image::{DynamicImage, ImageFormat, ImageReader, Limits};
use serde::de::{self, Deserializer, Unexpected, Visitor};
use serde::Deserialize;

use gracenav_proto::{clip_message, Echo};

use super::{yaml, MapError};

/// Largest image accepted, in pixels (4096 × 4096): building the map takes
/// about 30 bytes a pixel, the distance transform's half-cell lattice most.
pub(crate) const MAX_GRID_CELLS: usize = 1 << 24;
/// Bounds on `resolution` and `origin` (m) that keep every world coordinate
/// of a map within ±1.5 × 10⁶ m, like the shapes format's.
const MAX_RESOLUTION: f64 = 100.0;
const MAX_COORDINATE: f64 = 1e6;

#[derive(Deserialize)]
struct Document {
    image: String,
    resolution: f64,
    origin: [f64; 3],
    #[serde(deserialize_with = "zero_or_one")]
    negate: bool,
    occupied_thresh: f64,
    free_thresh: f64,
    #[serde(default)]
    mode: Mode,
}

#[derive(Clone, Copy, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Mode {
    #[default]
    Trinary,
    Scale,
    Raw,
}

/// The `image` key alone, which [`Map::load`](super::Map::load) needs before
/// it can read the image.
#[derive(Deserialize)]
struct ImageKey {
    image: String,
}

/// What a cell of an occupancy grid holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Cell {
    Free,
    Occupied,
    Unknown,
}

/// The pixel rule's parameters.
#[derive(Clone, Copy)]
struct Rule {
    negate: bool,
    occupied_thresh: f64,
    free_thresh: f64,
}

impl Rule {
    /// ROS's rule: occupancy p = (max − v) / max (v / max with `negate`);
    /// occupied if p > occupied_thresh, free if p < free_thresh, unknown
    /// otherwise. Both comparisons are strict, as in ROS 1's map_server and
    /// ROS 2's nav2_map_server (`occupied_thresh < occ`, `occ < free_thresh`).
    fn classify(self, value: u16, max: u16) -> Cell {
        let level = if self.negate { value } else { max - value };
        let p = f64::from(level) / f64::from(max);
        if p > self.occupied_thresh {
            Cell::Occupied
        } else if p < self.free_thresh {
            Cell::Free
        } else {
            Cell::Unknown
        }
    }
}

/// An occupancy grid in the world frame.
#[derive(Clone)]
pub(crate) struct Grid {
    pub(crate) width: usize,
    pub(crate) height: usize,
    /// World position of the bottom-left corner of the bottom-left cell.
    pub(crate) origin: [f64; 2],
    pub(crate) resolution: f64,
    /// Row-major, row 0 at the bottom (the image's last row).
    pub(crate) cells: Vec<Cell>,
}

/// A rectangle of whole cells: columns `x0..x1`, rows `y0..y1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Rect {
    pub(crate) x0: usize,
    pub(crate) x1: usize,
    pub(crate) y0: usize,
    pub(crate) y1: usize,
}

impl Grid {
    /// The cell holding `p`; cells are half-open, `[i r, (i + 1) r)`.
    pub(crate) fn cell_at(&self, p: [f64; 2]) -> Option<Cell> {
        let fx = (p[0] - self.origin[0]) / self.resolution;
        let fy = (p[1] - self.origin[1]) / self.resolution;
        let inside = fx >= 0.0 && fy >= 0.0 && fx < self.width as f64 && fy < self.height as f64;
        inside.then(|| self.cells[fy as usize * self.width + fx as usize])
    }

    /// [min, max] corners in the world frame.
    pub(crate) fn bounds(&self) -> [[f64; 2]; 2] {
        let extent = |n: usize, o: f64| o + n as f64 * self.resolution;
        [
            self.origin,
            [
                extent(self.width, self.origin[0]),
                extent(self.height, self.origin[1]),
            ],
        ]
    }

    /// The non-free cells merged into rectangles: runs along each row, then
    /// runs spanning the same columns in consecutive rows. Not minimal, but
    /// walls and unknown margins collapse to a few rectangles each.
    pub(crate) fn blocked_rectangles(&self) -> Vec<Rect> {
        let mut rects: Vec<Rect> = Vec::new();
        let mut open = std::collections::HashMap::new();
        for (y, row) in self.cells.chunks_exact(self.width).enumerate() {
            let mut still_open = std::collections::HashMap::new();
            for (x0, x1) in runs(row) {
                let k = match open.remove(&(x0, x1)) {
                    Some(k) => {
                        let r: &mut Rect = &mut rects[k];
                        r.y1 = y + 1;
                        k
                    }
                    None => {
                        rects.push(Rect {
                            x0,
                            x1,
                            y0: y,
                            y1: y + 1,
                        });
                        rects.len() - 1
                    }
                };
                still_open.insert((x0, x1), k);
            }
            open = still_open;
        }
        rects
    }

    /// World [min, max] corners of a rectangle of cells.
    pub(crate) fn rect_corners(&self, r: Rect) -> [[f64; 2]; 2] {
        let at = |i: usize, o: f64| o + i as f64 * self.resolution;
        [
            [at(r.x0, self.origin[0]), at(r.y0, self.origin[1])],
            [at(r.x1, self.origin[0]), at(r.y1, self.origin[1])],
        ]
    }
}

/// Column ranges of the non-free runs of a row.
fn runs(row: &[Cell]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut start = None;
    for (x, cell) in row.iter().chain([&Cell::Free]).enumerate() {
        match (start, *cell == Cell::Free) {
            (None, false) => start = Some(x),
            (Some(s), true) => {
                out.push((s, x));
                start = None;
            }
            _ => {}
        }
    }
    out
}

/// The value of `image:`, for finding the image next to the YAML file.
pub(crate) fn image_name(file: &str, text: &str) -> Result<String, MapError> {
    Ok(yaml::parse::<ImageKey>(file, text)?.image)
}

/// Parses the YAML, decodes the image and applies the pixel rule.
pub(crate) fn parse(file: &str, text: &str, image_bytes: &[u8]) -> Result<Grid, MapError> {
    let doc: Document = yaml::parse(file, text)?;
    let invalid = |field: &str, message: String| MapError::Invalid {
        file: file.to_owned(),
        field: field.to_owned(),
        message,
    };
    let rule = validate(&doc).map_err(|(field, m)| invalid(field, m))?;
    let (width, height, pixels, max) =
        decode(image_bytes).map_err(|m| invalid("image", format!("{} {m}", Echo(&doc.image))))?;
    // Image row 0 is the top of the map; grid row 0 is the bottom.
    let cells: Vec<Cell> = pixels
        .chunks_exact(width)
        .rev()
        .flatten()
        .map(|&v| rule.classify(v, max))
        .collect();
    if !cells.contains(&Cell::Free) {
        return Err(invalid(
            "image",
            format!(
                "{} has no free cell (free_thresh {}, negate {}): there is nowhere to go",
                Echo(&doc.image),
                doc.free_thresh,
                u8::from(doc.negate)
            ),
        ));
    }
    Ok(Grid {
        width,
        height,
        origin: [doc.origin[0], doc.origin[1]],
        resolution: doc.resolution,
        cells,
    })
}

/// Checks every field but the image; an error names the field.
fn validate(doc: &Document) -> Result<Rule, (&'static str, String)> {
    if doc.image.is_empty() {
        return Err(("image", "must name the image file".to_owned()));
    }
    let r = doc.resolution;
    if !(r.is_finite() && r > 0.0) {
        return Err(("resolution", format!("must be a positive number (got {r})")));
    }
    if r > MAX_RESOLUTION {
        return Err((
            "resolution",
            format!("must be at most {MAX_RESOLUTION} m per pixel (got {r})"),
        ));
    }
    let [x, y, yaw] = doc.origin;
    if ![x, y, yaw]
        .iter()
        .all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE)
    {
        return Err((
            "origin",
            format!(
                "must be finite numbers within ±{MAX_COORDINATE} m (got {:?})",
                doc.origin
            ),
        ));
    }
    if yaw != 0.0 {
        return Err((
            "origin",
            format!("yaw must be 0: rotated maps are not supported (got {yaw})"),
        ));
    }
    for (field, t) in [
        ("occupied_thresh", doc.occupied_thresh),
        ("free_thresh", doc.free_thresh),
    ] {
        if !(0.0..=1.0).contains(&t) {
            return Err((field, format!("must be in [0, 1] (got {t})")));
        }
    }
    if doc.free_thresh >= doc.occupied_thresh {
        return Err((
            "free_thresh",
            format!(
                "must be below occupied_thresh (got free_thresh {}, occupied_thresh {})",
                doc.free_thresh, doc.occupied_thresh
            ),
        ));
    }
    if let Mode::Raw = doc.mode {
        return Err(("mode", "`raw` is not supported (use trinary or scale)".to_owned()));
    }
    Ok(Rule {
        negate: doc.negate,
        occupied_thresh: doc.occupied_thresh,
        free_thresh: doc.free_thresh,
    })
}

/// Decodes a grayscale PNM (PGM, or PBM): width, height, samples row-major
/// from the top, and the sample maximum the decoder scaled them to.
fn decode(bytes: &[u8]) -> Result<(usize, usize, Vec<u16>, u16), String> {
    if !(bytes.len() >= 2 && bytes[0] == b'P' && (b'1'..=b'7').contains(&bytes[1])) {
        return Err("is not a PGM image: no `P2`/`P5` magic number at its start".to_owned());
    }
    let unreadable = |e: image::ImageError| {
        format!(
            "is not a readable PGM image ({}): check that the header (magic number, width, height, maxval from 1 to 65535) matches the pixel data that follows it",
            clip_message(&e.to_string())
        )
    };
    let reader = || {
        let mut reader = ImageReader::with_format(Cursor::new(bytes), ImageFormat::Pnm);
        let mut limits = Limits::default();
        limits.max_alloc = Some(2 * MAX_GRID_CELLS as u64);
        reader.limits(limits);
        reader
    };
    // The header alone first: its size decides what decoding allocates.
    let (w, h) = reader().into_dimensions().map_err(unreadable)?;
    check_size(w, h)?;
    let image = reader().decode().map_err(unreadable)?;
    if (image.width(), image.height()) != (w, h) {
        return Err(format!(
            "decodes to {} × {} pixels where its header says {w} × {h}",
            image.width(),
            image.height()
        ));
    }
    let (width, height) = (w as usize, h as usize);
    let (samples, max) = match image {
        DynamicImage::ImageLuma8(img) => (img.into_raw().into_iter().map(u16::from).collect(), 255),
        DynamicImage::ImageLuma16(img) => (img.into_raw(), u16::MAX),
        other => {
            return Err(format!(
                "is a {:?} image; only grayscale PGM (or PBM) without alpha is supported",
                other.color()
            ))
        }
    };
    Ok((width, height, samples, max))
}

/// A PGM header's size, before anything is allocated for the pixels: at
/// least one pixel, at most [`MAX_GRID_CELLS`].
fn check_size(width: u32, height: u32) -> Result<(), String> {
    if width == 0 || height == 0 {
        return Err(format!(
            "is {width} × {height} pixels: a map image needs at least one pixel (a positive width and height in its header)"
        ));
    }
    let pixels = u64::from(width) * u64::from(height);
    if pixels > MAX_GRID_CELLS as u64 {
        return Err(format!(
            "is {width} × {height} pixels, more than the {MAX_GRID_CELLS} (4096 × 4096) supported: crop the map or save it at a coarser resolution"
        ));
    }
    Ok(())
}

/// ROS files write `negate` as 0 or 1; YAML booleans are accepted too.
fn zero_or_one<'de, D: Deserializer<'de>>(d: D) -> Result<bool, D::Error> {
    struct Flag;
    impl Visitor<'_> for Flag {
        type Value = bool;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("0 or 1")
        }
        fn visit_bool<E: de::Error>(self, v: bool) -> Result<bool, E> {
            Ok(v)
        }
        fn visit_u64<E: de::Error>(self, v: u64) -> Result<bool, E> {
            match v {
                0 => Ok(false),
                1 => Ok(true),
                _ => Err(E::invalid_value(Unexpected::Unsigned(v), &self)),
            }
        }
        fn visit_i64<E: de::Error>(self, v: i64) -> Result<bool, E> {
            u64::try_from(v)
                .map_err(|_| E::invalid_value(Unexpected::Signed(v), &self))
                .and_then(|v| self.visit_u64(v))
        }
    }
    d.deserialize_any(Flag)
}

#[cfg(test)]
mod tests {
    use super::*;

    const YAML: &str = "image: tiny.pgm\nresolution: 0.5\norigin: [-1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

    /// 4 × 3 pixels, row 0 at the top. p = (255 − v) / 255: 254 → 0.004
    /// (free), 0 → 1 (occupied), 205 → 0.196 (unknown: 0.19608 is not below
    /// 0.196), 89 → 0.651 (occupied), 90 → 0.647 (unknown), 205 … .
    fn tiny_pgm() -> Vec<u8> {
        let mut bytes = b"P5\n4 3\n255\n".to_vec();
        bytes.extend_from_slice(&[
            0, 254, 254, 254, // top row
            254, 205, 89, 254, //
            90, 254, 254, 205, // bottom row
        ]);
        bytes
    }

    #[test]
    fn pixel_rule_thresholds_are_strict() {
        let rule = Rule {
            negate: false,
            occupied_thresh: 0.6,
            free_thresh: 0.2,
        };
        // p = 153/255 = 0.6 exactly is not occupied; p = 51/255 = 0.2 is not free.
        assert_eq!(rule.classify(102, 255), Cell::Unknown);
        assert_eq!(rule.classify(101, 255), Cell::Occupied);
        assert_eq!(rule.classify(204, 255), Cell::Unknown);
        assert_eq!(rule.classify(205, 255), Cell::Free);
        let negated = Rule { negate: true, ..rule };
        assert_eq!(negated.classify(255, 255), Cell::Occupied);
        assert_eq!(negated.classify(0, 255), Cell::Free);
    }

    #[test]
    fn tiny_pgm_cells_are_classified_with_row_zero_at_the_top() {
        let grid = parse("tiny.yaml", YAML, &tiny_pgm()).unwrap();
        assert_eq!((grid.width, grid.height), (4, 3));
        use Cell::{Free as F, Occupied as O, Unknown as U};
        #[rustfmt::skip]
        let expected = [
            U, F, F, U, // bottom row first: the image's last row
            F, U, O, F,
            O, F, F, F, // the image's first row is the top of the map
        ];
        assert_eq!(grid.cells, expected);
        // origin is the bottom-left corner of the bottom-left pixel.
        assert_eq!(grid.bounds(), [[-1.0, 2.0], [1.0, 3.5]]);
        assert_eq!(grid.cell_at([-0.75, 2.25]), Some(U));
        assert_eq!(grid.cell_at([-0.75, 3.25]), Some(O));
        assert_eq!(grid.cell_at([0.25, 2.75]), Some(O));
        assert_eq!(grid.cell_at([-1.01, 2.25]), None);
    }

    #[test]
    fn blocked_rectangles_cover_exactly_the_non_free_cells() {
        let grid = parse("tiny.yaml", YAML, &tiny_pgm()).unwrap();
        let mut covered = vec![0; grid.cells.len()];
        for r in grid.blocked_rectangles() {
            for y in r.y0..r.y1 {
                for x in r.x0..r.x1 {
                    covered[y * grid.width + x] += 1;
                }
            }
        }
        for (cell, count) in grid.cells.iter().zip(covered) {
            assert_eq!(count, usize::from(*cell != Cell::Free));
        }
    }

    /// The message of the error `image` gives with [`YAML`].
    fn refusal(image: &[u8]) -> String {
        match parse("tiny.yaml", YAML, image) {
            Err(e @ MapError::Invalid { .. }) => e.to_string(),
            Err(e) => panic!("not an invalid-field error: {e}"),
            Ok(grid) => panic!("accepted as {} × {}", grid.width, grid.height),
        }
    }

    #[test]
    fn an_empty_image_is_refused_not_a_panic() {
        // A 0 × 0 PGM once reached `chunks_exact(0)`, which panics.
        for image in [
            &b"P5\n0 0\n255\n"[..],
            b"P5\n0 3\n255\n",
            b"P5\n4 0\n255\n",
            b"P2\n0 0\n255\n",
        ] {
            let m = refusal(image);
            assert!(m.contains("needs at least one pixel"), "{m}");
            assert!(m.starts_with("tiny.yaml: field `image`: \"tiny.pgm\""), "{m}");
        }
    }

    #[test]
    fn malformed_pgm_headers_and_data_are_refused() {
        let mut short = tiny_pgm();
        short.truncate(short.len() - 1);
        let mut long_header = b"P5\n5 3\n255\n".to_vec();
        long_header.extend_from_slice(&tiny_pgm()[11..]);
        for (what, image, says) in [
            ("truncated data", short, "not a readable PGM image"),
            (
                "a header larger than the data",
                long_header,
                "not a readable PGM image",
            ),
            ("maxval 0", b"P5\n1 1\n0\n\x00".to_vec(), "MAXVAL is zero"),
            (
                "maxval over 65535",
                b"P5\n1 1\n65536\n\x00\x00".to_vec(),
                "MAXVAL exceeds",
            ),
            ("no maxval", b"P5\n1 1\n".to_vec(), "not a readable PGM image"),
            (
                "a non-number size",
                b"P5\nx 1\n255\n\x00".to_vec(),
                "not a readable PGM image",
            ),
            ("an empty file", Vec::new(), "no `P2`/`P5` magic"),
            ("a PNG", b"\x89PNG\r\n".to_vec(), "no `P2`/`P5` magic"),
            ("colour", b"P6\n1 1\n255\n\x00\x00\x00".to_vec(), "only grayscale"),
        ] {
            let m = refusal(&image);
            assert!(m.contains(says), "{what}: {m}");
            assert!(m.len() < 600, "{what}: {} bytes", m.len());
        }
    }

    #[test]
    fn huge_declared_dimensions_are_refused_before_allocating() {
        for header in [
            "P5\n4097 4097\n255\n",
            "P5\n4294967295 4294967295\n255\n",
            "P2\n16777217 1\n255\n",
        ] {
            let m = refusal(header.as_bytes());
            assert!(
                m.contains("more than the 16777216 (4096 × 4096) supported"),
                "{header:?}: {m}"
            );
        }
        // The largest size accepted gets past the size check to the data.
        let m = refusal(b"P5\n4096 4096\n255\n");
        assert!(m.contains("not a readable PGM image"), "{m}");
    }

    #[test]
    fn a_huge_image_name_is_echoed_short() {
        let yaml = YAML.replace("tiny.pgm", &"p".repeat(1 << 20));
        let e = parse("tiny.yaml", &yaml, b"P5\n0 0\n255\n")
            .err()
            .unwrap()
            .to_string();
        assert!(e.len() < 400, "{} bytes: {}", e.len(), &e[..200]);
        assert!(e.contains("… (1048576 bytes)"), "{e}");
    }
}
