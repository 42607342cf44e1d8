//! `navd bench`: medians of the offline stages on the paper's lab, a real
//! warehouse map and a synthetic 100 m × 100 m map, beside the paper's
//! figures, and our tree beside scipy's Dijkstra on the same exported graph.
//!
//! Timings are medians of repeated runs in one process; on a small, noisy
//! machine compare ratios within one run, not figures across runs.

use std::hint::black_box;
use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context};
use serde::Serialize;
use serde_json::json;

use crate::graph::Graph;
use crate::library::{Library, LibraryParams};
use crate::map::Map;
use crate::palette::{Palette, PaletteParams};
use crate::primitive::HOLD;
use crate::tree::{Criterion, Goal, Tree};

/// The paper's lab figures (dual-core robot computer, 2012).
const PAPER_BUILD_MS: f64 = 2500.0;
const PAPER_TREE_MS: f64 = 50.0;

/// Arguments of `navd bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print JSON instead of text.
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
    /// Only the obstacle updates (on lab and depot as navd serves them).
    #[arg(long)]
    obstacles_only: bool,
    #[command(flatten)]
    palette: super::PaletteArgs,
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

#[derive(Serialize)]
struct MapBench {
    map: String,
    library_policies: usize,
    graceful_edges: usize,
    build_ms: f64,
    instantiate_ms: f64,
    graph_ms: f64,
    tree_ms: f64,
    reachable_policies: usize,
    bytes_per_policy: f64,
}

fn bench_map(
    palette: &Arc<Palette>,
    map: &Map,
    params: &LibraryParams,
    goal: Goal,
    runs: usize,
) -> anyhow::Result<MapBench> {
    let library = Library::instantiate(palette.clone(), map, params);
    let graph = Graph::build(&library);
    let tree = Tree::for_goal(&library, &graph, map, &goal, Criterion::Fastest)
        .with_context(|| format!("goal {goal:?} on {}", map.name()))?;
    let instantiate_ms = median_ms(runs, || Library::instantiate(palette.clone(), map, params));
    let graph_ms = median_ms(runs, || Graph::build(&library));
    let build_ms = median_ms(runs, || {
        Graph::build(&Library::instantiate(palette.clone(), map, params))
    });
    let tree_ms = median_ms(runs, || {
        Tree::build(&library, &graph, tree.goal, Criterion::Fastest)
    });
    Ok(MapBench {
        map: map.name().to_owned(),
        library_policies: library.len(),
        graceful_edges: graph.edge_count(),
        build_ms,
        instantiate_ms,
        graph_ms,
        tree_ms,
        reachable_policies: tree.reachable(),
        bytes_per_policy: super::bytes_per_policy(&library, &graph, &tree),
    })
}

/// What one obstacle update costs navd on a served library: the nodes a
/// person blocks, found through the grid, and the tree repaired from the
/// person's last place, beside the tree built again.
#[derive(Serialize)]
struct ObstacleBench {
    map: String,
    library_policies: usize,
    updates: usize,
    /// Median nodes a 0.3 m person walking at 1 m/s (2 s horizon) blocks.
    blocked_nodes: usize,
    /// Median time to find them (ms).
    blocked_ms: f64,
    /// Median time to repair the tree from the last update (ms).
    repair_ms: f64,
    /// Median time to build the tree (ms), for scale.
    tree_build_ms: f64,
    /// Whether every repaired tree's reachable count equals that of a tree
    /// repaired from scratch (a cheap check of the bench's own runs).
    consistent: bool,
    peak_rss_mb: Option<f64>,
}

