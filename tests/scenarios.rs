//! The paper's experiments as a user would run them (issue 5): `navd serve`
//! and one `simbot` process per robot, separate processes talking Zenoh on
//! loopback, checked from simbot's logs and navd's events. Each test says
//! which scenario and robot failed, and by how much.
//!
//! 1. Point to point: the lab map, goal (2, 2) from four starts, four robots
//!    of one navd at once; each ends ≤ 5 cm from the goal at rest, and the
//!    footprint clears every obstacle along its whole logged path.
//! 2. Disturbance: a drag mid-run gives a domain exit, a re-capture and
//!    still an arrival.
//! 3. Two robots with their own goals served by one navd at once.
//! 4. Surveillance: the lab_patrol map, four moving goals, five loops; the
//!    goals are passed in order, five times, at speed, and the robot comes to
//!    rest after the last.
//!
//! The baselines (the prepares-only composition and stop-and-go) are
//! `tests/baselines.rs`. How navd and simbot are found and started: the test kit
//! (`testkit/`, [`gracenav_testkit`]).

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::path::Path;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use gracenav::cli::surveillance_patrol;
use gracenav::map::Map;
use gracenav::simbot::LogLine;
use gracenav_proto::{decode, Event, EventKind, Loops};

use support::{arrival_faults, assert_no_faults, clearance_faults, Stage, ARRIVAL};

/// The paper's goal in the lab.
const GOAL: [f64; 2] = [2.0, 2.0];

impl Stage {
    /// navd serving the lab under a prefix of its own, ready, with the test
    /// subscribed to every robot's events.
    async fn open(name: &'static str) -> Stage {
        Stage::open_on(name, "lab.yaml").await
    }

    /// [`Stage::open`] on `maps/{map}`.
    async fn open_on(name: &'static str, map: &str) -> Stage {
        Stage::start(name, map, &[]).await
    }
}

/// The lab map navd plans on.
fn lab() -> &'static Map {
    static MAP: OnceLock<Map> = OnceLock::new();
    MAP.get_or_init(|| Map::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab.yaml")).unwrap())
}

/// What is wrong with `bot`'s logged run toward `goal`: where it ended, how
/// fast it still moved, and the worst clearance of its footprint.
fn path_faults(scenario: &str, bot: &str, start: [f64; 2], goal: [f64; 2], log: &[LogLine]) -> Vec<String> {
    let mut faults = arrival_faults(scenario, bot, start, goal, log);
    faults.extend(clearance_faults(scenario, bot, lab(), log));
    faults
}

/// Whether `kinds` has `first`, then later `second`.
fn in_order(kinds: &[EventKind], first: fn(&EventKind) -> bool, second: fn(&EventKind) -> bool) -> bool {
    kinds
        .iter()
        .position(first)
        .is_some_and(|i| kinds[i..].iter().any(second))
}

#[tokio::test(flavor = "multi_thread")]
async fn point_to_point_from_four_starts_arrives_at_rest_without_touching_an_obstacle() {
    const STARTS: [[f64; 2]; 4] = [[0.5, 1.0], [2.5, 0.5], [0.5, 2.5], [1.5, 0.5]];
    let stage = Stage::open("point to point").await;
    let mut bots = Vec::new();
    for (i, start) in STARTS.into_iter().enumerate() {
        bots.push(stage.robot(&format!("p2p{i}"), start, &[]).await);
    }
    for bot in &bots {
        stage.submit(bot, GOAL).await;
    }
    let events = stage.until_arrived(&bots.iter().collect::<Vec<_>>()).await;
    let mut faults = Vec::new();
    for bot in bots {
        let exits = events[&bot.id]
            .iter()
            .filter(|k| matches!(k, EventKind::DomainExit { .. }))
            .count();
        if exits > 0 {
            faults.push(format!(
                "{}: {} left a funnel {exits} times in a nominal run",
                stage.name, bot.id
            ));
        }
        let (id, start) = (bot.id.clone(), bot.start);
        faults.extend(path_faults(stage.name, &id, start, GOAL, &bot.stop()));
    }
    assert_no_faults(&faults);
}

