//! One demo scenario as a user runs it: a simulated robot on its own Zenoh
//! session, a task submitted to navd over the protocol, and the events
//! navd publishes until the task ends. What happened is measured from the
//! robot's own log, not from navd's view of it.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use gracenav_link::{query, wait_robot_known};
use gracenav_proto::{
    decode, encode, Event, EventKind, Goal, Keys, ObstacleId, ObstacleShape, PolicySwitch, Reply, RobotId,
    SourceId, TaskState, TaskStatus, TaskSubmit,
};
use serde::Serialize;
use zenoh::Session;

use crate::cli::walk;
use crate::library::LibraryParams;
use crate::map::Map;
use crate::sim::Disturbance;
use crate::simbot::log::{self, LogLine};
use crate::simbot::{Config, SimBot};

/// How close a point goal must be reached, at rest (m): DESIGN §7's 5 cm.
const POINT_TOLERANCE: f64 = 0.05;

/// A task for one simulated robot.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Its name in the summary and the file names.
    pub name: &'static str,
    /// The robot that runs it.
    pub robot: &'static str,
    /// Where the robot stands at first (m).
    pub start: [f64; 2],
    /// Its goal.
    pub goal: Goal,
    /// Done to the robot on its own clock.
    pub disturbances: Vec<Disturbance>,
    /// Longest it may take.
    pub limit: Duration,
    /// Stop watching when the robot is stranded (navd tells it to balance
    /// in place right after a domain exit: no start domain holds its state,
    /// the fate of a baseline) rather than wait out `limit`; the task has
    /// not ended, so it is not reached. A pause's `balancing` (no pose for
    /// the pose timeout) follows no domain exit and does not count.
    pub end_when_stranded: bool,
    /// Someone walking about while it runs, reported to navd as a tracker
    /// would ([`crate::cli::walk`]'s walker).
    pub walker: Option<Walker>,
}

/// A person walking back and forth along waypoints, from the moment the
/// task is accepted until it ends.
#[derive(Debug, Clone)]
pub struct Walker {
    /// The obstacle source (the key's `{source}`).
    pub source: &'static str,
    /// Waypoints (m).
    pub via: Vec<[f64; 2]>,
    /// Walking speed (m/s).
    pub speed: f64,
    /// Radius (m).
    pub radius: f64,
}

/// What the summary reports for a scenario.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// The scenario.
    pub scenario: &'static str,
    /// Whether the task ended `done` within tolerance: a point goal at rest
    /// ≤ 5 cm away, a patrol through every goal in order.
    pub reached: bool,
    /// A point goal: distance from it at the end. A patrol: the largest
    /// distance from a goal when navd reported it passed (m).
    pub final_error_m: f64,
    /// Smallest distance from the robot's footprint to an obstacle or the
    /// map's edge along the logged path; negative is a collision (m).
    pub min_clearance_m: f64,
    /// Peak body lean (deg).
    pub max_lean_deg: f64,
    /// Switches the robot received.
    pub switches: u64,
    /// Re-captures after domain exits.
    pub recaptures: usize,
    /// From submit to the task's end (s).
    pub duration_s: f64,
    /// What the figures draw.
    #[serde(skip)]
    pub trace: Trace,
}

/// The run behind an [`Outcome`].
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// The robot's log, one line a pose period.
    pub log: Vec<LogLine>,
    /// Every switch it was sent.
    pub switches: Vec<PolicySwitch>,
    /// Where it left a funnel (m).
    pub exits: Vec<[f64; 2]>,
    /// The goals' positions (m).
    pub goals: Vec<[f64; 2]>,
    /// Where the walker was reported, with its radius (m).
    pub walker: Option<(Vec<[f64; 2]>, f64)>,
}

