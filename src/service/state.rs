//! What navd plans with: the map, its policy library and graph, and the
//! single-goal trees of recent goals. Loading and tree building are the
//! heavy, synchronous parts of the service; callers run them with
//! `tokio::task::spawn_blocking` so the reactor keeps moving messages.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use gracenav_proto::{ErrorCode, Optimality, ProtoError};

use crate::graph::Graph;
use crate::library::{Library, LibraryParams};
use crate::map::Map;
use crate::palette::cache;
use crate::palette::PaletteParams;
use crate::sim::PositionState;
use crate::supervisor::best_start;
use crate::tree::{Criterion, Goal, GoalError, Tree};

use super::config::ServiceConfig;

/// The trees cache key: a point goal's exact coordinates and the criterion.
/// Bit patterns, because two goals are the same tree only if they are equal.
type TreeKey = (u64, u64, Criterion);

/// The map, library, graph and cached trees.
#[derive(Debug)]
pub struct Planner {
    /// The map tasks are planned on.
    pub map: Map,
    /// The policies placed on it.
    pub library: Arc<Library>,
    /// Their gracefully prepares graph.
    pub graph: Graph,
    trees: Mutex<VecDeque<(TreeKey, Arc<Tree>)>>,
    max_trees: usize,
}

impl Planner {
    /// Load the palette and the map, instantiate the library and build the
    /// graph. Blocking: seconds if the palette must be built.
    pub fn load(config: &ServiceConfig) -> anyhow::Result<Planner> {
        let path = config.palette_cache.clone().unwrap_or_else(cache::default_path);
        let (palette, _, origin) = cache::load_or_build(&path, &PaletteParams::default(), false)
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| format!("palette {}", path.display()))?;
        tracing::info!(palette = %path.display(), ?origin, policies = palette.policies.len(), "palette ready");
        let map = Map::load(&config.map).with_context(|| format!("map {}", config.map.display()))?;
        let library = Library::instantiate(Arc::new(palette), &map, &LibraryParams::default());
        anyhow::ensure!(!library.is_empty(), "no policy fits on map {}", map.name());
        let graph = Graph::build(&library);
        tracing::info!(map = map.name(), policies = library.len(), "library ready");
        Ok(Planner {
            map,
            library: Arc::new(library),
            graph,
            trees: Mutex::new(VecDeque::new()),
            max_trees: config.max_trees.max(1),
        })
    }

    /// The tree to the point goal `(x, y)`, from the cache or built
    /// (blocking). Goal errors carry the protocol's codes.
    pub fn point_tree(&self, x: f64, y: f64, optimality: Optimality) -> Result<Arc<Tree>, ProtoError> {
        let criterion = match optimality {
            Optimality::Fastest => Criterion::Fastest,
            Optimality::Shortest => Criterion::Shortest,
        };
        let key = (x.to_bits(), y.to_bits(), criterion);
        if let Some(tree) = self.cached(&key) {
            return Ok(tree);
        }
        // Built outside the lock: two submits of one new goal may both build
        // it, which costs a little time but never blocks the other goals.
        let tree = Tree::for_goal(
            &self.library,
            &self.graph,
            &self.map,
            &Goal::Point([x, y]),
            criterion,
        )
        .map_err(goal_error)?;
        let tree = Arc::new(tree);
        let mut trees = self.trees.lock().unwrap_or_else(|p| p.into_inner());
        trees.retain(|(k, _)| *k != key);
        trees.push_front((key, tree.clone()));
        trees.truncate(self.max_trees);
        Ok(tree)
    }

    fn cached(&self, key: &TreeKey) -> Option<Arc<Tree>> {
        let mut trees = self.trees.lock().unwrap_or_else(|p| p.into_inner());
        let i = trees.iter().position(|(k, _)| k == key)?;
        let hit = trees.remove(i)?;
        let tree = hit.1.clone();
        trees.push_front(hit);
        Some(tree)
    }

    /// Whether a robot in state `s` can start toward the goal of `tree`: some
    /// start domain holds it (`not_covered` otherwise) and one of those leads
    /// to the goal (`unreachable` otherwise).
    pub fn check_start(&self, tree: &Tree, s: &PositionState) -> Result<(), ProtoError> {
        if best_start(&self.library, tree, s).is_some() {
            return Ok(());
        }
        let state = format!("[{:.3}, {:.3}, {:.3}, {:.3}]", s[0], s[1], s[2], s[3]);
        if self.library.start_domains_containing(s).is_empty() {
            Err(ProtoError::new(
                ErrorCode::NotCovered,
                format!("no policy's start domain holds the robot's state {state}"),
            ))
        } else {
            Err(ProtoError::new(
                ErrorCode::Unreachable,
                format!("no policy chain leads from the robot's state {state} to the goal"),
            ))
        }
    }
}

/// A core goal error as the protocol's error.
pub fn goal_error(e: GoalError) -> ProtoError {
    let code = match e {
        GoalError::OutsideMap(..) => ErrorCode::OutsideMap,
        GoalError::InObstacle(..) => ErrorCode::InObstacle,
        GoalError::NotCovered(..) => ErrorCode::NotCovered,
        GoalError::Unreachable(..) => ErrorCode::Unreachable,
    };
    ProtoError::new(code, e.to_string())
}
