//! `navd fleet-bench`: how many robots one navd carries.
//!
//! For each fleet size N, a fresh `navd serve` runs as its own process
//! (navd's defaults, the given map, loopback TCP, multicast scouting off)
//! and this process plays N synthetic robots on one Zenoh session: each
//! follows its switches with the executor's own bookkeeping
//! ([`Executor`] of [`SwitchPlan`]s) and tracks the reference perfectly
//! (the pose is the reference's position and velocity, upright), so that
//! the robots cost this side little and navd sees what real robots on
//! their way would send: poses at 100 Hz, inside the funnels.
//!
//! - **Goals**: each robot starts at rest at a seeded standable point and
//!   is sent a goal `now` from a seeded set of [`GOALS`] standable points
//!   (few, so that navd's tree cache serves most submits, as at a site
//!   with a few stations), a new one every [`RETARGET`] (staggered).
//! - **Pushes**: about once per [`PUSH_EVERY`] per robot running a task
//!   (as its events say; seeded), a robot's pose jumps to another standable point at rest, far outside its
//!   funnel, as a hard shove would put it; navd must re-capture it with a
//!   `start: now` switch. The time from that pose's put to the switch's
//!   arrival (stamped in the subscriber's callback) is one pose → switch
//!   sample, as `navd latency` measures it; a push with no such switch
//!   within [`ANSWER_WITHIN`] is counted unanswered.
//! - **Late switches**: a switch sent ahead (`start: after k`) that
//!   arrives after switch k reached its t_f, so the hand-over could not be
//!   graceful.
//! - **Queries under load**: a task status query every 100 ms, timed.
//! - **Pauses**: `paused` events of the fleet's tasks in the window (a
//!   robot whose poses navd did not take in time).
//! - **A pose flood** (`--flood-ids K`): from the window's start, poses
//!   under K made-up robot ids, each id once, as fast as one thread of this
//!   side can put them, beside the fleet; navd must keep at most
//!   `max_robots` of them and serve the fleet meanwhile. Reported: how
//!   long the flood took and, after it, how soon navd's CPU (over 1 s)
//!   settles under [`SETTLED`] of a core above what the fleet itself cost
//!   before the flood.
//! - **navd's cost**: CPU (utime + stime from `/proc/PID/stat`) over the
//!   measured window, per second and per pose sent, and peak RSS
//!   (`VmHWM`).
//!
//! The robots publish from one task ticking at 100 Hz; on this 2-core
//! machine they share the CPU with navd, as N executors on N robots would
//! not. Poses sent are counted, not poses navd took (a pose may be dropped
//! under congestion, `CongestionControl::Drop`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use gracenav_link::{query, wait_serving};
use gracenav_proto::{
    decode, encode, Event, EventKind, Keys, PolicySwitch, Reply, RobotId, RobotTopic, SwitchStart, TaskList,
    TaskStatus,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use super::coverage::nearest_rank;
use super::{loopback, loopback_peer};
use crate::executor::{Executor, Plan, SwitchPlan};
use crate::library::LibraryParams;
use crate::map::standable::{self, Standable};
use crate::map::Map;

/// Goal points the robots are sent to, seeded.
const GOALS: usize = 16;
/// How often each robot gets a new goal.
const RETARGET: Duration = Duration::from_secs(8);
/// Mean time between pushes of one robot.
const PUSH_EVERY: Duration = Duration::from_secs(10);
/// A push that gets no re-capture within this long is unanswered.
const ANSWER_WITHIN: Duration = Duration::from_secs(1);
/// The pose period.
const PERIOD: Duration = Duration::from_millis(10);
/// How long the fleet runs before the window measured: every robot known
/// and sent its first goal.
const WARMUP: Duration = Duration::from_secs(4);
/// navd's CPU above the fleet's own at which a flood counts as absorbed
/// (cores): issue 15's "idle CPU back under 5 %".
const SETTLED: f64 = 0.05;

/// Arguments of `navd fleet-bench`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Fleet sizes to measure, each on a fresh navd.
    #[arg(long, value_delimiter = ',', default_value = "10,100,300,1000")]
    robots: Vec<usize>,
    /// Seconds measured per fleet size, after a warm-up of 4 s.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// The map navd serves and the robots drive on.
    #[arg(long, default_value = "maps/lab.yaml")]
    map: PathBuf,
    /// First of two loopback ports (navd's, this side's).
    #[arg(long, default_value_t = 34000)]
    port: u16,
    /// Seed of starts, goals and pushes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also flood navd with poses under this many made-up robot ids from
    /// the window's start (see the module doc); 0 for none.
    #[arg(long, default_value_t = 0, value_name = "K")]
    flood_ids: usize,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Nearest-rank percentiles (ms).
#[derive(Debug, Default, Serialize)]
struct Percentiles {
    p50: f64,
    p99: f64,
    p999: f64,
}

impl Percentiles {
    fn of(mut v: Vec<f64>) -> Option<Percentiles> {
        v.sort_by(f64::total_cmp);
        let at = |q: f64| nearest_rank(&v, q).map(round3);
        Some(Percentiles {
            p50: at(0.5)?,
            p99: at(0.99)?,
            p999: at(0.999)?,
        })
    }
}

/// One fleet size's figures.
#[derive(Debug, Serialize)]
struct Row {
    robots: usize,
    seconds: f64,
    poses_sent_per_s: f64,
    /// navd's CPU over the window (cores).
    navd_cores: f64,
    /// navd's CPU per pose sent (µs).
    navd_us_per_pose: f64,
    navd_peak_rss_mb: f64,
    pushes: usize,
    pushes_unanswered: usize,
    /// Pose put → re-capture switch arrival (ms).
    push_to_switch_ms: Option<Percentiles>,
    switches: usize,
    late_switches: usize,
    submits_refused: usize,
    /// `paused` events of the fleet's tasks.
    paused: usize,
    /// Task status round trip while loaded (ms).
    status_ms: Option<Percentiles>,
    /// The pose flood, if one was sent.
    flood: Option<Flood>,
}

/// What a pose flood cost navd.
#[derive(Debug, Serialize)]
struct Flood {
    /// Made-up ids, one pose each.
    ids: usize,
    /// How long putting them took (s).
    seconds: f64,
    /// navd's CPU over the second before the flood (cores): the fleet's own.
    cores_before: f64,
    /// navd's CPU over each second after the flood ended (cores).
    cores_after: Vec<f64>,
    /// Seconds after the flood's end until navd's CPU over a second was
    /// within [`SETTLED`] of `cores_before`; `None` if not in the window.
    settled_after_s: Option<f64>,
}

/// Run every fleet size in turn and print the report.
pub fn run(args: Args) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Runtime::new()?;
    let mut rows = Vec::new();
    for (k, &n) in args.robots.iter().enumerate() {
        let port = args.port + 2 * k as u16;
        let row = runtime.block_on(measure(&args, n, port))?;
        if !args.json {
            eprintln!("{n} robots measured");
        }
        rows.push(row);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        print_table(&rows);
    }
    Ok(())
}

