//! What the multi-process tests share beyond the test kit
//! ([`gracenav_testkit`]: navd and simbot as child processes, readiness by
//! navd's liveliness token, endpoints on Unix sockets): a scenario's stage
//! (navd, the test's session and its robots), one query with its reply, and
//! the checks of a run.
//!
//! Every test has its own key prefix and its own directory of sockets, so
//! tests run in parallel, and runs at once, without hearing each other.

use std::collections::HashMap;
use std::ops::Deref;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use gracenav::library::LibraryParams;
use gracenav::map::Map;
use gracenav::simbot::LogLine;
use gracenav_proto::{decode, Event, EventKind, Keys, Reply, RobotId, TaskStatus};
// Each test binary uses a part of the kit too.
#[allow(unused_imports)]
pub use gracenav_testkit::{free_ports, peer, session, NavdProcess, Process, SimbotProcess, Sockets};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

/// One query, its one reply decoded; `None` if nothing answered in time.
pub async fn query<T>(session: &Session, key: &str, payload: Vec<u8>, timeout: Duration) -> Option<Reply<T>>
where
    Reply<T>: gracenav_proto::Message,
{
    gracenav_link::query(session, key, payload, timeout)
        .await
        .expect("navd answers errors in the envelope, and every reply it sends decodes")
}

/// Wait until navd knows `robot` (it has had its poses); panics after 5 s.
pub async fn wait_robot_known(session: &Session, keys: &Keys, robot: &str) {
    let robot = gracenav_proto::RobotId::new(robot).unwrap();
    gracenav_link::wait_robot_known(session, keys, &robot, Duration::from_secs(5))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
}

/// A scenario's navd, the test's session on it and a folder for the logs.
pub struct Stage {
    /// The scenario, for failure messages.
    pub name: &'static str,
    /// navd.
    pub navd: NavdProcess,
    /// The stage's sockets: navd's and the test session's.
    pub sockets: Sockets,
    /// The test's session.
    pub session: Session,
    /// The scenario's keys, under a prefix of its own.
    pub keys: Keys,
    /// Logs of its robots.
    pub dir: tempfile::TempDir,
    /// Every robot's events.
    pub events: Subscriber<FifoChannelHandler<Sample>>,
}

impl Stage {
    /// navd serving `maps/{map}` under a prefix of its own on sockets of
    /// its own, with `extra` flags for `navd serve`, ready, with the test
    /// subscribed to every robot's events.
    pub async fn start(name: &'static str, map: &str, extra: &[&str]) -> Stage {
        let keys = Keys::new(&format!("scenario-{}-{name}", std::process::id())).unwrap();
        let sockets = Sockets::new();
        let session = session(&sockets.test()).await;
        let mut navd = NavdProcess::serve(keys.prefix())
            .map(map)
            .on(&sockets)
            .args(extra)
            .spawn();
        navd.wait_ready(&session, &keys).await;
        let events = session.declare_subscriber(keys.all_events()).await.unwrap();
        Stage {
            name,
            navd,
            sockets,
            session,
            keys,
            dir: tempfile::tempdir().unwrap(),
            events,
        }
    }

    /// A simbot process playing `robot` from `start`, with `extra` flags;
    /// returns once navd has seen its poses.
    pub async fn robot(&self, robot: &str, start: [f64; 2], extra: &[&str]) -> Simbot {
        let process = SimbotProcess::builder(robot, self.keys.prefix())
            .at(start)
            .connect(&self.sockets.navd())
            .log_in(self.dir.path())
            .args(extra)
            .spawn();
        let log = process.log_file.clone().expect("a stage's robot keeps its log");
        let mut bot = Simbot { process, log };
        self.wait_known(&mut bot).await;
        bot
    }

