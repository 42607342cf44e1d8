//! The gracefully prepares graph Ω(L) over the library, and the weaker
//! prepares graph that the paper improves on (DESIGN §4).
//!
//! Φ₁ ⪰_G Φ₂ iff (i) G₁ ⊂ S₂, (ii) σ₁(t_f) = σ₂(0) and σ̇₁(t_f) = σ̇₂(0),
//! (iii) φ₁(t_f) = φ₂(0). Condition (ii) says both meet at one trim state, so
//! edges are found by giving every trim state an id (a perfect hash: direct
//! addressing on the finest grid lattice × the trim velocities), never by
//! testing pairs. Conditions (i) and (iii) depend only on the two palette
//! policies (funnels and gains are invariant under placement), so they are a
//! small palette × palette table.
//!
//! Storage is a hub CSR in both directions: trim state → policies that start
//! there, trim state → policies that end there, plus each policy's start
//! state id and its end key ([`NodeKeys`]), which trees read their costs
//! off. The successors of Φ₁ are the policies starting at Φ₁'s end state that
//! the table allows; the explicit edge list (for export and checks) is derived
//! from it.

use std::sync::Arc;

use serde::Serialize;

use crate::funnel::Funnel;
use crate::library::{diff, Library};
use crate::palette::{Palette, Policy};
use crate::sim::PositionState;

/// Compressed sparse rows: the targets of row r are `targets[offsets[r]..offsets[r+1]]`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Csr<T = u32> {
    /// Row starts, one more than the number of rows.
    pub offsets: Vec<u32>,
    /// Column indices (or whatever the rows hold).
    pub targets: Vec<T>,
}

impl<T: Copy + Default> Csr<T> {
    /// Build from (row, target) pairs by a counting sort; rows keep the
    /// pairs' order. `pairs` is walked twice, to count and to fill, so
    /// nothing of its size is held but the result.
    pub fn from_pairs<I: IntoIterator<Item = (u32, T)>>(rows: usize, pairs: impl Fn() -> I) -> Csr<T> {
        let mut offsets = vec![0u32; rows + 1];
        for (r, _) in pairs() {
            offsets[r as usize + 1] += 1;
        }
        for r in 0..rows {
            offsets[r + 1] += offsets[r];
        }
        let mut fill = offsets.clone();
        let mut targets = vec![T::default(); offsets[rows] as usize];
        for (r, t) in pairs() {
            targets[fill[r as usize] as usize] = t;
            fill[r as usize] += 1;
        }
        Csr { offsets, targets }
    }

    /// The targets of row `r`.
    #[inline]
    pub fn row(&self, r: u32) -> &[T] {
        &self.targets[self.offsets[r as usize] as usize..self.offsets[r as usize + 1] as usize]
    }

    /// The targets of rows `rows.start` to `rows.end − 1`, one after another.
    #[inline]
    pub fn row_span(&self, rows: std::ops::Range<usize>) -> &[T] {
        &self.targets[self.offsets[rows.start] as usize..self.offsets[rows.end] as usize]
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Heap bytes.
    pub fn bytes(&self) -> usize {
        std::mem::size_of::<u32>() * self.offsets.len() + std::mem::size_of::<T>() * self.targets.len()
    }
}

/// What a tree needs of each node to read the node's cost to go off its
/// keys ([`crate::tree::Tree`]): its end key, (trim state s where it ends) ·
/// classes + (its junction class c), and its palette entry, for its weight
/// (through its stencil, the library's). 4 B a node, shared by the graph
/// and every tree built on it.
#[derive(Debug)]
pub struct NodeKeys {
    end_key: Vec<u32>,
    /// Each node's stencil (the library's array).
    stencil: Arc<[u16]>,
    /// Each stencil's palette entry.
    stencil_palette: Vec<u16>,
    classes: u32,
}

impl NodeKeys {
    /// Node `a`'s end key: end state · classes + junction class.
    #[inline]
    pub fn end_key(&self, a: u32) -> u32 {
        self.end_key[a as usize]
    }

