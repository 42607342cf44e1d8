//! Exact Euclidean distance transform of an occupancy grid (Felzenszwalb and
//! Huttenlocher, *Distance Transforms of Sampled Functions*, 2012), sampled at
//! cell centres.
//!
//! The distance wanted is from a cell centre to the nearest point of the
//! *union of blocked squares*, not to the nearest blocked centre. The closest
//! point of a closed axis-aligned square to a point is the point clamped into
//! the square, so from a cell centre it always has coordinates that are whole
//! multiples of half a cell. A point transform on the half-cell lattice (whose
//! node is blocked when it lies in a blocked square) is therefore exact at the
//! centres, and only the centre rows of it are ever stored.

/// Blocked cells of a `width` × `height` grid, row-major, row 0 at the bottom.
/// Everything outside the grid counts as blocked.
pub(crate) struct Blocked<'a> {
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) cells: &'a [bool],
}

impl Blocked<'_> {
    /// Whether padded cell `(i, j)` is blocked; the padding is a one-cell ring
    /// standing for the outside, which is as near as the outside ever gets.
    fn padded(&self, i: usize, j: usize) -> bool {
        i == 0 || j == 0 || i > self.width || j > self.height || self.cells[(j - 1) * self.width + (i - 1)]
    }

    /// Whether half-cell lattice node `(u, v)` of the padded grid lies in a
    /// blocked (closed) square: a node touches one, two or four squares.
    fn node(&self, u: usize, v: usize) -> bool {
        let touching = |n: usize, cells: usize| {
            let lo = if n % 2 == 1 {
                n / 2
            } else {
                (n / 2).saturating_sub(1)
            };
            lo..=(n / 2).min(cells - 1)
        };
        touching(u, self.width + 2).any(|i| touching(v, self.height + 2).any(|j| self.padded(i, j)))
    }
}

/// Distance from every cell centre to the nearest blocked square or the grid
/// boundary, in cells, row-major like the input.
pub(crate) fn distance_to_blocked(grid: &Blocked<'_>) -> Vec<f64> {
    let nu = 2 * (grid.width + 2) + 1;
    let column = column_pass(grid, nu);
    let mut out = Vec::with_capacity(grid.width * grid.height);
    let mut f = vec![0.0; nu];
    let mut d = vec![0.0; nu];
    let mut scratch = Envelope::new(nu);
    // Padded centre rows 1..=height are the real cells; row 0 is the ring.
    for row in column.chunks_exact(nu).skip(1).take(grid.height) {
        for (fu, &g) in f.iter_mut().zip(row) {
            *fu = f64::from(g) * f64::from(g);
        }
        scratch.transform(&f, &mut d);
        // Centre of real cell i is padded node u = 2 (i + 1) + 1.
        out.extend((0..grid.width).map(|i| 0.5 * d[2 * i + 3].sqrt()));
    }
    out
}

/// For every lattice column `u` and every padded centre row, the distance in
/// lattice steps along `v` to the nearest blocked node. Row-major by centre
/// row so both sweeps walk memory in order; the ring makes every column start
/// and end blocked, so no distance is infinite.
fn column_pass(grid: &Blocked<'_>, nu: usize) -> Vec<u32> {
    let nv = 2 * (grid.height + 2) + 1;
    let mut column = vec![u32::MAX; nu * (grid.height + 2)];
    let mut last = vec![0usize; nu];
    for v in 0..nv {
        for (u, last_u) in last.iter_mut().enumerate() {
            if grid.node(u, v) {
                *last_u = v;
            }
            if v % 2 == 1 {
                column[(v / 2) * nu + u] = (v - *last_u) as u32;
            }
        }
    }
    last.fill(nv - 1);
    for v in (0..nv).rev() {
        for (u, next_u) in last.iter_mut().enumerate() {
            if grid.node(u, v) {
                *next_u = v;
            }
            if v % 2 == 1 {
                let cell = &mut column[(v / 2) * nu + u];
                *cell = (*cell).min((*next_u - v) as u32);
            }
        }
    }
    column
}

/// The lower envelope of parabolas of the 1D transform, kept between rows to
/// avoid reallocating.
struct Envelope {
    vertex: Vec<usize>,
    boundary: Vec<f64>,
}

impl Envelope {
    fn new(n: usize) -> Self {
        Envelope {
            vertex: vec![0; n],
            boundary: vec![0.0; n + 1],
        }
    }

    /// `d[q] = min_p (q − p)² + f[p]`, exactly, in O(n). All `f` must be finite.
    fn transform(&mut self, f: &[f64], d: &mut [f64]) {
        let (v, z) = (&mut self.vertex, &mut self.boundary);
        let parabola = |p: usize| f[p] + (p * p) as f64;
        let mut k = 0;
        v[0] = 0;
        z[0] = f64::NEG_INFINITY;
        z[1] = f64::INFINITY;
        for q in 1..f.len() {
            let mut s;
            loop {
                let p = v[k];
                s = (parabola(q) - parabola(p)) / (2 * (q - p)) as f64;
                if s > z[k] {
                    break;
                }
                // z[0] is −∞, so this never runs past the first parabola.
                k -= 1;
            }
            k += 1;
            v[k] = q;
            z[k] = s;
            z[k + 1] = f64::INFINITY;
        }
        k = 0;
        for (q, dq) in d.iter_mut().enumerate() {
            while z[k + 1] < q as f64 {
                k += 1;
            }
            let p = v[k];
            *dq = ((q as f64) - (p as f64)).powi(2) + f[p];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: distance from each centre to the nearest blocked square or
    /// the outside, in cells.
    fn brute_force(grid: &Blocked<'_>) -> Vec<f64> {
        let (w, h) = (grid.width, grid.height);
        let mut out = Vec::new();
        for j in 0..h {
            for i in 0..w {
                let (x, y) = (i as f64 + 0.5, j as f64 + 0.5);
                let mut best = x.min(y).min(w as f64 - x).min(h as f64 - y);
                for bj in 0..h {
                    for bi in 0..w {
                        if grid.cells[bj * w + bi] {
                            let dx = (bi as f64 - x).max(x - (bi + 1) as f64).max(0.0);
                            let dy = (bj as f64 - y).max(y - (bj + 1) as f64).max(0.0);
                            best = best.min(dx.hypot(dy));
                        }
                    }
                }
                out.push(best);
            }
        }
        out
    }

    #[test]
    fn transform_matches_brute_force_distance_to_blocked_squares() {
        let (w, h) = (23, 17);
        // A deterministic scatter of blocked cells, with a wall and a gap.
        let cells: Vec<bool> = (0..w * h)
            .map(|n| (n * 7919) % 31 == 0 || (n % w == 11 && n / w != 8))
            .collect();
        let grid = Blocked {
            width: w,
            height: h,
            cells: &cells,
        };
        let fast = distance_to_blocked(&grid);
        for (n, (a, b)) in fast.iter().zip(brute_force(&grid)).enumerate() {
            assert!((a - b).abs() < 1e-12, "cell {n}: transform {a}, brute force {b}");
        }
    }

    #[test]
    fn empty_grid_distance_is_distance_to_the_boundary() {
        let cells = vec![false; 5 * 3];
        let grid = Blocked {
            width: 5,
            height: 3,
            cells: &cells,
        };
        let d = distance_to_blocked(&grid);
        assert_eq!(d[0], 0.5);
        assert_eq!(d[5 + 2], 1.5);
    }
}
