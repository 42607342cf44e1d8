//! `navd bench`: medians of the offline stages on the paper's lab, a real
//! warehouse map and a synthetic 100 m × 100 m map, each as navd serves it
//! (its default library parameters) and each in a process of its own, so
//! that its peak resident set is its own; beside the paper's figures, and
//! our tree beside scipy's Dijkstra on the same exported graph.
//!
//! Timings are medians of repeated runs in one process; on a small, noisy
//! machine compare ratios within one run, not figures across runs.

use std::hint::black_box;
use std::io::Write;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use serde::Serialize;
use serde_json::json;

use crate::graph::Graph;
use crate::library::Library;
use crate::map::Map;
use crate::obstacle::{Blocked, Obstacle, ObstacleShape, Obstacles};
use crate::palette::{Palette, PaletteParams};
use crate::primitive::HOLD;
use crate::service::config::MapBudget;
use crate::tree::{Criterion, Goal, Tree};

use super::coverage::Quantiles;

/// The paper's lab figures (dual-core robot computer, 2012).
const PAPER_BUILD_MS: f64 = 2500.0;
const PAPER_TREE_MS: f64 = 50.0;

/// Arguments of `navd bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print compact JSON (one line) instead of pretty-printed JSON.
    #[arg(long)]
    json: bool,
    /// Repetitions per timing (the median is reported).
    #[arg(long, default_value_t = 9)]
    runs: usize,
    /// Skip the scipy comparison (it needs python3 and installs scipy if missing).
    #[arg(long)]
    no_scipy: bool,
    /// Skip the palette build timing (three builds of about a second each).
    #[arg(long)]
    no_palette: bool,
    /// Run one section in this process only. Without it each section runs
    /// in a process of its own (this binary, `--only` that section), so
    /// that each reports its own peak resident set.
    #[arg(long, value_enum)]
    only: Option<Section>,
    #[command(flatten)]
    palette: super::PaletteArgs,
}

/// A section of the report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Section {
    /// The paper's lab, as navd serves it, beside the paper's figures and scipy.
    Lab,
    /// The depot warehouse map, as navd serves it.
    Depot,
    /// A synthetic 100 m × 100 m site with 200 boxes, as navd would serve it.
    Site,
    /// Obstacle updates on lab and depot as navd serves them.
    Repair,
}

impl Section {
    const ALL: [Section; 4] = [Section::Lab, Section::Depot, Section::Site, Section::Repair];

    /// Its name on the command line and in the report.
    fn name(self) -> String {
        use clap::ValueEnum;
        self.to_possible_value()
            .expect("every section has a name")
            .get_name()
            .to_owned()
    }
}

