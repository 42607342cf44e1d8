//! Serve every place a robot can stand (issue 12), through the real
//! processes: `navd serve` and `simbot`, talking Zenoh on loopback.
//!
//! 1. Seeded random servable pairs (start at rest, goal at rest, both
//!    standable and in one component) on the lab, lab_patrol and
//!    tb3_sandbox (narrow: most of it is served by the narrow scales):
//!    every robot arrives at rest within 5 cm of its goal and its
//!    footprint never touches an obstacle. The pairs are printed, and
//!    `GRACENAV_SEED` replays another draw.
//! 2. A robot cancelled mid-motion comes to rest within its braking
//!    distance (0.5 m, or the planner's braking distance from above
//!    0.72 m/s), and is then
//!    served a new goal from where it stopped.
//! 3. Seeded random pushes mid-run: the robot leaves its funnel and still
//!    arrives.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use gracenav::map::standable::{self, Standable};
use gracenav::map::Map;
use gracenav_proto::{decode, encode, Event, EventKind, Reply, TaskCancel, TaskStatus};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use support::{arrival_faults, assert_no_faults, clearance_faults, query, Simbot, Stage};

/// Pairs per map; robots per batch (one navd serves a batch at once).
const PAIRS: usize = 10;
const BATCH: usize = 5;

fn map(name: &str) -> Map {
    Map::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("maps").join(name)).unwrap()
}