/// One synthetic robot.
struct Bot {
    id: RobotId,
    publisher: zenoh::pubsub::Publisher<'static>,
    executor: Executor<SwitchPlan>,
    /// Where it stands when it runs no switch.
    rest: [f64; 2],
    /// When a push's pose was put and where it put the robot: it stays
    /// there, at rest and off its reference, until its re-capture arrives.
    pushed: Option<(Instant, [f64; 2])>,
    /// It runs a task, as its events say.
    running: bool,
    /// The newest `start: now` switch taken.
    latest_now: u64,
    next_push: Instant,
    next_goal: Instant,
}

impl Bot {
    /// Where it is at executor time `t`: where a push put it, on the
    /// reference, or at rest.
    fn state(&mut self, t: f64) -> [f64; 4] {
        if let Some((_, at)) = self.pushed {
            return [at[0], at[1], 0.0, 0.0];
        }
        match self.executor.reference(t) {
            Some(r) => [r[0].pos, r[1].pos, r[0].vel, r[1].vel],
            None => [self.rest[0], self.rest[1], 0.0, 0.0],
        }
    }
}

/// A fleet of `n` robots on a fresh navd for `args.seconds`.
async fn measure(args: &Args, n: usize, port: u16) -> anyhow::Result<Row> {
    let map = Map::load(&args.map).with_context(|| format!("loading {}", args.map.display()))?;
    let standable = Standable::new(&map, LibraryParams::default().robot_radius, standable::MARGIN);
    let points: Vec<[f64; 2]> = standable
        .sample_pairs(&map, n.max(GOALS) + 64, args.seed)
        .into_iter()
        .map(|(start, _)| start)
        .collect();
    if points.len() < GOALS + 1 {
        bail!("{} has too few standable points for a fleet", args.map.display());
    }
    let goals = &points[..GOALS];
    let prefix = format!("fleet-{}-{n}", std::process::id());
    let keys = Keys::new(&prefix)?;
    let (navd_port, own_port) = (port, port + 1);
    let session = zenoh::open(loopback_peer(own_port, None)?)
        .await
        .map_err(|e| anyhow::anyhow!(e))?;
    let mut navd = Navd::start(&args.map, &prefix, navd_port, own_port)?;
    wait_serving(&session, &keys, Duration::from_secs(120), || {
        let exited = navd.child.try_wait();
        exited
            .ok()
            .flatten()
            .map(|status| anyhow::anyhow!("it exited with {status}"))
    })
    .await?;

    let (tx, rx) = mpsc::channel::<(usize, PolicySwitch, Instant)>();
    let parse_keys = keys.clone();
    let _switches = session
        .declare_subscriber(keys.all_robots(RobotTopic::Switch))
        .callback(move |sample| {
            let arrived = Instant::now();
            let Some(key) = parse_keys.parse_robot_key(sample.key_expr().as_str()) else {
                return;
            };
            let Some(i) = key.robot.as_str().strip_prefix('f').and_then(|i| i.parse().ok()) else {
                return;
            };
            if let Ok(switch) = decode::<PolicySwitch>(&sample.payload().to_bytes()) {
                let _ = tx.send((i, switch, arrived));
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!(e))?;

    // Which robots run a task: only those are pushed (navd supervises no
    // other), from their events, in order.
    let (events_tx, events_rx) = mpsc::channel::<(usize, Change)>();
    let parse_keys = keys.clone();
    let _events = session
        .declare_subscriber(keys.all_events())
        .callback(move |sample| {
            let Some(i) = parse_keys
                .parse_robot_key(sample.key_expr().as_str())
                .and_then(|key| key.robot.as_str().strip_prefix('f').and_then(|i| i.parse().ok()))
            else {
                return;
            };
            let change = match decode::<Event>(&sample.payload().to_bytes()).map(|e| e.kind) {
                Ok(EventKind::Started) => Change::Running(true),
                Ok(EventKind::Done | EventKind::Failed { .. } | EventKind::Cancelled) => {
                    Change::Running(false)
                }
                Ok(EventKind::Paused { .. }) => Change::Paused,
                _ => return,
            };
            let _ = events_tx.send((i, change));
        })
        .await
        .map_err(|e| anyhow::anyhow!(e))?;

    let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ n as u64);
    let t0 = Instant::now();
    let mut bots = Vec::with_capacity(n);
    for i in 0..n {
        let id = RobotId::new(format!("f{i}"))?;
        let publisher = session
            .declare_publisher(keys.pose(&id))
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Drop)
            .await
            .map_err(|e| anyhow::anyhow!(e))?;
        let stagger = |every: Duration, rng: &mut ChaCha8Rng| every.mul_f64(rng.random::<f64>());
        bots.push(Bot {
            id,
            publisher,
            executor: Executor::default(),
            rest: points[GOALS + i % (points.len() - GOALS)],
            pushed: None,
            running: false,
            latest_now: 0,
            next_push: t0 + WARMUP / 2 + stagger(2 * PUSH_EVERY, &mut rng),
            next_goal: t0 + WARMUP / 4 + stagger(WARMUP / 2, &mut rng),
        });
    }

    let window = Duration::from_secs_f64(args.seconds);
    let end = t0 + WARMUP + window;
    let mut counts = Counts::default();
    let mut cpu0 = None;
    let mut flood = Flooding::default();
    let submits = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let status = tokio::spawn(status_load(session.clone(), keys.clone(), t0 + WARMUP, end));
    let mut tick = tokio::time::interval(PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tick.tick().await;
        let now = Instant::now();
        if now >= end {
            break;
        }
        let measuring = now >= t0 + WARMUP;
        if measuring && cpu0.is_none() {
            cpu0 = Some((cpu_seconds(navd.pid())?, now));
            if args.flood_ids > 0 {
                flood.start(
                    session.clone(),
                    keys.clone(),
                    args.flood_ids,
                    points[GOALS],
                    navd.pid(),
                )?;
            }
        }
        if !measuring && now + Duration::from_secs(1) >= t0 + WARMUP {
            flood.before(now, navd.pid())?;
        }
        let t = (now - t0).as_secs_f64();
        while let Ok((i, change)) = events_rx.try_recv() {
            match (change, bots.get_mut(i)) {
                (Change::Running(running), Some(bot)) => bot.running = running,
                (Change::Paused, _) if measuring => counts.paused += 1,
                _ => {}
            }
        }
        if measuring {
            flood.tick(now, navd.pid())?;
        }
        while let Ok((i, switch, arrived)) = rx.try_recv() {
            let Some(bot) = bots.get_mut(i) else { continue };
            let at = (arrived - t0).as_secs_f64();
            match switch.start {
                SwitchStart::Now => {
                    if let Some((pushed, _)) = bot.pushed.take() {
                        if measuring {
                            counts.push_ms.push((arrived - pushed).as_secs_f64() * 1e3);
                        }
                    }
                    bot.latest_now = bot.latest_now.max(switch.switch.0);
                }
                SwitchStart::After(prev) => {
                    let late = match bot.executor.running(at) {
                        Some((id, elapsed, plan)) => id == prev.0 && elapsed > plan.duration(),
                        None => false,
                    };
                    if late && measuring {
                        counts.late += 1;
                    }
                }
            }
            if measuring {
                counts.switches += 1;
            }
            bot.executor.accept_switch(&switch, at);
        }
        for bot in &mut bots {
            if bot.pushed.is_some_and(|(p, _)| now - p > ANSWER_WITHIN) {
                bot.pushed = None;
                if measuring {
                    counts.unanswered += 1;
                }
            }
            let mut state = bot.state(t);
            if now >= bot.next_push && bot.pushed.is_none() {
                let to = points[GOALS + rng.random_range(0..points.len() - GOALS)];
                let here = [state[0], state[1]];
                // Only a robot on its way: navd re-captures a robot only
                // for a task, and one with no switch has not started.
                let running = bot.running && bot.executor.executing(t).is_some();
                if running && (to[0] - here[0]).hypot(to[1] - here[1]) > 0.5 {
                    state = [to[0], to[1], 0.0, 0.0];
                    bot.rest = to;
                    bot.pushed = Some((now, to));
                    if measuring {
                        counts.pushes += 1;
                    }
                }
                bot.next_push = now + PUSH_EVERY.mul_f64(2.0 * rng.random::<f64>());
            }
            if bot.executor.reference(t).is_none() {
                bot.rest = [state[0], state[1]];
            }
            let pose = encode(&bot.executor.pose(t, state, [0.0; 2])).map_err(|e| anyhow::anyhow!("{e}"))?;
            bot.publisher.put(pose).wait().map_err(|e| anyhow::anyhow!(e))?;
            if measuring {
                counts.poses += 1;
            }
            if now >= bot.next_goal {
                bot.next_goal = now + RETARGET;
                let goal = goals[rng.random_range(0..GOALS)];
                tokio::spawn(submit(
                    session.clone(),
                    keys.clone(),
                    bot.id.clone(),
                    goal,
                    submits.clone(),
                ));
            }
        }
    }
    let (cpu_start, wall_start) = cpu0.context("the window never started")?;
    let cpu = cpu_seconds(navd.pid())? - cpu_start;
    let wall = wall_start.elapsed().as_secs_f64();
    let rss = peak_rss_mb(navd.pid())?;
    let status_ms = status.await??;
    navd.stop();
    session.close().await.map_err(|e| anyhow::anyhow!(e))?;
    Ok(Row {
        robots: n,
        seconds: round3(wall),
        poses_sent_per_s: round3(counts.poses as f64 / wall),
        navd_cores: round3(cpu / wall),
        navd_us_per_pose: round3(cpu / counts.poses.max(1) as f64 * 1e6),
        navd_peak_rss_mb: round3(rss),
        pushes: counts.pushes,
        pushes_unanswered: counts.unanswered,
        push_to_switch_ms: Percentiles::of(counts.push_ms),
        switches: counts.switches,
        late_switches: counts.late,
        submits_refused: submits.load(std::sync::atomic::Ordering::Relaxed),
        paused: counts.paused,
        status_ms: Percentiles::of(status_ms),
        flood: flood.report(),
    })
}

