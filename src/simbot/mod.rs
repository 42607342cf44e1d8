//! simbot: a simulated ballbot that is a real executor of gracenav's wire
//! protocol (`proto/README.md`), run as its own process (the `simbot` binary,
//! [`cli`]) or in-process on a tokio runtime ([`SimBot::spawn`]:
//! tests and `navd demo`, on a Zenoh session of its own).
//!
//! It owns the robot's side of a deployment and nothing of navd's: it
//! declares the robot's liveliness token, publishes its pose at 100 Hz,
//! follows the policy switches it receives (`start: now` at once, `after: N`
//! exactly at switch N's t_f) and reports which one it runs. The physics and
//! the executor are gracenav's [`SimExecutor`], the loop the offline closed
//! loop runs: both axes of the nonlinear model integrated at 1 kHz, the
//! feedback law of each switch at its own period, stepped in pose periods
//! in step with wall time (a late tick is caught up, not skipped).
//!
//! On command it is pushed (a velocity impulse) or dragged (held upright and
//! carried, the paper's Fig. 7), adds noise and latency to what it publishes,
//! and logs every pose period ([`log`]): the state, the reference, every
//! hand-over between switches with its reference acceleration jump, and
//! navd's events about the robot, so a run can be measured from its log
//! alone ([`log::metrics`]).
//!
//! Before its first switch, and when navd says `balancing`, it balances in
//! place with the robot's own law (the palette's LQR). The protocol has no
//! message that tells an executor to balance, only that event to clients, so
//! simbot listens to its own events key for it.
//!
//! # Layout
//!
//! - [`Config`], [`run`], [`SimBot`]: the executor loop and its handle.
//! - [`cli`]: the `simbot` binary's flags.
//! - [`log`]: the JSON lines log, one [`LogLine`] a pose period.
//! - [`sensor`]: measurement noise on the published poses.

pub mod cli;
pub mod log;
pub mod sensor;

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use crate::executor::{SimExecutor, SwitchPlan};
use crate::feedback::FeedbackLaw;
use crate::palette::PaletteParams;
use crate::sim::{Ballbot, ClosedLoop, Disturbance, PositionState};
use anyhow::Context;
use gracenav_proto::{
    decode, encode, Event, EventKind, Keys, PolicySwitch, RobotId, SwitchId, SwitchStart, TaskId,
};
use serde::Serialize;
use tokio::sync::{mpsc, oneshot, watch};
use tokio::time::{Instant, MissedTickBehavior};
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::Session;

pub use log::LogLine;
pub use sensor::Noise;

use log::Log;
use sensor::Sensor;

/// Poses go out at 100 Hz; the simulation advances one pose period a tick.
pub const POSE_PERIOD: Duration = Duration::from_millis(10);

/// Poses waiting out the added latency. Bounded: a pose that finds it full
/// is dropped, as a congested link would (a newer one follows in 10 ms).
const OUTBOX: usize = 1024;

/// What a simbot is and does.
#[derive(Debug, Clone)]
pub struct Config {
    /// The robot it plays.
    pub robot: RobotId,
    /// The keys of its deployment.
    pub keys: Keys,
    /// Where it stands at first, upright and at rest (m).
    pub start: [f64; 2],
    /// Pushes and drags, on simulated time.
    pub disturbances: Vec<Disturbance>,
    /// Noise on the position state it publishes.
    pub noise: Noise,
    /// Delay added to every pose it publishes.
    pub latency: Duration,
    /// Where to write its log, if anywhere.
    pub log: Option<PathBuf>,
    /// Stop after this much simulated time (s).
    pub duration: Option<f64>,
}

impl Config {
    /// `robot` of the deployment at `keys`, standing at `start`; no
    /// disturbance, noise, latency, log or time limit.
    pub fn new(robot: RobotId, keys: Keys, start: [f64; 2]) -> Config {
        Config {
            robot,
            keys,
            start,
            disturbances: Vec::new(),
            noise: Noise::default(),
            latency: Duration::ZERO,
            log: None,
            duration: None,
        }
    }
}

/// A switch as it arrived.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// Its id.
    pub switch: SwitchId,
    /// The task it serves.
    pub task: TaskId,
    /// Its policy's name.
    pub policy: String,
    /// When it was to start.
    pub start: SwitchStart,
    /// Simulated time of arrival (s).
    pub at: f64,
}

/// What a running simbot shows: updated every pose period and on every switch.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Status {
    /// Simulated time (s).
    pub time: f64,
    /// The true position state.
    pub state: PositionState,
    /// Switches received.
    pub switches: u64,
    /// The first switch received.
    pub first_switch: Option<Received>,
    /// The latest switch received.
    pub last_switch: Option<Received>,
}