/// Median of `runs` timings of `f` (ms).
fn median_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> f64 {
    let mut v: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let t = Instant::now();
            black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One map as navd serves it: its default library parameters within the
/// default `[limits] max_policies`, every coverage round and narrow scale
/// that fits it.
#[derive(Serialize)]
struct MapBench {
    map: String,
    library_policies: usize,
    /// Halving rounds placed (the d grid counts one): fewer than the
    /// default parameters' when the budget left the finer ones out.
    halving_rounds: usize,
    max_policies: usize,
    graceful_edges: usize,
    /// Instantiation and graph, one after the other (median, ms).
    build_ms: f64,
    instantiate_ms: f64,
    graph_ms: f64,
    tree_ms: f64,
    reachable_policies: usize,
    /// Heap bytes kept: the library (placed policies, start index,
    /// lattices), the graph and one tree.
    library_bytes: usize,
    graph_bytes: usize,
    tree_bytes: usize,
    /// All three per library policy.
    bytes_per_policy: f64,
    /// The process's peak resident set (VmHWM) after building and timing.
    peak_rss_mb: Option<f64>,
    /// Builds timed (each after the last one's library and graph are
    /// dropped, so that the peak is one library's).
    runs: usize,
}

/// The library navd places on `map` with its default budget.
fn served_library(palette: &Arc<Palette>, map: &Map) -> anyhow::Result<Library> {
    crate::service::state::served_library(palette.clone(), map, &MapBudget::default())
        .with_context(|| format!("navd refuses map {}", map.name()))
}

/// A library and its graph as navd builds them for `map`.
fn serve(palette: &Arc<Palette>, map: &Map) -> anyhow::Result<(Library, Graph)> {
    let library = served_library(palette, map)?;
    let graph = Graph::build(&library);
    Ok((library, graph))
}

fn bench_map(palette: &Arc<Palette>, map: &Map, goal: Option<Goal>, runs: usize) -> anyhow::Result<MapBench> {
    let runs = runs.max(1);
    let (mut instantiate, mut graph_ms, mut build) = (Vec::new(), Vec::new(), Vec::new());
    let mut served = None;
    for _ in 0..runs {
        drop(served.take());
        let clock = Instant::now();
        let library = served_library(palette, map)?;
        let placed = clock.elapsed().as_secs_f64() * 1e3;
        let graph = Graph::build(black_box(&library));
        let total = clock.elapsed().as_secs_f64() * 1e3;
        instantiate.push(placed);
        graph_ms.push(total - placed);
        build.push(total);
        served = Some((library, graph));
    }
    let (library, graph) = served.expect("at least one run");
    let goal = goal.map_or_else(|| free_goal(&library, &graph, map), Ok)?;
    let tree = Tree::for_goal(&library, &graph, map, &goal, Criterion::Fastest)
        .with_context(|| format!("goal {goal:?} on {}", map.name()))?;
    let tree_ms = median_ms(runs, || {
        Tree::build(&library, &graph, tree.goal, Criterion::Fastest)
    });
    let median = |v: Vec<f64>| Quantiles::of(v).p50.unwrap_or(f64::NAN);
    let max_policies = MapBudget::default().max_policies;
    Ok(MapBench {
        map: map.name().to_owned(),
        library_policies: library.len(),
        halving_rounds: library.rounds.iter().filter(|r| r.scale == 0).count(),
        max_policies,
        graceful_edges: graph.edge_count(),
        build_ms: median(build),
        instantiate_ms: median(instantiate),
        graph_ms: median(graph_ms),
        tree_ms,
        reachable_policies: tree.reachable(),
        library_bytes: library.bytes(),
        graph_bytes: graph.bytes(),
        tree_bytes: tree.bytes(),
        bytes_per_policy: super::bytes_per_policy(&library, &graph, &tree),
        peak_rss_mb: super::coverage::peak_rss_mb(),
        runs,
    })
}

/// What obstacle updates cost navd on a served library: the nodes they
/// block, found through the grid, and the tree repaired, beside the tree
/// built again.
#[derive(Serialize)]
struct RepairBench {
    map: String,
    library_policies: usize,
    /// Building the goal's tree from scratch (median of 3, ms): what a
    /// repair saves, not counting the library and graph a map put rebuilds.
    tree_build_ms: f64,
    /// A 0.3 m person walking at 1 m/s back and forth toward the goal (2 s
    /// horizon), an update every 0.1 s, each repaired from the one before.
    person: RepairRun,
    /// A still 0.5 m obstacle (0.25 m radius) appearing at a seeded random
    /// free place, repaired from the tree without obstacles.
    appear: RepairRun,
    /// Seed of the places `appear` used.
    appear_seed: u64,
    /// Whether every tenth repaired tree has the costs of the tree without
    /// obstacles repaired for the same obstacles at once (a check of the
    /// bench's own runs).
    consistent: bool,
    /// `tree_build_ms` over the p99 of `appear.total_ms`.
    rebuild_over_appear_p99: Option<f64>,
    peak_rss_mb: Option<f64>,
}

/// One kind of update, timed per update (ms).
#[derive(Serialize)]
struct RepairRun {
    updates: usize,
    /// Median nodes blocked.
    blocked_nodes: usize,
    /// Finding the blocked nodes.
    blocked_ms: Quantiles,
    /// Repairing the tree.
    repair_ms: Quantiles,
    /// Both: an update's cost per cached tree.
    total_ms: Quantiles,
}

/// Times a sequence of obstacle sets: each is swept, its blocked nodes
/// found, and the tree repaired from the previous set's (`chained`) or
/// from the tree without obstacles.
fn time_repairs(
    library: &Library,
    graph: &Graph,
    tree: &Tree,
    updates: impl Iterator<Item = Obstacle>,
    chained: bool,
    consistent: &mut bool,
) -> RepairRun {
    let (mut blocked_ms, mut repair_ms, mut total_ms, mut counts) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut before, mut repaired) = (Blocked::default(), tree.clone());
    for (k, obstacle) in updates.enumerate() {
        let swept = Obstacles::new(&[obstacle], 2.0, k as u64 + 1);
        let clock = Instant::now();
        let blocked = swept.blocked(library);
        let found = clock.elapsed().as_secs_f64() * 1e3;
        let from = if chained { &repaired } else { tree };
        let changed = if chained {
            blocked.changes_from(&before)
        } else {
            blocked.ids().to_vec()
        };
        let clock = Instant::now();
        let next = from.repaired(graph, &blocked, &changed);
        let fixed = clock.elapsed().as_secs_f64() * 1e3;
        if k % 10 == 0 {
            let fresh = tree.repaired(graph, &blocked, blocked.ids());
            *consistent &= fresh.reachable() == next.reachable()
                && fresh
                    .costs()
                    .zip(next.costs())
                    .all(|(a, b)| a == b || (a - b).abs() < 1e-9);
        }
        repaired = next;
        blocked_ms.push(found);
        repair_ms.push(fixed);
        total_ms.push(found + fixed);
        counts.push(blocked.ids().len() as f64);
        before = blocked;
    }
    RepairRun {
        updates: counts.len(),
        blocked_nodes: Quantiles::of(counts).p50.unwrap_or(0.0) as usize,
        blocked_ms: Quantiles::of(blocked_ms),
        repair_ms: Quantiles::of(repair_ms),
        total_ms: Quantiles::of(total_ms),
    }
}

