//! Criterion benchmarks of the offline stages (palette build and
//! verification, library + graph on the lab map, one tree), of navd's
//! own work on a re-capture, without the network, and of a recording's
//! work per pose.

use std::path::Path;
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion as Bench};
use gracenav::connector::{ConnectorParams, Connectors, Measured};
use gracenav::executor::{Executor, SwitchPlan};
use gracenav::graph::Graph;
use gracenav::library::{Library, LibraryParams};
use gracenav::map::Map;
use gracenav::obstacle::World;
use gracenav::palette::{cache, Palette, PaletteParams};
use gracenav::route::Leg;
use gracenav::service::robot::{Outgoing, Robot};
use gracenav::service::state::Planner;
use gracenav::tree::{Criterion, Goal, Tree};
use gracenav_proto::{decode, decode_with, encode, Limits, Optimality, PoseUpdate, RobotId, TaskId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn palette() -> Arc<Palette> {
    static PALETTE: OnceLock<Arc<Palette>> = OnceLock::new();
    PALETTE
        .get_or_init(|| {
            // navd's own palette file, as navd loads it (built once if missing).
            let (palette, _, _) =
                cache::load_or_build(&cache::default_path(), &PaletteParams::default(), false)
                    .expect("palette");
            Arc::new(palette)
        })
        .clone()
}

fn lab() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab.yaml")
}

fn stages(c: &mut Bench) {
    let palette = palette();
    let map = Map::load(&lab()).expect("lab map");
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
    // The work behind every start from rest and every re-capture: a
    // connector searched and verified on the nonlinear model, from seeded
    // standable points (printed, so a change of speed can be replayed).
    let connectors = Connectors::new(&palette, params.robot_radius, ConnectorParams::default());
    let world = World::of(&map);
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let mut starts = Vec::new();
    while starts.len() < 8 {
        let p = [rng.random_range(0.0..3.5), rng.random_range(0.0..3.5)];
        if map.exact_clearance(p) >= 0.30 {
            starts.push(Measured::at_rest(p));
        }
    }
    eprintln!(
        "connector/from rest: starts {:?}",
        starts
            .iter()
            .map(|m| [m.state[0], m.state[1]])
            .collect::<Vec<_>>()
    );
    let mut next = 0;
    c.bench_function("connector/from rest", |b| {
        b.iter(|| {
            next = (next + 1) % starts.len();
            connectors.start(&library, &world, &tree, &starts[next])
        })
    });
    let mut slow = c.benchmark_group("palette");
    slow.sample_size(10);
    slow.bench_function("build+verify", |b| {
        b.iter(|| Palette::build(&PaletteParams::default()))
    });
    slow.finish();
}

/// What navd does between a pose's arrival and its re-capture switch's
/// put, as `navd latency` provokes it: decode a pose at rest far from the
/// running reference, let the robot's supervisor re-capture, and splice the
/// switches (the new one and the one sent ahead) and their events.
fn recapture(c: &mut Bench) {
    let planner = Planner::open(&lab(), palette(), 16, 0.05, Default::default()).expect("lab planner");
    let route = Arc::new(
        planner
            .route(
                &gracenav_proto::Goal::Point { x: 2.0, y: 2.0 },
                Optimality::Fastest,
            )
            .expect("a route to (2, 2)"),
    );
    let mut executor: Executor<SwitchPlan> = Executor::default();
    let mut robot = Robot::new(RobotId::new("bb1").expect("id"));
    robot.on_pose(executor.pose(0.0, [0.5, 1.0, 0.0, 0.0], [0.0; 2]), &planner, 0.0);
    let task = TaskId::new("t1").expect("id");
    let (first, _) = robot.start(task, route, Leg::default(), &planner, 0.0);
    // What navd's outbox does before each put: splice the payloads.
    let splice = |out: &[Outgoing]| -> Vec<Vec<u8>> {
        out.iter()
            .filter_map(|o| match o {
                Outgoing::Switch(order) => Some(order.payload(&planner).expect("a finite library").to_vec()),
                Outgoing::Event(_) => None,
            })
            .collect()
    };
    let take = |executor: &mut Executor<SwitchPlan>, payloads: Vec<Vec<u8>>, t: f64| {
        for payload in payloads {
            executor.accept_switch(&decode(&payload).expect("navd's switch"), t);
        }
    };
    take(&mut executor, splice(&first), 0.0);
    let away = [[1.0, 1.5, 0.0, 0.0], [1.5, 1.0, 0.0, 0.0]];
    let limits = Limits::default();
    let (mut t, mut i) = (0.0, 0);
    // Timed by hand: the executor taking the switches (decoding 50 KB of
    // JSON) is the robot's work, not navd's, and must not be counted.
    c.bench_function("navd/pose→re-capture (no network)", |b| {
        b.iter_custom(|iters| {
            let mut spent = Duration::ZERO;
            for _ in 0..iters {
                t += 0.01;
                i += 1;
                let bytes = encode(&executor.pose(t, away[i % 2], [0.0; 2])).expect("pose");
                let start = Instant::now();
                let pose: PoseUpdate = decode_with(&bytes, &limits).expect("pose");
                let out = robot.on_pose(pose, &planner, t).0;
                let payloads = splice(&out);
                spent += start.elapsed();
                assert!(
                    out.iter().any(|o| matches!(o, Outgoing::Switch(_))),
                    "every measured pose must be re-captured"
                );
                take(&mut executor, payloads, t);
            }
            spent
        })
    });
}

/// A recording's work per pose, as `navd serve --record` does it on its
/// writer thread: ten robots at 100 Hz (a pose every millisecond of log
/// time) into a file, raw only and with the view. At 1000 poses a second,
/// t µs per pose is t ‰ of a core.
fn recording(c: &mut Bench) {
    use gracenav::record::Recording;
    use gracenav::service::tap::navd_view;
    let keys = gracenav_proto::Keys::new("bench").unwrap();
    let robots: Vec<String> = (0..10).map(|i| format!("bench/robot/bb{i}/pose")).collect();
    // Made before: encoding a pose is the robot's work.
    let poses: Vec<Vec<u8>> = (0..1000u64)
        .map(|k| {
            encode(&PoseUpdate {
                time: k as f64 * 1e-3,
                state: [0.5 + k as f64 * 1e-3, 1.0, 0.3, 0.0],
                lean: [0.01, 0.0],
                executing: None,
            })
            .expect("pose")
        })
        .collect();
    let dir = tempfile::tempdir().expect("a temporary directory");
    let mut group = c.benchmark_group("record");
    for with_view in [false, true] {
        let name = if with_view {
            "pose (raw + view)"
        } else {
            "pose (raw)"
        };
        let mut recording =
            Recording::create(&dir.path().join(format!("{name}.mcap")), keys.clone()).unwrap();
        let mut view = navd_view(keys.clone());
        let mut k = 0u64;
        group.bench_function(name, |b| {
            b.iter(|| {
                k += 1;
                let key = &robots[(k % 10) as usize];
                let payload = &poses[(k % 1000) as usize];
                let log_time = 1_800_000_000_000_000_000 + k * 1_000_000;
                recording.write(key, log_time, None, payload).unwrap();
                if with_view {
                    for frame in view.observe(key, log_time, payload) {
                        recording.write_frame(&frame).unwrap();
                    }
                }
            })
        });
        recording.finish().unwrap();
    }
    group.finish();
}

criterion_group!(benches, stages, recapture, recording);
criterion_main!(benches);