    /// Node `a`'s palette entry.
    #[inline]
    pub fn palette(&self, a: u32) -> usize {
        usize::from(self.stencil_palette[usize::from(self.stencil[a as usize])])
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.end_key.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.end_key.is_empty()
    }

    /// Heap bytes of its own (the stencils are the library's).
    pub fn bytes(&self) -> usize {
        self.end_key.len() * std::mem::size_of::<u32>()
            + self.stencil_palette.len() * std::mem::size_of::<u16>()
    }
}

/// The gracefully prepares graph of a library.
#[derive(Debug, Clone)]
pub struct Graph {
    start_state: Vec<u32>,
    nodes: Arc<NodeKeys>,
    starting: Csr,
    ending: Csr,
    graceful: Vec<bool>,
    palette_len: usize,
    /// Each palette policy's junction class: the index of its row of
    /// `graceful` among the distinct rows.
    class: Vec<u8>,
    /// A palette policy of each class.
    class_rep: Vec<u16>,
    edges: usize,
}

/// Whether palette policy `a` gracefully prepares `b` when `a` ends where `b`
/// starts: (i) G_a ⊂ S_b, (ii) equal acceleration and lean at the junction
/// (position and velocity are the shared trim state), (iii) equal feedback
/// law (gains and feed-forward torque).
pub fn prepares_at_trim(palette: &Palette, a: &Policy, b: &Policy) -> bool {
    let model = &palette.params.model;
    let end = a.primitive.reference(model, a.primitive.duration);
    let start = b.primitive.reference(model, 0.0);
    let same = |x: f64, y: f64| (x - y).abs() <= 1e-9;
    // In the local frames: a trim junction has zero acceleration, lean and
    // torque in every orientation, so comparing magnitudes is enough.
    let junction = (0..2).all(|i| {
        same(end[i].acc.abs(), start[i].acc.abs())
            && same(end[i].lean.abs(), start[i].lean.abs())
            && same(end[i].torque.abs(), start[i].torque.abs())
    });
    a.funnel.goal_inside_start_of(&b.funnel) && junction && a.law == b.law
}

impl Graph {
    /// Build the graph of `library` by hashing trim states.
    pub fn build(library: &Library) -> Graph {
        let palette = &library.palette;
        let n = library.len();
        let hasher = TrimHasher::new(library);
        let mut start_state = Vec::with_capacity(n);
        let mut end_state = Vec::with_capacity(n);
        for placed in library.placements() {
            start_state.push(hasher.key(&placed.start_state(palette)));
            end_state.push(hasher.key(&placed.end_state(palette)));
        }
        // Compact the sparse keys into dense state ids.
        let mut dense = vec![u32::MAX; hasher.capacity()];
        let mut states = 0u32;
        for k in start_state.iter_mut().chain(end_state.iter_mut()) {
            let slot = &mut dense[*k as usize];
            if *slot == u32::MAX {
                *slot = states;
                states += 1;
            }
            *k = *slot;
        }
        let by_row = |rows: usize, of: &[u32]| {
            Csr::from_pairs(rows, || of.iter().enumerate().map(|(i, &s)| (s, i as u32)))
        };
        let starting = by_row(states as usize, &start_state);
        let m = palette.policies.len();
        let graceful: Vec<bool> = (0..m * m)
            .map(|ab| prepares_at_trim(palette, &palette.policies[ab / m], &palette.policies[ab % m]))
            .collect();
        let (class, class_rep) = junction_classes(&graceful, m);
        let classes = class_rep.len() as u32;
        assert!(
            u64::from(states) * u64::from(classes) <= u64::from(u32::MAX),
            "{states} trim states × {classes} junction classes do not fit u32 keys"
        );
        let (stencil, stencil_palette) = library.node_stencils();
        let mut end_key = end_state;
        for (k, &st) in end_key.iter_mut().zip(stencil.iter()) {
            *k = *k * classes + u32::from(class[usize::from(stencil_palette[usize::from(st)])]);
        }
        let ending = by_row((states * classes) as usize, &end_key);
        let mut graph = Graph {
            start_state,
            nodes: Arc::new(NodeKeys {
                end_key,
                stencil,
                stencil_palette,
                classes,
            }),
            starting,
            ending,
            graceful,
            palette_len: m,
            class,
            class_rep,
            edges: 0,
        };
        graph.edges = graph.count_edges();
        graph
    }

