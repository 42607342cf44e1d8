//! Obstacles as parry shapes in world metres, for exact point queries: one
//! [`Compound`] whose bounding volume hierarchy finds the nearest part in
//! about log(n) steps, so the same code serves a lab with two obstacles and
//! a warehouse grid merged into thousands of rectangles.

use parry2d_f64::math::{Pose, Vector};
use parry2d_f64::query::PointQuery;
use parry2d_f64::shape::{CompositeShapeRef, Compound, SharedShape};

/// The union of a map's obstacles (possibly none).
#[derive(Clone)]
pub(crate) struct Obstacles {
    compound: Option<Compound>,
}

impl Obstacles {
    /// The union of `parts`, each a convex shape placed by its pose.
    pub(crate) fn new(parts: Vec<(Pose, SharedShape)>) -> Obstacles {
        Obstacles {
            compound: (!parts.is_empty()).then(|| Compound::new(parts)),
        }
    }

    /// Distance from `p` to the nearest obstacle, 0 inside one, or `None`
    /// when none is within `max_dist` (which lets the search prune).
    pub(crate) fn distance_within(&self, p: [f64; 2], max_dist: f64) -> Option<f64> {
        let point = Vector::new(p[0], p[1]);
        let (_, projection) =
            CompositeShapeRef(self.compound.as_ref()?).project_local_point(point, max_dist, true)?;
        Some((projection.point - point).length())
    }

    /// Whether `p` is in an obstacle (obstacles are closed sets).
    pub(crate) fn contains(&self, p: [f64; 2]) -> bool {
        self.compound
            .as_ref()
            .is_some_and(|c| c.contains_local_point(Vector::new(p[0], p[1])))
    }

    /// How many convex parts make up the union.
    pub(crate) fn parts(&self) -> usize {
        self.compound.as_ref().map_or(0, |c| c.shapes().len())
    }
}

/// Signed distance from `p` to the boundary of the box `bounds`: positive
/// inside; outside, minus the overshoot along the worse axis; −∞ for NaN.
pub(crate) fn bounds_clearance(bounds: &[[f64; 2]; 2], p: [f64; 2]) -> f64 {
    if p[0].is_nan() || p[1].is_nan() {
        // `f64::min` would drop the NaN and call the point inside.
        return f64::NEG_INFINITY;
    }
    (p[0] - bounds[0][0])
        .min(bounds[1][0] - p[0])
        .min(p[1] - bounds[0][1])
        .min(bounds[1][1] - p[1])
}

/// The closed polygon of an axis-aligned box, counter-clockwise.
pub(crate) fn box_outline(min: [f64; 2], max: [f64; 2]) -> Vec<[f64; 2]> {
    vec![min, [max[0], min[1]], max, [min[0], max[1]]]
}
