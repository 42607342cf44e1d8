//! The library L(Π, M): palette policies placed on a map (DESIGN §4).
//!
//! Every verified palette policy is placed at every point of a world-aligned
//! grid (spacing d, then d/2, d/4 … in later coverage rounds) in each of the
//! four orientations, and kept only where its outer funnel D', grown by the
//! robot's radius, stays inside the map and clear of obstacles. Placement
//! uses the map's conservative clearance field, and exact geometry where
//! the field is too low to tell, so a kept policy is clear by construction
//! (tests check it independently with exact geometry).
//!
//! Coverage is the fraction of the bounded position state space (free x, y
//! and |ẋ|, |ẏ| ≤ v_max) inside the union of start domains, by uniform
//! sampling; below the target the grid is halved, up to a maximum of rounds,
//! and every round is reported.
//!
//! A policy on a halved grid starts and ends on the finer lattice: its net
//! motion is a multiple of d, so no primitive links it back to the coarse
//! grid. Such policies form their own lattice cosets; they count for coverage
//! and connect among themselves, but a goal on another coset is unreachable
//! from them, and the tree says so (infinite cost to go).

use std::cell::OnceCell;
use std::sync::Arc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::map::Map;
use crate::model::BallbotParams;
use crate::palette::{NarrowParams, Palette, Policy};
use crate::primitive::{AxisReference, Orientation, CAPTURE};
use crate::sim::PositionState;

mod start_index;
use start_index::StartIndex;

/// How a library is instantiated and its coverage measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LibraryParams {
    /// The robot's footprint radius (m): D' is grown by it.
    pub robot_radius: f64,
    /// Coverage at which grid halving stops (0–1).
    pub coverage_target: f64,
    /// Grid rounds at most (1 = the d grid only). Connectors take a robot
    /// into the library from wherever it stands ([`crate::connector`]), so
    /// for point goals the halved grids' start domains no longer decide
    /// what is served: with 1 round instead of 3, the same seeded pairs on
    /// lab and depot were all served, with the same closed-loop times
    /// (depot's median 17.75 s against 17.64 s) and pushes recovered, for
    /// 0.73 M policies on depot instead of 4.68 M. But a moving goal is a
    /// cruise's end state, so one off the d grid (a patrol's (2.25, 0.75)
    /// at 0.5 m/s) needs the halved grids' cruises: the default stays 3.
    pub max_rounds: usize,
    /// Speed bound of the position state space for coverage (m/s).
    pub v_max: f64,
    /// Uniform samples per coverage estimate.
    pub coverage_samples: usize,
    /// Seed of the coverage samples.
    pub seed: u64,
}

impl Default for LibraryParams {
    fn default() -> Self {
        LibraryParams {
            robot_radius: 0.25,
            coverage_target: 0.5,
            max_rounds: 3,
            v_max: 0.5,
            coverage_samples: 20_000,
            seed: 7,
        }
    }
}

/// A palette policy placed on the map, as [`Library::placed`] reads it
/// off the library (which keeps 2 B a node, not this).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlacedPolicy {
    /// World position of the policy's local origin, σ(0) (m).
    pub origin: [f64; 2],
    /// Index into the palette.
    pub palette: u16,
    /// Orientation of the local frame.
    pub orientation: Orientation,
    /// Coverage round whose grid placed it (0 = spacing d).
    pub round: u8,
}

/// One coverage round as reported.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CoverageRound {
    /// 0 for the d grid, 1 for d/2, … then one round per narrow scale.
    pub round: usize,
    /// The narrow scale it placed (0 = full size).
    pub scale: u8,
    /// Grid spacing of this round (m).
    pub spacing: f64,
    /// Library size after this round.
    pub policies: usize,
    /// Covered fraction of the bounded position state space after this round.
    pub coverage: f64,
}

/// The library: placed policies in a deterministic order (round, grid row,
/// grid column, palette index, orientation); a policy's index in it is its
/// node id in every graph and tree.
///
/// Every placed policy is a stencil (palette entry, orientation) at a
/// point of its round's grid, and placement numbers them point by point,
/// so the library keeps each node's stencil (2 B) and each grid point's
/// first node (4 B a point, [`Lattice`]): a node's point, and so its
/// origin, is found by a binary search over its round's points
/// ([`Library::placed`]), and a walk over all of them needs none
/// ([`Library::placements`]).
#[derive(Debug, Clone)]
pub struct Library {
    /// The palette the policies come from.
    pub palette: Arc<Palette>,
    /// Instantiation parameters.
    pub params: LibraryParams,
    /// Each node's stencil: an index into `stencils` (shared with the
    /// graph's [`crate::graph::NodeKeys`]).
    stencil_of: Arc<[u16]>,
    /// Coverage, round by round.
    pub rounds: Vec<CoverageRound>,
    /// Spacing of the finest grid used (m).
    pub finest_spacing: f64,
    index: StartIndex,
    stencils: Vec<Stencil>,
    /// Each round's grid, with where its nodes sit (one per round).
    lattices: Vec<Lattice>,
}

impl Library {
    /// Instantiate `palette` on `map`: its full-size policies on the d grid,
    /// halving the grid until the coverage target or the round limit is
    /// reached, then each narrow scale k on its own grid d/2ᵏ, in the band
    /// where scale k − 1 does not fit ([`narrow_band`]).
    pub fn instantiate(palette: Arc<Palette>, map: &Map, params: &LibraryParams) -> Library {
        match Library::instantiate_within(palette, map, params, usize::MAX) {
            Ok(library) => library,
            Err(e) => unreachable!("no Vec holds more than usize::MAX policies: {e}"),
        }
    }

