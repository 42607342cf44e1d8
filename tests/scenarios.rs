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
//! The baselines (the prepares-only composition and stop-and-go) are not
//! here yet: each will be one more `#[tokio::test]` that opens a [`Stage`]
//! with the next port block index.
//!
//! # How the simbot binary is found
//!
//! Cargo gives an integration test the path of its own package's binaries
//! only (`CARGO_BIN_EXE_navd`), and simbot cannot be a binary of this
//! package: it depends on this crate, so this crate can depend on it only as
//! a dev-dependency, which binaries do not see (a `src/bin/simbot.rs` here
//! could not call simbot's library). So the suite asks the cargo that runs
//! it to build simbot once per run and starts the executable cargo reports:
//! never a stale binary, on a clean clone too. The build selects what
//! `cargo test --workspace --all-targets` selects (`--workspace --tests`,
//! same profile and target directory), so it resolves the same features and
//! reuses every artifact of that run (without the variables cargo sets for
//! a test, so no build script reruns): only simbot's `main.rs` is compiled
//! and linked. Run alone (`cargo test --test scenarios`), the first run
//! builds the rest of the workspace's tests too.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use gracenav::library::LibraryParams;
use gracenav::map::Map;
use gracenav_proto::{decode, Event, EventKind, Keys, Reply, TaskList, TaskStatus};
use gracenav_simbot::LogLine;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

use support::{endpoint, query, Navd};

/// The paper's goal in the lab.
const GOAL: [f64; 2] = [2.0, 2.0];
/// How close to its goal a robot must end (m), and how slowly (m/s).
const ARRIVAL: f64 = 0.05;
/// Wall-clock limit for every robot of a scenario to reach its goal.
const ARRIVAL_LIMIT: Duration = Duration::from_secs(90);

/// A scenario's navd, the test's session on it and a folder for the logs.
struct Stage {
    name: &'static str,
    navd: Navd,
    navd_port: u16,
    session: Session,
    keys: Keys,
    dir: tempfile::TempDir,
    events: Subscriber<FifoChannelHandler<Sample>>,
}

impl Stage {
    /// navd serving the lab under a prefix of its own on port block `index`,
    /// ready, with the test subscribed to every robot's events.
    async fn open(name: &'static str, index: u16) -> Stage {
        Stage::open_on(name, index, "lab.yaml").await
    }

    /// [`Stage::open`] on `maps/{map}`.
    async fn open_on(name: &'static str, index: u16, map: &str) -> Stage {
        // Eight blocks: room for the patrol and baseline scenarios to come.
        let (navd_port, test_port) = support::ports(19000, 8, index);
        // Built before navd starts, so no clock runs while cargo works.
        simbot_exe();
        let keys = Keys::new(&format!("scenario-{}-{name}", std::process::id())).unwrap();
        let session = support::session(test_port).await;
        let mut navd = Navd::start_on(map, keys.prefix(), navd_port, test_port);
        navd.wait_ready(&session, &keys).await;
        let events = session.declare_subscriber(keys.all_events()).await.unwrap();
        Stage {
            name,
            navd,
            navd_port,
            session,
            keys,
            dir: tempfile::tempdir().unwrap(),
            events,
        }
    }

    /// A simbot process playing `robot` from `start`, with `extra` flags;
    /// returns once navd has seen its poses.
    async fn robot(&self, robot: &str, start: [f64; 2], extra: &[&str]) -> Bot {
        let log = self.dir.path().join(format!("{robot}.jsonl"));
        let stderr = std::fs::File::create(self.dir.path().join(format!("{robot}.stderr"))).unwrap();
        let child = Command::new(simbot_exe())
            .args(["--robot", robot, "--prefix", self.keys.prefix()])
            .args(["--start", &format!("{},{}", start[0], start[1])])
            .args(["--connect", &endpoint(self.navd_port), "--log"])
            .arg(&log)
            .args(extra)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("cannot start simbot");
        let mut bot = Bot {
            id: robot.to_owned(),
            start,
            child,
            log,
        };
        self.wait_known(&mut bot).await;
        bot
    }

