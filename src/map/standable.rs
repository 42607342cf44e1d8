//! The standable set and servable pairs (DESIGN §4b): where a robot may stand
//! at rest, and which (start, goal) pairs a navigator should be able to serve.
//!
//! # Definitions
//!
//! - A position p is **standable** when the robot's footprint disk (radius
//!   `robot_radius`, 0.25 m by default) grown by a margin (0.05 m,
//!   [`MARGIN`]) lies in free space: the exact clearance of p
//!   ([`Map::exact_clearance`]) is at least `robot_radius + margin`. The
//!   standable set is closed.
//! - A (start at rest, goal at rest) pair is **servable** when both positions
//!   are standable and lie in one connected component of the standable set.
//! - It is *served* when navd accepts it and the robot comes to rest within
//!   5 cm of the goal without touching an obstacle; that is for the tests and
//!   benchmarks that use this module to measure.
//!
//! # The grid
//!
//! A [`Standable`] tiles the map's bounds exactly like the map's clearance
//! field ([`Map::field_cell`]: the shapes map's `field_resolution`, 0.02 m by
//! default, or a ROS map's own cells). The field is the natural grid: its
//! value in a cell is a lower bound on the clearance of *every* point of that
//! (closed) cell, so a cell is marked **standable** when the field's value at
//! its centre, [`Map::clearance`], is at least `robot_radius + margin`, and
//! then every point of it is standable. A coarser grid would need a second
//! margin for the part of the cell away from the centre; a finer one would
//! read the same field values several times over.
//!
//! The marked cells, the *grid-standable set*, are sandwiched between two
//! level sets of the exact clearance d (with c the cell diagonal, at most
//! twice the field's error, plus its `f32` rounding):
//!
//! ```text
//! { d ≥ r + margin + c }  ⊆  grid-standable  ⊆  { d ≥ r + margin } = standable
//! ```
//!
//! so it misses at most a band one cell diagonal wide along the standable
//! set's boundary (2.8 cm on the lab maps, 7.1 cm on 5 cm ROS maps).
//!
//! # Components
//!
//! Marked cells are joined into components by **8-connectivity** (edge and
//! corner neighbours), by a breadth-first search over the grid (no
//! recursion). It is sound: two closed cells that touch share at least one
//! point, which is standable because both cells are, so each grid component
//! lies inside one component of the standable set. 4-connectivity would be
//! sound too but split a diagonal passage one cell wide, which the standable
//! set does not. The converse does not hold exactly: a passage of the
//! standable set narrower than the band above can be missed, splitting one
//! component of the standable set into two grid components. Everything here
//! is thus conservative: a pair this module calls servable is servable, and
//! sampled pairs are drawn from the grid-standable set.
//!
//! Components are numbered by decreasing size (ties in grid scan order, from
//! the bottom-left cell row by row), so component 0 is the largest.
//!
//! # Sampling
//!
//! [`Standable::sample_pairs`] draws the start uniformly over the
//! grid-standable set (a uniform marked cell, then a uniform point in it) and
//! the goal uniformly over the start's component; every point is confirmed
//! with the exact clearance, and a point that fails is redrawn a bounded
//! number of times. [`Standable::sample_pairs_to`] fixes the goal and draws
//! the start uniformly over the goal's component. Seeded [`ChaCha8Rng`]: the same map, parameters, `n` and
//! seed give the same pairs on any machine.
//!
//! Everything here is pure and synchronous. Building is one field lookup per
//! cell plus a linear-time labelling: about 1 ms on the lab map and under
//! 10 ms on the 30 m × 15 m depot map (185 000 cells).

use std::collections::VecDeque;
use std::fmt;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::Map;

/// The margin (m) by which the footprint is grown in the definition of a
/// standable position.
pub const MARGIN: f64 = 0.05;

/// Label of a cell that is not standable.
const NONE: u32 = u32::MAX;

/// How many draws a sampled point gets to pass the exact check before the
/// sampler gives up on it (only rounding at a cell's edge can fail it).
const TRIES: usize = 64;

