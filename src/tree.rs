//! Single-goal trees Γ(Ω, goal): Dijkstra from the goal over reversed
//! gracefully prepares edges gives every node its cost to go and its next
//! node (DESIGN §4). Nothing needs replanning when the robot jumps to another
//! funnel: the tree already knows the way from there.
//!
//! The cost of edge Φ₁ → Φ₂ is that of executing Φ₁: its duration (fastest
//! time) or its path length (shortest path). The cost to go of a node is the
//! cost until the goal policy starts; the goal's own is 0.
//!
//! Every predecessor of Φ₂ ends at Φ₂'s start state, and policies whose
//! rows of the palette table are equal (a junction class) may go on with the
//! same policies from wherever they end. So a policy's best successor is
//! the best policy leaving its end state that its class allows, and Dijkstra
//! runs over (trim state, junction class) keys, a few per grid point; a tree
//! keeps only its keys and reads each policy's cost off its end key. Checked
//! against a brute-force shortest path.
//!
//! When dynamic obstacles block nodes or free them ([`crate::obstacle`]), a
//! tree is repaired, not rebuilt ([`Tree::repaired`]): only the nodes whose
//! way to the goal went through a newly blocked node, and those a freed node
//! gives a cheaper way, are looked at again.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashSet};
use std::sync::Arc;

use fixedbitset::FixedBitSet;
use serde::{Deserialize, Serialize};

use crate::chunked::Chunked;
use crate::graph::{Graph, NodeKeys};
use crate::library::{diff, Connector, Library};
use crate::map::Map;
use crate::obstacle::Blocked;
use crate::primitive::{Primitive, PrimitiveKind, HOLD};
use crate::sim::PositionState;

/// What a tree minimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// Time to the goal (s).
    #[default]
    Fastest,
    /// Path length of the references to the goal (m).
    Shortest,
}

/// A navigation goal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Goal {
    /// Come to rest at (x, y): a hold policy.
    Point([f64; 2]),
    /// Pass through (x, y) at velocity (vx, vy): a cruise policy.
    Moving(PositionState),
}

impl Goal {
    /// The goal as a position state.
    pub fn state(&self) -> PositionState {
        match *self {
            Goal::Point([x, y]) => [x, y, 0.0, 0.0],
            Goal::Moving(s) => s,
        }
    }
}

/// Why a goal cannot be served.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize)]
pub enum GoalError {
    /// Not inside the map's bounds, the `[min, max]` corners that follow
    /// (m): the message names them, so that a client can say where a goal
    /// may go without parsing the map itself.
    #[error(
        "goal ({0:.2}, {1:.2}) is outside the map's bounds, x in [{x0:.2}, {x1:.2}] and y in [{y0:.2}, {y1:.2}] m",
        x0 = .2[0][0],
        x1 = .2[1][0],
        y0 = .2[0][1],
        y1 = .2[1][1]
    )]
    OutsideMap(f64, f64, [[f64; 2]; 2]),
    /// In or too close to an obstacle for the robot.
    #[error("goal ({0:.2}, {1:.2}) is in an obstacle or closer to one than the robot's radius")]
    InObstacle(f64, f64),
    /// No trim policy's goal domain holds it.
    #[error("goal {0:?} is not covered: no {1} policy's goal domain contains it")]
    NotCovered(PositionState, &'static str),
    /// No hold's G holds the goal and no approach connector to it verified.
    #[error("goal {0:?} is not covered: no approach connector to it could be verified ({1})")]
    NoApproach(PositionState, String),
    /// The goal policy exists but no other policy leads to it.
    #[error("goal {0:?} is unreachable: no policy leads to its goal policy")]
    Unreachable(PositionState),
}

/// The goal node for `goal`: the trim policy closest to it (in position
/// state) whose goal domain G contains it, a hold for a point goal and a
/// cruise for a moving one.
pub fn goal_node(library: &Library, map: &Map, goal: &Goal) -> Result<u32, GoalError> {
    let s = goal.state();
    let [min, max] = map.bounds();
    if !(min[0]..=max[0]).contains(&s[0]) || !(min[1]..=max[1]).contains(&s[1]) {
        return Err(GoalError::OutsideMap(s[0], s[1], [min, max]));
    }
    if !map.is_free([s[0], s[1]]) || map.exact_clearance([s[0], s[1]]) < library.params.robot_radius {
        return Err(GoalError::InObstacle(s[0], s[1]));
    }
    let moving = matches!(goal, Goal::Moving(_));
    let best = (0..library.len() as u32)
        .filter(|&id| {
            let p = &library.policy(id).primitive;
            if moving {
                p.kind == PrimitiveKind::Trim && p.end_velocity != [0.0, 0.0]
            } else {
                p.name == HOLD
            }
        })
        .filter_map(|id| {
            let e = diff(&s, &library.end_state(id));
            let f = &library.policy(id).funnel;
            f.in_goal(&e).then(|| (e.iter().map(|v| v * v).sum::<f64>(), id))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0));
    best.map(|(_, id)| id)
        .ok_or(GoalError::NotCovered(s, if moving { "cruise" } else { "hold" }))
}

