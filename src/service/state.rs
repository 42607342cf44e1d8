//! What navd plans with: the map, its policy library and graph, and the
//! single-goal trees of recent goals. Loading and tree building are the
//! heavy, synchronous parts of the service; callers run them with
//! `tokio::task::spawn_blocking` so the reactor keeps moving messages.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::{Arc, Mutex, OnceLock};

use anyhow::Context;
use gracenav_proto::{
    self as proto, ErrorCode, MapData, MapFile, MapFormat, MapName, Optimality, ProtoError,
};

use crate::connector::{ConnectorParams, Connectors, Measured};
use crate::graph::Graph;
use crate::library::{Library, LibraryParams, TooManyPolicies};
use crate::map::{Map, MapSource, PartsError};
use crate::obstacle::{Obstacles, Overlay};
use crate::palette::cache;
use crate::palette::{Palette, PaletteParams};
use crate::route::Route;
use crate::supervisor::{entry, Composition, Deferred, Planning};
use crate::tree::{Criterion, Goal, GoalError, Tree};

use super::config::{MapBudget, ServiceConfig};
use super::switches::SwitchEncoder;

/// The trees cache key: whether the goal moves, its exact position state and
/// the criterion. Bit patterns, because two goals are the same tree only if
/// they are equal.
type TreeKey = (bool, [u64; 4], Criterion);

/// A cached tree, or the build of one under way: whoever asks for it while
/// it is built waits for that build rather than start another, so a burst
/// of submits to one new goal (a fleet sent to a station) builds its tree
/// once, and every task holds that one tree. Goal errors are cached too:
/// they are the same for the same goal on the same map.
type TreeCell = Arc<OnceLock<Result<Arc<Tree>, ProtoError>>>;

/// The map, library, graph and cached trees.
#[derive(Debug)]
pub struct Planner {
    /// The map tasks are planned on.
    pub map: Map,
    /// The file it was read from, as map get returns it.
    pub file: MapFile,
    /// The policies placed on it.
    pub library: Arc<Library>,
    /// Their gracefully prepares graph.
    pub graph: Graph,
    /// Their switch payloads.
    pub switches: SwitchEncoder,
    /// Connectors for robots that no start domain holds, and approaches to
    /// goals that no hold's G holds.
    pub connectors: Connectors,
    /// How every robot's supervisor composes the policies.
    pub composition: Composition,
    trees: Mutex<VecDeque<(TreeKey, TreeCell)>>,
    max_trees: usize,
    /// Also bounds the cache, in bytes (`max_tree_bytes`).
    budget: MapBudget,
}

/// The library navd places `palette` on `map` with: the default
/// [`LibraryParams`] within `budget`'s `max_policies`
/// ([`Library::instantiate_within`]). The benchmarks and `navd coverage`
/// measure this one.
pub fn served_library(
    palette: Arc<Palette>,
    map: &Map,
    budget: &MapBudget,
) -> Result<Library, TooManyPolicies> {
    Library::instantiate_within(palette, map, &LibraryParams::default(), budget.max_policies)
}

impl Planner {
    /// `route` repaired for `overlay` on this planner ([`Route::repaired`]).
    pub fn repaired(&self, route: &Route, overlay: Arc<Overlay>) -> Route {
        route.repaired(&self.graph, &self.connectors, &self.map, overlay)
    }

    /// Load the palette of the configured repertoire and the map,
    /// instantiate the library and build the graph; robots' supervisors
    /// will compose as configured. Blocking: seconds if the palette must be
    /// built.
    pub fn load(config: &ServiceConfig) -> anyhow::Result<Planner> {
        let mut params = PaletteParams::default();
        params.primitives.repertoire = config.planner.repertoire;
        let path = config
            .palette_cache
            .clone()
            .unwrap_or_else(|| cache::default_path_for(config.planner.repertoire));
        let (palette, _, origin) = cache::load_or_build(&path, &params, false)
            .map_err(|e| anyhow::anyhow!(e))
            .with_context(|| format!("palette {}", path.display()))?;
        tracing::info!(palette = %path.display(), ?origin, repertoire = ?config.planner.repertoire, policies = palette.policies.len(), "palette ready");
        let planner = Planner::open(
            &config.map,
            Arc::new(palette),
            config.limits.max_trees,
            config.reference_period,
            config.limits.map_budget(),
        )?
        .composing(config.planner.composition);
        tracing::info!(
            map = planner.map.name(),
            policies = planner.library.len(),
            composition = ?planner.composition,
            "library ready"
        );
        Ok(planner)
    }