/// The standable set of a map for one robot radius and margin, on the map's
/// field grid, with its 8-connected components (see the [module doc](self)
/// for the definitions, the grid and why it is conservative).
#[derive(Clone)]
pub struct Standable {
    robot_radius: f64,
    margin: f64,
    /// Bottom-left corner of the grid (the map's bounds' min).
    min: [f64; 2],
    /// Cell size (m) along x and y.
    cell: [f64; 2],
    /// Cells along x and y.
    cells: [usize; 2],
    /// Component of every cell, row-major from the bottom row; [`NONE`] when
    /// the cell is not standable.
    labels: Vec<u32>,
    /// Marked cells grouped by component, each group in scan order.
    members: Vec<u32>,
    /// Component k's cells are `members[offsets[k]..offsets[k + 1]]`.
    offsets: Vec<u32>,
}

/// Summary numbers of a [`Standable`], for coverage reports (`Display` gives
/// one line; `Serialize` gives JSON).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StandableStats {
    /// The footprint radius (m).
    pub robot_radius: f64,
    /// The margin (m) added to it.
    pub margin: f64,
    /// Cell size (m) along x and y.
    pub cell: [f64; 2],
    /// Cells of the grid over the map's bounds.
    pub grid_cells: usize,
    /// Cells marked standable.
    pub standable_cells: usize,
    /// Area of the marked cells (m²).
    pub standable_area_m2: f64,
    /// 8-connected components of the marked cells.
    pub components: usize,
    /// Cells of the largest component.
    pub largest_component_cells: usize,
    /// The largest component's share of the marked cells (0–1; 0 if none is
    /// marked). A uniform standable start can reach a uniform standable goal
    /// with at least this probability.
    pub largest_component_share: f64,
}

impl Standable {
    /// Marks the cells of `map`'s field grid where a footprint of
    /// `robot_radius` grown by `margin` is free, and labels their
    /// 8-connected components.
    ///
    /// # Panics
    ///
    /// If `robot_radius` or `margin` is negative or not finite.
    pub fn new(map: &Map, robot_radius: f64, margin: f64) -> Standable {
        assert!(
            robot_radius.is_finite() && robot_radius >= 0.0,
            "robot radius must be finite and non-negative, got {robot_radius}"
        );
        assert!(
            margin.is_finite() && margin >= 0.0,
            "margin must be finite and non-negative, got {margin}"
        );
        let [lo, hi] = map.bounds();
        let cell = map.field_cell();
        // The field tiles the bounds exactly with cells of `cell`: recover
        // the counts. The field has at most 4 M cells, so they fit in u32.
        let along = |axis: usize| (((hi[axis] - lo[axis]) / cell[axis]).round() as usize).max(1);
        let cells = [along(0), along(1)];
        let count = cells[0] * cells[1];
        assert!(count < NONE as usize, "a field of {count} cells");
        let need = robot_radius + margin;
        let mut standable = Standable {
            robot_radius,
            margin,
            min: lo,
            cell,
            cells,
            labels: vec![NONE; count],
            members: Vec::new(),
            offsets: vec![0],
        };
        let marked: Vec<bool> = (0..count)
            .map(|k| map.clearance(standable.centre(k)) >= need)
            .collect();
        standable.label(&marked);
        standable
    }