/// The tree toward one goal node, kept per (trim state, junction class)
/// key, not per node: a node's cost to go and next node are its end key's,
/// C(a) = w(a) + C(end(a), class(a)) and next(a) = the policy attaining it
/// ([`Tree::build`]), read through the graph's [`NodeKeys`]. Keys are a few
/// per grid point where nodes are dozens, so a tree costs 12 B a key and no
/// bytes a node. Its key arrays are shared, chunk by chunk, with the trees
/// repaired from it ([`Chunked`]): a clone or a repair costs what it
/// changes, not the library's size.
#[derive(Debug, Clone)]
pub struct Tree {
    /// The goal node.
    pub goal: u32,
    /// What it minimises.
    pub criterion: Criterion,
    /// C(s, c) per (trim state s, junction class c), key s · classes + c.
    key_cost: Chunked<f64>,
    /// The policy leaving s that attains C(s, c), [`NONE`] where ∞.
    key_next: Chunked<u32>,
    /// Each node's end key and palette entry (the graph's).
    nodes: Arc<NodeKeys>,
    /// w per palette entry under `criterion`.
    weights: Arc<[f64]>,
    /// The nodes taken out of the graph (a repaired tree's), none for a
    /// tree built on the whole graph.
    blocked: Option<Arc<FixedBitSet>>,
    reachable: usize,
    arrival: Option<Arc<Connector>>,
}

const NONE: u32 = u32::MAX;

impl Tree {
    /// Dijkstra from `goal` over reversed edges of `graph`, over (trim
    /// state, junction class) pairs. Policies whose rows of the palette
    /// table are equal form a junction class ([`Graph::junction_class`]):
    /// whichever of them ends at a trim state may go on with the same
    /// policies. So with C(s, c) = min over policies b leaving s that class
    /// c prepares of C(b), and C(a) = w(a) + C(end(a), class(a)), each
    /// policy's cost is final when its (end state, class) is settled, and
    /// the heap holds a few entries per trim state, not one per policy
    /// (dozens per grid point). With one class, when the table allows every
    /// junction, this is Dijkstra over trim states alone. The goal policy's
    /// cost is 0.
    pub fn build(library: &Library, graph: &Graph, goal: u32, criterion: Criterion) -> Tree {
        let keys = graph.state_count() * graph.junction_classes();
        let mut tree = Tree {
            goal,
            criterion,
            key_cost: Chunked::filled(keys, f64::INFINITY),
            key_next: Chunked::filled(keys, NONE),
            nodes: graph.nodes().clone(),
            weights: edge_weights(library, criterion).into(),
            blocked: None,
            reachable: 1,
            arrival: None,
        };
        let mut heap = BinaryHeap::new();
        tree.offer(graph, goal, 0.0, &mut heap);
        tree.relax(graph, heap);
        tree
    }

    /// The tree to `goal`: its goal node, then Dijkstra; a goal that no other
    /// policy leads to is `Unreachable`.
    pub fn for_goal(
        library: &Library,
        graph: &Graph,
        map: &Map,
        goal: &Goal,
        criterion: Criterion,
    ) -> Result<Tree, GoalError> {
        let node = goal_node(library, map, goal)?;
        let tree = Tree::build(library, graph, node, criterion);
        if tree.reachable() <= 1 {
            return Err(GoalError::Unreachable(goal.state()));
        }
        Ok(tree)
    }

    /// The same tree ending past its goal node with `arrival`, an approach
    /// connector from the goal node's start state to rest exactly at a goal
    /// point that no hold's G contains. Every node whose next is the goal
    /// node goes on to the arrival instead (their G lies in its S), and so
    /// does the goal node itself; costs to go stay those until the goal
    /// node would start, one constant short of the arrival's end.
    pub fn with_arrival(self, arrival: Arc<Connector>) -> Tree {
        Tree {
            arrival: Some(arrival),
            ..self
        }
    }

