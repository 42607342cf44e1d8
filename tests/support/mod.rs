//! What the multi-process tests share: navd and simbot as child processes
//! (killed when dropped, also when a test panics), readiness by navd's
//! liveliness token, the test's own Zenoh peer and one query with its reply.
//!
//! Every test has its own key prefix and a block of two loopback ports
//! (navd's and the test session's), so tests run in parallel without
//! hearing each other.
//!
//! Both are binaries of this package, so cargo builds them with the test
//! and names them (`CARGO_BIN_EXE_navd`, `CARGO_BIN_EXE_simbot`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use std::collections::HashMap;

use gracenav::library::LibraryParams;
use gracenav::map::Map;
use gracenav::simbot::LogLine;
use gracenav_link::{session_config, Mode};
use gracenav_proto::{decode, Event, EventKind, Keys, Reply, RobotId, TaskStatus};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

/// Ports a test binary may use from its `first`: each binary owns a block
/// of this many, and the blocks do not overlap.
pub const PORT_BLOCK: u16 = 1000;

/// The two loopback ports of test `index` of a test binary whose
/// `tests_per_binary` tests share the block from `first`: navd's and the
/// test session's. Spread by process id within the block so that
/// concurrent runs of the binary seldom collide.
pub fn ports(first: u16, tests_per_binary: u16, index: u16) -> (u16, u16) {
    let run = 2 * tests_per_binary;
    let base = first + (std::process::id() % u32::from(PORT_BLOCK / run)) as u16 * run + index * 2;
    (base, base + 1)
}

/// The test's peer: listens on its own loopback port (navd connects to it
/// at once), configured as navd configures its own session.
pub async fn session(listen: u16) -> Session {
    let config = session_config(Mode::Peer, &[endpoint(listen)], &[]).unwrap();
    zenoh::open(config).await.unwrap()
}

/// `tcp/127.0.0.1:{port}`.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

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

/// Send `signal` (`-TERM`, `-KILL`) to `child` and wait for it to exit;
/// its exit status, or `None` if it still runs after 10 s.
pub fn signal(child: &mut Child, signal: &str) -> Option<ExitStatus> {
    let sent = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success(), "cannot send {signal} to process {}", child.id());
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if let Some(status) = child.try_wait().unwrap() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// navd as a child process.
pub struct Navd {
    child: Child,
    log: tempfile::NamedTempFile,
}

impl Navd {
    /// `navd serve` on the lab map under `prefix`, listening on `listen` and
    /// connecting to the test session at `connect`.
    pub fn start(prefix: &str, listen: u16, connect: u16) -> Navd {
        Navd::start_on("lab.yaml", prefix, listen, connect)
    }

    /// [`Navd::start`] on `maps/{map}`.
    pub fn start_on(map: &str, prefix: &str, listen: u16, connect: u16) -> Navd {
        Navd::start_with(map, prefix, listen, connect, &[])
    }

    /// [`Navd::start_on`] with `extra` flags for `navd serve`.
    pub fn start_with(map: &str, prefix: &str, listen: u16, connect: u16, extra: &[&str]) -> Navd {
        let log = tempfile::NamedTempFile::new().unwrap();
        let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps").join(map);
        let child = Command::new(env!("CARGO_BIN_EXE_navd"))
            .args(["serve", "--prefix", prefix, "--map"])
            .arg(map)
            .args(["--listen", &endpoint(listen), "--connect", &endpoint(connect)])
            .args(extra)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(log.reopen().unwrap())
            .spawn()
            .expect("cannot start navd");
        Navd { child, log }
    }

    /// What navd has logged so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }

    /// Wait until navd's liveliness token shows on `session`: navd declares
    /// it last, once it serves. Panics with navd's log if navd exits first
    /// or takes longer than 25 s.
    pub async fn wait_ready(&mut self, session: &Session, keys: &Keys) {
        let alive = session
            .liveliness()
            .declare_subscriber(keys.navd_alive())
            .history(true)
            .await
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(25);
        loop {
            if let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_millis(200), alive.recv_async()).await
            {
                // Only navd's exact key: a wildcard token is not navd.
                if sample.kind() == SampleKind::Put && sample.key_expr().as_str() == keys.navd_alive() {
                    return;
                }
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!(
                    "navd exited with {status} before serving; its log:\n{}",
                    self.log()
                );
            }
            assert!(
                Instant::now() < deadline,
                "navd's liveliness token did not show within 25 s; its log:\n{}",
                self.log()
            );
        }
    }
}