    /// Labels the 8-connected components of `marked` by breadth-first
    /// search, then renumbers them by decreasing size and groups the cells.
    fn label(&mut self, marked: &[bool]) {
        let [nx, ny] = self.cells;
        let mut sizes: Vec<u32> = Vec::new();
        let mut queue = VecDeque::new();
        for seed in 0..marked.len() {
            if !marked[seed] || self.labels[seed] != NONE {
                continue;
            }
            let label = sizes.len() as u32;
            let mut size = 0u32;
            self.labels[seed] = label;
            queue.push_back(seed);
            while let Some(k) = queue.pop_front() {
                size += 1;
                let (i, j) = (k % nx, k / nx);
                for nj in j.saturating_sub(1)..=(j + 1).min(ny - 1) {
                    for ni in i.saturating_sub(1)..=(i + 1).min(nx - 1) {
                        let n = nj * nx + ni;
                        if marked[n] && self.labels[n] == NONE {
                            self.labels[n] = label;
                            queue.push_back(n);
                        }
                    }
                }
            }
            sizes.push(size);
        }
        // Largest first; the sort is stable, so ties stay in scan order.
        let mut order: Vec<u32> = (0..sizes.len() as u32).collect();
        order.sort_by_key(|&c| std::cmp::Reverse(sizes[c as usize]));
        let mut rank = vec![0u32; sizes.len()];
        for (new, &old) in order.iter().enumerate() {
            rank[old as usize] = new as u32;
        }
        self.offsets = Vec::with_capacity(sizes.len() + 1);
        self.offsets.push(0);
        for &old in &order {
            let last = *self.offsets.last().unwrap_or(&0);
            self.offsets.push(last + sizes[old as usize]);
        }
        let mut next = self.offsets.clone();
        self.members = vec![0; *self.offsets.last().unwrap_or(&0) as usize];
        for (k, label) in self.labels.iter_mut().enumerate() {
            if *label != NONE {
                *label = rank[*label as usize];
                let slot = &mut next[*label as usize];
                self.members[*slot as usize] = k as u32;
                *slot += 1;
            }
        }
    }

    /// The footprint radius (m) this set was built for.
    pub fn robot_radius(&self) -> f64 {
        self.robot_radius
    }

    /// The margin (m) this set was built for.
    pub fn margin(&self) -> f64 {
        self.margin
    }

    /// Whether `p` is standable, exactly: [`Map::exact_clearance`] at `p` is
    /// at least `robot_radius + margin`. `map` must be the map this set was
    /// built from. True also for the few standable points near the set's
    /// boundary that lie in no marked cell (see [`Standable::component`]).
    pub fn is_standable(&self, map: &Map, p: [f64; 2]) -> bool {
        map.exact_clearance(p) >= self.robot_radius + self.margin
    }

    /// The component (0 = the largest) of the marked cell that holds `p`, or
    /// `None` if `p` is outside the bounds or its cell is not marked. A point
    /// with `Some` is standable; cells are half-open, so a point on a cell's
    /// lower or left edge belongs to that cell.
    pub fn component(&self, p: [f64; 2]) -> Option<u32> {
        self.cell_of(p)
            .map(|k| self.labels[k])
            .filter(|&label| label != NONE)
    }

    /// Whether (`start`, `goal`), both at rest, is servable by this grid's
    /// reckoning: both standable by the exact check and in one component. A
    /// `true` is always right; a `false` may be a servable pair with a point
    /// in the boundary band or joined only by a passage narrower than a cell
    /// (see the [module doc](self)).
    pub fn is_servable(&self, map: &Map, start: [f64; 2], goal: [f64; 2]) -> bool {
        self.is_standable(map, start)
            && self.is_standable(map, goal)
            && self.component(start).is_some()
            && self.component(start) == self.component(goal)
    }

    /// Up to `n` servable (start, goal) pairs, seeded: the start uniform over
    /// the grid-standable set, the goal uniform over the start's component,
    /// both confirmed by the exact check. Empty when nothing is standable;
    /// fewer than `n` only if some point fails the exact check 64 times
    /// running (never seen on the shipped maps). Never loops forever. `map` must be the map this set was built from.
    pub fn sample_pairs(&self, map: &Map, n: usize, seed: u64) -> Vec<([f64; 2], [f64; 2])> {
        self.sample(map, n, seed, None)
    }