/// The `repair` rows of one map as navd serves it (default library
/// parameters, every coverage round).
fn bench_repair(
    palette: &Arc<Palette>,
    map: &Map,
    goal: Option<Goal>,
    updates: usize,
) -> anyhow::Result<RepairBench> {
    use rand::{Rng, SeedableRng};
    let (library, graph) = serve(palette, map)?;
    let goal = goal.map_or_else(|| free_goal(&library, &graph, map), Ok)?;
    let tree = Tree::for_goal(&library, &graph, map, &goal, Criterion::Fastest)
        .with_context(|| format!("goal {goal:?} on {}", map.name()))?;
    let tree_build_ms = median_ms(3, || Tree::build(&library, &graph, tree.goal, Criterion::Fastest));
    let mut consistent = true;
    let g = goal.state();
    let [min, max] = map.bounds();
    let from = [min[0] + 0.5 * (g[0] - min[0]), min[1] + 0.25 * (g[1] - min[1])];
    let dir = {
        let d = [g[0] - from[0], g[1] - from[1]];
        let n = d[0].hypot(d[1]).max(1e-9);
        [d[0] / n, d[1] / n]
    };
    // Back and forth between `from` and the goal, so every update has the
    // person on the map.
    let length = (g[0] - from[0]).hypot(g[1] - from[1]).max(1.0);
    let walk = (0..updates).map(|k| {
        let s = (0.1 * k as f64) % (2.0 * length);
        let (along, sign) = if s < length {
            (s, 1.0)
        } else {
            (2.0 * length - s, -1.0)
        };
        Obstacle {
            label: "bench/person".into(),
            shape: ObstacleShape::Circle {
                center: [from[0] + dir[0] * along, from[1] + dir[1] * along],
                radius: 0.3,
            },
            velocity: [sign * dir[0], sign * dir[1]],
        }
    });
    let person = time_repairs(&library, &graph, &tree, walk, true, &mut consistent);
    const APPEAR_SEED: u64 = 1;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(APPEAR_SEED);
    let places =
        std::iter::repeat_with(move || [rng.random_range(min[0]..max[0]), rng.random_range(min[1]..max[1])])
            .filter(|&p| map.clearance(p) > 0.25)
            .take(updates);
    let appearing = places.map(|center| Obstacle {
        label: "bench/box".into(),
        shape: ObstacleShape::Circle { center, radius: 0.25 },
        velocity: [0.0, 0.0],
    });
    let appear = time_repairs(&library, &graph, &tree, appearing, false, &mut consistent);
    Ok(RepairBench {
        map: map.name().to_owned(),
        library_policies: library.len(),
        tree_build_ms,
        rebuild_over_appear_p99: appear.total_ms.p99.map(|p99| tree_build_ms / p99),
        person,
        appear,
        appear_seed: APPEAR_SEED,
        consistent,
        peak_rss_mb: super::coverage::peak_rss_mb(),
    })
}