    /// [`Library::instantiate`] within `max_policies`: placement stops at
    /// the first batch of grid rows (two per thread) past the budget, so a
    /// map too large for the service costs at most that many policies of
    /// memory (2 B each) and a few rows, never the whole site's.
    ///
    /// A site too large for every halving round still gets a library: the
    /// halving rounds are coverage (start domains for states off the d
    /// grid, cruises for moving goals off it), while the d grid and the
    /// narrow scales are where the robot can go at all. So a halving round
    /// past the budget is left out, with the finer ones (the library's
    /// `params.max_rounds` says how many were placed), and if a narrow
    /// round then passes it, the last halving round is taken back and the
    /// narrow rounds placed again. The library is the one placement with
    /// those halving rounds in the first place gives. Only a map whose d
    /// grid and narrow rounds alone need more than the budget is refused. A
    /// map within the budget gets exactly [`Library::instantiate`]'s
    /// library.
    pub fn instantiate_within(
        palette: Arc<Palette>,
        map: &Map,
        params: &LibraryParams,
        max_policies: usize,
    ) -> Result<Library, TooManyPolicies> {
        let stencils = Stencil::all(&palette, params.robot_radius);
        let samples = coverage_samples(map, params);
        let d = palette.params.primitives.d;
        let mut placing = Placing {
            map,
            palette: &palette,
            stencils: &stencils,
            samples: &samples,
            max_policies,
            covered: vec![false; samples.len()],
            stencil_of: Vec::new(),
            rounds: Vec::new(),
            spacings: Vec::new(),
            lattices: Vec::new(),
        };
        let mut params = *params;
        // What each halving round left covered, to go back to when a
        // narrow round passes the budget.
        let mut after_halving = Vec::new();
        for round in 0..params.max_rounds.max(1) {
            let grid = Grid {
                scale: 0,
                spacing: d / f64::from(1u32 << round),
                skip_coarse: round > 0,
                band: f64::INFINITY,
            };
            match placing.add(grid) {
                Ok(coverage) => {
                    after_halving.push(placing.covered.clone());
                    if coverage >= params.coverage_target {
                        break;
                    }
                }
                Err(e) if round == 0 => return Err(e),
                Err(_) => {
                    params.max_rounds = after_halving.len();
                    break;
                }
            }
        }
        // The narrow rounds, with one halving round fewer each time they
        // pass the budget: the rounds before are as a placement with fewer
        // rounds would place them, so they are kept, not placed again.
        loop {
            let halving = after_halving.len();
            let narrow = (1..=palette.params.narrow.scales).try_for_each(|scale| {
                let spacing = d * NarrowParams::factor(scale);
                placing
                    .add(Grid {
                        scale,
                        spacing,
                        skip_coarse: false,
                        band: narrow_band(&palette, &stencils, scale, spacing),
                    })
                    .map(|_| ())
            });
            match narrow {
                Ok(()) => break,
                Err(e) if halving <= 1 => return Err(e),
                Err(_) => {
                    params.max_rounds = halving - 1;
                    after_halving.pop();
                    let covered = after_halving.last().expect("the d grid's round").clone();
                    placing.back_to(halving - 1, covered);
                }
            }
        }
        let Placing {
            stencil_of,
            rounds,
            spacings,
            lattices,
            ..
        } = placing;
        let index = StartIndex::build(
            map,
            &palette,
            &spacings,
            lattices
                .iter()
                .enumerate()
                .flat_map(|(round, l)| l.placements(round, &stencil_of, &stencils)),
        );
        Ok(Library {
            palette,
            params,
            stencil_of: stencil_of.into(),
            rounds,
            finest_spacing: spacings.iter().copied().fold(d, f64::min),
            index,
            stencils,
            lattices,
        })
    }

    /// Number of placed policies.
    pub fn len(&self) -> usize {
        self.stencil_of.len()
    }

    /// Whether nothing could be placed.
    pub fn is_empty(&self) -> bool {
        self.stencil_of.is_empty()
    }

    /// Node `id`'s stencil.
    fn stencil(&self, id: u32) -> &Stencil {
        &self.stencils[usize::from(self.stencil_of[id as usize])]
    }

    /// Each node's stencil, and each stencil's palette entry: a node's
    /// palette entry is `palettes[stencils[id]]`.
    pub(crate) fn node_stencils(&self) -> (Arc<[u16]>, Vec<u16>) {
        let palettes = self.stencils.iter().map(|s| s.palette).collect();
        (self.stencil_of.clone(), palettes)
    }

    /// The palette entry of node `id`: an index into the palette.
    #[inline]
    pub fn palette_of(&self, id: u32) -> usize {
        usize::from(self.stencil(id).palette)
    }

    /// The palette policy behind node `id`.
    pub fn policy(&self, id: u32) -> &Policy {
        &self.palette.policies[self.palette_of(id)]
    }

    /// Node `id` as placed: its round's grid point found by binary search
    /// over the round's points (O(log points)).
    pub fn placed(&self, id: u32) -> PlacedPolicy {
        let round = self
            .lattices
            .partition_point(|l| l.end() <= id)
            .min(self.lattices.len() - 1);
        let lattice = &self.lattices[round];
        let point = lattice.first.partition_point(|&f| f <= id) - 1;
        let stencil = self.stencil(id);
        PlacedPolicy {
            origin: lattice.origin(point),
            palette: stencil.palette,
            orientation: stencil.orientation,
            round: round as u8,
        }
    }