    /// Up to `n` servable (start, `goal`) pairs with the goal fixed, seeded:
    /// the start uniform over the goal's component, confirmed by the exact
    /// check (the demo's point-to-point starts). Empty when `goal` is not
    /// standable or lies in no marked cell; otherwise as
    /// [`Standable::sample_pairs`]. `map` must be the map this set was
    /// built from.
    pub fn sample_pairs_to(
        &self,
        map: &Map,
        goal: [f64; 2],
        n: usize,
        seed: u64,
    ) -> Vec<([f64; 2], [f64; 2])> {
        self.sample(map, n, seed, Some(goal))
    }

    /// The sampler of [`Standable::sample_pairs`] (`goal` `None`: each
    /// goal drawn over its start's component) and
    /// [`Standable::sample_pairs_to`] (the start drawn over the fixed
    /// goal's component).
    fn sample(&self, map: &Map, n: usize, seed: u64, goal: Option<[f64; 2]>) -> Vec<([f64; 2], [f64; 2])> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = Vec::with_capacity(n.min(1 << 20));
        if self.members.is_empty() {
            return out;
        }
        let fixed = match goal {
            None => None,
            Some(g) => match self.component(g).filter(|_| self.is_standable(map, g)) {
                Some(label) => Some((g, label)),
                None => return out,
            },
        };
        for _ in 0..n {
            let Some((start, label)) = self.draw(map, &mut rng, fixed.map(|(_, label)| label)) else {
                continue;
            };
            let goal = match fixed {
                Some((g, _)) => Some(g),
                None => self.draw(map, &mut rng, Some(label)).map(|(g, _)| g),
            };
            if let Some(goal) = goal {
                out.push((start, goal));
            }
        }
        out
    }

    /// Up to `n` standable positions, seeded, uniform over the
    /// grid-standable set and confirmed by the exact check (for coverage of
    /// the standable set). Empty when nothing is standable.
    pub fn sample_positions(&self, map: &Map, n: usize, seed: u64) -> Vec<[f64; 2]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        if self.members.is_empty() {
            return Vec::new();
        }
        (0..n)
            .filter_map(|_| self.draw(map, &mut rng, None).map(|(p, _)| p))
            .collect()
    }

    /// A uniform point of component `within` (or of any marked cell) that
    /// passes the exact check, with its component; `None` after [`TRIES`]
    /// failures. The set must not be empty.
    fn draw(&self, map: &Map, rng: &mut ChaCha8Rng, within: Option<u32>) -> Option<([f64; 2], u32)> {
        let cells = within.map_or(&self.members[..], |c| self.members_of(c));
        for _ in 0..TRIES {
            let k = cells[rng.random_range(0..cells.len())] as usize;
            let (i, j) = (k % self.cells[0], k / self.cells[0]);
            let u: [f64; 2] = [rng.random(), rng.random()];
            let p = [
                self.min[0] + (i as f64 + u[0]) * self.cell[0],
                self.min[1] + (j as f64 + u[1]) * self.cell[1],
            ];
            // Rounding may put p on the next cell's edge: redraw rather than
            // hand out a point whose component() differs from its cell's.
            if self.cell_of(p) == Some(k) && self.is_standable(map, p) {
                return Some((p, self.labels[k]));
            }
        }
        None
    }

    /// The number of components.
    pub fn component_count(&self) -> usize {
        self.offsets.len() - 1
    }

    /// The marked cells of component `c` (0 = the largest); 0 for a
    /// component that does not exist.
    pub fn component_cells(&self, c: u32) -> usize {
        self.members_of(c).len()
    }

    /// The cells of component `c`, empty if there is no such component.
    fn members_of(&self, c: u32) -> &[u32] {
        let c = c as usize;
        match (self.offsets.get(c), self.offsets.get(c + 1)) {
            (Some(&lo), Some(&hi)) => &self.members[lo as usize..hi as usize],
            _ => &[],
        }
    }

    /// The largest component's share of the marked cells (0–1; 0 when none
    /// is marked).
    pub fn fraction_in_largest_component(&self) -> f64 {
        if self.members.is_empty() {
            0.0
        } else {
            self.component_cells(0) as f64 / self.members.len() as f64
        }
    }

    /// Cell counts, area and component sizes, for coverage reports.
    pub fn stats(&self) -> StandableStats {
        StandableStats {
            robot_radius: self.robot_radius,
            margin: self.margin,
            cell: self.cell,
            grid_cells: self.labels.len(),
            standable_cells: self.members.len(),
            standable_area_m2: self.members.len() as f64 * self.cell[0] * self.cell[1],
            components: self.component_count(),
            largest_component_cells: self.component_cells(0),
            largest_component_share: self.fraction_in_largest_component(),
        }
    }

    /// Centre of cell `k` (row-major from the bottom row).
    fn centre(&self, k: usize) -> [f64; 2] {
        let (i, j) = (k % self.cells[0], k / self.cells[0]);
        [
            self.min[0] + (i as f64 + 0.5) * self.cell[0],
            self.min[1] + (j as f64 + 0.5) * self.cell[1],
        ]
    }

    /// The cell holding `p` (half-open cells), if `p` is in the bounds.
    fn cell_of(&self, p: [f64; 2]) -> Option<usize> {
        let fx = (p[0] - self.min[0]) / self.cell[0];
        let fy = (p[1] - self.min[1]) / self.cell[1];
        let inside = fx >= 0.0 && fy >= 0.0 && fx < self.cells[0] as f64 && fy < self.cells[1] as f64;
        inside.then(|| fy as usize * self.cells[0] + fx as usize)
    }
}