#[tokio::test(flavor = "multi_thread")]
async fn a_drag_mid_run_is_a_domain_exit_then_a_recapture_and_still_an_arrival() {
    // Dragged 4 s into simbot's run (about 3 s into the task) to the paper's
    // Fig. 7 release point, over 1.5 s.
    const DRAG_AT: f64 = 4.0;
    let stage = Stage::open("disturbance").await;
    let flags = ["--drag-at", "4.0", "--drag-to", "1.6,1.1", "--drag-for", "1.5"];
    let bot = stage.robot("drag0", [0.5, 1.0], &flags).await;
    stage.submit(&bot, GOAL).await;
    let events = stage.until_arrived(&[&bot]).await.remove(&bot.id).unwrap();
    let (id, start) = (bot.id.clone(), bot.start);
    let log = bot.stop();
    let mut faults = Vec::new();
    let first_switch = log.iter().find(|l| l.switch.is_some()).map(|l| l.t);
    if first_switch.is_none_or(|t| t >= DRAG_AT) {
        faults.push(format!(
            "{}: the drag at {DRAG_AT} s came before the task's first switch ({first_switch:?})",
            stage.name
        ));
    }
    let exit = |k: &EventKind| matches!(k, EventKind::DomainExit { .. });
    let recaptured = |k: &EventKind| matches!(k, EventKind::Recaptured { .. });
    let reached = |k: &EventKind| matches!(k, EventKind::GoalReached { .. });
    if !in_order(&events, exit, recaptured) || !in_order(&events, recaptured, reached) {
        faults.push(format!(
            "{}: expected domain_exit, then recaptured, then goal_reached; got {events:#?}",
            stage.name
        ));
    }
    if !log.iter().any(|l| l.held) {
        faults.push(format!("{}: the log shows no drag", stage.name));
    }
    faults.extend(path_faults(stage.name, &id, start, GOAL, &log));
    assert_no_faults(&faults);
}

#[tokio::test(flavor = "multi_thread")]
async fn two_robots_of_one_navd_each_reach_their_own_goal() {
    let stage = Stage::open("two robots").await;
    let a = stage.robot("duo-a", [0.5, 1.0], &[]).await;
    let b = stage.robot("duo-b", [2.5, 0.5], &[]).await;
    let goals = [(&a, GOAL), (&b, [0.5, 2.5])];
    let mut tasks = Vec::new();
    for (bot, goal) in goals {
        tasks.push(stage.submit(bot, goal).await.task);
    }
    assert_ne!(tasks[0], tasks[1], "each robot has its own task");
    stage.until_arrived(&[&a, &b]).await;
    let mut faults = Vec::new();
    for (bot, goal) in [(a, GOAL), (b, [0.5, 2.5])] {
        let (id, start) = (bot.id.clone(), bot.start);
        faults.extend(path_faults(stage.name, &id, start, goal, &bot.stop()));
    }
    assert_no_faults(&faults);
}

#[tokio::test(flavor = "multi_thread")]
async fn surveillance_passes_four_moving_goals_in_order_five_times_then_rests() {
    let stage = Stage::open_on("surveillance", "lab_patrol.yaml").await;
    let bot = stage.robot("patrol", [0.75, 0.75], &[]).await;
    let goal = serde_json::to_string(&surveillance_patrol(Loops::Count(5))).unwrap();
    let task = stage.submit_goal(&bot, &goal).await.task;
    let deadline = Instant::now() + Duration::from_secs(150);
    let mut kinds = Vec::new();
    while !matches!(kinds.last(), Some(EventKind::Done)) {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, stage.events.recv_async()).await else {
            panic!(
                "surveillance: not done within 150 s; events {kinds:?}\nnavd's log:\n{}",
                stage.navd.log()
            );
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        if event.task != task {
            continue;
        }
        assert!(
            !matches!(
                event.kind,
                EventKind::Failed { .. } | EventKind::DomainExit { .. } | EventKind::Balancing { .. }
            ),
            "surveillance: {:?} after {kinds:?}",
            event.kind
        );
        kinds.push(event.kind);
    }
    let passed: Vec<(u32, u32)> = kinds
        .iter()
        .filter_map(|k| match k {
            EventKind::GoalReached {
                goal_index,
                loop_index,
            } => Some((*goal_index, *loop_index)),
            _ => None,
        })
        .collect();
    let want: Vec<(u32, u32)> = (0..5).flat_map(|l| (0..4).map(move |g| (g, l))).collect();
    assert_eq!(passed, want, "surveillance: goals passed out of order");
    let loops = kinds
        .iter()
        .filter(|k| matches!(k, EventKind::LoopDone { .. }))
        .count();
    assert_eq!(loops, 5, "surveillance: {loops} loops done of 5");
    let map = Map::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("maps/lab_patrol.yaml")).unwrap();
    let log = bot.stop();
    let mut faults = clearance_faults(stage.name, "patrol", &map, &log);
    let speed = log.last().map_or(f64::INFINITY, |l| l.state[2].hypot(l.state[3]));
    if speed > ARRIVAL {
        faults.push(format!(
            "surveillance: still moving at {speed:.3} m/s after the last loop"
        ));
    }
    assert_no_faults(&faults);
}
