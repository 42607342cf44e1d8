//! Dynamic obstacles (DESIGN §4c): people, carts and open doors that the
//! map does not have, reported while robots run.
//!
//! An obstacle is a circle or an axis-aligned box moving at a constant
//! velocity v. Over the horizon [0, h] it may be anywhere in its shape swept
//! along v·t: a capsule for a circle, the convex hull of the box at both
//! ends for a box. Planning treats that swept region W as an obstacle of
//! the map:
//!
//! - a node is **blocked** when its outer funnel D', grown by the robot's
//!   radius, meets W: exactly the test placement applied to the map, so a
//!   node that is not blocked keeps the guarantee it was placed with
//!   (D' obstacle-free), now against W too;
//! - a blocked node has no cost to go in any tree ([`crate::tree::Tree::repaired`]),
//!   so no robot is sent into it, and no tree edge leads through it;
//! - connectors are checked against W as against the map
//!   ([`Obstacles::distance`]).
//!
//! Blocked nodes are found through the library's start index
//! ([`crate::library::Library::meeting`]), never by scanning the library.
//! Everything here is pure: which obstacles exist, and for how long, is the
//! service's business.

use std::sync::{Arc, OnceLock};

use fixedbitset::FixedBitSet;
use parry2d_f64::math::Vector;
use parry2d_f64::query::PointQuery;
use parry2d_f64::shape::{Capsule, ConvexPolygon};

pub use gracenav_proto::ObstacleShape;
use gracenav_proto::MAX_LISTED_OBSTACLES;

use crate::library::Library;
use crate::map::Map;

/// One reported obstacle.
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Who it is, for people and events (e.g. `lidar/person-1`).
    pub label: String,
    /// Where it is now: a disk or an axis-aligned box (the protocol's
    /// shape, in the map frame).
    pub shape: ObstacleShape,
    /// How it moves (m/s, map frame).
    pub velocity: [f64; 2],
}

/// An obstacle's swept region W over the horizon, as a parry shape, with
/// the axis-aligned box that holds it (for the grid lookup).
#[derive(Clone)]
struct Swept {
    label: String,
    shape: Region,
    /// [min, max] corners.
    bounds: [[f64; 2]; 2],
    /// The obstacle as reported, and over how long it was swept.
    reported: Obstacle,
    horizon: f64,
}

impl std::fmt::Debug for Swept {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Swept")
            .field("label", &self.label)
            .field("bounds", &self.bounds)
            .finish()
    }
}

/// The shape of W. A concrete type, not a `dyn Shape`: a blocked-node
/// lookup asks for thousands of distances per update.
#[derive(Clone)]
enum Region {
    /// A circle swept along its velocity.
    Capsule(Capsule),
    /// A box at both ends of its motion, hulled.
    Hull(ConvexPolygon),
}

impl Swept {
    fn new(obstacle: &Obstacle, horizon: f64) -> Swept {
        let d = [obstacle.velocity[0] * horizon, obstacle.velocity[1] * horizon];
        let (center, half, shape) = match obstacle.shape {
            ObstacleShape::Circle { center, radius } => {
                let a = Vector::new(center[0], center[1]);
                let b = Vector::new(center[0] + d[0], center[1] + d[1]);
                (center, [radius; 2], Region::Capsule(Capsule::new(a, b, radius)))
            }
            ObstacleShape::Box {
                center,
                half_extents: h,
            } => {
                let corners: Vec<Vector> = [0.0, 1.0]
                    .into_iter()
                    .flat_map(|s| {
                        [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]].map(|[u, v]| {
                            Vector::new(center[0] + u * h[0] + s * d[0], center[1] + v * h[1] + s * d[1])
                        })
                    })
                    .collect();
                let hull = ConvexPolygon::from_convex_hull(&corners)
                    .expect("a box with positive extents has a hull");
                (center, h, Region::Hull(hull))
            }
        };
        // The shape at both ends of its motion, boxed.
        let end = [center[0] + d[0], center[1] + d[1]];
        Swept {
            label: obstacle.label.clone(),
            reported: obstacle.clone(),
            horizon,
            shape,
            bounds: [
                [center[0].min(end[0]) - half[0], center[1].min(end[1]) - half[1]],
                [center[0].max(end[0]) + half[0], center[1].max(end[1]) + half[1]],
            ],
        }
    }

    /// Distance from `p` to where the obstacle is `dt` seconds after it was
    /// reported, moving on at its velocity (0 inside); ∞ past the horizon,
    /// where nothing is claimed of it (a later report will say).
    fn distance_at(&self, p: [f64; 2], dt: f64) -> f64 {
        if dt > self.horizon {
            return f64::INFINITY;
        }
        let dt = dt.max(0.0);
        let v = self.reported.velocity;
        match self.reported.shape {
            ObstacleShape::Circle { center, radius } => {
                (p[0] - center[0] - v[0] * dt).hypot(p[1] - center[1] - v[1] * dt) - radius
            }
            ObstacleShape::Box { center, half_extents } => {
                let out = |k: usize| ((p[k] - center[k] - v[k] * dt).abs() - half_extents[k]).max(0.0);
                out(0).hypot(out(1))
            }
        }
    }

    /// Distance from `p` to W, 0 inside.
    fn distance(&self, p: [f64; 2]) -> f64 {
        let p = Vector::new(p[0], p[1]);
        match &self.shape {
            Region::Capsule(c) => c.distance_to_local_point(p, true),
            Region::Hull(h) => h.distance_to_local_point(p, true),
        }
    }
}