impl fmt::Debug for Standable {
    /// The summary numbers: the grid is far too large to print.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Standable")
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

impl fmt::Display for StandableStats {
    /// One line, e.g. (the lab map) `standable (r 0.25 m + 0.05 m): 16035 of
    /// 30625 cells (6.41 m²), 1 component, largest 100.0 %`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "standable (r {} m + {} m): {} of {} cells ({:.2} m²), {} component{}, largest {:.1} %",
            self.robot_radius,
            self.margin,
            self.standable_cells,
            self.grid_cells,
            self.standable_area_m2,
            self.components,
            if self.components == 1 { "" } else { "s" },
            100.0 * self.largest_component_share
        )
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::time::Instant;

    use super::*;

    const R: f64 = 0.25;

    fn load(name: &str) -> Map {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps").join(name);
        Map::load(&path).unwrap_or_else(|e| panic!("{e}"))
    }

    fn shapes(yaml: &str) -> Map {
        Map::from_shapes_yaml("test.yaml", yaml).unwrap_or_else(|e| panic!("{e}"))
    }

    /// 4 m × 2 m split at x = 2 by a 0.1 m wall, with a door of `door` m
    /// centred at y = 1 (0 for no door).
    fn two_rooms(door: f64) -> Map {
        let half = 0.5 * door;
        shapes(&format!(
            "name: rooms\nbounds: {{min: [0.0, 0.0], max: [4.0, 2.0]}}\nobstacles:\n  \
             - box: {{center: [2.0, {lo}], half_extents: [0.05, {lh}]}}\n  \
             - box: {{center: [2.0, {hi}], half_extents: [0.05, {lh}]}}\n",
            lh = 0.5 * (1.1 - half),
            lo = 0.5 * (-0.1 + 1.0 - half),
            hi = 0.5 * (1.0 + half + 2.1),
        ))
    }

    fn assert_servable(map: &Map, set: &Standable, pairs: &[([f64; 2], [f64; 2])]) {
        let need = R + MARGIN;
        for &(s, g) in pairs {
            for p in [s, g] {
                let d = map.exact_clearance(p);
                assert!(
                    d >= need,
                    "{}: {p:?} has exact clearance {d} < {need}",
                    map.name()
                );
            }
            let (cs, cg) = (set.component(s), set.component(g));
            assert!(
                cs.is_some() && cs == cg,
                "{}: {s:?} in {cs:?}, {g:?} in {cg:?}",
                map.name()
            );
            assert!(set.is_servable(map, s, g));
        }
    }