    /// The approach connector past the goal node, if the tree has one.
    pub fn arrival(&self) -> Option<&Arc<Connector>> {
        self.arrival.as_ref()
    }

    /// The arrival, unless obstacles block it: a tree repaired around
    /// obstacles on its arrival has its goal node blocked, so that nothing
    /// leads there (`Route::repaired` in the service).
    pub fn open_arrival(&self) -> Option<&Arc<Connector>> {
        self.arrival().filter(|_| self.cost_to_go(self.goal).is_some())
    }

    /// This tree with the nodes of `blocked` taken out of the graph, where
    /// `changed` lists the nodes blocked now and not when this tree was
    /// built or last repaired, or the other way round
    /// ([`Blocked::changes_from`]). A bounded re-run of the build's
    /// Dijkstra over (trim state, junction class) keys, with
    /// C(s, c) = min over unblocked b leaving s that c prepares of C(b):
    ///
    /// 1. a newly blocked node loses its cost, and so does every key it
    ///    attained and every node of those keys (the nodes ending at s in
    ///    class c, whose next it is), and on through the keys those
    ///    attained;
    /// 2. each freed node that its key gives a cost offers itself to the
    ///    keys of its start state; each lost key takes the best unblocked
    ///    node leaving its state that kept a cost;
    /// 3. Dijkstra from those keys lowers C wherever it improves and
    ///    carries each decrease on, as the build does.
    ///
    /// Taking nodes out only raises costs, so a cost kept in step 1 is still
    /// optimal; freeing one only lowers them, which step 3 spreads. The
    /// costs are those of a tree built without the blocked nodes (checked
    /// against a brute-force shortest path). The work is proportional to
    /// the nodes whose cost changes and their keys' rows of the graph, and
    /// the new tree shares every other chunk of its arrays with this one.
    pub fn repaired(&self, graph: &Graph, blocked: &Blocked, changed: &[u32]) -> Tree {
        debug_assert!(Arc::ptr_eq(&self.nodes, graph.nodes()), "a tree of another graph");
        let classes = graph.junction_classes();
        let mut tree = self.clone();
        tree.blocked = blocked.bitset();
        // 1. Losses. A node counts out of `reachable` once, if this tree
        // (before the repair) gave it a cost.
        let mut lost_keys = Vec::new();
        let mut lost = HashSet::new();
        let mut stack: Vec<u32> = changed
            .iter()
            .copied()
            .filter(|&id| blocked.contains(id))
            .collect();
        while let Some(b) = stack.pop() {
            if self.cost_to_go(b).is_none() || !lost.insert(b) {
                continue; // unreachable already, and so is every node through it
            }
            tree.reachable -= 1;
            let s = graph.start_state_of(b);
            for c in 0..classes {
                let k = s as usize * classes + c;
                if tree.key_next.get(k) != b {
                    continue;
                }
                tree.key_cost.set(k, f64::INFINITY);
                tree.key_next.set(k, NONE);
                lost_keys.push(k);
                stack.extend(graph.ending_in(k as u32));
            }
        }
        // 2. Freed nodes, each costed off its key as step 1 left it (a key
        // opened from here on counts its nodes itself), then the lost keys.
        let mut heap = BinaryHeap::new();
        let freed: Vec<(u32, f64)> = changed
            .iter()
            .copied()
            .filter(|&id| !blocked.contains(id))
            .filter_map(|f| tree.cost_to_go(f).map(|via| (f, via)))
            .collect();
        tree.reachable += freed.len();
        for (f, via) in freed {
            tree.offer(graph, f, via, &mut heap);
        }
        for k in lost_keys {
            let (s, c) = ((k / classes) as u32, k % classes);
            let best = graph
                .starting_at(s)
                .iter()
                .copied()
                .filter(|&b| graph.class_prepares(c, tree.nodes.palette(b)))
                .filter_map(|b| tree.cost_to_go(b).map(|cost| (cost, b)))
                .min_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
            if let Some((cost, b)) = best {
                tree.lower(graph, k, cost, b, &mut heap);
            }
        }
        // 3.
        tree.relax(graph, heap);
        #[cfg(debug_assertions)]
        {
            let counted = (0..tree.nodes.len() as u32)
                .filter(|&id| tree.cost_to_go(id).is_some())
                .count();
            debug_assert_eq!(
                tree.reachable, counted,
                "reachable nodes, counted as the repair went"
            );
        }
        tree
    }