/// What the window counted.
#[derive(Debug, Default)]
struct Counts {
    poses: usize,
    pushes: usize,
    unanswered: usize,
    push_ms: Vec<f64>,
    switches: usize,
    late: usize,
    paused: usize,
}

/// A fleet event that matters to the bench.
enum Change {
    /// The robot's task started (`true`) or ended.
    Running(bool),
    /// Its task paused.
    Paused,
}

/// A pose flood under way, and navd's CPU around it.
#[derive(Default)]
struct Flooding {
    /// navd's CPU time and when, a second before the window.
    before: Option<(f64, Instant)>,
    /// navd's CPU over that second (cores): the fleet's own cost.
    cores_before: f64,
    /// The flooding thread: ids put and how long it took.
    thread: Option<std::thread::JoinHandle<anyhow::Result<(usize, f64)>>>,
    done: Option<(usize, f64)>,
    /// Since the flood ended: the last CPU sample and each second's cores.
    last: Option<(f64, Instant)>,
    cores_after: Vec<f64>,
}

impl Flooding {
    /// Take navd's CPU a second before the window, once.
    fn before(&mut self, now: Instant, pid: u32) -> anyhow::Result<()> {
        if self.before.is_none() {
            self.before = Some((cpu_seconds(pid)?, now));
        }
        Ok(())
    }