impl Navd {
    /// Stop navd as an operator would (SIGTERM) and wait for it to exit
    /// (10 s at most); its exit status.
    pub fn terminate(&mut self) -> ExitStatus {
        signal(&mut self.child, "-TERM")
            .unwrap_or_else(|| panic!("navd ignored SIGTERM for 10 s:\n{}", self.log()))
    }

    /// Whether navd still runs.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// navd's resident memory now (bytes), from `/proc/{pid}/status`.
    pub fn rss(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        let kb = status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .expect("VmRSS in /proc/{pid}/status");
        kb * 1024
    }
}

impl Drop for Navd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A scenario's navd, the test's session on it and a folder for the logs.
pub struct Stage {
    /// The scenario, for failure messages.
    pub name: &'static str,
    /// navd.
    pub navd: Navd,
    /// The port navd listens on.
    pub navd_port: u16,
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
    /// navd serving `maps/{map}` under a prefix of its own on `ports`
    /// (navd's, the test session's) with `extra` flags for `navd serve`,
    /// ready, with the test subscribed to every robot's events.
    pub async fn start(
        name: &'static str,
        (navd_port, test_port): (u16, u16),
        map: &str,
        extra: &[&str],
    ) -> Stage {
        let keys = Keys::new(&format!("scenario-{}-{name}", std::process::id())).unwrap();
        let session = session(test_port).await;
        let mut navd = Navd::start_with(map, keys.prefix(), navd_port, test_port, extra);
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
    pub async fn robot(&self, robot: &str, start: [f64; 2], extra: &[&str]) -> Simbot {
        let mut bot = Simbot::spawn(
            self.dir.path(),
            robot,
            self.keys.prefix(),
            self.navd_port,
            start,
            extra,
        );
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
            if let Ok(Some(status)) = bot.child.try_wait() {
                panic!(
                    "{}: simbot {} exited with {status}: {}",
                    self.name,
                    bot.id,
                    bot.stderr()
                );
            }
            assert!(
                Instant::now() < deadline,
                "{}: navd never saw {}'s poses: {r:?}; simbot's log:\n{}",
                self.name,
                bot.id,
                bot.stderr()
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
    navd: &Navd,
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
    navd: &Navd,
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

/// One simbot process; killed if dropped before it is stopped.
pub struct Simbot {
    /// The robot it plays.
    pub id: String,
    /// Where it stood at first.
    pub start: [f64; 2],
    /// The process.
    pub child: Child,
    /// Its log (JSON lines).
    pub log: PathBuf,
    stderr: PathBuf,
}

impl Simbot {
    /// simbot playing `robot` under `prefix` from `start`, connected to navd
    /// on `navd_port`, with `extra` flags; its log and stderr go to `dir`.
    pub fn spawn(
        dir: &Path,
        robot: &str,
        prefix: &str,
        navd_port: u16,
        start: [f64; 2],
        extra: &[&str],
    ) -> Simbot {
        let log = dir.join(format!("{robot}.jsonl"));
        let stderr = dir.join(format!("{robot}.stderr"));
        let child = Command::new(env!("CARGO_BIN_EXE_simbot"))
            .args(["--robot", robot, "--prefix", prefix])
            .args(["--start", &format!("{},{}", start[0], start[1])])
            .args(["--connect", &endpoint(navd_port), "--log"])
            .arg(&log)
            .args(extra)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .expect("cannot start simbot");
        Simbot {
            id: robot.to_owned(),
            start,
            child,
            log,
            stderr,
        }
    }

    /// What it has logged to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    /// Stop it as an operator would (SIGTERM) and read its log; its clean
    /// exit and summary line are part of the check.
    pub fn stop(mut self) -> Vec<LogLine> {
        let status = signal(&mut self.child, "-TERM")
            .unwrap_or_else(|| panic!("simbot {} ignored SIGTERM for 10 s", self.id));
        let mut summary = String::new();
        std::io::Read::read_to_string(&mut self.child.stdout.take().unwrap(), &mut summary).unwrap();
        assert!(status.success(), "simbot {} exited with {status}", self.id);
        let summary: serde_json::Value = serde_json::from_str(summary.trim())
            .unwrap_or_else(|e| panic!("simbot {}'s summary line {summary:?}: {e}", self.id));
        assert_eq!(summary["robot"], self.id.as_str());
        gracenav::simbot::log::read(&self.log).unwrap()
    }
}

impl Drop for Simbot {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