    /// Every node as placed, in id order, without a search.
    pub fn placements(&self) -> impl Iterator<Item = PlacedPolicy> + '_ {
        self.lattices
            .iter()
            .enumerate()
            .flat_map(|(round, l)| l.placements(round, &self.stencil_of, &self.stencils))
            .map(|(_, placed)| placed)
    }

    /// The grid points where nodes are placed, round by round (each point
    /// once a round, in no other order).
    pub fn origins(&self) -> impl Iterator<Item = [f64; 2]> + '_ {
        self.lattices.iter().flat_map(|l| {
            l.first
                .windows(2)
                .enumerate()
                .filter(|(_, ids)| ids[0] < ids[1])
                .map(|(point, _)| l.origin(point))
        })
    }

    /// The world-frame reference of node `id` at time `t` since it started.
    pub fn reference(&self, id: u32, t: f64) -> [AxisReference; 2] {
        let local = self.policy(id).primitive.reference(&self.palette.params.model, t);
        to_world(&self.placed(id), &local)
    }

    /// Node `id`'s reference path in world coordinates: σ's position every
    /// `step` seconds of its time, t = 0 to T.
    pub fn world_path(&self, id: u32, step: f64) -> Vec<[f64; 2]> {
        self.policy(id)
            .primitive
            .sample_times(step)
            .map(|t| {
                let r = self.reference(id, t);
                [r[0].pos, r[1].pos]
            })
            .collect()
    }

    /// World position state σ(0) of node `id`.
    pub fn start_state(&self, id: u32) -> PositionState {
        self.placed(id).start_state(&self.palette)
    }

    /// World position state σ(t_f) of node `id`.
    pub fn end_state(&self, id: u32) -> PositionState {
        self.placed(id).end_state(&self.palette)
    }

    /// Whether state `s` lies in the start domain S of node `id`.
    pub fn in_start(&self, id: u32, s: &PositionState) -> bool {
        let s0 = self.start_state(id);
        self.policy(id).funnel.in_start(&diff(s, &s0))
    }

    /// Every node whose start domain contains `s`, in id order. Costs
    /// O(policies whose S can reach the grid cell of `s`), not O(library).
    pub fn start_domains_containing(&self, s: &PositionState) -> Vec<u32> {
        let mut ids: Vec<u32> = self
            .index
            .candidates(s)
            .filter(|entry| entry.holds(&self.index, s))
            .map(|entry| entry.id)
            .collect();
        ids.sort_unstable();
        ids
    }

    /// Nodes whose start domain's position disk may hold `s` (a superset of
    /// the start domains containing it).
    pub(crate) fn start_candidates<'a>(&'a self, s: &PositionState) -> impl Iterator<Item = u32> + 'a {
        self.index.candidates(s).map(|entry| entry.id)
    }

    /// Every node whose start position lies within `radius` of `p`, each
    /// once, in no particular order. Costs O(cells in the disk), not
    /// O(library).
    pub fn starts_within(&self, p: [f64; 2], radius: f64) -> impl Iterator<Item = u32> + '_ {
        self.index.entries_within(p, radius).map(|entry| entry.id)
    }

    /// Heap bytes the library keeps: each node's stencil (2 B), the start
    /// index (8 B a node, [`start_index`]), the lattices (4 B a grid
    /// point) and the stencils.
    pub fn bytes(&self) -> usize {
        use std::mem::size_of;
        let lattices: usize = self
            .lattices
            .iter()
            .map(|l| l.first.len() * size_of::<u32>())
            .sum();
        let stencils: usize = self
            .stencils
            .iter()
            .map(|s| size_of::<Stencil>() + s.disks.len() * size_of::<Disk>())
            .sum();
        self.stencil_of.len() * size_of::<u16>() + self.index.bytes() + lattices + stencils
    }

    /// The covered fraction after the last round.
    pub fn coverage(&self) -> f64 {
        self.rounds.last().map_or(0.0, |r| r.coverage)
    }

    /// Every node whose outer funnel D', grown by the robot's radius, meets
    /// a region inside the box `bounds` ([min, max] corners), in id order:
    /// `distance(p)` is the distance from p to the region (0 inside). The
    /// disks are the ones placement found clear (the stencil's), so a node
    /// is reported exactly when placement, run again with the region as an
    /// obstacle, would not have kept it.
    ///
    /// Candidates are read off each round's grid ([`Lattice`]): the points
    /// whose stencils' box can meet `bounds`, so the cost is O(nodes near
    /// the region), not O(library). Each node's stencil box, then each
    /// disk's, is tested against `bounds` before any distance is asked
    /// for; per grid point the distance d₀ is queried once, and a disk
    /// (c, r) only if |c| + r > d₀, since distance(o + c) ≥ d₀ − |c|
    /// (distance is 1-Lipschitz).
    pub fn meeting(&self, bounds: [[f64; 2]; 2], distance: impl Fn([f64; 2]) -> f64) -> Vec<u32> {
        let mut ids = Vec::new();
        // Lattices come in round order and each yields its points row by
        // row, as placement numbered them: the ids come out sorted.
        for lattice in &self.lattices {
            for (o, nodes) in lattice.points_meeting(bounds) {
                let d0 = OnceCell::new();
                ids.extend(nodes.filter(|&id| {
                    let stencil = self.stencil(id);
                    if !overlaps(&shifted(&stencil.bounds, o), &bounds) {
                        return false;
                    }
                    let d0 = *d0.get_or_init(|| distance(o));
                    d0 < stencil.reach
                        && stencil.disks.iter().any(|disk| {
                            let c = [o[0] + disk.center[0], o[1] + disk.center[1]];
                            let r = disk.radius;
                            overlaps(&[[c[0] - r, c[1] - r], [c[0] + r, c[1] + r]], &bounds)
                                && disk.outer > d0
                                && distance(c) < r
                        })
                }));
            }
        }
        debug_assert!(ids.is_sorted());
        ids
    }
}

/// Whether two boxes ([min, max] corners) overlap.
#[inline]
fn overlaps(a: &[[f64; 2]; 2], b: &[[f64; 2]; 2]) -> bool {
    a[0][0] < b[1][0] && b[0][0] < a[1][0] && a[0][1] < b[1][1] && b[0][1] < a[1][1]
}

/// Box `b` moved by `o`.
#[inline]
fn shifted(b: &[[f64; 2]; 2], o: [f64; 2]) -> [[f64; 2]; 2] {
    [[b[0][0] + o[0], b[0][1] + o[1]], [b[1][0] + o[0], b[1][1] + o[1]]]
}

/// A connector policy (DESIGN §4b): a policy computed on demand for one
/// state of one robot and placed where that state is, off the grid, in the
/// map's own axes. It hands over to a library node at its end, gracefully
/// (it ends at that node's start trim state, upright, with the same law, and
/// its G lies in the node's S), or it ends at rest at a goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Connector {
    /// σ (its start at the local origin), the feedback law and the verified funnel.
    pub policy: Policy,
    /// World position of σ(0) (m).
    pub origin: [f64; 2],
    /// The node it hands over to at t_f; `None` when it ends at rest at the goal.
    pub successor: Option<u32>,
}