    /// The same planner, its robots' supervisors composing as `composition` says.
    pub fn composing(self, composition: Composition) -> Planner {
        Planner { composition, ..self }
    }

    /// [`Planner::new`] on the map file at `path`.
    pub fn open(
        path: &Path,
        palette: Arc<Palette>,
        max_trees: usize,
        reference_period: f64,
        budget: MapBudget,
    ) -> anyhow::Result<Planner> {
        let at = || format!("map {}", path.display());
        let source = Map::read_source(path).with_context(at)?;
        let map = Map::from_parts(
            &path.display().to_string(),
            &source.text,
            source.image.as_deref(),
            budget.max_map_cells,
        )
        .map_err(|e| match e {
            PartsError::Bad(e) => anyhow::Error::new(e),
            PartsError::TooLarge { .. } => anyhow::anyhow!("{e} (`[limits] max_map_cells`)"),
        })
        .with_context(at)?;
        let file = map_file(&map, source);
        Planner::new(map, file, palette, max_trees, reference_period, budget)
            .map_err(|e| anyhow::anyhow!("map {}: {}", path.display(), e.message))
    }

    /// A planner for a map that arrived over the network (map put), with this
    /// planner's palette and settings. Blocking. A map that cannot be parsed
    /// or that no policy fits is a `bad_request` naming why.
    pub fn with_map(&self, file: MapFile) -> Result<Planner, ProtoError> {
        // The protocol's validation already paired formats and images.
        let image = match (file.format, &file.image) {
            (MapFormat::Ros, Some(image)) => Some(&image.0[..]),
            (MapFormat::Ros, None) => return Err(bad_map("a ros map needs its image")),
            (MapFormat::Shapes, _) => None,
        };
        let map = Map::from_parts(file.name.as_str(), &file.text, image, self.budget.max_map_cells).map_err(
            |e| match e {
                PartsError::Bad(e) => bad_map(&e.to_string()),
                PartsError::TooLarge { .. } => too_large(format!(
                    "{e} (`[limits] max_map_cells`): send a smaller map or a coarser resolution, or raise the limit"
                )),
            },
        )?;
        Ok(Planner::new(
            map,
            file,
            self.library.palette.clone(),
            self.max_trees,
            self.switches.period(),
            self.budget,
        )?
        .composing(self.composition))
    }

    /// Place `palette` on `map` (which came from `file`), build the graph
    /// and encode the switch bodies with reference samples
    /// `reference_period` apart; trees are cached up to `max_trees` (at
    /// least one). Supervisors compose gracefully ([`Planner::composing`]
    /// for a baseline).
    pub fn new(
        map: Map,
        file: MapFile,
        palette: Arc<Palette>,
        max_trees: usize,
        reference_period: f64,
        budget: MapBudget,
    ) -> Result<Planner, ProtoError> {
        let library = served_library(palette, &map, &budget).map_err(|e| {
            too_large(format!(
                "map {}: {e}, navd's limit (`[limits] max_policies`): send a smaller map, or raise the limit",
                map.name()
            ))
        })?;
        if library.is_empty() {
            return Err(bad_map(&format!("no policy fits on map {}", map.name())));
        }
        let halving = library.params.max_rounds;
        if halving < LibraryParams::default().max_rounds {
            tracing::warn!(
                map = %map.name(),
                policies = library.len(),
                max_policies = budget.max_policies,
                halving_rounds = halving,
                "the map's finer halving rounds would pass max_policies and are left out: \
                 moving goals off the d grid are not covered"
            );
        }
        let graph = Graph::build(&library);
        let switches = SwitchEncoder::new(&library, reference_period)?;
        let connectors = Connectors::new(
            &library.palette,
            library.params.robot_radius,
            ConnectorParams::default(),
        );
        Ok(Planner {
            map,
            file,
            library: Arc::new(library),
            graph,
            switches,
            connectors,
            composition: Composition::Graceful,
            trees: Mutex::new(VecDeque::new()),
            max_trees: max_trees.max(1),
            budget,
        })
    }

