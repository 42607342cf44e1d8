//! The precomputed clearance field behind [`Map::clearance`](super::Map::clearance).
//!
//! The field tiles the map's bounds with `nx` × `ny` cells and stores, per
//! cell, `d(c) − h`: the exact clearance `d` at the cell centre `c` minus the
//! cell's half-diagonal `h`. Clearance is a distance, so it is 1-Lipschitz:
//! for any `p` in the cell, `d(p) ≥ d(c) − |p − c| ≥ d(c) − h`. The stored
//! value is thus a lower bound everywhere in the cell, and
//! `d(p) − (d(c) − h) ≤ |p − c| + h ≤ 2h`: it is never more than one cell
//! diagonal below the truth. Values are rounded down to `f32`, which keeps
//! the bound and halves the memory of the hot array.

use rayon::prelude::*;

/// Above this many cells the field resolution is coarsened: 4 M cells is a
/// 100 m × 100 m map at 5 cm, 16 MB of `f32`.
pub(crate) const MAX_FIELD_CELLS: usize = 4_000_000;

/// How a field tiles the bounds.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Tiling {
    pub(crate) min: [f64; 2],
    pub(crate) cells: [usize; 2],
    pub(crate) cell: [f64; 2],
}

impl Tiling {
    /// Square-ish cells of about `resolution` tiling `bounds` exactly, with at
    /// most [`MAX_FIELD_CELLS`] cells.
    pub(crate) fn fit(bounds: [[f64; 2]; 2], resolution: f64) -> Tiling {
        let size = [bounds[1][0] - bounds[0][0], bounds[1][1] - bounds[0][1]];
        let along = |len: f64, res: f64| ((len / res) * (1.0 - 1e-12)).ceil().max(1.0) as usize;
        let mut cells = [along(size[0], resolution), along(size[1], resolution)];
        if cells[0].saturating_mul(cells[1]) > MAX_FIELD_CELLS {
            let coarse = (size[0] * size[1] / MAX_FIELD_CELLS as f64).sqrt();
            cells = [along(size[0], coarse), along(size[1], coarse)];
            while cells[0] * cells[1] > MAX_FIELD_CELLS {
                let longer = usize::from(cells[1] > cells[0]);
                cells[longer] -= 1;
            }
        }
        Tiling {
            min: bounds[0],
            cells,
            cell: [size[0] / cells[0] as f64, size[1] / cells[1] as f64],
        }
    }

    fn centre(&self, i: usize, j: usize) -> [f64; 2] {
        [
            self.min[0] + (i as f64 + 0.5) * self.cell[0],
            self.min[1] + (j as f64 + 0.5) * self.cell[1],
        ]
    }

    fn half_diagonal(&self) -> f64 {
        0.5 * self.cell[0].hypot(self.cell[1])
    }
}

/// Per-cell lower bounds on clearance; see the module doc for the bound.
#[derive(Clone)]
pub(crate) struct Field {
    tiling: Tiling,
    inv_cell: [f64; 2],
    max: [f64; 2],
    values: Vec<f32>,
}