    /// Dijkstra over keys from the entries of `heap`: each key settled
    /// gives every unblocked node ending there (in its class) its cost,
    /// which that node offers to the keys of its start state.
    fn relax(&mut self, graph: &Graph, mut heap: BinaryHeap<Reverse<(Cost, u32)>>) {
        while let Some(Reverse((Cost(c), k))) = heap.pop() {
            if c > self.key_cost.get(k as usize) {
                continue; // a stale entry
            }
            for &a in graph.ending_in(k) {
                if a == self.goal || self.is_blocked(a) {
                    continue;
                }
                let via = c + self.weights[self.nodes.palette(a)];
                self.offer(graph, a, via, &mut heap);
            }
        }
    }

    /// Node `b` now costs `via`: lower each key of its start state that it
    /// improves, and queue it.
    fn offer(&mut self, graph: &Graph, b: u32, via: f64, heap: &mut BinaryHeap<Reverse<(Cost, u32)>>) {
        let classes = graph.junction_classes();
        let s = graph.start_state_of(b) as usize;
        let palette = self.nodes.palette(b);
        for c in 0..classes {
            if graph.class_prepares(c, palette) {
                self.lower(graph, s * classes + c, via, b, heap);
            }
        }
    }

    /// C(k) = `via` by way of `b`, if that is lower. A key that had no cost
    /// gives one to the unblocked nodes ending there, which `reachable`
    /// counts.
    fn lower(
        &mut self,
        graph: &Graph,
        k: usize,
        via: f64,
        b: u32,
        heap: &mut BinaryHeap<Reverse<(Cost, u32)>>,
    ) {
        let was = self.key_cost.get(k);
        if via >= was {
            return;
        }
        if was.is_infinite() {
            // The row's nodes but the goal (whose cost is its own) and the
            // blocked ones: only a repaired tree's rows need reading.
            let enders = graph.ending_in(k as u32);
            let goal = usize::from(self.nodes.end_key(self.goal) == k as u32 && !self.is_blocked(self.goal));
            let blocked = self.blocked.as_ref().map_or(0, |set| {
                enders.iter().filter(|&&a| set.contains(a as usize)).count()
            });
            self.reachable += enders.len() - goal - blocked;
        }
        self.key_cost.set(k, via);
        self.key_next.set(k, b);
        heap.push(Reverse((Cost(via), k as u32)));
    }

    /// Whether node `id` is taken out of this tree's graph.
    fn is_blocked(&self, id: u32) -> bool {
        self.blocked.as_ref().is_some_and(|set| set.contains(id as usize))
    }

    /// Cost to go from node `id`, or `None` if the goal cannot be reached
    /// from it: 0 at the goal, else w(id) + C(end key of id).
    pub fn cost_to_go(&self, id: u32) -> Option<f64> {
        if self.is_blocked(id) {
            return None;
        }
        if id == self.goal {
            return Some(0.0);
        }
        let c = self.key_cost.get(self.nodes.end_key(id) as usize);
        c.is_finite().then(|| c + self.weights[self.nodes.palette(id)])
    }

    /// The node after `id` on the way to the goal.
    pub fn next(&self, id: u32) -> Option<u32> {
        if id == self.goal || self.is_blocked(id) {
            return None;
        }
        let n = self.key_next.get(self.nodes.end_key(id) as usize);
        (n != NONE).then_some(n)
    }

    /// Nodes from which the goal is reachable (the goal included).
    pub fn reachable(&self) -> usize {
        self.reachable
    }

    /// The node sequence from `id` to the goal (empty if unreachable).
    pub fn path_from(&self, id: u32) -> Vec<u32> {
        if self.cost_to_go(id).is_none() {
            return Vec::new();
        }
        std::iter::successors(Some(id), |&n| self.next(n)).collect()
    }