/// The obstacles planning avoids: each swept over the horizon.
#[derive(Debug, Clone, Default)]
pub struct Obstacles {
    swept: Vec<Swept>,
    generation: u64,
}

impl Obstacles {
    /// `obstacles`, each swept over `horizon` seconds of its motion, as the
    /// caller's update number `generation` (greater than 0, counting up):
    /// what was checked against one generation need not be checked again.
    pub fn new(obstacles: &[Obstacle], horizon: f64, generation: u64) -> Obstacles {
        Obstacles {
            swept: obstacles
                .iter()
                .map(|o| Swept::new(o, horizon.max(0.0)))
                .collect(),
            generation,
        }
    }

    /// The update number these came with (0 for [`Obstacles::none`]).
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.swept.is_empty()
    }

    /// How many there are.
    pub fn len(&self) -> usize {
        self.swept.len()
    }

    /// Distance from `p` to the nearest swept region (0 inside one; ∞ when
    /// there are none): what connectors add to the map's clearance.
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        self.swept
            .iter()
            .map(|w| w.distance(p))
            .fold(f64::INFINITY, f64::min)
    }

    /// Distance from `p` to the nearest obstacle where it will be `dt`
    /// seconds after these were reported (∞ when there are none): the
    /// space-time test of a policy already running, whose timing is known,
    /// over the horizon (a receding one: each report moves it on). W, every
    /// place over the horizon, is what policies that may run later must
    /// avoid; a place where the obstacle will be is in W, so a policy
    /// planned clear of W passes this test.
    pub fn distance_at(&self, p: [f64; 2], dt: f64) -> f64 {
        self.swept
            .iter()
            .map(|w| w.distance_at(p, dt))
            .fold(f64::INFINITY, f64::min)
    }

    /// The label of obstacle `k`.
    pub fn label(&self, k: usize) -> &str {
        &self.swept[k].label
    }

    /// The nodes of `library` the obstacles block.
    pub fn blocked(&self, library: &Library) -> Blocked {
        let by_obstacle: Vec<Vec<u32>> = self
            .swept
            .iter()
            .map(|w| library.meeting(w.bounds, |p| w.distance(p)))
            .collect();
        let mut ids: Vec<u32> = by_obstacle.iter().flatten().copied().collect();
        ids.sort_unstable();
        ids.dedup();
        let mut set = FixedBitSet::with_capacity(library.len());
        set.extend(ids.iter().map(|&id| id as usize));
        Blocked {
            ids,
            set: Arc::new(set),
            by_obstacle,
        }
    }
}

/// No obstacles: what the static parts of planning (trees, approaches to a
/// goal) are checked against.
static NONE: Obstacles = Obstacles {
    swept: Vec::new(),
    generation: 0,
};

impl Obstacles {
    /// No obstacles.
    pub fn none() -> &'static Obstacles {
        &NONE
    }
}

/// What a connector must keep D' clear of: the map and the obstacles
/// reported since it was loaded.
#[derive(Debug, Clone, Copy)]
pub struct World<'a> {
    /// The map.
    pub map: &'a Map,
    /// The dynamic obstacles, swept.
    pub obstacles: &'a Obstacles,
}