impl Field {
    /// Builds the field from `exact(c, upper)`, the exact clearance at cell
    /// centre `c`. `upper` is an upper bound on the answer (from the
    /// neighbouring centre, by the Lipschitz property) that lets a nearest
    /// obstacle search stop early; `exact` may return anything up to the
    /// true value but no more. Rows are computed in parallel.
    pub(crate) fn from_exact<F>(tiling: Tiling, exact: F) -> Field
    where
        F: Fn([f64; 2], f64) -> f64 + Sync,
    {
        let [nx, ny] = tiling.cells;
        let mut values = vec![0.0f32; nx * ny];
        let h = tiling.half_diagonal();
        values.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
            let mut upper = f64::INFINITY;
            for (i, value) in row.iter_mut().enumerate() {
                let d = exact(tiling.centre(i, j), upper);
                // A little slack so rounding never makes the bound bind.
                upper = d + tiling.cell[0] * (1.0 + 1e-9) + 1e-12;
                *value = f32_not_above(d - h);
            }
        });
        Field::new(tiling, values)
    }

    /// Builds the field from the exact centre clearances `distances`, in
    /// metres, one per cell, row-major from the bottom row.
    pub(crate) fn from_distances(tiling: Tiling, distances: &[f64]) -> Field {
        let h = tiling.half_diagonal();
        let values = distances.iter().map(|d| f32_not_above(d - h)).collect();
        Field::new(tiling, values)
    }

    fn new(tiling: Tiling, values: Vec<f32>) -> Field {
        Field {
            tiling,
            inv_cell: [1.0 / tiling.cell[0], 1.0 / tiling.cell[1]],
            max: [
                tiling.min[0] + tiling.cells[0] as f64 * tiling.cell[0],
                tiling.min[1] + tiling.cells[1] as f64 * tiling.cell[1],
            ],
            values,
        }
    }

    /// Feeds the tiling and every value to `h` (for [`super::Map::geometry`]).
    pub(crate) fn hash_into(&self, h: &mut sha2::Sha256) {
        use sha2::Digest;
        let t = &self.tiling;
        for v in t.min.iter().chain(&t.cell) {
            h.update(v.to_le_bytes());
        }
        for n in t.cells {
            h.update((n as u64).to_le_bytes());
        }
        for v in &self.values {
            h.update(v.to_le_bytes());
        }
    }

    /// The cell size (m) along x and y.
    pub(crate) fn cell(&self) -> [f64; 2] {
        self.tiling.cell
    }

    /// Whether any cell centre has positive clearance.
    pub(crate) fn has_free_centre(&self) -> bool {
        let h = self.tiling.half_diagonal();
        self.values.iter().any(|&v| f64::from(v) + h > 0.0)
    }

    /// The lower bound at `p`: one array read inside the bounds; outside, the
    /// negative of how far `p` is beyond them along the worse axis (and −∞
    /// for a non-finite `p`).
    #[inline]
    pub(crate) fn lookup(&self, p: [f64; 2]) -> f64 {
        let fx = (p[0] - self.tiling.min[0]) * self.inv_cell[0];
        let fy = (p[1] - self.tiling.min[1]) * self.inv_cell[1];
        let [nx, ny] = self.tiling.cells;
        if fx >= 0.0 && fy >= 0.0 && fx <= nx as f64 && fy <= ny as f64 {
            // `as usize` saturates and the max corner belongs to the last cell.
            let i = (fx as usize).min(nx - 1);
            let j = (fy as usize).min(ny - 1);
            f64::from(self.values[j * nx + i])
        } else {
            self.outside(p)
        }
    }

    #[cold]
    fn outside(&self, p: [f64; 2]) -> f64 {
        let beyond = (self.tiling.min[0] - p[0])
            .max(p[0] - self.max[0])
            .max(self.tiling.min[1] - p[1])
            .max(p[1] - self.max[1]);
        if beyond > 0.0 {
            -beyond
        } else {
            f64::NEG_INFINITY
        }
    }
}

/// The largest `f32` that is not above `x`.
fn f32_not_above(x: f64) -> f32 {
    let v = x as f32;
    if f64::from(v) <= x {
        v
    } else if v > 0.0 {
        f32::from_bits(v.to_bits() - 1)
    } else if v == 0.0 {
        -f32::from_bits(1)
    } else {
        f32::from_bits(v.to_bits() + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_to_f32_never_goes_up() {
        for x in [0.1, -0.1, 1e-50, -1e-50, 3.0, 0.0, 123.456_789_012_345, -7.3e-3] {
            let v = f32_not_above(x);
            assert!(f64::from(v) <= x, "{x} rounded to {v}");
            assert!((f64::from(v) - x).abs() <= x.abs() * 1e-6 + 1e-44);
        }
    }

    #[test]
    fn tiling_is_exact_and_capped() {
        let lab = Tiling::fit([[0.0, 0.0], [3.5, 3.5]], 0.02);
        assert_eq!(lab.cells, [175, 175]);
        let big = Tiling::fit([[0.0, 0.0], [100.0, 100.0]], 0.02);
        assert!(big.cells[0] * big.cells[1] <= MAX_FIELD_CELLS);
        assert!((big.cell[0] - 0.05).abs() < 1e-3, "{:?}", big.cell);
        let thin = Tiling::fit([[0.0, 0.0], [1e6, 1e-3]], 0.02);
        assert!(thin.cells[0] * thin.cells[1] <= MAX_FIELD_CELLS);
        assert_eq!(thin.cells[1], 1);
    }

    #[test]
    fn lookup_outside_the_bounds_is_negative() {
        let tiling = Tiling::fit([[0.0, 0.0], [1.0, 1.0]], 0.5);
        let field = Field::from_exact(tiling, |c, _| c[0].min(c[1]).min(1.0 - c[0]).min(1.0 - c[1]));
        assert!(field.lookup([-0.01, 0.5]) < 0.0);
        assert!(field.lookup([0.5, 1.2]) < 0.0);
        assert_eq!(field.lookup([f64::NAN, 0.5]), f64::NEG_INFINITY);
        assert!(field.lookup([0.5, 0.5]) <= 0.5);
        assert!(field.lookup([1.0, 1.0]) <= 0.0);
    }
}