    /// The ways to the goal of at most `n` holds spread over the map, each
    /// from its hold to the goal node: the tree as the paper's Fig. 4 shows
    /// it, in part. Holds are picked farthest-first among those that reach
    /// the goal (each the farthest from the goal and the holds already kept;
    /// ties to the lowest id), so the same tree always gives the same ways.
    ///
    /// A hold that lies on a kept way (within its start domain's radius of
    /// the way's reference, sampled every `step` s) would add little but a
    /// dot on another way's line, so it is passed over, and a kept way whose
    /// hold a later way runs through is dropped.
    pub fn spread_branches(&self, library: &Library, n: usize, step: f64) -> Vec<Vec<u32>> {
        let xy = |id: u32| {
            let s = library.start_state(id);
            [s[0], s[1]]
        };
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
        let mut candidates: Vec<u32> = (0..library.len() as u32)
            .filter(|&id| {
                id != self.goal && library.policy(id).name() == HOLD && self.cost_to_go(id).is_some()
            })
            .collect();
        // Whether hold `id` lies on the way `path`, apart from `id` itself.
        let on_way = |id: u32, path: &[u32]| {
            let (at, reach) = (xy(id), library.policy(id).funnel.pos_radius);
            path.iter().filter(|&&m| m != id).any(|&m| {
                library
                    .world_path(m, step)
                    .into_iter()
                    .any(|q| dist(q, at) <= reach)
            })
        };
        let mut branches: Vec<Vec<u32>> = Vec::new();
        while branches.len() < n && !candidates.is_empty() {
            let gap = |id: u32| {
                branches
                    .iter()
                    .map(|b| b[0])
                    .chain([self.goal])
                    .map(|m| dist(xy(m), xy(id)))
                    .fold(f64::INFINITY, f64::min)
            };
            // The first of the farthest: ties go to the lowest id.
            let (best, _) = candidates
                .iter()
                .enumerate()
                .map(|(k, &id)| (k, gap(id)))
                .fold((0, f64::NEG_INFINITY), |a, b| if b.1 > a.1 { b } else { a });
            let id = candidates.remove(best);
            let path = self.path_from(id);
            if branches.iter().any(|b| on_way(id, b)) {
                continue;
            }
            branches.retain(|b| !on_way(b[0], &path));
            branches.push(path);
        }
        branches
    }

    /// The junctions of the tree's routes at rest and at a moving trim
    /// state: for every hold that reaches the goal (a robot at rest on the
    /// lattice), each hand-over between two policies of its route after the
    /// hold ([`JunctionKind::into`] the second; a hold on the way counts as
    /// at rest). The hand-over into a goal that holds still is left out: a
    /// route to rest ends at rest.
    pub fn route_junctions(&self, library: &Library) -> RouteJunctions {
        let goal_rests = library.policy(self.goal).primitive.holds_still();
        let mut out = RouteJunctions::default();
        for hold in
            (0..library.len() as u32).filter(|&id| id != self.goal && library.policy(id).name() == HOLD)
        {
            let path = self.path_from(hold);
            for w in path.get(1..).unwrap_or_default().windows(2) {
                if w[1] == self.goal && goal_rests {
                    continue;
                }
                match JunctionKind::into(&library.policy(w[1]).primitive) {
                    JunctionKind::Moving => out.moving += 1,
                    JunctionKind::AtRest | JunctionKind::IntoHold => out.at_rest += 1,
                }
            }
        }
        out
    }

    /// Heap bytes of the tree's own: its keys (12 B each). The nodes' end
    /// keys are the graph's ([`Graph::bytes`]), and a repaired tree's
    /// blocked set is the [`Blocked`] it was repaired around.
    pub fn bytes(&self) -> usize {
        self.key_cost.len() * (std::mem::size_of::<f64>() + std::mem::size_of::<u32>())
    }

    /// Every node's cost to go, for export and checks (∞ where unreachable).
    pub fn costs(&self) -> impl Iterator<Item = f64> + '_ {
        (0..self.nodes.len() as u32).map(|id| self.cost_to_go(id).unwrap_or(f64::INFINITY))
    }
}

/// Where a hand-over between two policies is, told by the policy that
/// takes over (its start is the junction's trim state).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JunctionKind {
    /// It starts at speed: the robot flows on.
    Moving,
    /// It starts at rest and moves.
    AtRest,
    /// It is a trim at rest: the route stops there.
    IntoHold,
}

impl JunctionKind {
    /// The kind of a hand-over to `next`.
    pub fn into(next: &Primitive) -> JunctionKind {
        let v = next.start_velocity;
        if next.holds_still() {
            JunctionKind::IntoHold
        } else if v[0].hypot(v[1]) > 1e-6 {
            JunctionKind::Moving
        } else {
            JunctionKind::AtRest
        }
    }
}

/// [`Tree::route_junctions`]: hand-overs on the routes from rest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct RouteJunctions {
    /// At a moving trim state: the robot flows from one policy into the next.
    pub moving: usize,
    /// At rest.
    pub at_rest: usize,
}

