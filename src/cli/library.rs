//! `navd library`: place the palette on a map, build the graphs and one tree.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use serde::Serialize;

use crate::graph::{prepares_edge_count, Graph};
use crate::library::{CoverageRound, Library, LibraryParams};
use crate::map::Map;
use crate::tree::{goal_node, Criterion, Goal, RouteJunctions, Tree};

/// Arguments of `navd library`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The map (shapes YAML or ROS map_server YAML).
    #[arg(long)]
    map: PathBuf,
    /// Point goal `X,Y` or moving goal `X,Y,VX,VY` (m, m/s).
    #[arg(long, value_parser = super::parse_goal)]
    goal: Goal,
    /// What the tree minimises.
    #[arg(long, value_enum, default_value = "fastest")]
    criterion: CriterionArg,
    /// The robot's footprint radius (m).
    #[arg(long, default_value_t = LibraryParams::default().robot_radius)]
    robot_radius: f64,
    /// Grid rounds at most (1 = the d grid only).
    #[arg(long, default_value_t = LibraryParams::default().max_rounds)]
    max_rounds: usize,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
    /// Write the paper's Fig. 4 (a partial tree over the map) as SVG into this folder.
    #[arg(long, value_name = "DIR")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    palette: super::PaletteArgs,
}

/// `--criterion`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum CriterionArg {
    /// Least time to the goal.
    Fastest,
    /// Shortest reference path.
    Shortest,
}

impl From<CriterionArg> for Criterion {
    fn from(c: CriterionArg) -> Self {
        match c {
            CriterionArg::Fastest => Criterion::Fastest,
            CriterionArg::Shortest => Criterion::Shortest,
        }
    }
}

#[derive(Serialize)]
struct Report {
    map: String,
    palette_policies: usize,
    library_policies: usize,
    trim_states: usize,
    graceful_edges: usize,
    prepares_edges: usize,
    coverage: f64,
    coverage_rounds: Vec<CoverageRound>,
    goal_policy: u32,
    goal_policy_name: String,
    reachable_policies: usize,
    route_junctions: RouteJunctions,
    instantiate_ms: f64,
    graph_ms: f64,
    tree_ms: f64,
    bytes_per_policy: f64,
}

/// Run `navd library`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let palette = args.palette.load()?;
    let map = Map::load(&args.map)?;
    let params = LibraryParams {
        robot_radius: args.robot_radius,
        max_rounds: args.max_rounds,
        ..LibraryParams::default()
    };
    let t0 = Instant::now();
    let library = Library::instantiate(palette.clone(), &map, &params);
    let instantiate_ms = ms(t0);
    let t1 = Instant::now();
    let graph = Graph::build(&library);
    let graph_ms = ms(t1);
    let goal = goal_node(&library, &map, &args.goal).with_context(|| format!("on {}", args.map.display()))?;
    let t2 = Instant::now();
    let tree = Tree::build(&library, &graph, goal, args.criterion.into());
    let tree_ms = ms(t2);
    let report = Report {
        map: map.name().to_owned(),
        palette_policies: palette.policies.len(),
        library_policies: library.len(),
        trim_states: graph.state_count(),
        graceful_edges: graph.edge_count(),
        prepares_edges: prepares_edge_count(&library),
        coverage: library.coverage(),
        coverage_rounds: library.rounds.clone(),
        goal_policy: goal,
        goal_policy_name: library.policy(goal).name().to_owned(),
        reachable_policies: tree.reachable(),
        route_junctions: tree.route_junctions(&library),
        instantiate_ms,
        graph_ms,
        tree_ms,
        bytes_per_policy: super::bytes_per_policy(&library, &graph, &tree),
    };
    let out = &mut super::stdout();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        print_text(out, &report)?;
    }
    if let Some(dir) = args.plot {
        for f in crate::plot::tree_figure(&library, &graph, &tree, &map, &dir)? {
            eprintln!("navd: wrote {}", f.display());
        }
    }
    Ok(())
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn print_text(out: &mut impl Write, r: &Report) -> std::io::Result<()> {
    writeln!(
        out,
        "map {}: {} palette policies → {} library policies on {} trim states",
        r.map, r.palette_policies, r.library_policies, r.trim_states
    )?;
    for c in &r.coverage_rounds {
        writeln!(
            out,
            "  round {}: grid {:.4} m, {} policies, coverage {:.1} %",
            c.round,
            c.spacing,
            c.policies,
            100.0 * c.coverage
        )?;
    }
    writeln!(
        out,
        "graceful edges {}, prepares edges {}",
        r.graceful_edges, r.prepares_edges
    )?;
    writeln!(
        out,
        "goal policy #{} ({}), reachable from {} policies",
        r.goal_policy, r.goal_policy_name, r.reachable_policies
    )?;
    let j = r.route_junctions;
    writeln!(
        out,
        "routes from every hold: {} junctions at a moving trim state, {} at rest ({:.0} % moving)",
        j.moving,
        j.at_rest,
        100.0 * j.moving as f64 / (j.moving + j.at_rest).max(1) as f64
    )?;
    writeln!(
        out,
        "instantiate {:.2} ms, graph {:.2} ms, tree {:.3} ms, {:.0} bytes per policy",
        r.instantiate_ms, r.graph_ms, r.tree_ms, r.bytes_per_policy
    )?;
    Ok(())
}