impl Connector {
    /// The world-frame reference at time `t` since it started.
    pub fn reference(&self, model: &BallbotParams, t: f64) -> [AxisReference; 2] {
        let mut r = self.policy.primitive.reference(model, t);
        for (axis, origin) in r.iter_mut().zip(self.origin) {
            axis.pos += origin;
        }
        r
    }

    /// World position state σ(0).
    pub fn start_state(&self) -> PositionState {
        let v = self.policy.primitive.start_velocity;
        [self.origin[0], self.origin[1], v[0], v[1]]
    }

    /// World position state σ(t_f): a trim state.
    pub fn end_state(&self) -> PositionState {
        let (d, v) = (
            self.policy.primitive.displacement,
            self.policy.primitive.end_velocity,
        );
        [self.origin[0] + d[0], self.origin[1] + d[1], v[0], v[1]]
    }

    /// Whether state `s` lies in its start domain S.
    pub fn in_start(&self, s: &PositionState) -> bool {
        self.policy.funnel.in_start(&diff(s, &self.start_state()))
    }
}

/// `a − b` for position states.
pub fn diff(a: &PositionState, b: &PositionState) -> PositionState {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2], a[3] - b[3]]
}

impl PlacedPolicy {
    /// World position state σ(0) of this placement of a policy of `palette`.
    pub fn start_state(&self, palette: &Palette) -> PositionState {
        let p = &palette.policies[self.palette as usize].primitive;
        let v = self.orientation.rotate(p.start_velocity);
        [self.origin[0], self.origin[1], v[0], v[1]]
    }

    /// World position state σ(t_f) of this placement of a policy of `palette`.
    pub fn end_state(&self, palette: &Palette) -> PositionState {
        let p = &palette.policies[self.palette as usize].primitive;
        let delta = self.orientation.rotate(p.displacement);
        let v = self.orientation.rotate(p.end_velocity);
        [self.origin[0] + delta[0], self.origin[1] + delta[1], v[0], v[1]]
    }
}

fn to_world(placed: &PlacedPolicy, local: &[AxisReference; 2]) -> [AxisReference; 2] {
    let o = placed.orientation;
    let field = |f: fn(&AxisReference) -> f64| o.rotate([f(&local[0]), f(&local[1])]);
    let pos = field(|r| r.pos);
    let vel = field(|r| r.vel);
    let acc = field(|r| r.acc);
    let jerk = field(|r| r.jerk);
    let lean = field(|r| r.lean);
    let lean_rate = field(|r| r.lean_rate);
    let lean_acc = field(|r| r.lean_acc);
    let torque = field(|r| r.torque);
    std::array::from_fn(|i| AxisReference {
        pos: pos[i] + placed.origin[i],
        vel: vel[i],
        acc: acc[i],
        jerk: jerk[i],
        lean: lean[i],
        lean_rate: lean_rate[i],
        lean_acc: lean_acc[i],
        torque: torque[i],
    })
}

/// Time step of the fine disks along a reference (s): at cruise speed they
/// are 5 mm apart, so the tube between two of them is within 2.5 mm of both.
const STENCIL_STEP: f64 = 0.01;
/// Fine disks per stencil disk.
const STENCIL_WINDOW: usize = 3;

/// The disks a placed policy must find clear, relative to its origin: D''s
/// position radius plus the robot's along the reference (plus the slack for
/// the tube between fine samples), bounded in windows of
/// [`STENCIL_WINDOW`] fine disks.
#[derive(Debug, Clone)]
struct Stencil {
    palette: u16,
    scale: u8,
    orientation: Orientation,
    disks: Vec<Disk>,
    /// Radius of a disk around the origin that holds every disk.
    reach: f64,
    /// The box ([min, max] corners, relative to the origin) that holds every disk.
    bounds: [[f64; 2]; 2],
}

impl Stencil {
    fn all(palette: &Palette, robot_radius: f64) -> Vec<Stencil> {
        let model = palette.params.model;
        let mut out = Vec::new();
        for (i, policy) in palette.policies.iter().enumerate() {
            if !policy.verification.verified {
                continue;
            }
            let f = &policy.funnel;
            let local: Vec<([f64; 2], f64)> = policy
                .primitive
                .sample_times(STENCIL_STEP)
                .map(|t| {
                    let r = policy.primitive.reference(&model, t);
                    ([r[0].pos, r[1].pos], f.outer_radii(t)[0] + robot_radius)
                })
                .collect();
            let gap = |j: usize, k: usize| {
                let (a, b) = (local[j].0, local[k].0);
                (a[0] - b[0]).hypot(a[1] - b[1])
            };
            let last = local.len() - 1;
            let local: Vec<([f64; 2], f64)> = (0..=last)
                .map(|j| {
                    (
                        local[j].0,
                        local[j].1 + 0.5 * gap(j.saturating_sub(1), j).max(gap(j, (j + 1).min(last))),
                    )
                })
                .collect();
            // One bounding disk per window of fine disks: it holds all of
            // them, and is as tight as the ball is slow (at the start of a
            // motion, next to a wall, where it matters).
            let disks: Vec<([f64; 2], f64)> = local
                .chunks(STENCIL_WINDOW)
                .map(|w| {
                    let c = w[w.len() / 2].0;
                    let r = w
                        .iter()
                        .map(|(p, r)| (p[0] - c[0]).hypot(p[1] - c[1]) + r)
                        .fold(0.0, f64::max);
                    (c, r)
                })
                .collect();
            let p = &policy.primitive;
            let placement = |o: Orientation| {
                [
                    o.rotate(p.displacement),
                    o.rotate(p.start_velocity),
                    o.rotate(p.end_velocity),
                ]
            };
            // A hold is the same policy in every orientation: place it once.
            let distinct: Vec<Orientation> = Orientation::ALL
                .into_iter()
                .enumerate()
                .filter(|&(k, o)| {
                    Orientation::ALL[..k]
                        .iter()
                        .all(|&q| placement(q) != placement(o))
                })
                .map(|(_, o)| o)
                .collect();
            for o in distinct {
                let disks: Vec<Disk> = disks.iter().map(|&(c, r)| Disk::new(o.rotate(c), r)).collect();
                let reach = disks.iter().map(|d| d.outer).fold(0.0, f64::max);
                let bounds = disks
                    .iter()
                    .fold([[f64::INFINITY; 2], [f64::NEG_INFINITY; 2]], |b, d| {
                        let (c, r) = (d.center, d.radius);
                        [
                            [b[0][0].min(c[0] - r), b[0][1].min(c[1] - r)],
                            [b[1][0].max(c[0] + r), b[1][1].max(c[1] + r)],
                        ]
                    });
                out.push(Stencil {
                    palette: i as u16,
                    scale: policy.scale,
                    orientation: o,
                    disks,
                    reach,
                    bounds,
                });
            }
        }
        out
    }