    /// Start putting one pose at rest at `at` under each of `ids` made-up
    /// ids, on a thread of its own (puts wait; the fleet's loop must not).
    fn start(
        &mut self,
        session: Session,
        keys: Keys,
        ids: usize,
        at: [f64; 2],
        pid: u32,
    ) -> anyhow::Result<()> {
        if let Some((cpu, when)) = self.before {
            self.cores_before = round3((cpu_seconds(pid)? - cpu) / when.elapsed().as_secs_f64());
        }
        let pose = encode(&Executor::<SwitchPlan>::default().pose(0.0, [at[0], at[1], 0.0, 0.0], [0.0; 2]));
        self.thread = Some(std::thread::spawn(move || {
            let pose = pose.map_err(|e| anyhow::anyhow!("{e}"))?;
            let started = Instant::now();
            for k in 0..ids {
                let id = RobotId::new(format!("flood{k}"))?;
                session
                    .put(keys.pose(&id), pose.clone())
                    .encoding(Encoding::APPLICATION_JSON)
                    .congestion_control(CongestionControl::Drop)
                    .wait()
                    .map_err(|e| anyhow::anyhow!(e))?;
            }
            Ok((ids, started.elapsed().as_secs_f64()))
        }));
        Ok(())
    }

    /// Each tick of the window: when the flood has ended, one CPU sample a
    /// second.
    fn tick(&mut self, now: Instant, pid: u32) -> anyhow::Result<()> {
        if self.thread.as_ref().is_some_and(|t| t.is_finished()) {
            let thread = self.thread.take().context("checked")?;
            self.done = Some(
                thread
                    .join()
                    .map_err(|_| anyhow::anyhow!("the flood thread panicked"))??,
            );
            self.last = Some((cpu_seconds(pid)?, now));
        }
        if let Some((cpu, at)) = self.last {
            if now - at >= Duration::from_secs(1) {
                let cpu_now = cpu_seconds(pid)?;
                self.cores_after
                    .push(round3((cpu_now - cpu) / (now - at).as_secs_f64()));
                self.last = Some((cpu_now, now));
            }
        }
        Ok(())
    }