    #[test]
    fn lab_pairs_are_standable_and_in_one_component() {
        let lab = load("lab.yaml");
        let set = Standable::new(&lab, R, MARGIN);
        let stats = set.stats();
        eprintln!("lab: {stats}");
        assert_eq!(stats.cell, [0.02, 0.02]);
        assert_eq!(stats.grid_cells, 175 * 175);
        // The two obstacles leave one room: one component.
        assert_eq!(stats.components, 1);
        assert_eq!(set.fraction_in_largest_component(), 1.0);
        // (3.5 - 0.6)² minus the two obstacles grown by 0.3 m, less a thin band.
        let grown_box = 1.0 * 1.0 - (4.0 - std::f64::consts::PI) * 0.3 * 0.3;
        let grown_disc = std::f64::consts::PI * 0.5 * 0.5;
        // The grown disc reaches 0.05 m past x = 3.2: add back that segment.
        let segment = 0.25 * 0.9f64.acos() - 0.45 * (0.25f64 - 0.45 * 0.45).sqrt();
        let exact = 2.9 * 2.9 - grown_box - grown_disc + segment;
        assert!(
            stats.standable_area_m2 <= exact && stats.standable_area_m2 > exact - 0.5,
            "area {} vs {exact}",
            stats.standable_area_m2
        );
        let pairs = set.sample_pairs(&lab, 2000, 1);
        assert_eq!(pairs.len(), 2000);
        assert_servable(&lab, &set, &pairs);
        // The paper's starts and goal are standable and servable.
        for start in [[0.5, 1.0], [2.5, 0.5], [0.5, 2.5], [1.5, 0.5]] {
            assert!(set.is_servable(&lab, start, [2.0, 2.0]), "{start:?}");
        }
        assert!(!set.is_standable(&lab, [0.2, 1.0]), "too near the wall");
        assert!(!set.is_servable(&lab, [0.2, 1.0], [2.0, 2.0]));
        assert_eq!(set.component([1.25, 2.25]), None, "inside the box");
        assert_eq!(set.component([-1.0, 1.0]), None);
        assert_eq!(set.component([f64::NAN, 1.0]), None);
    }

    #[test]
    fn marked_cells_are_standable_everywhere_and_miss_only_a_thin_band() {
        let need = R + MARGIN;
        for name in ["lab.yaml", "depot.yaml"] {
            let map = load(name);
            let set = Standable::new(&map, R, MARGIN);
            // Sound: the centre and corners of marked cells are standable
            // (about 20 000 cells of each map).
            let stride = (set.members.len() / 20_000).max(1);
            for &k in set.members.iter().step_by(stride) {
                let [x, y] = set.centre(k as usize);
                let [hx, hy] = [0.5 * set.cell[0], 0.5 * set.cell[1]];
                for p in [
                    [x, y],
                    [x - hx, y - hy],
                    [x + hx, y - hy],
                    [x - hx, y + hy],
                    [x + hx, y + hy],
                ] {
                    let d = map.exact_clearance(p);
                    assert!(d >= need - 1e-12, "{name}: cell {k} at {p:?}: {d}");
                }
            }
            // Nearly complete: any point a cell diagonal past the need is marked.
            let diagonal = set.cell[0].hypot(set.cell[1]);
            let [lo, hi] = map.bounds();
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let mut deep = 0;
            for _ in 0..20_000 {
                let p = [rng.random_range(lo[0]..hi[0]), rng.random_range(lo[1]..hi[1])];
                if map.exact_clearance(p) >= need + diagonal + 1e-6 {
                    deep += 1;
                    assert!(set.component(p).is_some(), "{name}: {p:?}");
                }
            }
            assert!(deep > 10_000, "{name}: {deep}");
        }
    }

