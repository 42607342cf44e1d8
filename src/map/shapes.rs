//! gracenav's shapes format (documented in the [module doc](super)): parsing,
//! validation, and the parry shapes of boxes, circles and polygons.

use parry2d_f64::math::{Pose, Vector};
use parry2d_f64::shape::{SharedShape, TriMesh};
use serde::Deserialize;

use super::{geometry, yaml, MapError};

/// Coordinates beyond this (m) are refused: nothing the robot drives is
/// 1000 km across, and it keeps cell counts and products finite.
const MAX_COORDINATE: f64 = 1e6;
/// A polygon's simplicity check and triangulation are quadratic in its points.
const MAX_POLYGON_POINTS: usize = 1000;
/// Vertices of the polygon that draws a circle.
const CIRCLE_OUTLINE_POINTS: usize = 64;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Document {
    name: Option<String>,
    bounds: Bounds,
    #[serde(default)]
    obstacles: Vec<Obstacle>,
    field_resolution: Option<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Bounds {
    min: [f64; 2],
    max: [f64; 2],
}

#[derive(Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
enum Obstacle {
    Box {
        center: [f64; 2],
        half_extents: [f64; 2],
    },
    Circle {
        center: [f64; 2],
        radius: f64,
    },
    Polygon {
        points: Vec<[f64; 2]>,
    },
}

/// A validated shapes document.
pub(crate) struct Shapes {
    pub(crate) name: Option<String>,
    pub(crate) bounds: [[f64; 2]; 2],
    pub(crate) field_resolution: Option<f64>,
    pub(crate) solid: Solid,
}

/// Obstacles as parry parts, with the outlines that draw them.
#[derive(Default)]
pub(crate) struct Solid {
    pub(crate) parts: Vec<(Pose, SharedShape)>,
    pub(crate) outlines: Vec<Vec<[f64; 2]>>,
}

impl Solid {
    /// Adds an axis-aligned box.
    pub(crate) fn add_box(&mut self, center: [f64; 2], half_extents: [f64; 2]) {
        self.parts.push((
            Pose::translation(center[0], center[1]),
            SharedShape::cuboid(half_extents[0], half_extents[1]),
        ));
        let corner = |s: f64| [center[0] + s * half_extents[0], center[1] + s * half_extents[1]];
        self.outlines
            .push(geometry::box_outline(corner(-1.0), corner(1.0)));
    }

    /// Adds a disc.
    pub(crate) fn add_circle(&mut self, center: [f64; 2], radius: f64) {
        self.parts
            .push((Pose::translation(center[0], center[1]), SharedShape::ball(radius)));
        let vertex = |k: usize| {
            let a = std::f64::consts::TAU * k as f64 / CIRCLE_OUTLINE_POINTS as f64;
            [center[0] + radius * a.cos(), center[1] + radius * a.sin()]
        };
        self.outlines
            .push((0..CIRCLE_OUTLINE_POINTS).map(vertex).collect());
    }

    /// Adds a simple polygon, counter-clockwise without collinear vertices,
    /// as triangles: parry's compound takes convex parts only.
    fn add_polygon(&mut self, points: Vec<[f64; 2]>) -> Option<()> {
        let vertices = points.iter().map(|p| Vector::new(p[0], p[1])).collect();
        let mesh = TriMesh::from_polygon(vertices)?;
        self.parts
            .extend(mesh.triangles().map(|t| (Pose::IDENTITY, SharedShape::new(t))));
        self.outlines.push(points);
        Some(())
    }
}

/// Parses and validates a shapes document.
pub(crate) fn parse(file: &str, text: &str) -> Result<Shapes, MapError> {
    let doc: Document = yaml::parse(file, text)?;
    let invalid = |field: &str, message: String| MapError::Invalid {
        file: file.to_owned(),
        field: field.to_owned(),
        message,
    };
    if let Some(name) = &doc.name {
        // A map's name travels in replies and log lines, so it follows the
        // protocol's id rule, length included.
        gracenav_proto::MapName::new(name.as_str()).map_err(|e| invalid("name", e.to_string()))?;
    }
    let bounds = [doc.bounds.min, doc.bounds.max];
    for (key, corner) in ["bounds.min", "bounds.max"].into_iter().zip(bounds) {
        check_point(corner).map_err(|m| invalid(key, m))?;
    }
    if !(bounds[0][0] < bounds[1][0] && bounds[0][1] < bounds[1][1]) {
        return Err(invalid(
            "bounds",
            format!(
                "`min` must be below `max` on both axes (got min {:?}, max {:?})",
                bounds[0], bounds[1]
            ),
        ));
    }
    if let Some(r) = doc.field_resolution {
        if !(r.is_finite() && r > 0.0) {
            return Err(invalid(
                "field_resolution",
                format!("must be a positive number of metres (got {r})"),
            ));
        }
    }
    let mut solid = Solid::default();
    for (n, obstacle) in doc.obstacles.into_iter().enumerate() {
        add(&mut solid, obstacle).map_err(|(key, m)| invalid(&format!("obstacles[{n}].{key}"), m))?;
    }
    Ok(Shapes {
        name: doc.name,
        bounds,
        field_resolution: doc.field_resolution,
        solid,
    })
}

/// Validates one obstacle and adds it; an error says which of its fields
/// (`kind.field`) is wrong.
fn add(solid: &mut Solid, obstacle: Obstacle) -> Result<(), (&'static str, String)> {
    match obstacle {
        Obstacle::Box { center, half_extents } => {
            check_point(center).map_err(|m| ("box.center", m))?;
            check_positive(half_extents).map_err(|m| ("box.half_extents", m))?;
            solid.add_box(center, half_extents);
        }
        Obstacle::Circle { center, radius } => {
            check_point(center).map_err(|m| ("circle.center", m))?;
            check_positive([radius]).map_err(|m| ("circle.radius", m))?;
            solid.add_circle(center, radius);
        }
        Obstacle::Polygon { points } => {
            let points = polygon(points).map_err(|m| ("polygon.points", m))?;
            solid
                .add_polygon(points)
                .ok_or(("polygon.points", "could not be triangulated".to_owned()))?;
        }
    }
    Ok(())
}

fn check_point(p: [f64; 2]) -> Result<(), String> {
    if p.iter().all(|v| v.is_finite() && v.abs() <= MAX_COORDINATE) {
        Ok(())
    } else {
        Err(format!(
            "must be finite coordinates within ±{MAX_COORDINATE} m (got {p:?})"
        ))
    }
}

fn check_positive<const N: usize>(v: [f64; N]) -> Result<(), String> {
    if v.iter()
        .all(|x| x.is_finite() && *x > 0.0 && *x <= MAX_COORDINATE)
    {
        Ok(())
    } else {
        let got = if N == 1 {
            format!("{}", v[0])
        } else {
            format!("{v:?}")
        };
        Err(format!("must be a positive number of metres (got {got})"))
    }
}

/// Validates a polygon's points and puts them in the form the triangulation
/// needs: counter-clockwise, no repeated or collinear vertices.
fn polygon(points: Vec<[f64; 2]>) -> Result<Vec<[f64; 2]>, String> {
    if points.len() < 3 || points.len() > MAX_POLYGON_POINTS {
        return Err(format!(
            "needs 3 to {MAX_POLYGON_POINTS} points (got {})",
            points.len()
        ));
    }
    for p in &points {
        check_point(*p)?;
    }
    let mut ring = drop_straight_vertices(points);
    if ring.len() < 3 {
        return Err("encloses no area".to_owned());
    }
    if !is_simple(&ring) {
        return Err("must be a simple polygon: its edges cross, touch or double back".to_owned());
    }
    if signed_area(&ring) == 0.0 {
        return Err("encloses no area".to_owned());
    }
    if signed_area(&ring) < 0.0 {
        ring.reverse();
    }
    Ok(ring)
}

/// Removes repeated points and vertices where the outline goes straight on,
/// which change nothing but would stall ear clipping.
fn drop_straight_vertices(mut ring: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    let mut changed = true;
    while changed && ring.len() >= 3 {
        changed = false;
        let n = ring.len();
        if let Some(k) = (0..n).find(|&k| {
            let (a, b, c) = (ring[(k + n - 1) % n], ring[k], ring[(k + 1) % n]);
            let (u, v) = (sub(b, a), sub(c, b));
            b == a || (cross(u, v) == 0.0 && dot(u, v) > 0.0)
        }) {
            ring.remove(k);
            changed = true;
        }
    }
    ring
}

/// Whether no two non-adjacent edges meet and no two adjacent edges overlap.
fn is_simple(ring: &[[f64; 2]]) -> bool {
    let n = ring.len();
    let edge = |k: usize| (ring[k], ring[(k + 1) % n]);
    (0..n).all(|i| {
        let (a, b) = edge(i);
        let (_, c) = edge((i + 1) % n);
        let doubles_back = cross(sub(b, a), sub(c, b)) == 0.0;
        !doubles_back
            && (i + 2..n)
                .filter(|&j| !(i == 0 && j == n - 1))
                .all(|j| !segments_meet(edge(i), edge(j)))
    })
}

/// Whether two closed segments share a point.
fn segments_meet((a, b): ([f64; 2], [f64; 2]), (c, d): ([f64; 2], [f64; 2])) -> bool {
    let side = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| cross(sub(q, p), sub(r, p));
    let (d1, d2) = (side(c, d, a), side(c, d, b));
    let (d3, d4) = (side(a, b, c), side(a, b, d));
    let within = |p: [f64; 2], q: [f64; 2], r: [f64; 2]| {
        (0..2).all(|k| p[k].min(q[k]) <= r[k] && r[k] <= p[k].max(q[k]))
    };
    (d1 * d2 < 0.0 && d3 * d4 < 0.0)
        || (d1 == 0.0 && within(c, d, a))
        || (d2 == 0.0 && within(c, d, b))
        || (d3 == 0.0 && within(a, b, c))
        || (d4 == 0.0 && within(a, b, d))
}

fn signed_area(ring: &[[f64; 2]]) -> f64 {
    let n = ring.len();
    0.5 * (0..n).map(|k| cross(ring[k], ring[(k + 1) % n])).sum::<f64>()
}

fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

fn cross(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[1] - a[1] * b[0]
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_is_made_counter_clockwise_without_straight_vertices() {
        let square_cw = vec![
            [0.0, 0.0],
            [0.0, 1.0],
            [1.0, 1.0],
            [1.0, 0.5],
            [1.0, 0.0],
            [0.0, 0.0],
        ];
        let ring = polygon(square_cw).unwrap();
        assert_eq!(ring.len(), 4);
        assert!(signed_area(&ring) > 0.0);
    }

    #[test]
    fn polygon_that_crosses_itself_is_refused() {
        let bow_tie = vec![[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]];
        assert!(polygon(bow_tie).unwrap_err().contains("simple"));
        let spike = vec![[0.0, 0.0], [2.0, 0.0], [1.0, 0.0], [1.0, 1.0]];
        assert!(polygon(spike).is_err());
    }

    #[test]
    fn collinear_points_enclose_no_area() {
        let line = vec![[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]];
        assert!(polygon(line).unwrap_err().contains("no area"));
    }
}
