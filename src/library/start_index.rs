//! The start index: which placed policies' start domains S may hold a
//! state, in O(policies nearby) whatever the library's size, at 8 bytes a
//! policy.
//!
//! A start domain is filed once, under the grid cell of its own start
//! position σ(0) (its *home* cell), and a query reads the cells within the
//! widest S of the library around the state. That reads about as many
//! entries as filing each S under every cell it touches (the cells around
//! a state hold the domains that reach it), where a full-size S touches
//! about five: on depot (4.68 M policies) the index is 38 MB (75 MB with
//! the 16-byte entries of before, and the peak resident set of `navd
//! library` fell from 2.57 GB to 0.43 GB with those).
//! Domains wider than a cell (the capture's) would widen every query, so
//! they are filed again, whole, under every cell they touch, and a query
//! reads those from its own cell only.
//!
//! Entries carry what [`Entry::holds`] needs, so a query touches nothing
//! else: the grid point of σ(0) (as the placement round's integer indices,
//! from which the origin is recomputed to the bit) and the placement
//! (palette entry and orientation), whose start velocity and radii are a
//! small table. Home entries are bucketed by cell and trim velocity, so a
//! query reads only the velocities within reach of the state's, and they
//! keep the grid point as a byte offset a side from their cell's corner
//! ([`HomeEntry`]): a cell spans a few grid steps of any round.

use crate::funnel::ellipse_norm;
use crate::graph::Csr;
use crate::library::{diff, PlacedPolicy};
use crate::map::Map;
use crate::palette::Palette;
use crate::primitive::Orientation;
use crate::sim::PositionState;

/// A bucket grid over start states, with each S filed under its home cell
/// (and the wide ones under every cell they touch).
#[derive(Debug, Clone)]
pub(super) struct StartIndex {
    min: [f64; 2],
    cell: f64,
    cols: usize,
    rows: usize,
    velocities: Vec<[f64; 2]>,
    /// The largest velocity radius of any S: trim velocities farther than
    /// this from a state's cannot have an S that holds it.
    vel_reach: f64,
    /// The largest position radius of an S that is not wide: the home cells
    /// within it of a state hold every narrow S that may hold the state.
    reach: f64,
    /// Per placement (`palette * 4 + orientation`): what its S is.
    placements: Vec<Placement>,
    /// Grid spacing of each placement round (m).
    spacings: Vec<f64>,
    /// Every entry, by home cell and trim velocity: bucket k's (see
    /// [`StartIndex::bucket`]) are row k, in id order.
    home: Csr<HomeEntry>,
    /// The wide entries again, by cell only, under every cell they touch.
    wide: Csr<Entry>,
}

/// What the S of one placement (palette entry, orientation) is.
#[derive(Debug, Clone, Copy, Default)]
struct Placement {
    /// σ(0)'s velocity in the world frame, as [`Library::start_state`](super::Library::start_state) has it.
    velocity: [f64; 2],
    /// Index into the trim velocities.
    trim: u8,
    pos_radius: f64,
    vel_radius: f64,
    /// Its S is wider than a cell.
    wide: bool,
}

/// A start domain as a query reads it, and as the wide ones are filed: 16
/// bytes (home entries are filed as [`HomeEntry`], 8).
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Entry {
    /// Grid indices of σ(0) on its round's grid.
    i: i32,
    j: i32,
    /// The node.
    pub(super) id: u32,
    palette: u16,
    orientation: Orientation,
    round: u8,
}

/// An entry as filed under its home cell: 8 bytes. The grid indices are
/// offsets from the cell's base ([`StartIndex::cell_base`]) on the entry's
/// round's grid, and the placement and round share 16 bits.
#[derive(Debug, Clone, Copy, Default)]
struct HomeEntry {
    id: u32,
    /// `palette * 4 + orientation` in the low 12 bits, the round above.
    placement_round: u16,
    di: u8,
    dj: u8,
}

/// Bits of [`HomeEntry::placement_round`] that hold the placement.
const PLACEMENT_BITS: u32 = 12;

impl Entry {
    fn placement<'a>(&self, index: &'a StartIndex) -> &'a Placement {
        &index.placements[self.palette as usize * 4 + self.orientation.0 as usize]
    }

    /// σ(0)'s position, as placement computed it.
    fn origin(&self, index: &StartIndex) -> [f64; 2] {
        let spacing = index.spacings[self.round as usize];
        [f64::from(self.i) * spacing, f64::from(self.j) * spacing]
    }

    /// Whether S holds `s`: [`crate::funnel::Funnel::in_start`] of its
    /// policy, to the bit.
    pub(super) fn holds(&self, index: &StartIndex, s: &PositionState) -> bool {
        let p = self.placement(index);
        let o = self.origin(index);
        let start = [o[0], o[1], p.velocity[0], p.velocity[1]];
        ellipse_norm(&diff(s, &start), p.pos_radius, p.vel_radius) <= 1.0
    }
}