impl<'a> World<'a> {
    /// The map alone.
    pub fn of(map: &'a Map) -> World<'a> {
        World {
            map,
            obstacles: Obstacles::none(),
        }
    }

    /// A lower bound on the distance from `p` to anything not free: the
    /// map's field ([`Map::clearance`]) and the exact distance to the
    /// obstacles.
    pub fn clearance(&self, p: [f64; 2]) -> f64 {
        self.map.clearance(p).min(self.obstacles.distance(p))
    }

    /// The exact distance from `p` to anything not free.
    pub fn exact_clearance(&self, p: [f64; 2]) -> f64 {
        self.map.exact_clearance(p).min(self.obstacles.distance(p))
    }
}

/// The nodes blocked by a set of [`Obstacles`], and by which.
#[derive(Debug, Clone, Default)]
pub struct Blocked {
    /// Sorted, each once.
    ids: Vec<u32>,
    /// The same as a bitset over node ids, for repair's inner loops; shared
    /// with the trees repaired around them.
    set: Arc<FixedBitSet>,
    /// For obstacle k, the nodes it blocks (sorted).
    by_obstacle: Vec<Vec<u32>>,
}

impl PartialEq for Blocked {
    fn eq(&self, other: &Blocked) -> bool {
        self.ids == other.ids && self.by_obstacle == other.by_obstacle
    }
}

impl Blocked {
    /// Whether node `id` is blocked.
    pub fn contains(&self, id: u32) -> bool {
        self.set.contains(id as usize)
    }

    /// The blocked nodes as a bitset over node ids, or `None` when there are
    /// none: what a tree repaired around them keeps.
    pub(crate) fn bitset(&self) -> Option<Arc<FixedBitSet>> {
        (!self.ids.is_empty()).then(|| self.set.clone())
    }

    /// The blocked nodes, sorted.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// The same nodes and `id` besides, blamed on no obstacle: a node
    /// blocked for a reason of its own (a tree's goal node, when the
    /// arrival past it is blocked).
    pub fn with(&self, id: u32) -> Blocked {
        let mut out = self.clone();
        if let Err(at) = out.ids.binary_search(&id) {
            out.ids.insert(at, id);
            let set = Arc::make_mut(&mut out.set);
            set.grow(id as usize + 1);
            set.insert(id as usize);
        }
        out
    }

    /// Nodes blocked here and not in `before`, or the other way round:
    /// what a tree repaired for `before` must look at again (sorted).
    pub fn changes_from(&self, before: &Blocked) -> Vec<u32> {
        let (a, b) = (&self.ids, &before.ids);
        let (mut i, mut j, mut out) = (0, 0, Vec::new());
        while i < a.len() || j < b.len() {
            match (a.get(i), b.get(j)) {
                (Some(x), Some(y)) if x == y => (i, j) = (i + 1, j + 1),
                (Some(x), Some(y)) if x < y => {
                    out.push(*x);
                    i += 1;
                }
                (Some(_), Some(y)) | (None, Some(y)) => {
                    out.push(*y);
                    j += 1;
                }
                (Some(x), None) => {
                    out.push(*x);
                    i += 1;
                }
                (None, None) => unreachable!("the loop condition"),
            }
        }
        out
    }

    /// The obstacles (indices into the [`Obstacles`] this came from) that
    /// block any of `nodes`, each once, in order.
    pub fn blocking(&self, nodes: &[u32]) -> Vec<usize> {
        (0..self.by_obstacle.len())
            .filter(|&k| nodes.iter().any(|n| self.by_obstacle[k].binary_search(n).is_ok()))
            .collect()
    }
}

/// What planning avoids: the obstacles, swept over the horizon, and the
/// nodes of one library they block. A route's trees are repaired for
/// exactly its overlay.
#[derive(Debug, Default)]
pub struct Overlay {
    /// The swept obstacles.
    pub obstacles: Obstacles,
    /// The nodes they block.
    pub blocked: Blocked,
}

impl Overlay {
    /// `obstacles` on `library`.
    pub fn new(obstacles: Obstacles, library: &Library) -> Overlay {
        let blocked = obstacles.blocked(library);
        Overlay { obstacles, blocked }
    }

    /// No obstacles.
    pub fn none() -> Arc<Overlay> {
        static NONE: OnceLock<Arc<Overlay>> = OnceLock::new();
        NONE.get_or_init(|| Arc::new(Overlay::default())).clone()
    }