/// A person walking across `map` toward the goal, `updates` reports 0.1 s
/// apart at 1 m/s: each update finds the blocked nodes and repairs the
/// tree from the previous one.
fn bench_obstacles(
    palette: &Arc<Palette>,
    map: &Map,
    goal: Goal,
    updates: usize,
) -> anyhow::Result<ObstacleBench> {
    use crate::obstacle::{Blocked, Obstacle, ObstacleShape, Obstacles};
    let library = Library::instantiate(palette.clone(), map, &LibraryParams::default());
    let graph = Graph::build(&library);
    let tree = Tree::for_goal(&library, &graph, map, &goal, Criterion::Fastest)
        .with_context(|| format!("goal {goal:?} on {}", map.name()))?;
    let g = goal.state();
    let [min, _] = map.bounds();
    let from = [min[0] + 0.5 * (g[0] - min[0]), min[1] + 0.25 * (g[1] - min[1])];
    let dir = {
        let d = [g[0] - from[0], g[1] - from[1]];
        let n = d[0].hypot(d[1]).max(1e-9);
        [d[0] / n, d[1] / n]
    };
    let tree_build_ms = median_ms(3, || Tree::build(&library, &graph, tree.goal, Criterion::Fastest));
    let (mut blocked_ms, mut repair_ms, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    let (mut before, mut repaired, mut consistent) = (Blocked::default(), tree.clone(), true);
    for k in 0..updates {
        let t = 0.1 * k as f64;
        let person = Obstacle {
            label: "bench/person".into(),
            shape: ObstacleShape::Circle {
                center: [from[0] + dir[0] * t, from[1] + dir[1] * t],
                radius: 0.3,
            },
            velocity: dir,
        };
        let swept = Obstacles::new(&[person], 2.0, k as u64 + 1);
        let clock = Instant::now();
        let blocked = swept.blocked(&library);
        blocked_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        let changed = blocked.changes_from(&before);
        let clock = Instant::now();
        repaired = repaired.repaired(&library, &graph, &blocked, &changed);
        repair_ms.push(clock.elapsed().as_secs_f64() * 1e3);
        if k % 10 == 0 {
            let fresh = tree.repaired(&library, &graph, &blocked, blocked.ids());
            consistent &= fresh.reachable() == repaired.reachable();
        }
        counts.push(blocked.ids().len() as f64);
        before = blocked;
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Ok(ObstacleBench {
        map: map.name().to_owned(),
        library_policies: library.len(),
        updates,
        blocked_nodes: median(counts) as usize,
        blocked_ms: median(blocked_ms),
        repair_ms: median(repair_ms),
        tree_build_ms,
        consistent,
        peak_rss_mb: super::coverage::peak_rss_mb(),
    })
}

/// The obstacle section: lab and depot as navd serves them (default
/// library parameters, every coverage round).
fn obstacle_report(palette: &Arc<Palette>, maps: &Path) -> anyhow::Result<serde_json::Value> {
    let lab_map = Map::load(&maps.join("lab.yaml"))?;
    let lab = bench_obstacles(palette, &lab_map, Goal::Point([2.0, 2.0]), 40)?;
    let depot_map = Map::load(&maps.join("depot.yaml"))?;
    let depot_goal = free_goal(palette, &depot_map, &LibraryParams::default())?;
    let depot = bench_obstacles(palette, &depot_map, depot_goal, 40)?;
    Ok(json!({"lab": lab, "depot": depot}))
}

/// Run `navd bench`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let palette = args.palette.load()?;
    let runs = args.runs;
    let maps = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps");
    if args.obstacles_only {
        let report = json!({"obstacles": obstacle_report(&palette, &maps)?});
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let lab_map = Map::load(&maps.join("lab.yaml"))?;
    let lab = bench_map(
        &palette,
        &lab_map,
        &LibraryParams::default(),
        Goal::Point([2.0, 2.0]),
        runs,
    )?;
    let one_round = LibraryParams {
        max_rounds: 1,
        ..LibraryParams::default()
    };
    let depot_map = Map::load(&maps.join("depot.yaml"))?;
    let depot_goal = free_goal(&palette, &depot_map, &one_round)?;
    let depot = bench_map(&palette, &depot_map, &one_round, depot_goal, runs.min(5))?;
    let big_map = Map::synthetic(100.0, 200, 1);
    let big_goal = free_goal(&palette, &big_map, &one_round)?;
    let big = bench_map(&palette, &big_map, &one_round, big_goal, 3)?;
    let palette_s =
        (!args.no_palette).then(|| median_ms(3, || Palette::build(&PaletteParams::default())) / 1e3);
    let scipy = if args.no_scipy {
        None
    } else {
        Some(scipy_side_by_side(&palette, &lab_map, runs)?)
    };
    let report = json!({
        "palette": palette_s.map(|s| json!({"build_s": s, "policies": palette.policies.len()})),
        "lab": {
            "library_policies": lab.library_policies,
            "build_ms": lab.build_ms,
            "tree_ms": lab.tree_ms,
            "paper_build_ms": PAPER_BUILD_MS,
            "paper_tree_ms": PAPER_TREE_MS,
            "build_speedup_vs_paper": PAPER_BUILD_MS / lab.build_ms,
            "tree_speedup_vs_paper": PAPER_TREE_MS / lab.tree_ms,
            "detail": lab,
        },
        "depot": depot,
        "synthetic_100m": big,
        "scipy": scipy,
        "obstacles": obstacle_report(&palette, &maps)?,
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_text(&report);
    }
    Ok(())
}

/// A point goal near the middle of the map that the library covers.
fn free_goal(palette: &Arc<Palette>, map: &Map, params: &LibraryParams) -> anyhow::Result<Goal> {
    let library = Library::instantiate(palette.clone(), map, params);
    let [min, max] = map.bounds();
    let mid = [(min[0] + max[0]) / 2.0, (min[1] + max[1]) / 2.0];
    let graph = Graph::build(&library);
    let mut holds: Vec<u32> = (0..library.len() as u32)
        .filter(|&i| library.policy(i).name() == HOLD)
        .collect();
    let dist = |i: &u32| {
        let s = library.start_state(*i);
        (s[0] - mid[0]).hypot(s[1] - mid[1])
    };
    holds.sort_by(|a, b| dist(a).total_cmp(&dist(b)));
    for h in holds {
        if Tree::build(&library, &graph, h, Criterion::Fastest).reachable() > library.len() / 4 {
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

/// Export the lab graph (CSR, edge weight = the source policy's duration) and
/// time scipy.sparse.csgraph.dijkstra on it against our tree.
fn scipy_side_by_side(palette: &Arc<Palette>, map: &Map, runs: usize) -> anyhow::Result<ScipyReport> {
    let library = Library::instantiate(palette.clone(), map, &LibraryParams::default());
    let graph = Graph::build(&library);
    let tree = Tree::for_goal(
        &library,
        &graph,
        map,
        &Goal::Point([2.0, 2.0]),
        Criterion::Fastest,
    )?;
    let ours_ms = median_ms(runs, || {
        Tree::build(&library, &graph, tree.goal, Criterion::Fastest)
    });
    let csr = graph.to_csr(&library);
    let weights = crate::tree::edge_weights(&library, Criterion::Fastest);
    let data: Vec<f64> = (0..library.len() as u32)
        .flat_map(|a| csr.row(a).iter().map(move |_| a))
        .map(|a| weights[library.policies[a as usize].palette as usize])
        .collect();
    let costs: Vec<Option<f64>> = tree.costs().iter().map(|c| c.is_finite().then_some(*c)).collect();
    let export = json!({
        "indptr": csr.offsets, "indices": csr.targets, "data": data,
        "goal": tree.goal, "costs": costs, "runs": runs,
    });
    let dir = tempfile::tempdir()?;
    let file = dir.path().join("lab_graph.json");
    std::fs::write(&file, serde_json::to_vec(&export)?)?;
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/scipy_tree.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&file)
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
        edges: csr.targets.len(),
        ours_ms,
        scipy_ms,
        speedup: scipy_ms / ours_ms,
        max_abs_cost_difference: diff,
        costs_equal: diff <= 1e-9 && theirs["same_reachable"].as_bool() == Some(true),
    })
}

fn print_text(r: &serde_json::Value) {
    println!("{}", serde_json::to_string_pretty(r).unwrap_or_default());
}