impl StartIndex {
    /// The index of `policies` (each with its node id), placed on `map`
    /// from `palette` in rounds of the grid `spacings`.
    pub(super) fn build(
        map: &Map,
        palette: &Palette,
        spacings: &[f64],
        policies: impl Iterator<Item = (u32, PlacedPolicy)>,
    ) -> StartIndex {
        let [min, max] = map.bounds();
        let full_size = || palette.policies.iter().filter(|p| p.scale == 0);
        // Cells the size of the smallest full-size S: most S span two or
        // three home cells a side, only the capture's is wider.
        let cell = (2.0
            * full_size()
                .map(|p| p.funnel.pos_radius)
                .fold(f64::INFINITY, f64::min))
        .max(1e-3);
        let velocities = palette.trim_velocities();
        assert!(
            velocities.len() <= 64,
            "a query's trim velocities are a 64-bit set"
        );
        let mut placements = vec![Placement::default(); palette.policies.len() * 4];
        for (k, policy) in palette.policies.iter().enumerate() {
            for o in Orientation::ALL {
                let velocity = o.rotate(policy.primitive.start_velocity);
                let trim = Palette::trim_velocity_index(&velocities, velocity)
                    .expect("start velocities are the palette's");
                placements[k * 4 + o.0 as usize] = Placement {
                    velocity,
                    trim: u8::try_from(trim).expect("a palette has fewer than 256 trim velocities"),
                    pos_radius: policy.funnel.pos_radius,
                    vel_radius: policy.funnel.vel_radius,
                    wide: policy.funnel.pos_radius > cell,
                };
            }
        }
        let narrow = palette
            .policies
            .iter()
            .map(|p| p.funnel.pos_radius)
            .filter(|&r| r <= cell);
        let cols = ((max[0] - min[0]) / cell).ceil() as usize + 1;
        let rows = ((max[1] - min[1]) / cell).ceil() as usize + 1;
        let mut index = StartIndex {
            min,
            cell,
            cols,
            rows,
            velocities,
            vel_reach: palette
                .policies
                .iter()
                .map(|p| p.funnel.vel_radius)
                .fold(0.0, f64::max),
            reach: narrow.fold(0.0, f64::max),
            placements,
            spacings: spacings.to_vec(),
            home: Csr::default(),
            wide: Csr::default(),
        };
        let entries: Vec<Entry> = policies.map(|(id, placed)| index.entry(id, &placed)).collect();
        let buckets = index.cols * index.rows * index.velocities.len();
        let home = Csr::from_pairs(buckets, || entries.iter().map(|e| index.file(e)));
        let wide_cells = |e: &Entry| {
            let p = e.placement(&index);
            if !p.wide {
                return Vec::new();
            }
            let (o, r) = (e.origin(&index), p.pos_radius);
            let lo = index.clamped_cell([o[0] - r, o[1] - r]);
            let hi = index.clamped_cell([o[0] + r, o[1] + r]);
            (lo.1..=hi.1)
                .flat_map(|row| (lo.0..=hi.0).map(move |c| (c, row)))
                .map(|c| index.cell_index(c) as u32)
                .collect()
        };
        let wide = Csr::from_pairs(index.cols * index.rows, || {
            entries
                .iter()
                .flat_map(|e| wide_cells(e).into_iter().map(move |cell| (cell, *e)))
        });
        index.home = home;
        index.wide = wide;
        index
    }

    fn entry(&self, id: u32, placed: &PlacedPolicy) -> Entry {
        let spacing = self.spacings[placed.round as usize];
        let grid = |x: f64| {
            let i = (x / spacing).round();
            debug_assert_eq!(
                (i * spacing).to_bits(),
                x.to_bits(),
                "an origin off its round's grid"
            );
            i as i32
        };
        Entry {
            i: grid(placed.origin[0]),
            j: grid(placed.origin[1]),
            id,
            palette: placed.palette,
            orientation: placed.orientation,
            round: placed.round,
        }
    }

    /// The grid index, on round `round`'s grid along `axis`, one below the
    /// first that cell column (or row) `c` may hold: an origin o of the
    /// cell has o ≥ min + c · cell, up to rounding, which the one below
    /// absorbs.
    fn cell_base(&self, axis: usize, c: usize, round: u8) -> i64 {
        ((self.min[axis] + c as f64 * self.cell) / self.spacings[round as usize]).floor() as i64 - 1
    }

    /// `e` as filed under its home cell, with its home bucket (the cell's
    /// row for its trim velocity).
    fn file(&self, e: &Entry) -> (u32, HomeEntry) {
        let (c, r) = self.clamped_cell(e.origin(self));
        let bucket = self.bucket(self.cell_index((c, r)), e.placement(self).trim) as u32;
        let offset = |axis: usize, cell: usize, i: i32| {
            u8::try_from(i64::from(i) - self.cell_base(axis, cell, e.round))
                .expect("a home cell spans fewer than 255 grid steps of every round")
        };
        let placement = e.palette as usize * 4 + e.orientation.0 as usize;
        assert!(
            placement < 1 << PLACEMENT_BITS && e.round < 1 << (16 - PLACEMENT_BITS),
            "a home entry holds 1024 palette entries and 16 rounds"
        );
        let home = HomeEntry {
            id: e.id,
            placement_round: placement as u16 | u16::from(e.round) << PLACEMENT_BITS,
            di: offset(0, c, e.i),
            dj: offset(1, r, e.j),
        };
        (bucket, home)
    }