    #[test]
    fn a_wall_makes_two_rooms_and_no_pair_crosses_it() {
        let map = two_rooms(0.0);
        let set = Standable::new(&map, R, MARGIN);
        eprintln!("two rooms: {}", set.stats());
        assert_eq!(set.component_count(), 2);
        // The rooms are alike; the tie goes to scan order: left room first.
        assert_eq!(set.component_cells(0), set.component_cells(1));
        assert_eq!(set.component_cells(2), 0);
        assert_eq!(set.component([1.0, 1.0]), Some(0));
        assert_eq!(set.component([3.0, 1.0]), Some(1));
        assert!((set.fraction_in_largest_component() - 0.5).abs() < 1e-12);
        assert!(!set.is_servable(&map, [1.0, 1.0], [3.0, 1.0]));
        assert!(set.is_servable(&map, [1.0, 1.0], [0.5, 0.5]));
        let pairs = set.sample_pairs(&map, 1000, 5);
        assert_eq!(pairs.len(), 1000);
        assert_servable(&map, &set, &pairs);
        for (s, g) in &pairs {
            assert_eq!(s[0] < 2.0, g[0] < 2.0, "{s:?} -> {g:?} crosses the wall");
        }
        let left = pairs.iter().filter(|(s, _)| s[0] < 2.0).count();
        assert!(
            (400..600).contains(&left),
            "{left} of 1000 starts in the left room"
        );
    }

    #[test]
    fn a_door_joins_the_rooms_only_when_the_robot_fits_through() {
        // The door's middle has clearance door / 2 against r + margin = 0.3.
        let wide = Standable::new(&two_rooms(0.8), R, MARGIN);
        assert_eq!(wide.component_count(), 1);
        let narrow = Standable::new(&two_rooms(0.5), R, MARGIN);
        assert_eq!(narrow.component_count(), 2);
        // A smaller robot fits through the narrow door.
        let small = Standable::new(&two_rooms(0.5), 0.15, MARGIN);
        assert_eq!(small.component_count(), 1);
    }

    #[test]
    fn sampling_is_deterministic_for_a_seed() {
        let lab = load("lab.yaml");
        let set = Standable::new(&lab, R, MARGIN);
        let a = set.sample_pairs(&lab, 100, 42);
        assert_eq!(a, set.sample_pairs(&lab, 100, 42));
        assert_eq!(a, Standable::new(&lab, R, MARGIN).sample_pairs(&lab, 100, 42));
        assert_ne!(a, set.sample_pairs(&lab, 100, 43));
        let p = set.sample_positions(&lab, 100, 42);
        assert_eq!(p.len(), 100);
        assert_eq!(p, set.sample_positions(&lab, 100, 42));
        assert!(p
            .iter()
            .all(|&q| set.is_standable(&lab, q) && set.component(q) == Some(0)));
    }

    #[test]
    fn pairs_to_a_fixed_goal_start_in_its_component() {
        let lab = load("lab.yaml");
        let set = Standable::new(&lab, R, MARGIN);
        let goal = [2.0, 2.0];
        let pairs = set.sample_pairs_to(&lab, goal, 200, 1);
        assert_eq!(pairs.len(), 200);
        assert!(pairs.iter().all(|&(_, g)| g == goal));
        assert_servable(&lab, &set, &pairs);
        assert_eq!(pairs, set.sample_pairs_to(&lab, goal, 200, 1));
        assert_ne!(pairs, set.sample_pairs_to(&lab, goal, 200, 2));
        // The starts spread over the room, not around the goal.
        let far = pairs
            .iter()
            .filter(|(s, _)| (s[0] - goal[0]).hypot(s[1] - goal[1]) > 1.0)
            .count();
        assert!(far > 100, "{far} of 200 starts more than 1 m from the goal");
        // Beside a wall in one of two rooms: the starts stay in that room.
        let rooms = two_rooms(0.0);
        let set = Standable::new(&rooms, R, MARGIN);
        let pairs = set.sample_pairs_to(&rooms, [3.0, 1.0], 100, 3);
        assert_eq!(pairs.len(), 100);
        assert!(pairs.iter().all(|(s, _)| s[0] > 2.0), "{pairs:?}");
        // A goal where the robot cannot stand has no pairs.
        let lab = load("lab.yaml");
        let set = Standable::new(&lab, R, MARGIN);
        for goal in [[0.2, 1.0], [1.25, 2.25], [-1.0, 1.0], [f64::NAN, 1.0]] {
            assert!(set.sample_pairs_to(&lab, goal, 10, 1).is_empty(), "{goal:?}");
        }
    }