    /// The flood's report, if one ended.
    fn report(&self) -> Option<Flood> {
        let (ids, seconds) = self.done?;
        let settled = self
            .cores_after
            .iter()
            .position(|&c| c <= self.cores_before + SETTLED);
        Some(Flood {
            ids,
            seconds: round3(seconds),
            cores_before: self.cores_before,
            cores_after: self.cores_after.clone(),
            settled_after_s: settled.map(|k| (k + 1) as f64),
        })
    }
}

/// Send `robot` to `goal` now; a refusal or no answer is counted.
async fn submit(
    session: Session,
    keys: Keys,
    robot: RobotId,
    goal: [f64; 2],
    refused: Arc<std::sync::atomic::AtomicUsize>,
) {
    let body = format!(
        r#"{{"schema":2,"robot":"{robot}","goal":{{"kind":"point","x":{},"y":{}}}}}"#,
        goal[0], goal[1]
    );
    let reply: anyhow::Result<Option<Reply<TaskStatus>>> = query(
        &session,
        &keys.task_submit(),
        body.into_bytes(),
        Duration::from_secs(5),
    )
    .await;
    if !matches!(reply, Ok(Some(Reply::Ok(_)))) {
        refused.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

/// Status queries for one robot every 100 ms from `start` to `end`: their
/// round trips (ms).
async fn status_load(session: Session, keys: Keys, start: Instant, end: Instant) -> anyhow::Result<Vec<f64>> {
    tokio::time::sleep_until(start.into()).await;
    let mut out = Vec::new();
    while Instant::now() < end {
        let sent = Instant::now();
        let r: Option<Reply<TaskList>> = query(
            &session,
            &keys.task_status(),
            br#"{"schema":2,"robot":"f0"}"#.to_vec(),
            Duration::from_secs(5),
        )
        .await?;
        if r.is_some() {
            out.push(sent.elapsed().as_secs_f64() * 1e3);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(out)
}

/// `navd serve` as a child process, killed when dropped.
struct Navd {
    child: Child,
}

impl Navd {
    fn start(map: &Path, prefix: &str, listen: u16, connect: u16) -> anyhow::Result<Navd> {
        let child = Command::new(std::env::current_exe()?)
            .args(["serve", "--prefix", prefix, "--map"])
            .arg(map)
            .args(["--listen", &loopback(listen), "--connect", &loopback(connect)])
            // navd's log on this stderr: warnings, unless RUST_LOG says.
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .stdout(Stdio::null())
            .spawn()
            .context("starting navd serve")?;
        Ok(Navd { child })
    }

    fn pid(&self) -> u32 {
        self.child.id()
    }

    fn stop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Navd {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A process's CPU time so far (s): utime + stime.
fn cpu_seconds(pid: u32) -> anyhow::Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // The command may hold spaces: the fields after it start past its ')'.
    let fields: Vec<&str> = stat[stat.rfind(')').context("no ) in /proc stat")? + 2..]
        .split_whitespace()
        .collect();
    let ticks: f64 = fields[11].parse::<f64>()? + fields[12].parse::<f64>()?;
    // The kernel's clock ticks per second: 100 on Linux.
    Ok(ticks / 100.0)
}

/// A process's peak resident set (MB), `VmHWM`.
fn peak_rss_mb(pid: u32) -> anyhow::Result<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let kb: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .context("no VmHWM")?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()?;
    Ok(kb / 1024.0)
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

fn print_table(rows: &[Row]) {
    println!(
        "{:>6} {:>9} {:>7} {:>8} {:>8} {:>7} {:>7} {:>23} {:>6} {:>6} {:>6} {:>15}",
        "robots",
        "poses/s",
        "cores",
        "µs/pose",
        "RSS MB",
        "pushes",
        "unansd",
        "push→switch p50/99/99.9",
        "late",
        "refus",
        "paused",
        "status p50/99"
    );
    let ms = |p: &Option<Percentiles>| {
        p.as_ref().map_or("–".to_owned(), |p| {
            format!("{:.1}/{:.1}/{:.1}", p.p50, p.p99, p.p999)
        })
    };
    for r in rows {
        println!(
            "{:>6} {:>9.0} {:>7.3} {:>8.1} {:>8.1} {:>7} {:>7} {:>23} {:>6} {:>6} {:>6} {:>15}",
            r.robots,
            r.poses_sent_per_s,
            r.navd_cores,
            r.navd_us_per_pose,
            r.navd_peak_rss_mb,
            r.pushes,
            r.pushes_unanswered,
            ms(&r.push_to_switch_ms),
            r.late_switches,
            r.submits_refused,
            r.paused,
            r.status_ms
                .as_ref()
                .map_or("–".to_owned(), |p| format!("{:.1}/{:.1}", p.p50, p.p99)),
        );
        if let Some(f) = &r.flood {
            let settled = f
                .settled_after_s
                .map_or("not in the window".to_owned(), |s| format!("within {s} s"));
            println!(
                "       flood: {} ids in {:.1} s; navd {:.3} cores before, after {:?}; settled {settled}",
                f.ids, f.seconds, f.cores_before, f.cores_after
            );
        }
    }
}