/// The weight of executing each palette policy under `criterion`.
pub fn edge_weights(library: &Library, criterion: Criterion) -> Vec<f64> {
    let model = library.palette.params.model;
    library
        .palette
        .policies
        .iter()
        .map(|p| match criterion {
            Criterion::Fastest => p.primitive.duration,
            Criterion::Shortest => {
                let pts: Vec<[f64; 2]> = p
                    .primitive
                    .sample_times(0.01)
                    .map(|t| {
                        let r = p.primitive.reference(&model, t);
                        [r[0].pos, r[1].pos]
                    })
                    .collect();
                pts.windows(2)
                    .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
                    .sum()
            }
        })
        .collect()
}

/// A total order on costs for the heap (costs are never NaN).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cost(f64);
impl Eq for Cost {}
impl PartialOrd for Cost {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Cost {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::sync::OnceLock;

    use super::*;
    use crate::library::tests::{lab_library, lab_map, small_library};
    use crate::palette::tests::palette;

    /// The lab library's graph and its fastest tree to (2, 2), built once.
    pub(crate) fn lab_tree() -> &'static (Graph, Tree) {
        static TREE: OnceLock<(Graph, Tree)> = OnceLock::new();
        TREE.get_or_init(|| {
            let graph = Graph::build(lab_library());
            let tree = Tree::for_goal(
                lab_library(),
                &graph,
                lab_map(),
                &Goal::Point([2.0, 2.0]),
                Criterion::Fastest,
            )
            .unwrap();
            (graph, tree)
        })
    }

    /// On the lab's tree to (2, 2), the routes from the holds hand over at
    /// speed about as often as at rest (the bends), and every hand-over
    /// after the first hold is counted once but the one into the goal hold.
    #[test]
    fn route_junctions_count_each_hand_over_from_rest_once_by_where_it_is() {
        let lib = lab_library();
        let (_, tree) = lab_tree();
        let j = tree.route_junctions(lib);
        assert!(j.moving > 0 && j.at_rest > 0, "{j:?}");
        let hand_overs: usize = (0..lib.len() as u32)
            .filter(|&id| id != tree.goal && lib.policy(id).name() == HOLD)
            .map(|hold| tree.path_from(hold).len().saturating_sub(3))
            .sum();
        assert_eq!(j.moving + j.at_rest, hand_overs);
    }

    /// Bellman–Ford on the explicit edge list: the brute-force reference.
    fn brute_force(library: &Library, graph: &Graph, goal: u32, criterion: Criterion) -> Vec<f64> {
        brute_force_avoiding(library, graph, goal, criterion, &Blocked::default())
    }

    /// [`brute_force`] on the graph without the nodes of `blocked`.
    fn brute_force_avoiding(
        library: &Library,
        graph: &Graph,
        goal: u32,
        criterion: Criterion,
        blocked: &Blocked,
    ) -> Vec<f64> {
        let csr = graph.to_csr();
        let w = edge_weights(library, criterion);
        let mut cost = vec![f64::INFINITY; library.len()];
        if !blocked.contains(goal) {
            cost[goal as usize] = 0.0;
        }
        loop {
            let mut changed = false;
            for a in (0..library.len() as u32).filter(|&a| !blocked.contains(a)) {
                let wa = w[library.palette_of(a)];
                for &b in csr.row(a) {
                    let via = cost[b as usize] + wa;
                    if a != goal && via < cost[a as usize] - 1e-12 {
                        cost[a as usize] = via;
                        changed = true;
                    }
                }
            }
            if !changed {
                return cost;
            }
        }
    }

    #[test]
    fn tree_costs_equal_a_brute_force_shortest_path() {
        let (map, lib) = small_library();
        let graph = Graph::build(lib);
        for criterion in [Criterion::Fastest, Criterion::Shortest] {
            let goal = goal_node(lib, map, &Goal::Point([1.0, 1.5])).unwrap();
            let tree = Tree::build(lib, &graph, goal, criterion);
            let want = brute_force(lib, &graph, goal, criterion);
            for (id, w) in want.iter().enumerate() {
                let got = tree.cost_to_go(id as u32).unwrap_or(f64::INFINITY);
                assert!(
                    (got == *w) || (got - w).abs() < 1e-9,
                    "{criterion:?} node {id}: {got} vs {w}"
                );
            }
            assert!(tree.reachable() > 10);
        }
    }