/// How a run went, printed by `simbot` as one JSON line when it stops.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// The robot.
    pub robot: RobotId,
    /// Simulated time when it stopped (s).
    pub time: f64,
    /// Poses published (before added latency).
    pub poses: u64,
    /// Poses dropped because the latency queue was full.
    pub dropped_poses: u64,
    /// Switches received.
    pub switches: u64,
    /// The true position state at the end.
    pub state: PositionState,
    /// Peak body lean (deg).
    pub max_lean_deg: f64,
}

/// Run a simbot on `session` until `shutdown` resolves or its time limit
/// passes. The session stays open; the robot's token and subscriptions go.
pub async fn run(
    session: Session,
    config: Config,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<Summary> {
    run_watched(session, config, shutdown, watch::channel(Status::default()).0).await
}

/// A simbot running in-process on the current tokio runtime; it stops when
/// told to or when dropped.
pub struct SimBot {
    status: watch::Receiver<Status>,
    stop: oneshot::Sender<()>,
    task: tokio::task::JoinHandle<anyhow::Result<Summary>>,
}

impl SimBot {
    /// Start `config` on `session`.
    pub fn spawn(session: Session, config: Config) -> SimBot {
        let (status_tx, status) = watch::channel(Status::default());
        let (stop, stopped) = oneshot::channel::<()>();
        let shutdown = async {
            // A dropped handle stops the robot too.
            let _ = stopped.await;
        };
        let task = tokio::spawn(run_watched(session, config, shutdown, status_tx));
        SimBot { status, stop, task }
    }

    /// What it shows now.
    pub fn status(&self) -> Status {
        self.status.borrow().clone()
    }

    /// Stop it and wait for its summary.
    pub async fn stop(self) -> anyhow::Result<Summary> {
        let _ = self.stop.send(());
        self.task.await.context("the simbot task failed")?
    }
}

async fn run_watched(
    session: Session,
    config: Config,
    shutdown: impl Future<Output = ()>,
    status: watch::Sender<Status>,
) -> anyhow::Result<Summary> {
    let z = |e: zenoh::Error| anyhow::anyhow!(e);
    let keys = config.keys.clone();
    let robot = config.robot.clone();
    let switches = session.declare_subscriber(keys.switch(&robot)).await.map_err(z)?;
    let events = session.declare_subscriber(keys.events(&robot)).await.map_err(z)?;
    let publisher = session
        .declare_publisher(keys.pose(&robot))
        .encoding(Encoding::APPLICATION_JSON)
        // Old poses are worthless (proto/README.md): drop rather than block.
        .congestion_control(CongestionControl::Drop)
        .await
        .map_err(z)?;
    let (outbox, mut due) = mpsc::channel::<(Instant, Vec<u8>)>(OUTBOX);
    let sender = tokio::spawn(async move {
        while let Some((at, bytes)) = due.recv().await {
            tokio::time::sleep_until(at).await;
            if let Err(e) = publisher.put(bytes).await {
                tracing::warn!(error = %e, "publishing a pose failed");
            }
        }
    });
    let token = session
        .liveliness()
        .declare_token(keys.robot_alive(&robot))
        .await
        .map_err(z)?;
    tracing::info!(robot = %robot, prefix = keys.prefix(), start = ?config.start, "simbot running");

    let mut bot = Bot::new(config, outbox, status)?;
    let mut tick = tokio::time::interval(POSE_PERIOD);
    tick.set_missed_tick_behavior(MissedTickBehavior::Burst);
    tick.tick().await;
    bot.report()?;
    tokio::pin!(shutdown);
    while !bot.done() {
        tokio::select! {
            () = &mut shutdown => break,
            sample = switches.recv_async() => bot.on_switch(&sample.map_err(|e| anyhow::anyhow!("{e}"))?),
            sample = events.recv_async() => bot.on_event(&sample.map_err(|e| anyhow::anyhow!("{e}"))?),
            _ = tick.tick() => {
                bot.sim.advance(POSE_PERIOD.as_secs_f64());
                bot.report()?;
            }
        }
    }
    let summary = bot.summary();
    tracing::info!(?summary, "simbot stopping");
    // The last poses still wait out their latency before the sender ends.
    drop(bot);
    let _ = sender.await;
    drop(token);
    Ok(summary)
}

/// The loop's state.
struct Bot {
    config: Config,
    sim: SimExecutor<SwitchPlan>,
    sensor: Sensor,
    outbox: mpsc::Sender<(Instant, Vec<u8>)>,
    log: Option<Log>,
    /// navd's events since the last log line.
    events: Vec<EventKind>,
    status: watch::Sender<Status>,
    poses: u64,
    dropped_poses: u64,
    max_lean_deg: f64,
}

impl Bot {
    fn new(
        config: Config,
        outbox: mpsc::Sender<(Instant, Vec<u8>)>,
        status: watch::Sender<Status>,
    ) -> anyhow::Result<Bot> {
        let params = PaletteParams::default();
        let closed_loop = ClosedLoop {
            model: params.model,
            law: FeedbackLaw::lqr(&params.model, &params.lqr).context("the balancing law")?,
            sim_step: params.plant.sim_step,
            torque_limit: params.plant.torque_limit,
        };
        let [x, y] = config.start;
        let mut sim = SimExecutor::new(closed_loop, Ballbot::upright(&params.model, &[x, y, 0.0, 0.0]));
        for d in &config.disturbances {
            sim.disturbances.add(*d);
        }
        let log = config.log.as_deref().map(Log::create).transpose()?;
        Ok(Bot {
            sensor: Sensor::new(config.noise)?,
            config,
            sim,
            outbox,
            log,
            events: Vec::new(),
            status,
            poses: 0,
            dropped_poses: 0,
            max_lean_deg: 0.0,
        })
    }

    fn done(&self) -> bool {
        self.config.duration.is_some_and(|d| self.sim.time() >= d - 1e-9)
    }

    /// Take a switch at the current simulated time.
    fn on_switch(&mut self, sample: &Sample) {
        let switch: PolicySwitch = match decode(&sample.payload().to_bytes()) {
            Ok(s) => s,
            Err(e) => return tracing::warn!(code = %e.code, message = e.message, "bad switch dropped"),
        };
        if switch.robot != self.config.robot {
            return tracing::warn!(robot = %switch.robot, "a switch for another robot dropped");
        }
        let now = self.sim.time();
        self.sim.executor.accept_switch(&switch, now);
        tracing::debug!(switch = %switch.switch, policy = switch.policy, start = ?switch.start, "switch");
        let received = Received {
            switch: switch.switch,
            task: switch.task,
            policy: switch.policy,
            start: switch.start,
            at: now,
        };
        self.status.send_modify(|s| {
            s.switches += 1;
            s.first_switch.get_or_insert_with(|| received.clone());
            s.last_switch = Some(received);
        });
    }

    /// Note navd's event for the log; balance in place when navd finds no
    /// policy for the state.
    fn on_event(&mut self, sample: &Sample) {
        let Ok(Event { kind, .. }) = decode(&sample.payload().to_bytes()) else {
            return;
        };
        if let EventKind::Balancing { .. } = kind {
            tracing::info!("navd has no policy for the state: balancing in place");
            self.sim.executor.balance();
        }
        if self.log.is_some() {
            self.events.push(kind);
        }
    }

    /// Publish the pose, log and show the state of the current period.
    fn report(&mut self) -> anyhow::Result<()> {
        let t = self.sim.time();
        let state = self.sim.state();
        let lean = self.sim.robot.lean();
        let measured = self.sensor.measure(state);
        let pose = self.sim.executor.pose(t, measured, lean);
        let bytes = encode(&pose).map_err(|e| anyhow::anyhow!("encoding a pose: {e}"))?;
        if self
            .outbox
            .try_send((Instant::now() + self.config.latency, bytes))
            .is_err()
        {
            self.dropped_poses += 1;
        }
        self.poses += 1;
        self.max_lean_deg = self.max_lean_deg.max(lean[0].hypot(lean[1]).to_degrees());
        // Taken with or without a log: the executor keeps them until then.
        let junctions = self.sim.executor.take_junctions();
        if let Some(log) = &mut self.log {
            let r = self.sim.reference();
            let running = self.sim.executor.running(t);
            log.write(&LogLine {
                t,
                state,
                reference: [r[0].pos, r[1].pos, r[0].vel, r[1].vel],
                reference_acc: [r[0].acc, r[1].acc],
                switch: running.map(|(id, ..)| id),
                policy: running.map(|(.., plan)| plan.policy().to_owned()),
                lean,
                torque: self.sim.control().torque,
                held: self.sim.held(),
                junctions,
                events: std::mem::take(&mut self.events),
            })?;
        }
        self.status.send_modify(|s| {
            s.time = t;
            s.state = state;
        });
        Ok(())
    }

    fn summary(&self) -> Summary {
        Summary {
            robot: self.config.robot.clone(),
            time: self.sim.time(),
            poses: self.poses,
            dropped_poses: self.dropped_poses,
            switches: self.status.borrow().switches,
            state: self.sim.state(),
            max_lean_deg: self.max_lean_deg,
        }
    }
}