/// The seed of this run's draws: `GRACENAV_SEED`, or a fixed one.
fn seed(default: u64) -> u64 {
    std::env::var("GRACENAV_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

/// `n` seeded servable pairs on `map`, printed so that a failure can be replayed.
fn pairs(name: &str, map: &Map, n: usize, seed: u64) -> Vec<([f64; 2], [f64; 2])> {
    let set = Standable::new(
        map,
        gracenav::library::LibraryParams::default().robot_radius,
        standable::MARGIN,
    );
    let pairs = set.sample_pairs(map, n, seed);
    assert_eq!(
        pairs.len(),
        n,
        "{name}: only {} servable pairs drawn",
        pairs.len()
    );
    for (i, (s, g)) in pairs.iter().enumerate() {
        eprintln!(
            "{name} seed {seed} pair {i}: start ({:.3}, {:.3}) goal ({:.3}, {:.3})",
            s[0], s[1], g[0], g[1]
        );
    }
    pairs
}

/// Every pair of `map_file` as a robot of one navd, a batch at a time.
async fn serve_random_pairs(name: &'static str, map_file: &str, default_seed: u64) {
    let seed = seed(default_seed);
    let map = map(map_file);
    let pairs = pairs(name, &map, PAIRS, seed);
    let stage = Stage::start(name, map_file, &[]).await;
    let mut faults = Vec::new();
    for (b, batch) in pairs.chunks(BATCH).enumerate() {
        let mut bots = Vec::new();
        for (i, &(start, goal)) in batch.iter().enumerate() {
            let bot = stage.robot(&format!("r{b}x{i}"), start, &[]).await;
            bots.push((bot, goal));
        }
        for (bot, goal) in &bots {
            stage.submit(bot, *goal).await;
        }
        stage
            .until_arrived(&bots.iter().map(|(b, _)| b).collect::<Vec<_>>())
            .await;
        for (bot, goal) in bots {
            let (id, start) = (bot.id.clone(), bot.start);
            let log = bot.stop();
            let who = format!("{name} seed {seed}");
            faults.extend(arrival_faults(&who, &id, start, goal, &log));
            faults.extend(clearance_faults(&who, &id, &map, &log));
        }
    }
    assert_no_faults(&faults);
}

#[tokio::test(flavor = "multi_thread")]
async fn seeded_random_servable_pairs_arrive_on_the_lab() {
    serve_random_pairs("lab pairs", "lab.yaml", 12).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn seeded_random_servable_pairs_arrive_on_lab_patrol() {
    serve_random_pairs("lab_patrol pairs", "lab_patrol.yaml", 13).await;
}

#[tokio::test(flavor = "multi_thread")]
async fn seeded_random_servable_pairs_arrive_on_tb3_sandbox() {
    serve_random_pairs("tb3_sandbox pairs", "tb3_sandbox.yaml", 14).await;
}

/// Wait for `bot`'s task event satisfying `want`, panicking on a failure
/// or after `limit`.
async fn wait_for(
    stage: &Stage,
    bot: &Simbot,
    limit: Duration,
    mut want: impl FnMut(&EventKind) -> bool,
) -> EventKind {
    let deadline = Instant::now() + limit;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, stage.events.recv_async()).await else {
            panic!(
                "{}: no such event for {} within {limit:?}\nnavd's log:\n{}",
                stage.name,
                bot.id,
                stage.navd.log()
            );
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        if event.robot.as_str() != bot.id {
            continue;
        }
        if let EventKind::Failed { code, message } = &event.kind {
            panic!("{}: {}'s task failed: {code}: {message}", stage.name, bot.id);
        }
        if want(&event.kind) {
            return event.kind;
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_robot_cancelled_mid_motion_stops_within_its_braking_distance_then_reaches_a_new_goal() {
    let stage = Stage::start("cancel", "lab.yaml", &[]).await;
    let bot = stage.robot("stopper", [1.0, 1.0], &[]).await;
    let first = stage.submit(&bot, [2.0, 2.0]).await;
    // Under way: 2 s into the first policy (a 3.3 s move from rest to
    // rest, braking from its peak); the assertion below checks the speed.
    wait_for(&stage, &bot, Duration::from_secs(30), |k| {
        if let EventKind::Switch {
            policy, time_to_go, ..
        } = k
        {
            eprintln!("cancel: switch to {policy}, {time_to_go:.2} s to go");
            return true;
        }
        false
    })
    .await;
    tokio::time::sleep(Duration::from_millis(2000)).await;
    let cancel = encode(&TaskCancel {
        task: first.task.clone(),
    })
    .unwrap();
    let reply: Option<Reply<TaskStatus>> = query(
        &stage.session,
        &stage.keys.task_cancel(),
        cancel,
        Duration::from_secs(10),
    )
    .await;
    assert!(matches!(reply, Some(Reply::Ok(_))), "cancel: {reply:?}");
    wait_for(&stage, &bot, Duration::from_secs(5), |k| {
        matches!(k, EventKind::Cancelled)
    })
    .await;
    // Let it come to rest, then send it on from there.
    tokio::time::sleep(Duration::from_secs(4)).await;
    let goal = [2.5, 2.75];
    stage.submit(&bot, goal).await;
    stage.until_arrived(&[&bot]).await;
    let start = bot.start;
    let log = bot.stop();
    let cancelled_at = log
        .iter()
        .position(|l| l.events.iter().any(|k| matches!(k, EventKind::Cancelled)))
        .expect("the log has the cancel");
    let at = &log[cancelled_at];
    let speed = at.state[2].hypot(at.state[3]);
    assert!(
        speed > 0.1,
        "cancel: the robot was not moving when cancelled ({speed:.3} m/s)"
    );
    // As far as it gets from where it was cancelled, until the next task starts.
    let after: Vec<_> = log[cancelled_at..]
        .iter()
        .take_while(|l| !l.events.iter().any(|k| matches!(k, EventKind::Started)))
        .collect();
    let rest = after.last().expect("lines after the cancel");
    let travel = after
        .iter()
        .map(|l| (l.state[0] - at.state[0]).hypot(l.state[1] - at.state[1]))
        .fold(0.0, f64::max);
    let still = rest.state[2].hypot(rest.state[3]);
    eprintln!(
        "cancelled at ({:.3}, {:.3}) moving {speed:.3} m/s; at most {travel:.3} m on, at rest {:.2} s later",
        at.state[0],
        at.state[1],
        rest.t - at.t
    );
    assert!(
        still < 0.02,
        "cancel: still moving at {still:.3} m/s when the next task started"
    );
    // Half a metre, or the braking distance of the planner's own stop
    // when that is longer: a symmetric nonic from v to rest at the 7.5°
    // recovery lean (a = g tan 7.5°) needs T = 2.46 v / a and covers v T / 2.
    let a = 9.81 * 7.5f64.to_radians().tan();
    let braking = 0.5 * speed * 2.46 * speed / a;
    let bound = braking.max(0.5);
    assert!(
        travel <= bound,
        "cancel: went {travel:.3} m on after the cancel (bound {bound:.3} m)"
    );
    let mut faults = arrival_faults("cancel", "stopper", start, goal, &log);
    faults.extend(clearance_faults("cancel", "stopper", &map("lab.yaml"), &log));
    assert_no_faults(&faults);
}

/// How many pushed robots must arrive of the ten, untouched. The bench's
/// target is 99 % over 200 pushes (`navd coverage --pushes 200`: 90.0 %
/// measured on 2026-12-21, 9 of the 20 failures with less room along the
/// push than the least braking distance); some pushes cannot be recovered
/// at all (0.56 m/s into a wall 0.25 m beyond the footprint, on top of the
/// robot's own motion). Since a robot at rest starts with a connector it
/// is at speed near the lab's box sooner, and seed 15 gave 8 to 10 of 10
/// in four runs on a loaded machine; one less is margin, so the test
/// fails when recovery regresses.
const PUSHED_ARRIVING: usize = 7;

#[tokio::test(flavor = "multi_thread")]
async fn seeded_random_pushes_mid_run_are_recaptured_and_the_robots_still_arrive() {
    let seed = seed(15);
    let stage = Stage::start("pushes", "lab.yaml", &[]).await;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let starts = [[0.5, 1.0], [2.5, 0.5], [0.5, 2.5], [1.5, 0.5], [0.75, 0.75]];
    let mut faults = Vec::new();
    let mut arrived = 0;
    let lab = map("lab.yaml");
    for round in 0..2 {
        let mut bots = Vec::new();
        for (i, start) in starts.iter().enumerate() {
            let speed = rng.random_range(0.2..0.6);
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            // While the robot is on its way: since a robot at rest starts
            // with a connector, a run in the lab takes about 5 s (the
            // median over `navd coverage --at-rest`), and a push after
            // the goal is reached is nobody's to recover.
            let at: f64 = rng.random_range(1.5..4.0);
            let push = format!("{:.3},{:.3}", speed * angle.cos(), speed * angle.sin());
            let push_at = format!("{at:.2}");
            eprintln!(
                "pushes seed {seed} round {round} robot {i}: from {start:?} pushed {push} m/s at {at} s"
            );
            let bot = stage
                .robot(
                    &format!("push{round}x{i}"),
                    *start,
                    &["--push-at", &push_at, "--push", &push],
                )
                .await;
            bots.push((bot, at));
        }
        for (bot, _) in &bots {
            stage.submit(bot, [2.0, 2.0]).await;
        }
        let robots: Vec<&Simbot> = bots.iter().map(|(bot, _)| bot).collect();
        let reached = reached_within(&stage, &robots, Duration::from_secs(60)).await;
        for (bot, at) in bots {
            let (id, start) = (bot.id.clone(), bot.start);
            let log = bot.stop();
            if reached.contains(&id) {
                faults.extend(arrival_faults("pushes", &id, start, [2.0, 2.0], &log));
                // A robot that touched something on the way did not
                // recover: it counts against the arrivals, as one that
                // never arrived does (some pushes leave no room to brake).
                let touched = clearance_faults("pushes", &id, &lab, &log);
                if touched.is_empty() {
                    arrived += 1;
                } else {
                    eprintln!("pushes seed {seed}: {id} pushed at {at:.2} s: {touched:?}");
                }
            } else {
                let last = log.last().map(|l| l.state);
                eprintln!("pushes seed {seed}: {id} did not arrive; last state {last:?}");
            }
        }
    }
    eprintln!("pushes seed {seed}: {arrived} of 10 pushed robots arrived untouched");
    assert!(
        arrived >= PUSHED_ARRIVING,
        "pushes seed {seed}: only {arrived} of 10 arrived"
    );
    assert_no_faults(&faults);
}

/// The robots of `bots` whose goal navd reports reached within `limit`.
async fn reached_within(stage: &Stage, bots: &[&Simbot], limit: Duration) -> Vec<String> {
    let mut reached: Vec<String> = Vec::new();
    let deadline = Instant::now() + limit;
    while reached.len() < bots.len() {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, stage.events.recv_async()).await else {
            break;
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        if matches!(event.kind, EventKind::GoalReached { .. }) && !reached.contains(&event.robot.to_string())
        {
            reached.push(event.robot.to_string());
        }
    }
    reached
}