    /// Checks `tree` against the brute force without `blocked`: equal costs,
    /// next pointers that add up and never enter a blocked node.
    fn assert_avoids(lib: &Library, graph: &Graph, tree: &Tree, blocked: &Blocked, what: &str) {
        let want = brute_force_avoiding(lib, graph, tree.goal, tree.criterion, blocked);
        let w = edge_weights(lib, tree.criterion);
        for (id, want) in want.iter().enumerate() {
            let id = id as u32;
            let got = tree.cost_to_go(id).unwrap_or(f64::INFINITY);
            assert!(
                got == *want || (got - want).abs() < 1e-9,
                "{what}: node {id}: {got} vs {want}"
            );
            if let Some(n) = tree.next(id) {
                assert!(!blocked.contains(n), "{what}: node {id} leads into blocked {n}");
                assert!(graph.prepares(id, n));
                let via = w[lib.palette_of(id)] + tree.cost_to_go(n).unwrap();
                assert!((via - got).abs() < 1e-9, "{what}: node {id}");
            }
        }
        let finite = want.iter().filter(|c| c.is_finite()).count();
        assert_eq!(tree.reachable(), finite, "{what}");
    }

    #[test]
    fn a_repaired_tree_has_the_costs_of_the_graph_without_the_blocked_nodes() {
        use crate::obstacle::{tests::random_obstacles, Obstacles};
        let lib = lab_library();
        let (graph, tree) = lab_tree();
        let mut before = Blocked::default();
        let mut repaired = tree.clone();
        // Obstacles come, move and go: each step repairs the last tree.
        for seed in 0..5u64 {
            let n = (seed % 3) as usize;
            let obstacles = random_obstacles(100 + seed, n);
            let blocked = Obstacles::new(&obstacles, 1.5, seed + 1).blocked(lib);
            let what = format!("seed {} ({} obstacles: {obstacles:?})", 100 + seed, n);
            let fresh = tree.repaired(graph, &blocked, blocked.ids());
            assert_avoids(lib, graph, &fresh, &blocked, &what);
            repaired = repaired.repaired(graph, &blocked, &blocked.changes_from(&before));
            assert_avoids(
                lib,
                graph,
                &repaired,
                &blocked,
                &format!("{what}, repaired in turn"),
            );
            before = blocked;
        }
        let cleared = repaired.repaired(graph, &Blocked::default(), before.ids());
        assert_avoids(lib, graph, &cleared, &Blocked::default(), "every obstacle gone");
        assert_eq!(cleared.reachable(), tree.reachable());
    }

    /// On seeded synthetic maps with seeded goals and obstacles (all in the
    /// messages): built and repaired trees against the brute force.
    #[test]
    fn on_seeded_maps_trees_and_repairs_equal_a_brute_force_shortest_path() {
        use rand::{Rng, SeedableRng};

        use crate::library::tests::seeded_library;
        use crate::obstacle::{tests::random_obstacles, Obstacles};
        for seed in 0..2u64 {
            let (_, lib) = seeded_library(3.5, 3, 1, seed);
            let graph = Graph::build(&lib);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let holds: Vec<u32> = (0..lib.len() as u32)
                .filter(|&id| lib.policy(id).name() == HOLD)
                .collect();
            let goal = holds[rng.random_range(0..holds.len())];
            let what = format!("seed {seed}, goal node {goal}");
            for criterion in [Criterion::Fastest, Criterion::Shortest] {
                let tree = Tree::build(&lib, &graph, goal, criterion);
                assert_avoids(
                    &lib,
                    &graph,
                    &tree,
                    &Blocked::default(),
                    &format!("{what}, {criterion:?}"),
                );
                let obstacles = random_obstacles(200 + seed, 2);
                let blocked = Obstacles::new(&obstacles, 1.5, seed + 1).blocked(&lib);
                assert!(tree.reachable() > 100 && !blocked.ids().is_empty(), "{what}");
                let repaired = tree.repaired(&graph, &blocked, blocked.ids());
                let what = format!("{what}, {criterion:?}, repaired for {obstacles:?}");
                assert_avoids(&lib, &graph, &repaired, &blocked, &what);
            }
        }
    }