    /// Whether every disk is clear at `origin`: one field lookup when the
    /// whole stencil fits in the clearance around the origin, else the
    /// field per disk and exact geometry where the field is too low (it
    /// may be up to two cells low, which in a narrow place is the
    /// difference between fitting and not).
    ///
    /// Exact clearance is 1-Lipschitz, so the exact clearance e₀ at the
    /// origin (`exact_at_origin`, computed once per grid point for all its
    /// stencils) clears a disk (c, r) when e₀ − |c| ≥ r; only the disks it
    /// does not clear cost a query of their own. A nanometre of slack keeps
    /// the bound from clearing what a query of its own would not.
    ///
    /// The field is never more than `field_slack` (its cell's diagonal)
    /// below exact clearance, and its `f32` rounding a relative 2⁻²³ more,
    /// so a disk whose field reading is farther than that below its radius
    /// cannot be clear: it is refused without exact geometry.
    fn fits(
        &self,
        map: &Map,
        field_slack: f64,
        origin: [f64; 2],
        clearance_at_origin: f64,
        exact_at_origin: &OnceCell<f64>,
    ) -> bool {
        if clearance_at_origin >= self.reach {
            return true;
        }
        self.disks.iter().all(|disk| {
            let (c, r) = (disk.center, disk.radius);
            let p = [origin[0] + c[0], origin[1] + c[1]];
            let field = map.clearance(p);
            field >= r
                || (field + field_slack + field.abs() * f64::from(f32::EPSILON) >= r
                    && (*exact_at_origin.get_or_init(|| map.exact_clearance(origin))
                        - (disk.outer - r)
                        - 1e-9
                        >= r
                        || map.exact_clearance(p) >= r))
        })
    }
}

/// One disk of a stencil, relative to the origin.
#[derive(Debug, Clone, Copy)]
struct Disk {
    center: [f64; 2],
    radius: f64,
    /// |center| + radius: no point of the disk is farther from the origin,
    /// so a region d₀ away from the origin cannot meet it when d₀ ≥ this.
    outer: f64,
}

impl Disk {
    fn new(center: [f64; 2], radius: f64) -> Disk {
        Disk {
            center,
            radius,
            outer: center[0].hypot(center[1]) + radius,
        }
    }
}

/// A library being placed, round by round.
struct Placing<'a> {
    map: &'a Map,
    palette: &'a Palette,
    stencils: &'a [Stencil],
    samples: &'a [PositionState],
    max_policies: usize,
    /// Which coverage samples a start domain placed so far holds.
    covered: Vec<bool>,
    stencil_of: Vec<u16>,
    rounds: Vec<CoverageRound>,
    spacings: Vec<f64>,
    lattices: Vec<Lattice>,
}

impl Placing<'_> {
    /// Place `grid`'s round, and say what it covers: the fraction of the
    /// samples the start domains placed so far hold. A round past the
    /// budget leaves nothing of it.
    fn add(&mut self, grid: Grid) -> Result<f64, TooManyPolicies> {
        let round = self.rounds.len();
        let first_new = self.stencil_of.len();
        let lattice = place(
            self.map,
            self.stencils,
            &grid,
            &mut self.stencil_of,
            self.max_policies,
        )
        .inspect_err(|_| self.stencil_of.truncate(first_new))?;
        self.spacings.push(grid.spacing);
        let new = StartIndex::build(
            self.map,
            self.palette,
            &self.spacings,
            lattice.placements(round, &self.stencil_of, self.stencils),
        );
        self.lattices.push(lattice);
        cover(&new, self.samples, &mut self.covered);
        let coverage = if self.samples.is_empty() {
            0.0
        } else {
            self.covered.iter().filter(|&&c| c).count() as f64 / self.samples.len() as f64
        };
        self.rounds.push(CoverageRound {
            round,
            scale: grid.scale,
            spacing: grid.spacing,
            policies: self.stencil_of.len(),
            coverage,
        });
        Ok(coverage)
    }

    /// Back to what the first `rounds` rounds (at least one) placed, which
    /// left `covered` covered.
    fn back_to(&mut self, rounds: usize, covered: Vec<bool>) {
        self.stencil_of.truncate(self.rounds[rounds - 1].policies);
        self.rounds.truncate(rounds);
        self.spacings.truncate(rounds);
        self.lattices.truncate(rounds);
        self.covered = covered;
    }
}

/// The grid of one placement round.
#[derive(Debug, Clone, Copy)]
struct Grid {
    /// Which scale's stencils it places.
    scale: u8,
    /// Grid spacing (m).
    spacing: f64,
    /// Skip the points of the coarser grid (a halving round of the full size).
    skip_coarse: bool,
    /// Only origins whose clearance is below this (m).
    band: f64,
}

/// Where scale k is placed: origins whose clearance is below what the
/// coarser scale's widest stencil needs, plus one grid step, so that the
/// band overlaps the coarser scale's policies by a row of shared rest
/// states (where the two join). Off the band the coarser scale fits and
/// the finer one would only cost memory.
fn narrow_band(palette: &Palette, stencils: &[Stencil], scale: u8, spacing: f64) -> f64 {
    // The capture's wide funnel is no measure of where the scale fits.
    let coarser = stencils
        .iter()
        .filter(|s| s.scale + 1 == scale && palette.policies[s.palette as usize].name() != CAPTURE)
        .flat_map(|s| s.disks.iter().map(|d| d.radius))
        .fold(0.0, f64::max);
    coarser + spacing
}