    fn count_edges(&self) -> usize {
        // Per state: (policies ending there by palette index) × (starting there by palette index).
        let m = self.palette_len;
        let mut ends = vec![0usize; m];
        let mut starts = vec![0usize; m];
        let mut total = 0;
        for s in 0..self.starting.rows() as u32 {
            ends.iter_mut().for_each(|c| *c = 0);
            starts.iter_mut().for_each(|c| *c = 0);
            for &a in self.ending_at(s) {
                ends[self.nodes.palette(a)] += 1;
            }
            for &b in self.starting.row(s) {
                starts[self.nodes.palette(b)] += 1;
            }
            for (a, &ea) in ends.iter().enumerate().filter(|(_, &e)| e > 0) {
                for (b, &sb) in starts.iter().enumerate().filter(|(_, &e)| e > 0) {
                    if self.graceful[a * m + b] {
                        total += ea * sb;
                    }
                }
            }
        }
        total
    }

    /// Whether node `a` gracefully prepares node `b`.
    #[inline]
    pub fn prepares(&self, a: u32, b: u32) -> bool {
        self.end_state_of(a) == self.start_state[b as usize]
            && self.graceful[self.nodes.palette(a) * self.palette_len + self.nodes.palette(b)]
    }

    /// Nodes that `a` gracefully prepares.
    pub fn successors(&self, a: u32) -> impl Iterator<Item = u32> + '_ {
        self.starting
            .row(self.end_state_of(a))
            .iter()
            .copied()
            .filter(move |&b| self.prepares(a, b))
    }

    /// Nodes that gracefully prepare `b`.
    pub fn predecessors(&self, b: u32) -> impl Iterator<Item = u32> + '_ {
        self.ending_at(self.start_state[b as usize])
            .iter()
            .copied()
            .filter(move |&a| self.prepares(a, b))
    }

    /// Number of junction classes: sets of palette policies that gracefully
    /// prepare the same palette policies (one when every junction is
    /// graceful; one per G size with the narrow scales).
    pub fn junction_classes(&self) -> usize {
        self.class_rep.len()
    }

    /// The junction class of palette policy `palette`.
    #[inline]
    pub fn junction_class(&self, palette: usize) -> usize {
        usize::from(self.class[palette])
    }

    /// Whether policies of junction class `class` gracefully prepare
    /// palette policy `palette` where they meet.
    #[inline]
    pub fn class_prepares(&self, class: usize, palette: usize) -> bool {
        self.graceful[usize::from(self.class_rep[class]) * self.palette_len + palette]
    }

    /// Nodes that end at trim state `s` (class by class).
    #[inline]
    pub(crate) fn ending_at(&self, s: u32) -> &[u32] {
        let classes = self.nodes.classes as usize;
        self.ending
            .row_span(s as usize * classes..(s as usize + 1) * classes)
    }

    /// Nodes whose end key ([`NodeKeys::end_key`]) is `k`: those that end
    /// at trim state k / classes in junction class k % classes, in id
    /// order.
    #[inline]
    pub(crate) fn ending_in(&self, k: u32) -> &[u32] {
        self.ending.row(k)
    }

    /// Nodes that start at trim state `s`.
    #[inline]
    pub(crate) fn starting_at(&self, s: u32) -> &[u32] {
        self.starting.row(s)
    }

    /// The trim state id where node `a` ends.
    #[inline]
    pub(crate) fn end_state_of(&self, a: u32) -> u32 {
        self.nodes.end_key(a) / self.nodes.classes
    }

    /// Each node's end key and palette entry, as trees read them.
    pub fn nodes(&self) -> &Arc<NodeKeys> {
        &self.nodes
    }

    /// The trim state id where node `b` starts.
    #[inline]
    pub(crate) fn start_state_of(&self, b: u32) -> u32 {
        self.start_state[b as usize]
    }

    /// Number of gracefully prepares edges.
    pub fn edge_count(&self) -> usize {
        self.edges
    }

    /// Number of distinct trim states.
    pub fn state_count(&self) -> usize {
        self.starting.rows()
    }

    /// The explicit forward edge list, for export and checks.
    pub fn to_csr(&self) -> Csr {
        let n = self.start_state.len();
        Csr::from_pairs(n, || {
            (0..n as u32).flat_map(|a| self.successors(a).map(move |b| (a, b)))
        })
    }

    /// Heap bytes of the graph.
    pub fn bytes(&self) -> usize {
        4 * self.start_state.len() + self.nodes.bytes() + self.starting.bytes() + self.ending.bytes()
    }
}