    /// Its generation ([`Obstacles::generation`]).
    pub fn generation(&self) -> u64 {
        self.obstacles.generation()
    }

    /// The labels of the obstacles blocking any of `nodes`, at most
    /// [`MAX_LISTED_OBSTACLES`], as events name them.
    pub fn naming(&self, nodes: &[u32]) -> Vec<String> {
        self.blocked
            .blocking(nodes)
            .into_iter()
            .take(MAX_LISTED_OBSTACLES)
            .map(|k| self.obstacles.label(k).to_owned())
            .collect()
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::library::tests::lab_library;

    /// Seeded obstacles inside the lab, printed so a failure can be replayed.
    pub(crate) fn random_obstacles(seed: u64, n: usize) -> Vec<Obstacle> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|k| {
                let center = [rng.random_range(0.3..3.2), rng.random_range(0.3..3.2)];
                let shape = if rng.random_bool(0.5) {
                    ObstacleShape::Circle {
                        center,
                        radius: rng.random_range(0.05..0.3),
                    }
                } else {
                    ObstacleShape::Box {
                        center,
                        half_extents: [rng.random_range(0.05..0.3), rng.random_range(0.05..0.3)],
                    }
                };
                let velocity = if rng.random_bool(0.5) {
                    [rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6)]
                } else {
                    [0.0; 2]
                };
                Obstacle {
                    label: format!("test/o{k}"),
                    shape,
                    velocity,
                }
            })
            .collect()
    }

    #[test]
    fn a_node_is_blocked_exactly_when_its_outer_funnel_meets_a_swept_region() {
        let lib = lab_library();
        for seed in 0..6 {
            let obstacles = random_obstacles(seed, 3);
            let set = Obstacles::new(&obstacles, 2.0, 1);
            let blocked = set.blocked(lib);
            // Independently of the stencils: D' along each node's reference
            // every 10 ms (the stencils' own step), against the swept regions.
            let mut missed = 0;
            for id in 0..lib.len() as u32 {
                let policy = lib.policy(id);
                let meets = policy.primitive.sample_times(0.01).any(|t| {
                    let r = lib.reference(id, t);
                    let need = policy.funnel.outer_radii(t)[0] + lib.params.robot_radius;
                    set.distance([r[0].pos, r[1].pos]) < need
                });
                if meets && !blocked.contains(id) {
                    missed += 1;
                }
            }
            assert_eq!(missed, 0, "seed {seed}: {obstacles:?}");
            assert!(
                !blocked.ids().is_empty(),
                "seed {seed}: obstacles in the lab block something"
            );
            assert!(blocked.ids().len() < lib.len(), "seed {seed}");
        }
    }

    #[test]
    fn a_moving_obstacle_blocks_where_it_goes_and_a_still_one_only_where_it_is() {
        let lib = lab_library();
        let at = |velocity| Obstacle {
            label: "test/person".into(),
            shape: ObstacleShape::Circle {
                center: [0.8, 1.75],
                radius: 0.2,
            },
            velocity,
        };
        let still = Obstacles::new(&[at([0.0, 0.0])], 2.0, 1).blocked(lib);
        let walking = Obstacles::new(&[at([0.8, 0.0])], 2.0, 1).blocked(lib);
        assert!(still.ids().iter().all(|&id| walking.contains(id)));
        assert!(walking.ids().len() > still.ids().len());
        let ahead = Obstacles::new(&[at([0.8, 0.0])], 2.0, 1);
        assert_eq!(ahead.distance([2.4, 1.75]), 0.0, "where it will be in 2 s");
        assert!(Obstacles::new(&[at([0.0, 0.0])], 2.0, 1).distance([2.4, 1.75]) > 1.0);
    }

    #[test]
    fn changes_are_the_symmetric_difference() {
        let lib = lab_library();
        let a = Obstacles::new(&random_obstacles(11, 2), 1.0, 1).blocked(lib);
        let b = Obstacles::new(&random_obstacles(12, 2), 1.0, 1).blocked(lib);
        let changes = b.changes_from(&a);
        for id in 0..lib.len() as u32 {
            assert_eq!(
                changes.binary_search(&id).is_ok(),
                a.contains(id) != b.contains(id)
            );
        }
        assert!(b.changes_from(&b).is_empty());
        assert_eq!(Blocked::default().changes_from(&b), b.ids());
    }
}