    /// The map as map get returns it.
    pub fn map_data(&self) -> MapData {
        MapData {
            version: self.map.version().to_owned(),
            map: self.file.clone(),
        }
    }

    /// Every tree of a task's goal (blocking): one for a point goal; for a
    /// patrol one per moving goal and one to rest after the last, each
    /// checked to lead on to the next.
    pub fn route(&self, goal: &proto::Goal, optimality: Optimality) -> Result<Route, ProtoError> {
        let criterion = match optimality {
            Optimality::Fastest => Criterion::Fastest,
            Optimality::Shortest => Criterion::Shortest,
        };
        match goal {
            proto::Goal::Point { x, y } => Ok(Route::point(self.tree(&Goal::Point([*x, *y]), criterion)?)),
            proto::Goal::Patrol { goals, loops } => {
                let trees = goals
                    .iter()
                    .enumerate()
                    .map(|(i, g)| {
                        self.tree(&Goal::Moving([g.x, g.y, g.vx, g.vy]), criterion)
                            .map_err(|e| ProtoError::new(e.code, format!("goal {i}: {}", e.message)))
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                let rest = match loops {
                    proto::Loops::Forever => None,
                    proto::Loops::Count(_) => {
                        let last = trees.last().expect("validated: a patrol has goals").goal;
                        Some(self.rest_tree(last, criterion)?)
                    }
                };
                Route::patrol(trees, *loops, rest)
            }
        }
    }

    /// The tree to rest after passing goal node `node`: to the end of the
    /// quickest stop among the policies that can follow it.
    fn rest_tree(&self, node: u32, criterion: Criterion) -> Result<Arc<Tree>, ProtoError> {
        let mut stops: Vec<u32> = self
            .graph
            .successors(node)
            .filter(|&b| self.library.policy(b).primitive.end_velocity == [0.0, 0.0])
            .collect();
        stops.sort_by(|&a, &b| {
            let d = |id: u32| self.library.policy(id).primitive.duration;
            d(a).total_cmp(&d(b)).then(a.cmp(&b))
        });
        stops
            .into_iter()
            .find_map(|b| {
                let end = self.library.end_state(b);
                self.tree(&Goal::Point([end[0], end[1]]), criterion).ok()
            })
            .ok_or_else(|| {
                ProtoError::new(
                    ErrorCode::Unreachable,
                    "the robot cannot come to rest after the patrol's last goal: no stop fits there",
                )
            })
    }

    /// The tree to `goal`, from the cache or built (blocking). Goal errors
    /// carry the protocol's codes.
    fn tree(&self, goal: &Goal, criterion: Criterion) -> Result<Arc<Tree>, ProtoError> {
        let key = (
            matches!(goal, Goal::Moving(_)),
            goal.state().map(f64::to_bits),
            criterion,
        );
        // Built outside the cache's lock, so that one goal's build never
        // blocks another goal's.
        let cell = self.cell(key);
        let mut built = false;
        let tree = cell
            .get_or_init(|| {
                built = true;
                self.connectors
                    .destination(&self.library, &self.graph, &self.map, goal, criterion)
                    .map(Arc::new)
                    .map_err(goal_error)
            })
            .clone();
        if built {
            // Its bytes count only now that it is built.
            self.trim(&mut self.trees.lock().unwrap_or_else(|p| p.into_inner()));
        }
        tree
    }

    /// The cache's cell for `key`, the most recently used now: the one
    /// there, or a new empty one. The least recently used beyond
    /// `max_trees`, or past `max_tree_bytes` of built trees, are dropped;
    /// the newest stays.
    fn cell(&self, key: TreeKey) -> TreeCell {
        let mut trees = self.trees.lock().unwrap_or_else(|p| p.into_inner());
        let hit = match trees.iter().position(|(k, _)| *k == key) {
            Some(i) => trees.remove(i).expect("found").1,
            None => TreeCell::default(),
        };
        trees.push_front((key, hit.clone()));
        self.trim(&mut trees);
        hit
    }

    /// Drop the least recently used trees beyond `max_trees`, or past
    /// `max_tree_bytes` of built trees; the newest stays.
    fn trim(&self, trees: &mut VecDeque<(TreeKey, TreeCell)>) {
        let mut bytes = 0;
        let kept = trees
            .iter()
            .take(self.max_trees)
            .position(|(_, cell)| {
                bytes += cell_bytes(cell);
                bytes > self.budget.max_tree_bytes
            })
            .map_or(self.max_trees, |over| over.max(1));
        trees.truncate(kept);
    }

    /// Bytes of the trees the cache keeps now.
    #[cfg(test)]
    fn cached_tree_bytes(&self) -> usize {
        let trees = self.trees.lock().unwrap_or_else(|p| p.into_inner());
        trees.iter().map(|(_, cell)| cell_bytes(cell)).sum()
    }

    /// What the supervisors of this planner plan with, among `obstacles`.
    pub fn planning<'a>(&'a self, obstacles: &'a Obstacles) -> Planning<'a> {
        Planning {
            library: &self.library,
            graph: &self.graph,
            map: &self.map,
            obstacles,
            connectors: &self.connectors,
            deferred: None,
        }
    }

    /// Whether a robot measured `at` can start toward the goal of `tree`:
    /// some start domain holds it and leads to the goal, or a connector
    /// from there verifies. Else `not_covered` when no start domain holds
    /// the state, `unreachable` when those that do lead elsewhere, each
    /// with why no connector was had. Checked on the map alone: obstacles
    /// come and go within seconds, so a task whose way they block is taken
    /// and waits for one to open, rather than being refused.
    ///
    /// With `deferred`, a check that would compute a connector raises it
    /// instead and its result is not to be used.
    pub fn check_start(
        &self,
        tree: &Tree,
        at: &Measured,
        deferred: Option<&Deferred>,
    ) -> Result<(), ProtoError> {
        let planning = Planning {
            deferred,
            ..self.planning(Obstacles::none())
        };
        // A start domain that holds the robot is enough to start; the
        // connector entry might prefer is computed when the task starts.
        if entry(&planning, tree, None, at, false).is_ok() {
            return Ok(());
        }
        let why = match entry(&planning, tree, None, at, true) {
            Ok(_) => return Ok(()),
            Err(why) => why.map_or_else(String::new, |e| e.to_string()),
        };
        let s = &at.state;
        let state = format!("[{:.3}, {:.3}, {:.3}, {:.3}]", s[0], s[1], s[2], s[3]);
        if self.library.start_domains_containing(s).is_empty() {
            Err(ProtoError::new(
                ErrorCode::NotCovered,
                format!("no policy's start domain holds the robot's state {state}, and {why}"),
            ))
        } else {
            Err(ProtoError::new(
                ErrorCode::Unreachable,
                format!("no policy chain leads from the robot's state {state} to the goal, and {why}"),
            ))
        }
    }
}

/// The file of a map loaded from disk, as it travels; a map whose name is
/// no valid map id travels as `map`.
fn map_file(map: &Map, source: MapSource) -> MapFile {
    let name = MapName::new(map.name()).unwrap_or_else(|_| MapName::new("map").expect("a valid name"));
    MapFile::new(name, source.text, source.image)
}

/// A map put's refusal; `why` may quote the client's YAML, so its quotes are
/// cut short.
fn bad_map(why: &str) -> ProtoError {
    ProtoError::new(
        ErrorCode::BadRequest,
        format!("map refused: {}", proto::clip_message(why)),
    )
}

/// A map over navd's budget ([`MapBudget`]).
fn too_large(why: String) -> ProtoError {
    ProtoError::new(
        ErrorCode::TooLarge,
        format!("map refused: {}", proto::clip_message(&why)),
    )
}

/// A core goal error as the protocol's error.
pub fn goal_error(e: GoalError) -> ProtoError {
    let code = match e {
        GoalError::OutsideMap(..) => ErrorCode::OutsideMap,
        GoalError::InObstacle(..) => ErrorCode::InObstacle,
        GoalError::NotCovered(..) | GoalError::NoApproach(..) => ErrorCode::NotCovered,
        GoalError::Unreachable(..) => ErrorCode::Unreachable,
    };
    ProtoError::new(code, e.to_string())
}

/// Bytes of a cache cell's tree: none while it is built or for an error.
fn cell_bytes(cell: &TreeCell) -> usize {
    match cell.get() {
        Some(Ok(tree)) => tree.bytes(),
        _ => 0,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use std::time::Instant;

    use super::*;
    use crate::palette::tests::palette;

    /// A planner on `maps/<file>` as the service's tests plan on: 16 trees
    /// kept, references sampled every 10 ms.
    pub(crate) fn planner_on(file: &str) -> Planner {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps").join(file);
        Planner::open(&path, Arc::new(palette().clone()), 16, 0.01, MapBudget::default()).unwrap()
    }

    fn lab(budget: MapBudget) -> Planner {
        let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab.yaml"));
        Planner::open(path, Arc::new(palette().clone()), 4, 0.05, budget).unwrap()
    }

    fn shapes(name: &str, text: &str) -> MapFile {
        MapFile::shapes(MapName::new(name).unwrap(), text)
    }

    #[test]
    fn the_surveillance_patrol_runs_offline_from_seeded_starts_through_its_goals_in_order_without_a_jump() {
        use crate::map::standable::{self, Standable};
        use crate::offline::tests::assert_arrived;
        use crate::offline::{self, Scenario};
        use crate::route::Leg;
        use crate::supervisor::Composition;
        use gracenav_proto::{Loops, Optimality};

        let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab_patrol.yaml"));
        let planner =
            Planner::open(path, Arc::new(palette().clone()), 8, 0.05, MapBudget::default()).unwrap();
        let patrol = crate::cli::surveillance_patrol(Loops::Count(2));
        let route = Arc::new(planner.route(&patrol, Optimality::Fastest).unwrap());
        let rest = route.tree(Leg {
            goal_index: 3,
            loop_index: 1,
            resting: true,
        });
        let end = planner.library.end_state(rest.goal);
        // The demo's start, and standable places drawn by seed that the
        // patrol's first goal can be reached from.
        let seed = 24;
        let standable = Standable::new(
            &planner.map,
            planner.library.params.robot_radius,
            standable::MARGIN,
        );
        let first = [2.25, 0.75];
        let drawn = standable
            .sample_positions(&planner.map, 64, seed)
            .into_iter()
            .filter(|&p| standable.is_servable(&planner.map, p, first))
            .take(2);
        let closed_loop = planner.library.palette.closed_loop();
        for start in std::iter::once([0.75, 0.75]).chain(drawn) {
            let scenario = Scenario {
                start: [start[0], start[1], 0.0, 0.0],
                disturbances: Vec::new(),
                time_limit: 120.0,
                composition: Composition::Graceful,
            };
            let out = offline::run(
                &planner.planning(Obstacles::none()),
                route.clone(),
                &closed_loop,
                [end[0], end[1]],
                &scenario,
            );
            let at = format!("from {start:?} (seed {seed})");
            let goals: Vec<(u32, u32)> = out
                .goals
                .iter()
                .map(|(_, l)| (l.goal_index, l.loop_index))
                .collect();
            assert_eq!(
                goals,
                [(0, 0), (1, 0), (2, 0), (3, 0), (0, 1), (1, 1), (2, 1), (3, 1)],
                "{at}: each goal of each loop, in order"
            );
            assert_arrived(&out, &at);
            assert_eq!(out.balances, 0, "{at}");
            let m = out.metrics();
            eprintln!(
                "patrol {at}: done in {:?} s, {} switches, {} nominal junctions, max acc jump {:.2e}",
                out.arrival_time, out.switches, m.nominal_junctions, m.max_acc_jump
            );
            assert!(m.nominal_junctions >= 8, "{at}: {m:?}");
            assert!(
                m.max_acc_jump <= 1e-6,
                "{at}: goals are passed without a jump: {}",
                m.max_acc_jump
            );
        }
    }

    #[test]
    fn the_tree_cache_keeps_within_its_bytes_and_the_newest_tree_whatever_its_size() {
        let goals = [[2.0, 2.0], [0.5, 1.0], [2.5, 0.5], [0.5, 2.5], [1.5, 0.5]];
        let route = |planner: &Planner, [x, y]: [f64; 2]| {
            planner
                .route(&gracenav_proto::Goal::Point { x, y }, Optimality::Fastest)
                .unwrap()
        };
        let one = route(&lab(MapBudget::default()), goals[0])
            .tree(Default::default())
            .bytes();
        // Room for two and a half trees: two are kept, never three.
        let planner = lab(MapBudget {
            max_tree_bytes: one * 5 / 2,
            ..MapBudget::default()
        });
        for (k, &goal) in goals.iter().enumerate() {
            route(&planner, goal);
            let bytes = planner.cached_tree_bytes();
            assert!(
                bytes <= one * 5 / 2,
                "after goal {k}: {bytes} B cached, one tree is {one} B"
            );
            assert_eq!(bytes, one * (k + 1).min(2), "after goal {k}");
        }
        // Room for none: the newest stays.
        let planner = lab(MapBudget {
            max_tree_bytes: 1,
            ..MapBudget::default()
        });
        for &goal in &goals[..2] {
            route(&planner, goal);
            assert_eq!(planner.cached_tree_bytes(), one);
        }
    }

    #[test]
    fn a_few_bytes_describing_a_huge_site_are_refused_too_large_before_any_work() {
        let planner = lab(MapBudget::default());
        let t = Instant::now();
        let e = planner
            .with_map(shapes(
                "huge",
                "bounds: {min: [0, 0], max: [400, 400]}\nobstacles: []\n",
            ))
            .unwrap_err();
        eprintln!("refused in {:.2} ms: {e}", t.elapsed().as_secs_f64() * 1e3);
        assert_eq!(e.code, ErrorCode::TooLarge, "{e}");
        assert!(
            e.message.contains("400000000 grid cells") && e.message.contains("max_map_cells"),
            "{e}"
        );
    }

    #[test]
    fn a_map_that_needs_more_policies_than_the_budget_is_refused_too_large() {
        let budget = MapBudget {
            max_policies: 50_000,
            ..MapBudget::default()
        };
        // The lab's 42,928 fit; an empty 10 m square at a coarse field
        // resolution has few cells but needs several hundred thousand.
        let planner = lab(budget);
        let e = planner
            .with_map(shapes(
                "square",
                "bounds: {min: [0, 0], max: [10, 10]}\nfield_resolution: 0.1\nobstacles: []\n",
            ))
            .unwrap_err();
        assert_eq!(e.code, ErrorCode::TooLarge, "{e}");
        assert!(
            e.message.contains("more than 50000 policies") && e.message.contains("max_policies"),
            "{e}"
        );
        // Within the budget the same planner takes a map as before.
        let lab_text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab.yaml")).unwrap();
        assert!(planner.with_map(shapes("lab_again", &lab_text)).is_ok());
    }

    /// Eight submits to one new goal at once (a fleet sent to a station)
    /// build its tree once and all get that one tree: before, each built
    /// and kept its own, and 100 robots sent to 16 goals on the depot held
    /// 15 GB.
    #[test]
    fn a_burst_of_submits_to_one_new_goal_builds_its_tree_once_and_shares_it() {
        let planner = lab(MapBudget::default());
        let goal = proto::Goal::Point { x: 2.0, y: 2.0 };
        let start = std::sync::Barrier::new(8);
        let trees: Vec<Arc<Tree>> = std::thread::scope(|scope| {
            let builds: Vec<_> = (0..8)
                .map(|_| {
                    scope.spawn(|| {
                        start.wait();
                        planner
                            .route(&goal, Optimality::Fastest)
                            .unwrap()
                            .tree(Default::default())
                            .clone()
                    })
                })
                .collect();
            builds.into_iter().map(|b| b.join().unwrap()).collect()
        });
        for tree in &trees[1..] {
            assert!(
                Arc::ptr_eq(tree, &trees[0]),
                "a second tree was built for one goal"
            );
        }
        // A goal error is the same on every ask.
        let outside = proto::Goal::Point { x: -5.0, y: 2.0 };
        let e = planner.route(&outside, Optimality::Fastest).unwrap_err();
        assert_eq!(e.code, ErrorCode::OutsideMap, "{e}");
        // With the bounds, which navctl prints rather than parse the map.
        assert!(
            e.message.ends_with("x in [0.00, 3.50] and y in [0.00, 3.50] m"),
            "{e}"
        );
        assert_eq!(planner.route(&outside, Optimality::Fastest).unwrap_err(), e);
    }
}