    #[test]
    fn nothing_to_sample_gives_empty_output() {
        let lab = load("lab.yaml");
        let set = Standable::new(&lab, R, MARGIN);
        assert!(set.sample_pairs(&lab, 0, 1).is_empty());
        assert!(set.sample_positions(&lab, 0, 1).is_empty());
        // Too small: the best clearance, 0.25 m at the centre, is below 0.3 m.
        let tiny = shapes("bounds: {min: [0.0, 0.0], max: [0.5, 0.5]}\n");
        // Nearly all obstacle: a 0.1 m strip of free space.
        let full = shapes(
            "bounds: {min: [0.0, 0.0], max: [2.0, 2.0]}\nobstacles:\n  \
             - box: {center: [1.0, 1.05], half_extents: [1.1, 0.95]}\n",
        );
        for map in [&tiny, &full] {
            let set = Standable::new(map, R, MARGIN);
            let stats = set.stats();
            assert_eq!((stats.standable_cells, stats.components), (0, 0), "{stats}");
            assert_eq!(set.fraction_in_largest_component(), 0.0);
            assert_eq!(set.component_cells(0), 0);
            assert!(set.sample_pairs(map, 1000, 1).is_empty());
            assert!(set.sample_positions(map, 1000, 1).is_empty());
        }
        // With no robot at all, the strip is standable.
        assert!(Standable::new(&full, 0.0, 0.01).component_count() > 0);
    }

    /// Components of the marked cells by 4-connectivity, to compare.
    fn four_connected(set: &Standable) -> usize {
        let [nx, ny] = set.cells;
        let mut seen: Vec<bool> = set.labels.iter().map(|&l| l == NONE).collect();
        let mut count = 0;
        let mut stack = Vec::new();
        for seed in 0..seen.len() {
            if seen[seed] {
                continue;
            }
            count += 1;
            seen[seed] = true;
            stack.push(seed);
            while let Some(k) = stack.pop() {
                let (i, j) = (k % nx, k / nx);
                let mut visit = |n: usize| {
                    if !seen[n] {
                        seen[n] = true;
                        stack.push(n);
                    }
                };
                if i > 0 {
                    visit(k - 1);
                }
                if i + 1 < nx {
                    visit(k + 1);
                }
                if j > 0 {
                    visit(k - nx);
                }
                if j + 1 < ny {
                    visit(k + nx);
                }
            }
        }
        count
    }

    #[test]
    fn shipped_maps_report_and_build_fast() {
        for name in ["lab.yaml", "lab_patrol.yaml", "tb3_sandbox.yaml", "depot.yaml"] {
            let t = Instant::now();
            let map = load(name);
            let loaded = t.elapsed();
            let t = Instant::now();
            let set = Standable::new(&map, R, MARGIN);
            let built = t.elapsed();
            let stats = set.stats();
            let sizes: Vec<usize> = (0..stats.components.min(5) as u32)
                .map(|c| set.component_cells(c))
                .collect();
            let t = Instant::now();
            let pairs = set.sample_pairs(&map, 1000, 9);
            let sampled = t.elapsed();
            eprintln!(
                "{name}: load {loaded:.2?}, build {built:.2?}, 1000 pairs {sampled:.2?}; {stats}; \
                 largest sizes {sizes:?}; 4-connected components {}",
                four_connected(&set)
            );
            assert_eq!(pairs.len(), 1000, "{name}");
            assert_servable(&map, &set, &pairs);
            assert!(four_connected(&set) >= stats.components);
            assert!(stats.components >= 1 && stats.largest_component_share > 0.0);
        }
    }
}