    #[test]
    fn following_next_pointers_adds_up_to_the_cost_to_go() {
        let lib = lab_library();
        let graph = Graph::build(lib);
        let goal = goal_node(lib, lab_map(), &Goal::Point([2.0, 2.0])).unwrap();
        let tree = Tree::build(lib, &graph, goal, Criterion::Fastest);
        let w = edge_weights(lib, Criterion::Fastest);
        for id in (0..lib.len() as u32).filter(|&i| tree.cost_to_go(i).is_some()) {
            let path = tree.path_from(id);
            assert_eq!(*path.last().unwrap(), goal);
            let total: f64 = path[..path.len() - 1].iter().map(|&n| w[lib.palette_of(n)]).sum();
            assert!((total - tree.cost_to_go(id).unwrap()).abs() < 1e-9);
            assert!(path.windows(2).all(|p| graph.prepares(p[0], p[1])));
        }
    }

    #[test]
    fn goal_picks_the_hold_or_cruise_whose_goal_domain_holds_it() {
        let lib = lab_library();
        let hold = goal_node(lib, lab_map(), &Goal::Point([2.0, 2.0])).unwrap();
        assert_eq!(lib.policy(hold).name(), "hold");
        assert_eq!(lib.start_state(hold), [2.0, 2.0, 0.0, 0.0]);
        let cruise = goal_node(lib, lab_map(), &Goal::Moving([2.0, 1.0, 0.5, 0.0])).unwrap();
        assert!(lib.policy(cruise).name().starts_with("cruise"));
        let end = lib.end_state(cruise);
        assert!((end[0] - 2.0).abs() < 1e-9 && (end[2] - 0.5).abs() < 1e-9);
    }

    #[test]
    fn bad_goals_get_distinct_errors() {
        let lib = lab_library();
        let map = lab_map();
        assert!(matches!(
            goal_node(lib, map, &Goal::Point([5.0, 1.0])),
            Err(GoalError::OutsideMap(..))
        ));
        assert!(matches!(
            goal_node(lib, map, &Goal::Point([1.25, 2.25])),
            Err(GoalError::InObstacle(..))
        ));
        assert!(goal_node(lib, map, &Goal::Point([2.03, 1.97])).is_ok());
        assert!(matches!(
            goal_node(lib, map, &Goal::Point([2.06, 2.06])),
            Err(GoalError::NotCovered(..))
        ));
    }

    #[test]
    fn a_goal_in_an_alcove_that_only_the_narrow_scales_stand_in_gets_a_tree() {
        // A 0.64 m wide alcove, 1 m deep: 0.32 m of clearance at its axis,
        // where the robot can stand but no full-size hold fits (its D'
        // needs 0.47 m while it holds; a move through would fit, since its
        // funnel contracts to 2 cm by then).
        let yaml = "name: alcove\nbounds: {min: [0.0, 0.0], max: [4.0, 3.0]}\nobstacles:\n  \
                    - box: {center: [3.5, 0.59], half_extents: [0.5, 0.59]}\n  \
                    - box: {center: [3.5, 2.41], half_extents: [0.5, 0.59]}\n";
        let map = Map::from_shapes_yaml("alcove.yaml", yaml).unwrap();
        let goal = Goal::Point([3.5, 1.5]);
        let mut full_size_only = palette().clone();
        full_size_only.policies.retain(|p| p.scale == 0);
        full_size_only.params.narrow.scales = 0;
        let params = crate::library::LibraryParams::default();
        let build = |palette: &crate::palette::Palette| {
            let lib = Library::instantiate(std::sync::Arc::new(palette.clone()), &map, &params);
            let graph = Graph::build(&lib);
            let tree = Tree::for_goal(&lib, &graph, &map, &goal, Criterion::Fastest);
            (lib, graph, tree)
        };
        let (_, _, refused) = build(&full_size_only);
        assert!(matches!(refused, Err(GoalError::NotCovered(..))), "{refused:?}");
        let (lib, graph, tree) = build(palette());
        let tree = tree.expect("a narrow hold at the goal");
        assert!(lib.policy(tree.goal).scale > 0);
        let start = lib
            .start_domains_containing(&[1.0, 1.5, 0.0, 0.0])
            .into_iter()
            .filter(|&id| tree.cost_to_go(id).is_some())
            .min_by(|&a, &b| {
                tree.cost_to_go(a)
                    .unwrap()
                    .total_cmp(&tree.cost_to_go(b).unwrap())
            })
            .expect("the room leads into the alcove");
        let path = tree.path_from(start);
        let scales: Vec<u8> = path.iter().map(|&n| lib.policy(n).scale).collect();
        // Full size across the room, narrow into the alcove.
        assert_eq!(scales[0], 0, "{scales:?}");
        assert!(scales.iter().any(|&k| k > 0), "{scales:?}");
        assert!(path.windows(2).all(|w| graph.prepares(w[0], w[1])));
    }
}