/// The `repair` section: lab and depot as navd serves them.
fn repair_report(palette: &Arc<Palette>, maps: &Path) -> anyhow::Result<serde_json::Value> {
    let lab_map = Map::load(&maps.join("lab.yaml"))?;
    let lab = bench_repair(palette, &lab_map, Some(Goal::Point([2.0, 2.0])), 100)?;
    let depot_map = Map::load(&maps.join("depot.yaml"))?;
    let depot = bench_repair(palette, &depot_map, None, 100)?;
    Ok(json!({"lab": lab, "depot": depot}))
}

/// One section, in this process.
fn section(
    section: Section,
    args: &Args,
    palette: &Arc<Palette>,
    maps: &Path,
) -> anyhow::Result<serde_json::Value> {
    let runs = args.runs;
    Ok(match section {
        Section::Lab => {
            let map = Map::load(&maps.join("lab.yaml"))?;
            let lab = bench_map(palette, &map, Some(Goal::Point([2.0, 2.0])), runs)?;
            let scipy = if args.no_scipy {
                None
            } else {
                Some(scipy_side_by_side(
                    palette,
                    &map,
                    Some(Goal::Point([2.0, 2.0])),
                    runs,
                )?)
            };
            json!({
                "library_policies": lab.library_policies,
                "build_ms": lab.build_ms,
                "tree_ms": lab.tree_ms,
                "paper_build_ms": PAPER_BUILD_MS,
                "paper_tree_ms": PAPER_TREE_MS,
                "build_speedup_vs_paper": PAPER_BUILD_MS / lab.build_ms,
                "tree_speedup_vs_paper": PAPER_TREE_MS / lab.tree_ms,
                "detail": lab,
                "scipy": scipy,
            })
        }
        Section::Depot => {
            let map = Map::load(&maps.join("depot.yaml"))?;
            let mut depot = serde_json::to_value(bench_map(palette, &map, None, runs.min(5))?)?;
            // After bench_map has read the peak resident set: the export
            // holds the explicit edge list.
            if !args.no_scipy {
                depot["scipy"] = serde_json::to_value(scipy_side_by_side(palette, &map, None, runs.min(3))?)?;
            }
            depot
        }
        Section::Site => {
            // One build: it takes about a minute and most of the machine's memory.
            let map = Map::synthetic(100.0, 200, 1);
            serde_json::to_value(bench_map(palette, &map, None, 1)?)?
        }
        Section::Repair => repair_report(palette, maps)?,
    })
}

/// One section in a child process (this binary, `bench --only`), so that
/// its peak resident set is its own.
fn section_in_child(section: Section, args: &Args) -> anyhow::Result<serde_json::Value> {
    let exe = std::env::current_exe().context("this binary's path")?;
    let mut command = Command::new(exe);
    command
        .args(["bench", "--json", "--only", &section.name()])
        .args(["--runs", &args.runs.to_string()]);
    if args.no_scipy {
        command.arg("--no-scipy");
    }
    if let Some(cache) = &args.palette.cache {
        command.arg("--cache").arg(cache);
    }
    let out = command
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| format!("running the {} section", section.name()))?;
    if !out.status.success() {
        bail!("the {} section failed ({})", section.name(), out.status);
    }
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).context("a section's JSON")?;
    Ok(report[&section.name()].clone())
}

/// Run `navd bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let maps = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps");
    // Built (or loaded) here first, so that the sections only load it.
    let palette = args.palette.load()?;
    let mut report = serde_json::Map::new();
    if let Some(only) = args.only {
        report.insert(only.name(), section(only, &args, &palette, &maps)?);
    } else {
        let palette_s =
            (!args.no_palette).then(|| median_ms(3, || Palette::build(&PaletteParams::default())) / 1e3);
        report.insert(
            "palette".into(),
            json!(palette_s.map(|s| json!({"build_s": s, "policies": palette.policies.len()}))),
        );
        drop(palette);
        for s in Section::ALL {
            report.insert(s.name(), section_in_child(s, &args)?);
        }
    }
    let report = serde_json::Value::Object(report);
    // Text is the same JSON, laid out for a reader.
    let text = if args.json {
        serde_json::to_string(&report)?
    } else {
        serde_json::to_string_pretty(&report)?
    };
    writeln!(super::stdout(), "{text}")?;
    Ok(())
}