/// Each palette policy's class (its row of the m × m table among the
/// distinct rows, in order of first appearance) and a representative of
/// each class.
fn junction_classes(graceful: &[bool], m: usize) -> (Vec<u8>, Vec<u16>) {
    let mut class = Vec::with_capacity(m);
    let mut rep: Vec<u16> = Vec::new();
    let row = |a: usize| &graceful[a * m..(a + 1) * m];
    for a in 0..m {
        let c = rep
            .iter()
            .position(|&r| row(usize::from(r)) == row(a))
            .unwrap_or_else(|| {
                rep.push(a as u16);
                rep.len() - 1
            });
        class.push(u8::try_from(c).expect("at most 256 junction classes"));
    }
    (class, rep)
}

/// Direct addressing of trim states: the finest grid lattice × the distinct
/// trim velocities of the palette's rotations.
struct TrimHasher {
    origin: [i64; 2],
    cols: u64,
    rows: u64,
    spacing: f64,
    velocities: Vec<[f64; 2]>,
}

impl TrimHasher {
    fn new(library: &Library) -> Self {
        let velocities = library.palette.trim_velocities();
        let spacing = library.finest_spacing;
        let reach = library
            .palette
            .policies
            .iter()
            .map(|p| {
                p.primitive.displacement[0]
                    .abs()
                    .max(p.primitive.displacement[1].abs())
            })
            .fold(0.0, f64::max);
        let (mut lo, mut hi) = ([i64::MAX; 2], [i64::MIN; 2]);
        for origin in library.origins() {
            for i in 0..2 {
                let k = (origin[i] / spacing).round() as i64;
                lo[i] = lo[i].min(k);
                hi[i] = hi[i].max(k);
            }
        }
        let pad = (reach / spacing).ceil() as i64 + 1;
        if library.is_empty() {
            (lo, hi) = ([0; 2], [0; 2]);
        }
        TrimHasher {
            origin: [lo[0] - pad, lo[1] - pad],
            cols: (hi[0] - lo[0] + 2 * pad + 1) as u64,
            rows: (hi[1] - lo[1] + 2 * pad + 1) as u64,
            spacing,
            velocities,
        }
    }

    fn capacity(&self) -> usize {
        (self.cols * self.rows) as usize * self.velocities.len()
    }

    fn key(&self, s: &PositionState) -> u32 {
        let c = ((s[0] / self.spacing).round() as i64 - self.origin[0]) as u64;
        let r = ((s[1] / self.spacing).round() as i64 - self.origin[1]) as u64;
        let v = Palette::trim_velocity_index(&self.velocities, [s[2], s[3]])
            .expect("every trim velocity is one of the palette's") as u64;
        ((r * self.cols + c) * self.velocities.len() as u64 + v) as u32
    }
}