    /// Wait until navd answers a status query for `bot`: it has its poses.
    async fn wait_known(&self, bot: &mut Bot) {
        let deadline = Instant::now() + Duration::from_secs(20);
        let payload = format!(r#"{{"schema":1,"robot":"{}"}}"#, bot.id).into_bytes();
        loop {
            let r: Option<Reply<TaskList>> = query(
                &self.session,
                &self.keys.task_status(),
                payload.clone(),
                Duration::from_secs(1),
            )
            .await;
            if let Some(Reply::Ok(_)) = r {
                return;
            }
            if let Ok(Some(status)) = bot.child.try_wait() {
                panic!(
                    "{}: simbot {} exited with {status}: {}",
                    self.name,
                    bot.id,
                    self.stderr(bot)
                );
            }
            assert!(
                Instant::now() < deadline,
                "{}: navd never saw {}'s poses: {r:?}; simbot's log:\n{}",
                self.name,
                bot.id,
                self.stderr(bot)
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Send `bot` to rest at `goal`.
    async fn submit(&self, bot: &Bot, goal: [f64; 2]) -> TaskStatus {
        let goal = format!(r#"{{"kind":"point","x":{},"y":{}}}"#, goal[0], goal[1]);
        self.submit_goal(bot, &goal).await
    }

    /// Give `bot` the task of `goal`, a proto `Goal` as JSON.
    async fn submit_goal(&self, bot: &Bot, goal: &str) -> TaskStatus {
        let payload = format!(r#"{{"schema":1,"robot":"{}","goal":{goal}}}"#, bot.id);
        let reply: Option<Reply<TaskStatus>> = query(
            &self.session,
            &self.keys.task_submit(),
            payload.into_bytes(),
            Duration::from_secs(10),
        )
        .await;
        match reply {
            Some(Reply::Ok(status)) => status,
            other => panic!("{}: submit for {} to {goal:?}: {other:?}", self.name, bot.id),
        }
    }

    /// Every robot's events until each of `robots` has reached its goal;
    /// panics (with the events so far and navd's log) on a failed task or
    /// when [`ARRIVAL_LIMIT`] passes.
    async fn until_arrived(&self, robots: &[&Bot]) -> HashMap<String, Vec<EventKind>> {
        let mut seen: HashMap<String, Vec<EventKind>> = HashMap::new();
        let deadline = Instant::now() + ARRIVAL_LIMIT;
        let arrived = |seen: &HashMap<String, Vec<EventKind>>| {
            robots.iter().all(|b| {
                seen.get(&b.id)
                    .is_some_and(|k| k.iter().any(|k| matches!(k, EventKind::GoalReached { .. })))
            })
        };
        while !arrived(&seen) {
            let left = deadline.saturating_duration_since(Instant::now());
            let Ok(Ok(sample)) = tokio::time::timeout(left, self.events.recv_async()).await else {
                panic!(
                    "{}: not every robot arrived within {ARRIVAL_LIMIT:?}; events {seen:#?}\nnavd's log:\n{}",
                    self.name,
                    self.navd.log()
                );
            };
            let event: Event = decode(&sample.payload().to_bytes()).unwrap();
            if let EventKind::Failed { code, message } = &event.kind {
                panic!("{}: {}'s task failed: {code}: {message}", self.name, event.robot);
            }
            seen.entry(event.robot.to_string()).or_default().push(event.kind);
        }
        seen
    }

    fn stderr(&self, bot: &Bot) -> String {
        std::fs::read_to_string(self.dir.path().join(format!("{}.stderr", bot.id))).unwrap_or_default()
    }
}

/// One simbot process; killed if dropped before it is stopped.
struct Bot {
    id: String,
    start: [f64; 2],
    child: Child,
    log: PathBuf,
}

impl Bot {
    /// Stop it as an operator would (SIGTERM) and read its log; its clean
    /// exit and summary line are part of the check.
    fn stop(mut self) -> Vec<LogLine> {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
        assert!(sent.success(), "cannot signal simbot {}", self.id);
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                break status;
            }
            assert!(
                Instant::now() < deadline,
                "simbot {} ignored SIGTERM for 10 s",
                self.id
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut summary = String::new();
        std::io::Read::read_to_string(&mut self.child.stdout.take().unwrap(), &mut summary).unwrap();
        assert!(status.success(), "simbot {} exited with {status}", self.id);
        let summary: serde_json::Value = serde_json::from_str(summary.trim())
            .unwrap_or_else(|e| panic!("simbot {}'s summary line {summary:?}: {e}", self.id));
        assert_eq!(summary["robot"], self.id.as_str());
        gracenav_simbot::log::read(&self.log).unwrap()
    }
}

impl Drop for Bot {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The simbot executable, built once per test run by the cargo running it.
fn simbot_exe() -> &'static Path {
    static EXE: OnceLock<PathBuf> = OnceLock::new();
    EXE.get_or_init(|| {
        let profile = if cfg!(debug_assertions) { "test" } else { "release" };
        // `--workspace --tests` for the features of `cargo test --workspace
        // --all-targets`; `-p gracenav-simbot` alone would resolve others
        // and rebuild zenoh and all beneath it.
        let out = cargo()
            .args([
                "build",
                "--workspace",
                "--tests",
                "--bin",
                "simbot",
                "--profile",
                profile,
            ])
            .arg("--message-format=json-render-diagnostics")
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stderr(Stdio::inherit())
            .output()
            .expect("cannot run cargo to build simbot");
        assert!(out.status.success(), "cargo could not build simbot");
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|line| serde_json::from_str::<serde_json::Value>(line).ok())
            .filter(|m| m["reason"] == "compiler-artifact" && m["target"]["name"] == "simbot")
            // Not the unit-test harness of simbot's main.rs, also built by `--tests`.
            .filter(|m| m["profile"]["test"] == false)
            .find_map(|m| m["executable"].as_str().map(PathBuf::from))
            .expect("cargo built simbot but reported no executable")
    })
}

/// The cargo running this test, without the variables it sets for a test:
/// build scripts (ring's) rerun when one differs from the outer build's,
/// and everything above them would be rebuilt.
fn cargo() -> Command {
    let mut cargo = Command::new(std::env::var_os("CARGO").unwrap_or_else(|| env!("CARGO").into()));
    const SET_FOR_TESTS: [&str; 6] = [
        "CARGO_CRATE_NAME",
        "CARGO_BIN_NAME",
        "CARGO_PRIMARY_PACKAGE",
        "CARGO_TARGET_TMPDIR",
        "CARGO_RUSTC_CURRENT_DIR",
        "OUT_DIR",
    ];
    for (name, _) in std::env::vars_os() {
        let n = name.to_string_lossy();
        if n.starts_with("CARGO_PKG_") || n.starts_with("CARGO_MANIFEST_") || SET_FOR_TESTS.contains(&&*n) {
            cargo.env_remove(&name);
        }
    }
    cargo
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

/// Where `bot` ended against `goal`, and how fast it still moved.
fn arrival_faults(
    scenario: &str,
    bot: &str,
    start: [f64; 2],
    goal: [f64; 2],
    log: &[LogLine],
) -> Vec<String> {
    let who = format!("{scenario}: {bot} from {start:?}");
    let Some(last) = log.last() else {
        return vec![format!("{who}: empty log")];
    };
    let mut faults = Vec::new();
    let s = last.state;
    let off = (s[0] - goal[0]).hypot(s[1] - goal[1]);
    if off > ARRIVAL {
        faults.push(format!(
            "{who}: ended {off:.3} m from {goal:?} (limit {ARRIVAL} m)"
        ));
    }
    let speed = s[2].hypot(s[3]);
    if speed > ARRIVAL {
        faults.push(format!(
            "{who}: still moving at {speed:.3} m/s at the end (limit {ARRIVAL} m/s)"
        ));
    }
    faults
}

/// The worst clearance of `bot`'s footprint on `map` along its log, if it
/// touched an obstacle or a wall.
fn clearance_faults(scenario: &str, bot: &str, map: &Map, log: &[LogLine]) -> Vec<String> {
    let radius = LibraryParams::default().robot_radius;
    let worst = log
        .iter()
        .map(|l| (map.exact_clearance([l.state[0], l.state[1]]) - radius, l))
        .min_by(|a, b| a.0.total_cmp(&b.0));
    worst
        .filter(|(c, _)| *c < 0.0)
        .map(|(clearance, at)| {
            format!(
                "{scenario}: {bot}'s footprint {:.3} m into an obstacle or wall at ({:.3}, {:.3}), t = {:.2} s",
                -clearance, at.state[0], at.state[1], at.t
            )
        })
        .into_iter()
        .collect()
}

/// Panic listing every fault, if there is any.
fn assert_no_faults(faults: &[String]) {
    assert!(faults.is_empty(), "{}", faults.join("\n"));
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
    let stage = Stage::open("point to point", 0).await;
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
    let stage = Stage::open("disturbance", 1).await;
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
    let stage = Stage::open("two robots", 2).await;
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

/// The surveillance experiment's moving goals on lab_patrol (the cruise
/// ends of a 2 m square loop around the box, counter-clockwise).
const PATROL: [[f64; 4]; 4] = [
    [2.25, 0.75, 0.5, 0.0],
    [2.75, 2.25, 0.0, 0.5],
    [1.25, 2.75, -0.5, 0.0],
    [0.75, 1.25, 0.0, -0.5],
];

#[tokio::test(flavor = "multi_thread")]
async fn surveillance_passes_four_moving_goals_in_order_five_times_then_rests() {
    let stage = Stage::open_on("surveillance", 3, "lab_patrol.yaml").await;
    let bot = stage.robot("patrol", [0.75, 0.75], &[]).await;
    let goals: Vec<String> = PATROL
        .iter()
        .map(|g| format!(r#"{{"x":{},"y":{},"vx":{},"vy":{}}}"#, g[0], g[1], g[2], g[3]))
        .collect();
    let goal = format!(r#"{{"kind":"patrol","goals":[{}],"loops":5}}"#, goals.join(","));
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