    /// Wait until navd answers a status query for `bot`: it has its poses.
    async fn wait_known(&self, bot: &mut Simbot) {
        let deadline = Instant::now() + Duration::from_secs(20);
        let robot = RobotId::new(&bot.id).expect("a valid robot id");
        loop {
            let r = gracenav_link::robot_status(&self.session, &self.keys, &robot)
                .await
                .expect("navd answers errors in the envelope, and every reply it sends decodes");
            if let Some(Reply::Ok(_)) = r {
                return;
            }
            if let Some(status) = bot.process.exited() {
                panic!(
                    "{}: simbot {} exited with {status}: {}",
                    self.name,
                    bot.id,
                    bot.process.log()
                );
            }
            assert!(
                Instant::now() < deadline,
                "{}: navd never saw {}'s poses: {r:?}; simbot's log:\n{}",
                self.name,
                bot.id,
                bot.process.log()
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Send `bot` to rest at `goal`.
    pub async fn submit(&self, bot: &Simbot, goal: [f64; 2]) -> TaskStatus {
        let goal = format!(r#"{{"kind":"point","x":{},"y":{}}}"#, goal[0], goal[1]);
        self.submit_goal(bot, &goal).await
    }

    /// Give `bot` the task of `goal`, a proto `Goal` as JSON.
    pub async fn submit_goal(&self, bot: &Simbot, goal: &str) -> TaskStatus {
        let payload = format!(r#"{{"schema":2,"robot":"{}","goal":{goal}}}"#, bot.id);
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
}

/// The next event on `events` before `deadline`; when none comes, panics
/// with `what` went wrong (the events seen so far, say) and navd's log.
pub async fn next_event(
    events: &Subscriber<FifoChannelHandler<Sample>>,
    deadline: Instant,
    navd: &NavdProcess,
    what: impl FnOnce() -> String,
) -> Event {
    let left = deadline.saturating_duration_since(Instant::now());
    let Ok(Ok(sample)) = tokio::time::timeout(left, events.recv_async()).await else {
        panic!("{}\nnavd's log:\n{}", what(), navd.log());
    };
    decode(&sample.payload().to_bytes()).unwrap()
}

/// The kinds of every event on `events` up to the one that ends the task
/// (last); past `within`, panics with `what` (the seed, say), the events
/// so far and navd's log.
pub async fn task_events(
    events: &Subscriber<FifoChannelHandler<Sample>>,
    within: Duration,
    navd: &NavdProcess,
    what: &str,
) -> Vec<EventKind> {
    let mut kinds = Vec::new();
    let deadline = Instant::now() + within;
    loop {
        let event = next_event(events, deadline, navd, || {
            format!("{what}: the task did not end within {within:?}; events {kinds:?}")
        })
        .await;
        let end = ends_task(&event.kind);
        kinds.push(event.kind);
        if end {
            return kinds;
        }
    }
}

/// Whether an event ends its task.
pub fn ends_task(kind: &EventKind) -> bool {
    matches!(
        kind,
        EventKind::Done | EventKind::Failed { .. } | EventKind::Cancelled
    )
}

/// How close to its goal a robot must end (m), and how slowly (m/s).
pub const ARRIVAL: f64 = 0.05;
/// Wall-clock limit for every robot of a scenario to reach its goal.
pub const ARRIVAL_LIMIT: Duration = Duration::from_secs(90);

impl Stage {
    /// Every robot's events until each of `robots` has reached its goal;
    /// panics (with the events so far and navd's log) on a failed task or
    /// when [`ARRIVAL_LIMIT`] passes.
    pub async fn until_arrived(&self, robots: &[&Simbot]) -> HashMap<String, Vec<EventKind>> {
        let mut seen: HashMap<String, Vec<EventKind>> = HashMap::new();
        let deadline = Instant::now() + ARRIVAL_LIMIT;
        let arrived = |seen: &HashMap<String, Vec<EventKind>>| {
            robots.iter().all(|b| {
                seen.get(&b.id)
                    .is_some_and(|k| k.iter().any(|k| matches!(k, EventKind::GoalReached { .. })))
            })
        };
        while !arrived(&seen) {
            let event = next_event(&self.events, deadline, &self.navd, || {
                format!(
                    "{}: not every robot arrived within {ARRIVAL_LIMIT:?}; events {seen:#?}",
                    self.name
                )
            })
            .await;
            if let EventKind::Failed { code, message } = &event.kind {
                panic!("{}: {}'s task failed: {code}: {message}", self.name, event.robot);
            }
            seen.entry(event.robot.to_string()).or_default().push(event.kind);
        }
        seen
    }
}

/// Where `bot` ended against `goal`, and how fast it still moved.
pub fn arrival_faults(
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
pub fn clearance_faults(scenario: &str, bot: &str, map: &Map, log: &[LogLine]) -> Vec<String> {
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
pub fn assert_no_faults(faults: &[String]) {
    assert!(faults.is_empty(), "{}", faults.join("\n"));
}

/// A stage's simbot: the kit's process, its log read back when it stops.
pub struct Simbot {
    process: SimbotProcess,
    /// Its log (JSON lines).
    pub log: PathBuf,
}

impl Deref for Simbot {
    type Target = SimbotProcess;
    fn deref(&self) -> &SimbotProcess {
        &self.process
    }
}

impl Simbot {
    /// Stop it as an operator would (SIGTERM) and read its log; its clean
    /// exit and summary line are part of the check.
    pub fn stop(self) -> Vec<LogLine> {
        self.process.stop();
        gracenav::simbot::log::read(&self.log).unwrap()
    }
}