/// Run `scenario` against the navd of `keys` on `session`, planned on
/// `map`; the robot's log goes to `dir`. Progress goes to stderr.
pub async fn run(
    session: &Session,
    keys: &Keys,
    map: &Map,
    scenario: &Scenario,
    dir: &Path,
) -> anyhow::Result<Outcome> {
    let robot = RobotId::new(scenario.robot)?;
    let events = session
        .declare_subscriber(keys.events(&robot))
        .await
        .map_err(|e| anyhow::anyhow!(e))?;
    let switches = Arc::new(Mutex::new(Vec::new()));
    let sink = switches.clone();
    let _switches = session
        .declare_subscriber(keys.switch(&robot))
        .callback(move |sample| {
            if let Ok(s) = decode::<PolicySwitch>(&sample.payload().to_bytes()) {
                sink.lock().unwrap_or_else(|p| p.into_inner()).push(s);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!(e))?;
    let log_path = log_file(dir, scenario);
    let bot = SimBot::spawn(
        session.clone(),
        Config {
            disturbances: scenario.disturbances.clone(),
            log: Some(log_path.clone()),
            ..Config::new(robot.clone(), keys.clone(), scenario.start)
        },
    );
    wait_robot_known(session, keys, &robot, Duration::from_secs(10)).await?;
    let submit = TaskSubmit {
        robot: robot.clone(),
        goal: scenario.goal.clone(),
        optimality: Default::default(),
        start: Default::default(),
    };
    let reply: Option<Reply<TaskStatus>> = query(
        session,
        &keys.task_submit(),
        encode(&submit)?,
        Duration::from_secs(10),
    )
    .await?;
    let status = match reply {
        Some(Reply::Ok(status)) => status,
        Some(Reply::Error(e)) => bail!("{}: navd refused the task: {e}", scenario.name),
        None => bail!("{}: navd did not answer the submit", scenario.name),
    };
    eprintln!("[{}] task {} accepted for {}", scenario.name, status.task, robot);
    let submitted = Instant::now();
    let walking = match &scenario.walker {
        Some(w) => Some(walk(session, keys, w.clone()).await?),
        None => None,
    };
    let goals = goal_points(&scenario.goal);
    let mut watch = Watch::default();
    let deadline = submitted + scenario.limit;
    let mut exited = false;
    let end = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, events.recv_async()).await else {
            break None;
        };
        let Ok(event) = decode::<Event>(&sample.payload().to_bytes()) else {
            continue;
        };
        if event.task != status.task {
            continue;
        }
        let end = watch.see(scenario, &event.kind, &bot, &goals);
        let stranded = exited && matches!(event.kind, EventKind::Balancing { .. });
        exited = matches!(event.kind, EventKind::DomainExit { .. });
        if end.is_some() || scenario.end_when_stranded && stranded {
            // The robot hears navd's last word about when we do: let it log
            // it (with its next pose period) before it stops.
            let logged = Instant::now() + Duration::from_secs(2);
            let mut tail = log::Tail::new(&log_path);
            while !tail.logged(|k| *k == event.kind) && Instant::now() < logged {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            break end;
        }
    };
    let duration_s = submitted.elapsed().as_secs_f64();
    let walker = walking.map(Walking::stop);
    let summary = bot.stop().await?;
    let log = log::read(&log_path).with_context(|| format!("reading {}", log_path.display()))?;
    let final_error_m = match scenario.goal {
        Goal::Point { x, y } => (summary.state[0] - x).hypot(summary.state[1] - y),
        Goal::Patrol { .. } => watch.worst_pass,
    };
    let done = end == Some(TaskState::Done);
    let reached = done
        && match scenario.goal {
            Goal::Point { .. } => final_error_m <= POINT_TOLERANCE,
            Goal::Patrol { .. } => watch.passed == goals.len() * loops(&scenario.goal),
        };
    let switches = std::mem::take(&mut *switches.lock().unwrap_or_else(|p| p.into_inner()));
    Ok(Outcome {
        scenario: scenario.name,
        reached,
        final_error_m,
        min_clearance_m: min_clearance(map, &log),
        max_lean_deg: summary.max_lean_deg,
        switches: summary.switches,
        recaptures: watch.recaptures,
        duration_s,
        trace: Trace {
            log,
            switches,
            exits: watch.exits,
            goals,
            walker,
        },
    })
}

/// A [`Walker`] on its way: its liveliness token, the task putting its
/// updates, and the track put so far.
struct Walking {
    task: tokio::task::JoinHandle<()>,
    token: zenoh::liveliness::LivelinessToken,
    track: Arc<Mutex<Vec<[f64; 2]>>>,
    radius: f64,
}

impl Walking {
    /// The walker gone: its token too, so navd forgets it at once.
    fn stop(self) -> (Vec<[f64; 2]>, f64) {
        self.task.abort();
        drop(self.token);
        let track = std::mem::take(&mut *self.track.lock().unwrap_or_else(|p| p.into_inner()));
        (track, self.radius)
    }
}

/// Start `walker` under `keys` as `navd walk` runs one.
async fn walk(session: &Session, keys: &Keys, walker: Walker) -> anyhow::Result<Walking> {
    let source = SourceId::new(walker.source)?;
    let id = ObstacleId::new("person")?;
    let key = keys.obstacles(&source);
    let token = session
        .liveliness()
        .declare_token(&key)
        .await
        .map_err(|e| anyhow::anyhow!(e))?;
    let track = Arc::new(Mutex::new(Vec::new()));
    let (session, sink, radius) = (session.clone(), track.clone(), walker.radius);
    let task = tokio::spawn(async move {
        let started = Instant::now();
        let mut tick = tokio::time::interval(walk::PERIOD);
        loop {
            tick.tick().await;
            let t = started.elapsed().as_secs_f64();
            let update = walk::walker_update(&id, &walker.via, walker.speed, walker.radius, t);
            sink.lock()
                .unwrap_or_else(|p| p.into_inner())
                .extend(update.obstacles.iter().map(|o| match o.shape {
                    ObstacleShape::Circle { center, .. } | ObstacleShape::Box { center, .. } => center,
                }));
            let Ok(payload) = encode(&update) else { return };
            if session.put(&key, payload).await.is_err() {
                return; // the session closed: the demo is ending
            }
        }
    });
    Ok(Walking {
        task,
        token,
        track,
        radius,
    })
}

/// What the event stream has shown so far.
#[derive(Debug, Default)]
struct Watch {
    recaptures: usize,
    passed: usize,
    worst_pass: f64,
    exits: Vec<[f64; 2]>,
}

impl Watch {
    /// Note and print one event; the task's final state if it ended.
    fn see(
        &mut self,
        scenario: &Scenario,
        kind: &EventKind,
        bot: &SimBot,
        goals: &[[f64; 2]],
    ) -> Option<TaskState> {
        let name = scenario.name;
        match kind {
            EventKind::Switch {
                switch,
                policy,
                policies_to_go,
                time_to_go,
            } => eprintln!(
                "[{name}] switch {switch}: {policy}, {policies_to_go} {} and {time_to_go:.1} s to go",
                if *policies_to_go == 1 {
                    "policy"
                } else {
                    "policies"
                }
            ),
            EventKind::DomainExit { state, .. } => {
                self.exits.push([state[0], state[1]]);
                eprintln!("[{name}] domain exit at ({:.2}, {:.2})", state[0], state[1]);
            }
            EventKind::Recaptured {
                policy, time_to_go, ..
            } => {
                self.recaptures += 1;
                eprintln!("[{name}] re-captured by {policy}, {time_to_go:.1} s to go");
            }
            EventKind::Balancing { state, .. } => {
                eprintln!("[{name}] balancing at ({:.2}, {:.2})", state[0], state[1])
            }
            EventKind::GoalReached {
                goal_index,
                loop_index,
            } => {
                let s = bot.status().state;
                let g = goals[*goal_index as usize % goals.len()];
                let off = (s[0] - g[0]).hypot(s[1] - g[1]);
                self.worst_pass = self.worst_pass.max(off);
                self.passed += 1;
                eprintln!("[{name}] goal {goal_index} (loop {loop_index}) reached, {off:.3} m off");
            }
            EventKind::LoopDone { loop_index } => eprintln!("[{name}] loop {loop_index} done"),
            EventKind::Done => return Some(TaskState::Done),
            EventKind::Failed { code, message } => {
                eprintln!("[{name}] failed: {code}: {message}");
                return Some(TaskState::Failed);
            }
            EventKind::Cancelled => return Some(TaskState::Cancelled),
            _ => {}
        }
        None
    }
}

fn goal_points(goal: &Goal) -> Vec<[f64; 2]> {
    match goal {
        Goal::Point { x, y } => vec![[*x, *y]],
        Goal::Patrol { goals, .. } => goals.iter().map(|g| [g.x, g.y]).collect(),
    }
}

fn loops(goal: &Goal) -> usize {
    match goal {
        Goal::Patrol {
            loops: gracenav_proto::Loops::Count(n),
            ..
        } => *n as usize,
        _ => 1,
    }
}

/// min over the path of (clearance of the ball's centre − the robot's radius).
fn min_clearance(map: &Map, log: &[LogLine]) -> f64 {
    let radius = LibraryParams::default().robot_radius;
    log.iter()
        .map(|l| map.exact_clearance([l.state[0], l.state[1]]) - radius)
        .fold(f64::INFINITY, f64::min)
}

/// The log file a scenario writes into `dir`.
pub fn log_file(dir: &Path, scenario: &Scenario) -> PathBuf {
    dir.join(format!("{}.jsonl", scenario.name))
}
