//! The paper's Fig. 4: part of a single-goal tree over the map, with the XY
//! projections of its outer funnels and the obstacles.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::ensure;
use plotters::prelude::*;

use super::fig3::OUTER_FILL;
use super::frame::{Glyph, SERIES_COLOURS};
use super::plan::{PlanFigure, OBSTACLE_FILL};
use super::tube::{discs_along, draw_tube, without_covered, PATH_STEP};
use crate::graph::Graph;
use crate::library::Library;
use crate::map::Map;
use crate::tree::{Criterion, Tree};

/// File name of the figure.
const FIG4: &str = "fig4_tree.svg";
/// Branches drawn at most: enough to show the tree's shape, few enough to
/// tell apart.
const BRANCHES: usize = 6;

/// Nodes on more than one drawn branch: the tree's trunk.
const TRUNK_COLOUR: RGBColor = RGBColor(0x33, 0x33, 0x33);
const GOAL_COLOUR: RGBColor = RGBColor(0xd6, 0x27, 0x28);
const PATH_STROKE: u32 = 3;
const TRUNK_STROKE: u32 = 5;
const START_STROKE: u32 = 1;

/// Fig. 4 for `tree` over `map`, written into `dir` as `fig4_tree.svg`;
/// returns the files written.
///
/// The tree is shown in part: the ways to the goal of a few hold policies
/// (at most six) spread over the map, picked farthest-first from
/// the goal and each other among the holds that reach it, so the same tree
/// always gives the same figure (a hold on a way already drawn is passed
/// over: it would add only a dot). Every node on those ways is drawn: its
/// reference path in world coordinates, the XY projection of its outer
/// funnel D'(t) underneath, and the position disk of its start domain S;
/// the obstacles are filled grey inside the map's outline, and a star marks
/// the goal.
///
/// Each branch keeps one colour, named in the legend with its start and its
/// cost to go, so a reader can follow any start to the goal; nodes that
/// several branches share are drawn dark and wider, which shows where the
/// tree's branches merge. (Colouring by cost to go would say less: cost
/// grows along every branch alike, and neighbouring branches would blend.)
/// The D' tubes are unions of opaque pale disks rather than translucent
/// ones, which would darken wherever the disks of one tube overlap.
///
/// `graph` must be the graph `tree` was built on: every drawn step is
/// checked to be an edge of it, and that every branch ends at the goal.
pub fn tree_figure(
    library: &Library,
    graph: &Graph,
    tree: &Tree,
    map: &Map,
    dir: &Path,
) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let file = dir.join(FIG4);
    let branches = pick_branches(library, graph, tree)?;
    figure(library, tree, map, &branches).save(&file)?;
    Ok(vec![file])
}

/// One drawn branch: a hold's way to the goal.
#[derive(Debug, Clone, PartialEq)]
struct Branch {
    /// Node ids from the hold to the goal node, both included.
    path: Vec<u32>,
    /// The hold's cost to go.
    cost: f64,
}

fn xy(library: &Library, id: u32) -> [f64; 2] {
    let s = library.start_state(id);
    [s[0], s[1]]
}

/// The branches of [`tree_figure`]: [`Tree::spread_branches`], each way
/// checked to end at the goal along edges of `graph`.
fn pick_branches(library: &Library, graph: &Graph, tree: &Tree) -> anyhow::Result<Vec<Branch>> {
    tree.spread_branches(library, BRANCHES, PATH_STEP)
        .into_iter()
        .map(|path| {
            ensure!(
                path.last() == Some(&tree.goal),
                "the tree's way from node {} does not end at its goal {}",
                path[0],
                tree.goal
            );
            for step in path.windows(2) {
                ensure!(
                    graph.prepares(step[0], step[1]),
                    "tree step {} -> {} is not an edge of the graph",
                    step[0],
                    step[1]
                );
            }
            let cost = tree.cost_to_go(path[0]).expect("a way to the goal has a cost");
            Ok(Branch { path, cost })
        })
        .collect()
}

/// Every node of `branches` with the branch it is drawn for: its own, or
/// `None` where several branches share it.
fn node_owners(branches: &[Branch]) -> BTreeMap<u32, Option<usize>> {
    let mut owners: BTreeMap<u32, Option<usize>> = BTreeMap::new();
    for (b, branch) in branches.iter().enumerate() {
        for &id in &branch.path {
            owners
                .entry(id)
                .and_modify(|o| {
                    if *o != Some(b) {
                        *o = None;
                    }
                })
                .or_insert(Some(b));
        }
    }
    owners
}

/// Length of a polyline (m).
fn length(path: &[[f64; 2]]) -> f64 {
    path.windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

fn branch_colour(b: usize) -> RGBColor {
    SERIES_COLOURS[b % SERIES_COLOURS.len()]
}

/// The unit of a cost to go.
fn cost_unit(criterion: Criterion) -> &'static str {
    match criterion {
        Criterion::Fastest => "s",
        Criterion::Shortest => "m",
    }
}