/// Place the grid's stencils at every point of `grid`, appending each new
/// node's stencil (its index into `stencils`) to `out`; the lattice says
/// where the new nodes sit.
fn place(
    map: &Map,
    stencils: &[Stencil],
    grid: &Grid,
    out: &mut Vec<u16>,
    max_policies: usize,
) -> Result<Lattice, TooManyPolicies> {
    let spacing = grid.spacing;
    let [min, max] = map.bounds();
    let (i0, i1) = (
        (min[0] / spacing).ceil() as i64,
        (max[0] / spacing).floor() as i64,
    );
    let (j0, j1) = (
        (min[1] / spacing).ceil() as i64,
        (max[1] / spacing).floor() as i64,
    );
    let stencils: Vec<(u16, &Stencil)> = stencils
        .iter()
        .enumerate()
        .filter(|(_, s)| s.scale == grid.scale)
        .map(|(k, s)| (u16::try_from(k).expect("fewer than 65536 stencils"), s))
        .collect();
    let (cols, rows) = ((i1 - i0 + 1).max(0) as usize, (j1 - j0 + 1).max(0) as usize);
    // The field's most below exact clearance, and a nanometre for rounding.
    let field_slack = map.field_cell()[0].hypot(map.field_cell()[1]) + 1e-9;
    let mut first = Vec::with_capacity(cols * rows + 1);
    // One row's policies, and how many at each of its points.
    let row = |j: i64| {
        let mut placed = Vec::new();
        let mut counts = Vec::with_capacity(cols);
        for i in i0..=i1 {
            let before = placed.len();
            let origin = [i as f64 * spacing, j as f64 * spacing];
            let clearance = map.clearance(origin);
            // A point of a coarser round, or off the round's band.
            let skip =
                (grid.skip_coarse && i % 2 == 0 && j % 2 == 0) || clearance <= 0.0 || clearance >= grid.band;
            if !skip {
                let exact = OnceCell::new();
                placed.extend(
                    stencils
                        .iter()
                        .filter(|(_, s)| s.fits(map, field_slack, origin, clearance, &exact))
                        .map(|&(k, _)| k),
                );
            }
            counts.push((placed.len() - before) as u32);
        }
        (placed, counts)
    };
    // Rows in parallel, a batch at a time, appended in order: the ids are
    // the same as one row after another, and a map over the budget costs
    // at most one batch past it.
    let rows_j: Vec<i64> = (j0..=j1).collect();
    for batch in rows_j.chunks(2 * rayon::current_num_threads()) {
        let placed: Vec<(Vec<u16>, Vec<u32>)> = batch.par_iter().map(|&j| row(j)).collect();
        for (policies, counts) in placed {
            let mut at = out.len() as u32;
            for c in counts {
                first.push(at);
                at += c;
            }
            out.extend(policies);
        }
        if out.len() > max_policies {
            return Err(TooManyPolicies {
                limit: max_policies,
                placed: out.len(),
            });
        }
    }
    first.push(out.len() as u32);
    Ok(Lattice {
        spacing,
        i0,
        j0,
        cols,
        rows,
        first,
        bounds: stencils
            .iter()
            .fold([[f64::INFINITY; 2], [f64::NEG_INFINITY; 2]], |b, (_, s)| {
                [
                    [b[0][0].min(s.bounds[0][0]), b[0][1].min(s.bounds[0][1])],
                    [b[1][0].max(s.bounds[1][0]), b[1][1].max(s.bounds[1][1])],
                ]
            }),
    })
}

/// One round's grid and where its nodes sit. Placement numbers nodes point
/// by point (row by row), so the nodes at grid point k are the ids
/// `first[k]..first[k + 1]`: the nodes near a place are read off the grid
/// without a search (4 bytes per grid point).
#[derive(Debug, Clone)]
struct Lattice {
    spacing: f64,
    /// Grid indices of point 0, at (i0·spacing, j0·spacing).
    i0: i64,
    j0: i64,
    cols: usize,
    rows: usize,
    first: Vec<u32>,
    /// The box ([min, max], relative to the origin) that holds every
    /// stencil of the round.
    bounds: [[f64; 2]; 2],
}

impl Lattice {
    /// One past the last node id it placed.
    fn end(&self) -> u32 {
        *self
            .first
            .last()
            .expect("a lattice has one more entry than points")
    }

    /// Grid point `point`'s position, as placement computed it.
    fn origin(&self, point: usize) -> [f64; 2] {
        let (i, j) = (
            self.i0 + (point % self.cols) as i64,
            self.j0 + (point / self.cols) as i64,
        );
        [i as f64 * self.spacing, j as f64 * self.spacing]
    }

    /// The nodes it placed (as round `round`), in id order, each with its
    /// id: `stencil_of` and `stencils` are the library's.
    fn placements<'a>(
        &'a self,
        round: usize,
        stencil_of: &'a [u16],
        stencils: &'a [Stencil],
    ) -> impl Iterator<Item = (u32, PlacedPolicy)> + 'a {
        self.first.windows(2).enumerate().flat_map(move |(point, ids)| {
            let origin = self.origin(point);
            (ids[0]..ids[1]).map(move |id| {
                let stencil = &stencils[usize::from(stencil_of[id as usize])];
                let placed = PlacedPolicy {
                    origin,
                    palette: stencil.palette,
                    orientation: stencil.orientation,
                    round: round as u8,
                };
                (id, placed)
            })
        })
    }

    /// Grid points o whose stencil box, moved to o, may overlap `bounds`,
    /// row by row, each with the nodes placed there (points without any
    /// are skipped).
    fn points_meeting(
        &self,
        bounds: [[f64; 2]; 2],
    ) -> impl Iterator<Item = ([f64; 2], std::ops::Range<u32>)> + '_ {
        let span = |axis: usize, start: i64, len: usize| {
            let lo = bounds[0][axis] - self.bounds[1][axis];
            let hi = bounds[1][axis] - self.bounds[0][axis];
            let a = ((lo / self.spacing).floor() as i64).max(start);
            let b = ((hi / self.spacing).ceil() as i64).min(start + len as i64 - 1);
            a..=b
        };
        let cols = span(0, self.i0, self.cols);
        let rows = span(1, self.j0, self.rows);
        rows.flat_map(move |j| cols.clone().map(move |i| (i, j)))
            .filter_map(move |(i, j)| {
                let k = (j - self.j0) as usize * self.cols + (i - self.i0) as usize;
                let nodes = self.first[k]..self.first[k + 1];
                (!nodes.is_empty()).then_some(([i as f64 * self.spacing, j as f64 * self.spacing], nodes))
            })
    }
}

