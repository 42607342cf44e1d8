//! Criterion benchmarks of the offline stages: palette build and
//! verification, library + graph on the lab map, one tree.

use std::path::Path;
use std::sync::Arc;

use criterion::{criterion_group, criterion_main, Criterion as Bench};
use gracenav::graph::Graph;
use gracenav::library::{Library, LibraryParams};
use gracenav::map::Map;
use gracenav::palette::{Palette, PaletteParams};
use gracenav::tree::{Criterion, Goal, Tree};

fn stages(c: &mut Bench) {
    let palette = Arc::new(Palette::build(&PaletteParams::default()).expect("palette"));
    let map = Map::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab.yaml")).expect("lab map");
    let params = LibraryParams::default();
    let library = Library::instantiate(palette.clone(), &map, &params);
    let graph = Graph::build(&library);
    let tree = Tree::for_goal(
        &library,
        &graph,
        &map,
        &Goal::Point([2.0, 2.0]),
        Criterion::Fastest,
    )
    .expect("goal");

    c.bench_function("lab/instantiate+graph", |b| {
        b.iter(|| Graph::build(&Library::instantiate(palette.clone(), &map, &params)))
    });
    c.bench_function("lab/tree", |b| {
        b.iter(|| Tree::build(&library, &graph, tree.goal, Criterion::Fastest))
    });
    let mut slow = c.benchmark_group("palette");
    slow.sample_size(10);
    slow.bench_function("build+verify", |b| {
        b.iter(|| Palette::build(&PaletteParams::default()))
    });
    slow.finish();
}

criterion_group!(benches, stages);
criterion_main!(benches);