/// Fig. 4: tubes under the map, the paths and start domains on top, the
/// goal last.
fn figure(library: &Library, tree: &Tree, map: &Map, branches: &[Branch]) -> PlanFigure {
    let goal = xy(library, tree.goal);
    let mut fig = PlanFigure::new(format!(
        "Fig. 4 — partial tree to goal ({:.2}, {:.2}), map {}",
        goal[0],
        goal[1],
        map.name()
    ));
    let owners = node_owners(branches);
    for &id in owners.keys() {
        let f = &library.policy(id).funnel;
        let center = |t| {
            let r = library.reference(id, t);
            [r[0].pos, r[1].pos]
        };
        let discs = discs_along(f, center, |t| f.outer_radii(t)[0]);
        draw_tube(&mut fig, &without_covered(&discs), OUTER_FILL.filled());
    }
    fig.map(map);
    let colour = |owner: Option<usize>| owner.map_or(TRUNK_COLOUR, branch_colour);
    for (&id, &owner) in &owners {
        let r = library.policy(id).funnel.pos_radius;
        fig.circle(xy(library, id), r, colour(owner).stroke_width(START_STROKE));
    }
    // On the lattice, ways often run along each other: the longest paths
    // go underneath, so a short one on top of a long one still shows (and
    // a branch on the wider trunk shows inside a dark casing).
    let mut paths: Vec<(Vec<[f64; 2]>, Option<usize>)> = owners
        .iter()
        .map(|(&id, &owner)| (library.world_path(id, PATH_STEP), owner))
        .collect();
    paths.sort_by(|a, b| length(&b.0).total_cmp(&length(&a.0)));
    for (path, owner) in paths {
        let width = if owner.is_some() {
            PATH_STROKE
        } else {
            TRUNK_STROKE
        };
        fig.path(path, colour(owner).stroke_width(width));
    }
    for (b, branch) in branches.iter().enumerate() {
        fig.marker(xy(library, branch.path[0]), branch_colour(b).filled());
    }
    fig.star(goal, GOAL_COLOUR.filled());

    fig.legend("obstacle", OBSTACLE_FILL.filled(), Glyph::Swatch)
        .legend("D'(t), XY projection", OUTER_FILL.filled(), Glyph::Swatch);
    let unit = cost_unit(tree.criterion);
    for (b, branch) in branches.iter().enumerate() {
        let s = xy(library, branch.path[0]);
        fig.legend(
            format!("path from ({:.2}, {:.2}), {:.1} {unit}", s[0], s[1], branch.cost),
            branch_colour(b).stroke_width(PATH_STROKE),
            Glyph::Line,
        );
    }
    if owners.values().any(Option::is_none) {
        fig.legend(
            "shared by several paths",
            TRUNK_COLOUR.stroke_width(TRUNK_STROKE),
            Glyph::Line,
        );
    }
    fig.legend(
        "S, start domain",
        TRUNK_COLOUR.stroke_width(START_STROKE),
        Glyph::Disk,
    )
    .legend(
        format!("goal ({:.2}, {:.2})", goal[0], goal[1]),
        GOAL_COLOUR.filled(),
        Glyph::Star,
    );
    fig
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::library::tests::{lab_library, lab_map};
    use crate::plot::read_svg;
    use crate::primitive::HOLD;
    use crate::tree::Goal;

    /// SVG's spelling of a colour, as plotters writes it.
    fn hex(c: RGBColor) -> String {
        format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
    }

    #[test]
    fn draws_a_partial_tree_to_the_goal_over_the_lab() {
        let lib = lab_library();
        let graph = Graph::build(lib);
        let tree = Tree::for_goal(
            lib,
            &graph,
            lab_map(),
            &Goal::Point([2.0, 2.0]),
            Criterion::Fastest,
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let files = tree_figure(lib, &graph, &tree, lab_map(), dir.path()).unwrap();
        assert_eq!(files, vec![dir.path().join(FIG4)]);
        let text = read_svg(&files[0]);
        assert!(text.contains("Fig. 4 — partial tree to goal (2.00, 2.00), map lab"));

        // The data the figure is drawn from: a handful of branches, each a
        // hold's way that really ends at the goal.
        let branches = pick_branches(lib, &graph, &tree).unwrap();
        assert!(
            (4..=BRANCHES).contains(&branches.len()),
            "{} branches",
            branches.len()
        );
        for b in &branches {
            assert_eq!(lib.policy(b.path[0]).name(), HOLD);
            assert_eq!(*b.path.last().unwrap(), tree.goal);
            assert_eq!(b.path, tree.path_from(b.path[0]));
            assert!(b.path.windows(2).all(|s| tree.next(s[0]) == Some(s[1])));
            // Each branch has a way of its own before it joins another.
            let others = branches.iter().filter(|o| o.path[0] != b.path[0]);
            assert!(b.path[1] == tree.goal || others.clone().all(|o| !o.path.contains(&b.path[1])));
        }

        let obstacles = text
            .lines()
            .filter(|l| l.starts_with("<polygon") && l.contains(&format!("fill=\"{}\"", hex(OBSTACLE_FILL))))
            .count();
        assert!(obstacles >= lab_map().obstacle_outlines().len());
        // One wide polyline per drawn node (the axes, mesh, bounds and S
        // circles are thinner).
        let wide = [PATH_STROKE, TRUNK_STROKE].map(|w| format!("stroke-width=\"{w}\""));
        let paths = text
            .lines()
            .filter(|l| l.starts_with("<polyline") && wide.iter().any(|w| l.contains(w)))
            .count();
        assert_eq!(paths, node_owners(&branches).len());
    }

    #[test]
    fn shared_nodes_have_no_single_owner() {
        let b = |path: Vec<u32>| Branch { path, cost: 1.0 };
        let owners = node_owners(&[b(vec![1, 2, 9]), b(vec![3, 2, 9]), b(vec![4, 9])]);
        let want = [(1, Some(0)), (2, None), (3, Some(1)), (4, Some(2)), (9, None)];
        assert_eq!(owners.into_iter().collect::<Vec<_>>(), want);
    }
}