/// A point goal near the middle of the map whose tree a quarter of the
/// library reaches.
fn free_goal(library: &Library, graph: &Graph, map: &Map) -> anyhow::Result<Goal> {
    let [min, max] = map.bounds();
    let mid = [(min[0] + max[0]) / 2.0, (min[1] + max[1]) / 2.0];
    let mut holds: Vec<u32> = (0..library.len() as u32)
        .filter(|&i| library.policy(i).name() == HOLD)
        .collect();
    let dist = |i: &u32| {
        let s = library.start_state(*i);
        (s[0] - mid[0]).hypot(s[1] - mid[1])
    };
    holds.sort_by(|a, b| dist(a).total_cmp(&dist(b)));
    for h in holds {
        if Tree::build(library, graph, h, Criterion::Fastest).reachable() > library.len() / 4 {
            let s = library.start_state(h);
            return Ok(Goal::Point([s[0], s[1]]));
        }
    }
    bail!("no hold on {} reaches a quarter of the library", map.name())
}

#[derive(Serialize)]
struct ScipyReport {
    nodes: usize,
    edges: usize,
    ours_ms: f64,
    scipy_ms: f64,
    speedup: f64,
    max_abs_cost_difference: f64,
    costs_equal: bool,
}

/// Export the graph of the library navd serves on `map` (CSR, edge weight
/// = the source policy's duration) and time scipy.sparse.csgraph.dijkstra
/// on it against our tree to `goal` (or [`free_goal`]'s). The arrays go as
/// raw little-endian files (`scripts/scipy_tree.py` reads them with
/// `numpy.fromfile`), written row by row: depot's 183 M edges would be
/// gigabytes of JSON.
fn scipy_side_by_side(
    palette: &Arc<Palette>,
    map: &Map,
    goal: Option<Goal>,
    runs: usize,
) -> anyhow::Result<ScipyReport> {
    let (library, graph) = serve(palette, map)?;
    let goal = goal.map_or_else(|| free_goal(&library, &graph, map), Ok)?;
    let tree = Tree::for_goal(&library, &graph, map, &goal, Criterion::Fastest)?;
    let ours_ms = median_ms(runs, || {
        Tree::build(&library, &graph, tree.goal, Criterion::Fastest)
    });
    let weights = crate::tree::edge_weights(&library, Criterion::Fastest);
    let dir = tempfile::tempdir()?;
    let write = |name: &str, fill: &mut dyn FnMut(&mut dyn Write) -> std::io::Result<()>| {
        let path = dir.path().join(name);
        let mut out = std::io::BufWriter::new(std::fs::File::create(&path)?);
        fill(&mut out)?;
        out.flush()?;
        anyhow::Ok(path)
    };
    let n = library.len() as u32;
    let mut edges = 0u32;
    write("indptr.u32", &mut |out| {
        out.write_all(&0u32.to_le_bytes())?;
        for a in 0..n {
            edges += graph.successors(a).count() as u32;
            out.write_all(&edges.to_le_bytes())?;
        }
        Ok(())
    })?;
    write("indices.u32", &mut |out| {
        for a in 0..n {
            for b in graph.successors(a) {
                out.write_all(&b.to_le_bytes())?;
            }
        }
        Ok(())
    })?;
    write("data.f64", &mut |out| {
        for a in 0..n {
            let w = weights[library.palette_of(a)];
            for _ in graph.successors(a) {
                out.write_all(&w.to_le_bytes())?;
            }
        }
        Ok(())
    })?;
    write("costs.f64", &mut |out| {
        for c in tree.costs() {
            out.write_all(&c.to_le_bytes())?;
        }
        Ok(())
    })?;
    let meta = json!({"goal": tree.goal, "runs": runs, "nodes": n});
    std::fs::write(dir.path().join("meta.json"), serde_json::to_vec(&meta)?)?;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/scipy_tree.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(dir.path())
        .output()
        .with_context(|| format!("running {}", script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).context("scipy script output")?;
    let scipy_ms = theirs["dijkstra_ms"].as_f64().context("dijkstra_ms")?;
    let diff = theirs["max_abs_cost_difference"]
        .as_f64()
        .context("max_abs_cost_difference")?;
    Ok(ScipyReport {
        nodes: library.len(),
        edges: edges as usize,
        ours_ms,
        scipy_ms,
        speedup: scipy_ms / ours_ms,
        max_abs_cost_difference: diff,
        costs_equal: diff <= 1e-9 && theirs["same_reachable"].as_bool() == Some(true),
    })
}