/// Whether G of node `a` lies inside S of node `b` wherever they are: the
/// prepares relation (condition (i) alone). The funnels are balls of one
/// aspect in the norm of S, so `G_a ⊂ S_b` iff `‖c_a − c_b‖_b + g_a ρ_a/ρ_b ≤ 1`.
pub fn goal_inside_start(a: &Funnel, a_end: &PositionState, b: &Funnel, b_start: &PositionState) -> bool {
    let offset = b.norm(&diff(a_end, b_start));
    offset + a.goal_ratio * (a.pos_radius / b.pos_radius).max(a.vel_radius / b.vel_radius) <= 1.0 + 1e-12
}

/// Number of edges of the prepares graph (condition (i) only): for every
/// node, the nodes whose start domain holds its goal domain, found through
/// the library's start index.
pub fn prepares_edge_count(library: &Library) -> usize {
    (0..library.len() as u32)
        .map(|a| {
            let end = library.end_state(a);
            let fa = &library.policy(a).funnel;
            library
                .start_candidates(&end)
                .filter(|&b| goal_inside_start(fa, &end, &library.policy(b).funnel, &library.start_state(b)))
                .count()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use super::*;
    use crate::library::tests::{lab_library, small_library};

    #[test]
    fn every_graceful_edge_meets_conditions_i_to_iii_and_none_is_missed() {
        let (_, lib) = small_library();
        let graph = Graph::build(lib);
        let found: BTreeSet<(u32, u32)> = {
            let csr = graph.to_csr();
            (0..lib.len() as u32)
                .flat_map(|a| csr.row(a).iter().map(move |&b| (a, b)))
                .collect()
        };
        assert_eq!(found.len(), graph.edge_count());
        let model = lib.palette.params.model;
        let mut expected = BTreeSet::new();
        for a in 0..lib.len() as u32 {
            let (pa, end) = (lib.policy(a), lib.reference(a, lib.policy(a).primitive.duration));
            for b in 0..lib.len() as u32 {
                let (pb, start) = (lib.policy(b), lib.reference(b, 0.0));
                // (ii) in the world frame: position, velocity, acceleration, lean.
                let meet = (0..2).all(|i| {
                    [
                        end[i].pos - start[i].pos,
                        end[i].vel - start[i].vel,
                        end[i].acc - start[i].acc,
                        end[i].lean - start[i].lean,
                    ]
                    .iter()
                    .all(|d| d.abs() < 1e-9)
                });
                // (i) with the ellipsoid matrices, (iii) with the laws.
                let g_in_s = pa.funnel.goal_inside_start_of(&pb.funnel);
                let same_law =
                    pa.law == pb.law && (0..2).all(|i| (end[i].torque - start[i].torque).abs() < 1e-9);
                if meet && g_in_s && same_law {
                    expected.insert((a, b));
                }
            }
            let _ = model;
        }
        assert_eq!(found, expected);
        assert!(
            found.len() > lib.len(),
            "a graph worth testing: {} edges",
            found.len()
        );
    }

    #[test]
    fn prepares_graph_contains_the_graceful_graph() {
        let lib = lab_library();
        let graph = Graph::build(lib);
        assert!(prepares_edge_count(lib) >= graph.edge_count());
        for a in (0..lib.len() as u32).step_by(7) {
            for b in graph.successors(a) {
                let fa = &lib.policy(a).funnel;
                assert!(goal_inside_start(
                    fa,
                    &lib.end_state(a),
                    &lib.policy(b).funnel,
                    &lib.start_state(b)
                ));
                assert!(graph.predecessors(b).any(|p| p == a));
            }
        }
    }

    #[test]
    fn graph_numbering_is_deterministic() {
        let (map, lib) = small_library();
        let again = crate::library::Library::instantiate(lib.palette.clone(), map, &lib.params);
        assert_eq!(Graph::build(&again).to_csr(), Graph::build(lib).to_csr());
    }
}