    /// The entry filed as `h` under cell `cell`.
    fn unfile(&self, h: &HomeEntry, cell: usize) -> Entry {
        let (c, r) = (cell % self.cols, cell / self.cols);
        let round = (h.placement_round >> PLACEMENT_BITS) as u8;
        let placement = h.placement_round & ((1 << PLACEMENT_BITS) - 1);
        Entry {
            i: (self.cell_base(0, c, round) + i64::from(h.di)) as i32,
            j: (self.cell_base(1, r, round) + i64::from(h.dj)) as i32,
            id: h.id,
            palette: placement / 4,
            orientation: Orientation((placement % 4) as u8),
            round,
        }
    }

    fn clamped_cell(&self, p: [f64; 2]) -> (usize, usize) {
        let c = ((p[0] - self.min[0]) / self.cell)
            .floor()
            .clamp(0.0, (self.cols - 1) as f64);
        let r = ((p[1] - self.min[1]) / self.cell)
            .floor()
            .clamp(0.0, (self.rows - 1) as f64);
        (c as usize, r as usize)
    }

    fn cell_index(&self, (c, r): (usize, usize)) -> usize {
        r * self.cols + c
    }

    /// The cells of the box `[p − radius, p + radius]`, row by row.
    fn cells_within(&self, p: [f64; 2], radius: f64) -> impl Iterator<Item = usize> + '_ {
        let lo = self.clamped_cell([p[0] - radius, p[1] - radius]);
        let hi = self.clamped_cell([p[0] + radius, p[1] + radius]);
        (lo.1..=hi.1).flat_map(move |r| (lo.0..=hi.0).map(move |c| self.cell_index((c, r))))
    }

    /// Home bucket of the entries of `cell` with trim velocity `trim`.
    fn bucket(&self, cell: usize, trim: u8) -> usize {
        cell * self.velocities.len() + trim as usize
    }

    /// The home entries of `cell` with trim velocities `trims`, one bucket
    /// after another.
    fn home_entries(&self, cell: usize, trims: std::ops::Range<u8>) -> impl Iterator<Item = Entry> + '_ {
        self.home
            .row_span(self.bucket(cell, trims.start)..self.bucket(cell, trims.end))
            .iter()
            .map(move |h| self.unfile(h, cell))
    }

    /// Entries whose start position lies within `radius` of `p`, each once.
    pub(super) fn entries_within(&self, p: [f64; 2], radius: f64) -> impl Iterator<Item = Entry> + '_ {
        let trims = self.velocities.len() as u8;
        self.cells_within(p, radius)
            .flat_map(move |cell| self.home_entries(cell, 0..trims))
            .filter(move |e| {
                let o = e.origin(self);
                (o[0] - p[0]).hypot(o[1] - p[1]) <= radius
            })
    }

    /// Entries whose S may hold `s`: a superset of those that do, each once,
    /// with every S whose position disk (a hair wider) holds s's position.
    pub(super) fn candidates<'a>(&'a self, s: &PositionState) -> impl Iterator<Item = Entry> + 'a {
        let p = [s[0], s[1]];
        let vel = [s[2], s[3]];
        // The trim velocities within reach of the state's, as a bit set.
        let trims = self
            .velocities
            .iter()
            .enumerate()
            .filter(|(_, w)| (w[0] - vel[0]).hypot(w[1] - vel[1]) <= self.vel_reach)
            .fold(0u64, |m, (k, _)| m | 1 << k);
        let each = move || (0..64u8).filter(move |&k| trims >> k & 1 == 1);
        let own = self.cell_index(self.clamped_cell(p));
        let narrow = self
            .cells_within(p, self.reach)
            .flat_map(move |cell| each().flat_map(move |t| self.home_entries(cell, t..t + 1)))
            .filter(|e| !e.placement(self).wide);
        let wide = self
            .wide
            .row(own as u32)
            .iter()
            .copied()
            .filter(move |e| trims >> e.placement(self).trim & 1 == 1);
        narrow.chain(wide).filter(move |e| {
            let o = e.origin(self);
            // Loose by a millionth: S's own test and the prepares check's
            // 1e-12 tolerance must never find what this leaves out.
            let r = e.placement(self).pos_radius * (1.0 + 1e-6);
            (o[0] - p[0]).powi(2) + (o[1] - p[1]).powi(2) <= r * r
        })
    }

    /// Bytes the index keeps.
    pub(super) fn bytes(&self) -> usize {
        use std::mem::size_of;
        self.home.bytes() + self.wide.bytes() + self.placements.len() * size_of::<Placement>()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_home_entry_is_eight_bytes() {
        assert_eq!(std::mem::size_of::<HomeEntry>(), 8);
    }
}