/// A library refused by [`Library::instantiate_within`]: its map needs more
/// policies than the budget.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the map needs more than {limit} policies ({placed} placed when placement stopped)")]
pub struct TooManyPolicies {
    /// The budget.
    pub limit: usize,
    /// Policies placed when placement stopped (more than the budget).
    pub placed: usize,
}

/// Uniform samples of the bounded position state space: free (x, y), and
/// (ẋ, ẏ) in [−v_max, v_max]².
fn coverage_samples(map: &Map, params: &LibraryParams) -> Vec<PositionState> {
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let [min, max] = map.bounds();
    let mut out = Vec::with_capacity(params.coverage_samples);
    let mut tries = 0usize;
    while out.len() < params.coverage_samples && tries < params.coverage_samples * 1000 {
        tries += 1;
        let p = [rng.random_range(min[0]..max[0]), rng.random_range(min[1]..max[1])];
        // The field's lower bound, not exact geometry: a sample within a
        // field cell of an obstacle may be dropped, which errs toward fewer
        // free states and costs one array read instead of a parry query.
        if map.clearance(p) > 0.0 {
            let v = params.v_max;
            out.push([p[0], p[1], rng.random_range(-v..=v), rng.random_range(-v..=v)]);
        }
    }
    out
}

/// Mark the samples that a start domain of `index` holds: after each
/// round, the new round's index is asked only about the samples no earlier
/// round covered.
fn cover(index: &StartIndex, samples: &[PositionState], covered: &mut [bool]) {
    for (s, c) in samples.iter().zip(covered.iter_mut()) {
        *c = *c || index.candidates(s).any(|entry| entry.holds(index, s));
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::palette::tests::palette;

    /// A small map for brute-force checks: 2.5 m square, one box.
    pub(crate) fn small_map() -> Map {
        let yaml = "name: small\nbounds: {min: [0.0, 0.0], max: [2.5, 2.5]}\nobstacles:\n  - box: {center: [1.75, 0.75], half_extents: [0.15, 0.15]}\n";
        Map::from_shapes_yaml("small.yaml", yaml).unwrap()
    }

    pub(crate) fn lab_map() -> &'static Map {
        static MAP: OnceLock<Map> = OnceLock::new();
        MAP.get_or_init(|| {
            Map::load(std::path::Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/maps/lab.yaml"
            )))
            .unwrap()
        })
    }

    #[test]
    fn a_library_over_its_policy_budget_is_refused_and_one_within_it_is_the_same() {
        let (map, lib) = small_library();
        let n = lib.len();
        let again = Library::instantiate_within(lib.palette.clone(), map, &lib.params, n).unwrap();
        assert!(again.placements().eq(lib.placements()));
        let budget = n / 10;
        let e = Library::instantiate_within(lib.palette.clone(), map, &lib.params, budget).unwrap_err();
        assert_eq!(e.limit, budget);
        // Placement stopped within a grid row of the budget, not at the end.
        assert!(e.placed > budget && e.placed < n, "{e:?} of {n}");
    }

    #[test]
    fn halving_rounds_past_the_budget_are_left_out_and_the_d_grid_and_narrow_scales_stay() {
        let (map, lib) = (lab_map(), lab_library());
        let halving = |l: &Library| l.rounds.iter().filter(|r| r.scale == 0).count();
        let narrow = |l: &Library| l.rounds.iter().filter(|r| r.scale > 0).count();
        let full = halving(lib);
        assert!(full >= 2, "{:?}", lib.rounds);
        let with_rounds = |max_rounds: usize| {
            let params = LibraryParams {
                max_rounds,
                ..lib.params
            };
            Library::instantiate(lib.palette.clone(), map, &params)
        };
        let fewer = with_rounds(full - 1).len();
        // One short of the whole library: the last halving round passes it
        // (left out at once). Then one that every halving round fits but
        // not the narrow rounds after them (placed again with fewer).
        let narrow_past = lib.rounds[full - 1].policies.max(fewer);
        assert!(narrow_past < lib.len());
        for budget in [lib.len() - 1, narrow_past] {
            let smaller = Library::instantiate_within(lib.palette.clone(), map, &lib.params, budget).unwrap();
            assert!(smaller.len() <= budget, "budget {budget}: {:?}", smaller.rounds);
            assert!(halving(&smaller) < full, "budget {budget}: {:?}", smaller.rounds);
            assert_eq!(narrow(&smaller), narrow(lib), "budget {budget}");
            assert_eq!(smaller.params.max_rounds, halving(&smaller));
            // The d grid's nodes keep their ids, and the library is the one
            // placed with those rounds in the first place.
            let d = lib.rounds[0].policies;
            assert!(smaller.placements().take(d).eq(lib.placements().take(d)));
            let direct = Library::instantiate(lib.palette.clone(), map, &smaller.params);
            assert!(direct.placements().eq(smaller.placements()));
            assert_eq!(direct.rounds, smaller.rounds, "budget {budget}");
            assert_eq!(direct.finest_spacing, smaller.finest_spacing, "budget {budget}");
        }
        // Below the d grid's and the narrow scales' own: refused.
        let budget = with_rounds(1).len() - 1;
        let e = Library::instantiate_within(lib.palette.clone(), map, &lib.params, budget).unwrap_err();
        assert_eq!(e.limit, budget);
    }

    /// The small map's library on the d grid only.
    pub(crate) fn small_library() -> &'static (Map, Library) {
        static LIB: OnceLock<(Map, Library)> = OnceLock::new();
        LIB.get_or_init(|| {
            let map = small_map();
            let params = LibraryParams {
                max_rounds: 1,
                ..LibraryParams::default()
            };
            let lib = Library::instantiate(Arc::new(palette().clone()), &map, &params);
            (map, lib)
        })
    }

    /// The lab's library with the default parameters.
    pub(crate) fn lab_library() -> &'static Library {
        static LIB: OnceLock<Library> = OnceLock::new();
        LIB.get_or_init(|| {
            Library::instantiate(Arc::new(palette().clone()), lab_map(), &LibraryParams::default())
        })
    }

    #[test]
    fn no_placed_policy_lets_its_outer_funnel_touch_an_obstacle() {
        // Independent of the clearance field and the stencils: exact parry
        // distances along the reference at 10 ms.
        for (map, lib) in [
            (lab_map(), lab_library()),
            (&small_library().0, &small_library().1),
        ] {
            assert!(!lib.is_empty());
            for id in 0..lib.len() as u32 {
                let policy = lib.policy(id);
                let f = &policy.funnel;
                for t in policy.primitive.sample_times(0.01) {
                    let r = lib.reference(id, t);
                    let need = f.outer_radii(t)[0] + lib.params.robot_radius;
                    let have = map.exact_clearance([r[0].pos, r[1].pos]);
                    assert!(
                        have >= need - 1e-9,
                        "{} #{id} at t={t}: clearance {have:.3} < {need:.3}",
                        policy.name()
                    );
                }
            }
        }
    }

    #[test]
    fn instantiation_is_deterministic() {
        let (map, lib) = small_library();
        let again = Library::instantiate(lib.palette.clone(), map, &lib.params);
        assert!(again.placements().eq(lib.placements()));
        assert_eq!(again.rounds, lib.rounds);
    }

    #[test]
    fn coverage_is_reported_every_round_and_grows() {
        let lib = lab_library();
        assert!(!lib.rounds.is_empty());
        let full: Vec<&CoverageRound> = lib.rounds.iter().filter(|r| r.scale == 0).collect();
        for w in full.windows(2) {
            assert!(w[1].policies > w[0].policies);
            assert!(w[1].coverage >= w[0].coverage);
            assert!((w[1].spacing - w[0].spacing / 2.0).abs() < 1e-12);
        }
        let c = lib.coverage();
        assert!(c > 0.0 && c <= 1.0, "coverage {c}");
        let full_coverage = full.last().unwrap().coverage;
        assert!(full.len() == lib.params.max_rounds || full_coverage >= lib.params.coverage_target);
    }

    #[test]
    fn starts_within_a_disk_agree_with_a_scan_of_the_whole_library() {
        let lib = lab_library();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..50 {
            let p = [rng.random_range(-0.5..4.0), rng.random_range(-0.5..4.0)];
            let radius = rng.random_range(0.0..1.5);
            let mut fast: Vec<u32> = lib.starts_within(p, radius).collect();
            fast.sort_unstable();
            let slow: Vec<u32> = (0..lib.len() as u32)
                .filter(|&id| {
                    let s = lib.start_state(id);
                    (s[0] - p[0]).hypot(s[1] - p[1]) <= radius
                })
                .collect();
            assert_eq!(fast, slow, "around {p:?} within {radius}");
        }
    }

    /// A synthetic `size` m map of `obstacles` boxes drawn by `seed`
    /// ([`Map::synthetic`]), and its library of `max_rounds` halving rounds.
    pub(crate) fn seeded_library(
        size: f64,
        obstacles: usize,
        max_rounds: usize,
        seed: u64,
    ) -> (Map, Library) {
        let map = Map::synthetic(size, obstacles, seed);
        let params = LibraryParams {
            max_rounds,
            ..LibraryParams::default()
        };
        let lib = Library::instantiate(Arc::new(palette().clone()), &map, &params);
        (map, lib)
    }

    /// On seeded synthetic maps (the seed is in every message): a node read
    /// by search ([`Library::placed`]) is the walk's, and the start index
    /// agrees with a scan of the whole library.
    #[test]
    fn on_seeded_maps_a_node_read_by_search_and_the_start_lookup_agree_with_a_scan() {
        for seed in 0..3u64 {
            let (_, lib) = seeded_library(4.0, 4, 2, seed);
            assert!(!lib.is_empty(), "seed {seed}");
            for (id, placed) in lib.placements().enumerate() {
                assert_eq!(lib.placed(id as u32), placed, "seed {seed} node {id}");
            }
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            for _ in 0..200 {
                let s0 = lib.start_state(rng.random_range(0..lib.len() as u32));
                let s = s0.map(|v| v + rng.random_range(-0.1..0.1));
                let slow: Vec<u32> = (0..lib.len() as u32).filter(|&id| lib.in_start(id, &s)).collect();
                assert_eq!(lib.start_domains_containing(&s), slow, "seed {seed} state {s:?}");
            }
        }
    }

    #[test]
    fn start_domain_lookup_agrees_with_a_scan_of_the_whole_library() {
        let lib = lab_library();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut hits = 0;
        for k in 0..2000 {
            // Half the states near a policy's start, so that many are inside.
            let s = if k % 2 == 0 {
                let s0 = lib.start_state(rng.random_range(0..lib.len() as u32));
                s0.map(|v| v + rng.random_range(-0.1..0.1))
            } else {
                // Off the map's edges too: the index clamps to its grid.
                [
                    rng.random_range(-0.3..3.8),
                    rng.random_range(-0.3..3.8),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                ]
            };
            let fast = lib.start_domains_containing(&s);
            let slow: Vec<u32> = (0..lib.len() as u32).filter(|&id| lib.in_start(id, &s)).collect();
            assert_eq!(fast, slow, "state {s:?}");
            hits += usize::from(!fast.is_empty());
        }
        assert!(hits > 200, "only {hits} states in any start domain");
    }
}
