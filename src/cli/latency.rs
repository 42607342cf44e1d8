//! `navd latency`: pose → switch latency through Zenoh on loopback, beside
//! raw Zenoh ping-pongs measured in the same run, interleaved with it.
//!
//! Three round trips, one process, one tokio runtime, TCP on `127.0.0.1`
//! with multicast scouting off and explicit endpoints (the Zenoh
//! configuration of [`ServiceConfig::zenoh_config`], reused):
//!
//! 1. **Raw ping-pong, 64 B**: two peer sessions. The "pong" side echoes
//!    each ping from its subscriber's callback, as Zenoh's `z_pong` does
//!    (and as navd answers a pose), reliably and express as navd sends a
//!    switch; the ping side times the round trip from its put to the echo's
//!    arrival.
//! 2. **navd pose → switch**: navd's service ([`service::run`]) runs
//!    in-process on its own session with a fresh key prefix and ports; this
//!    side plays the executor on another session, with the executor's own
//!    bookkeeping ([`Executor`] of [`SwitchPlan`]s) but no physics. After a
//!    point goal is submitted, each measured pose reports the switch navd last
//!    started (one pose period into it) but a state far from its reference:
//!    at rest, alternately at (1.0, 1.5) and (1.5, 1.0) on the lab map, each
//!    inside some start domain. The supervisor sees a domain exit and
//!    re-captures with a `start: now` switch; the time from the pose's put to
//!    that switch's arrival is one sample. It covers a pose's trip to navd,
//!    decoding, the supervisor, splicing the switch, and the switch's trip
//!    back.
//! 3. **Raw ping-pong, navd-sized**: as 1, but a pose-sized ping answered
//!    with a pong the size of the median re-capture switch (a self-contained
//!    switch carries its policy's whole reference and funnel: about 24 KB),
//!    so that moving the bytes is told apart from navd's own work.
//!
//! 4. **navd obstacle → switch**: the robot is captured afresh at rest at
//!    the first of the two states (rounds of 2, not timed), then this side,
//!    as an obstacle source, puts a 0.1 m person on the first point of the
//!    way (the running policy's reference, then the one sent ahead) 0.6 m
//!    clear of the robot and 0.9 m of the goal: the way is blocked, so
//!    navd re-routes the robot and sends the new way's switches; the time from the update's put to the first newer switch's
//!    arrival is one sample. It covers the update's trip and decoding, finding the nodes
//!    it blocks, repairing the goal's tree, the supervisor and the switch's
//!    trip back. The person then goes (an empty list) and the round waits
//!    for what that brings.
//! 5. With `--sources N`: **navd pose → switch under obstacle load**, as 2
//!    while N other sources each put a person walking in a far corner of
//!    the map at 10 Hz (staggered), so that navd plans around obstacles
//!    all along; they go quiet (empty lists) between these blocks. The p99
//!    ratio to 2, measured in the same run, is the load's cost.
//!
//! navd's added latency is `pose_to_switch − raw_navd_sized` (what navd
//! adds to Zenoh moving the same messages), reported with
//! `pose_to_switch − raw_64_b` beside it, at p50 and p99.
//!
//! Fairness, since the figures are tens of microseconds on a noisy machine:
//! the kinds run in alternating blocks of [`BLOCK`] rounds, so drift in the
//! machine's load reaches all kinds alike; every arrival is timed in the
//! subscriber's callback, before any queue or decoding; and every round is
//! followed by the same pause (`--gap-ms`), in which navd's trailing messages
//! (the switch sent ahead, events) arrive and are taken, so that each round
//! measures one isolated re-capture, as after a push, not a queue behind
//! the last one. navd shares the CPU with the measuring side (in-process),
//! as a robot's executor would not.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use gracenav_link::query;
use gracenav_proto::{
    decode, encode, Keys, Obstacle, ObstacleId, ObstacleShape, ObstacleUpdate, PolicySwitch, Reply, RobotId,
    SourceId, SwitchId, SwitchStart, TaskStatus,
};
use serde::Serialize;
use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use zenoh::bytes::Encoding;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use super::walk::walker_update;
use super::{loopback, loopback_peer};
use crate::executor::{Executor, Plan, SwitchPlan};
use crate::service::config::ZenohConfig;
use crate::service::{self, ServiceConfig};

/// Round trips before measuring, of each kind.
const WARMUP: usize = 100;
/// Rounds of one kind in a row before the next kind's turn.
const BLOCK: usize = 25;
/// The robot this side plays.
const ROBOT: &str = "lat1";
/// The small ping payload size (bytes).
const PING_BYTES: usize = 64;
/// How long one round trip may take before the run is called failed.
const ROUND_TRIP_TIMEOUT: Duration = Duration::from_secs(2);
/// The point goal of the task: the lab's far corner, so that the way from
/// either state below is long enough for an obstacle round's person to
/// stand on it clear of both the robot and the goal.
const GOAL: [f64; 2] = [3.0, 3.0];
/// Where the robot stands before the task starts.
const START: [f64; 2] = [0.5, 1.0];
/// The two states the measured poses alternate between: at rest, each in
/// some start domain of the lab tree, each far outside the other's funnel.
const AWAY: [[f64; 4]; 2] = [[0.5, 0.5, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]];
/// An obstacle round's person stands on the way at least this far from
/// the robot (m), leaving room to go around it ...
const CLEAR_OF_ROBOT: f64 = 0.6;
/// ... and this far from the goal (m), which it would otherwise block.
const CLEAR_OF_GOAL: f64 = 0.9;
/// The obstacle's radius (m): a person seen from above, small enough to
/// leave the robot a way round.
const PERSON: f64 = 0.1;
/// How long an obstacle round waits for navd's answer before calling the
/// round unanswered (navd found nothing to change).
const OBSTACLE_WAIT: Duration = Duration::from_millis(500);
/// How long a round waits after its obstacle goes, for what that brings.
const SETTLE: Duration = Duration::from_millis(30);
/// How long the load sources run before a block of rounds under load:
/// three of their periods.
const WARM_LOAD: Duration = Duration::from_millis(300);
/// The rate of each load source (Hz), as a person tracker's.
const SOURCE_HZ: f64 = 10.0;
/// Where the load sources' people walk: a corner of the lab, far from the
/// measured states and the goal, `[min, max]` corners (m).
const LOAD_AREA: [[f64; 2]; 2] = [[2.9, 0.3], [3.2, 0.6]];
/// How fast the load sources' people walk (m/s), and their radius (m).
const LOAD_SPEED: f64 = 0.3;
const LOAD_RADIUS: f64 = 0.2;

/// Arguments of `navd latency`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Measured round trips of each kind, after a warm-up of 100 each.
    #[arg(long, value_name = "N", default_value_t = 1000)]
    samples: usize,
    /// First of seven loopback TCP ports used (P, P+1 for the 64 B
    /// ping-pong; P+2 for navd, P+3 for the executor side; P+4, P+5 for
    /// the navd-sized ping-pong; P+6 for the load sources).
    #[arg(long, value_name = "P", default_value_t = 7470)]
    port: u16,
    /// The map navd plans on.
    #[arg(long, value_name = "FILE", default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab.yaml"))]
    map: PathBuf,
    /// The palette file (default: $GRACENAV_CACHE/palette.json or ~/.cache/gracenav/palette.json).
    #[arg(long, value_name = "FILE")]
    cache: Option<PathBuf>,
    /// The pause after every round (ms).
    #[arg(long, value_name = "MS", default_value_t = 2.0)]
    gap_ms: f64,
    /// Obstacle sources putting people at 10 Hz each during the
    /// under-load blocks (0: no such blocks).
    #[arg(long, value_name = "N", default_value_t = 20)]
    sources: usize,
}

/// p50 and p99 of one set of round trips (µs).
#[derive(Debug, Clone, Copy, Serialize)]
struct Percentiles {
    p50: f64,
    p99: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `v` (µs); `v` must not be empty.
    fn of(mut v: Vec<f64>) -> Percentiles {
        v.sort_by(f64::total_cmp);
        // To 0.1 µs: finer is noise.
        let at = |p: f64| (v[((v.len() - 1) as f64 * p).round() as usize] * 10.0).round() / 10.0;
        Percentiles {
            p50: at(0.50),
            p99: at(0.99),
        }
    }

    /// `self − base`, per percentile.
    fn minus(self, base: Percentiles) -> Percentiles {
        let r = |x: f64| (x * 10.0).round() / 10.0;
        Percentiles {
            p50: r(self.p50 - base.p50),
            p99: r(self.p99 - base.p99),
        }
    }
}

/// Pose → switch latency while obstacle sources publish.
#[derive(Debug, Serialize)]
struct UnderLoad {
    sources: usize,
    /// Updates put by all sources together (per second).
    updates_per_s: f64,
    pose_to_switch_us: Percentiles,
    /// `pose_to_switch_us.p99 / pose_to_switch_us.p99` of the quiet rounds.
    p99_ratio: f64,
}

/// How the run was made.
#[derive(Debug, Serialize)]
struct Method {
    /// Measured round trips of each kind.
    samples: usize,
    warmup: usize,
    /// Rounds of one kind in a row.
    block: usize,
    /// Pause after every round (ms).
    gap_ms: f64,
}

/// Payload sizes (bytes).
#[derive(Debug, Serialize)]
struct Payloads {
    ping: usize,
    pose: usize,
    switch_p50: usize,
    switch_max: usize,
}

/// What `navd latency` reports.
#[derive(Debug, Serialize)]
struct Report {
    /// 64 B ping, 64 B pong.
    raw_64_b_us: Percentiles,
    /// A pose-sized ping answered with a switch-sized pong.
    raw_navd_sized_us: Percentiles,
    pose_to_switch_us: Percentiles,
    /// `pose_to_switch − raw_navd_sized`: what navd adds to Zenoh moving
    /// the same bytes.
    navd_added_us: Percentiles,
    /// `pose_to_switch − raw_64_b`: navd's work plus the cost of a
    /// self-contained switch's size.
    navd_and_size_added_us: Percentiles,
    /// An obstacle update on the running policy's way → the switch navd
    /// sends for it.
    obstacle_to_switch_us: Percentiles,
    /// Obstacle rounds navd sent no switch for within 500 ms.
    obstacle_unanswered: usize,
    /// Pose → switch while `sources` sources put obstacles at 10 Hz each.
    under_load: Option<UnderLoad>,
    method: Method,
    payload_bytes: Payloads,
}

/// Run `navd latency` on a multi-thread runtime (zenoh needs one).
pub fn run(args: Args) -> anyhow::Result<()> {
    anyhow::ensure!(args.samples > 0, "--samples must be at least 1");
    anyhow::ensure!(
        args.gap_ms.is_finite() && args.gap_ms >= 0.0,
        "--gap-ms must be a duration, got {}",
        args.gap_ms
    );
    anyhow::ensure!(args.port <= u16::MAX - 6, "--port leaves no room for seven ports");
    // Only what goes wrong: navd's own lines would break up the table.
    super::serve::init_logging_at("warn");
    let report = super::serve::runtime()?.block_on(measure(&args))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

/// The round trips, warmed up, then measured in alternating blocks.
async fn measure(args: &Args) -> anyhow::Result<Report> {
    let prefix = format!("gracenav-latency-{}", std::process::id());
    let mut navd = NavdSide::start(&prefix, args)
        .await
        .context("navd pose → switch")?;
    let mut warm_sizes = Vec::with_capacity(WARMUP);
    for _ in 0..WARMUP {
        warm_sizes.push(navd.round().await?.1);
    }
    for _ in 0..BLOCK {
        navd.obstacle_round().await?;
    }
    let switch_size = median(warm_sizes);
    let mut small = PingPong::open(&prefix, "small", args.port, PING_BYTES, PING_BYTES, gap(args))
        .await
        .context("raw 64 B ping-pong")?;
    let mut sized = PingPong::open(
        &prefix,
        "sized",
        args.port + 4,
        navd.pose_bytes,
        switch_size,
        gap(args),
    )
    .await
    .context("raw navd-sized ping-pong")?;
    for _ in 0..WARMUP {
        small.round().await?;
        sized.round().await?;
    }
    let mut load = if args.sources > 0 {
        Some(Load::start(&prefix, args.port + 6, args.port + 2, args.sources).await?)
    } else {
        None
    };

    let n = args.samples;
    let (mut raw_64, mut raw_sized) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let (mut navd_us, mut sizes) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let (mut obstacle_us, mut unanswered) = (Vec::with_capacity(n), 0);
    let mut loaded_us = Vec::with_capacity(n);
    while navd_us.len() < n {
        let k = BLOCK.min(n - navd_us.len());
        for _ in 0..k {
            raw_64.push(small.round().await?);
        }
        for _ in 0..k {
            let (us, size) = navd.round().await?;
            navd_us.push(us);
            sizes.push(size);
        }
        for _ in 0..k {
            raw_sized.push(sized.round().await?);
        }
        for _ in 0..k {
            match navd.obstacle_round().await? {
                Some(us) => obstacle_us.push(us),
                None => unanswered += 1,
            }
        }
        if let Some(load) = &mut load {
            load.set(true).await?;
            for _ in 0..k {
                loaded_us.push(navd.round().await?.0);
            }
            load.set(false).await?;
        }
    }
    small.close().await?;
    sized.close().await?;
    let updates_per_s = match load {
        Some(load) => load.stop().await?,
        None => 0.0,
    };
    let pose_bytes = navd.pose_bytes;
    navd.stop().await?;
    anyhow::ensure!(
        !obstacle_us.is_empty(),
        "navd answered none of {unanswered} obstacle rounds with a switch"
    );

    let switch_max = sizes.iter().copied().max().unwrap_or(0);
    let (raw_64, raw_sized, navd_us) = (
        Percentiles::of(raw_64),
        Percentiles::of(raw_sized),
        Percentiles::of(navd_us),
    );
    let under_load = (!loaded_us.is_empty()).then(|| {
        let loaded = Percentiles::of(loaded_us);
        UnderLoad {
            sources: args.sources,
            updates_per_s: (updates_per_s * 10.0).round() / 10.0,
            pose_to_switch_us: loaded,
            p99_ratio: (loaded.p99 / navd_us.p99 * 100.0).round() / 100.0,
        }
    });
    Ok(Report {
        raw_64_b_us: raw_64,
        raw_navd_sized_us: raw_sized,
        pose_to_switch_us: navd_us,
        navd_added_us: navd_us.minus(raw_sized),
        navd_and_size_added_us: navd_us.minus(raw_64),
        obstacle_to_switch_us: Percentiles::of(obstacle_us),
        obstacle_unanswered: unanswered,
        under_load,
        method: Method {
            samples: n,
            warmup: WARMUP,
            block: BLOCK,
            gap_ms: args.gap_ms,
        },
        payload_bytes: Payloads {
            ping: PING_BYTES,
            pose: pose_bytes,
            switch_p50: median(sizes),
            switch_max,
        },
    })
}

fn gap(args: &Args) -> Duration {
    Duration::from_secs_f64(args.gap_ms / 1e3)
}

/// Sleep `gap`, or not at all: a zero gap keeps the threads hot.
async fn pause(gap: Duration) {
    if !gap.is_zero() {
        tokio::time::sleep(gap).await;
    }
}

fn median(mut v: Vec<usize>) -> usize {
    v.sort_unstable();
    v.get(v.len() / 2).copied().unwrap_or(0)
}

fn print_table(r: &Report) {
    let sizes = format!("{} → {}", r.payload_bytes.pose, r.payload_bytes.switch_p50);
    println!("round trip on tcp/127.0.0.1          p50 (µs)   p99 (µs)   payload (B)");
    let row = |what: &str, p: Percentiles, bytes: &str| {
        println!("{what:<34} {:>10.1} {:>10.1}   {bytes}", p.p50, p.p99)
    };
    row("raw zenoh ping-pong, 64 B", r.raw_64_b_us, "64 → 64");
    row("raw zenoh ping-pong, navd-sized", r.raw_navd_sized_us, &sizes);
    row("navd pose → re-capture switch", r.pose_to_switch_us, &sizes);
    row("navd added (vs navd-sized)", r.navd_added_us, "");
    row("navd + switch size (vs 64 B)", r.navd_and_size_added_us, "");
    row("navd obstacle → switch", r.obstacle_to_switch_us, "");
    if let Some(load) = &r.under_load {
        let what = format!("pose → switch, {} sources at 10 Hz", load.sources);
        row(&what, load.pose_to_switch_us, "");
        println!(
            "(under load: {:.0} obstacle updates/s; p99 {:.2}× the quiet rounds')",
            load.updates_per_s, load.p99_ratio
        );
    }
    if r.obstacle_unanswered > 0 {
        println!(
            "({} obstacle rounds got no switch within 500 ms)",
            r.obstacle_unanswered
        );
    }
    println!(
        "({} round trips of each kind after {} warm-up, interleaved in blocks of {}, {} ms apart; largest switch {} B)",
        r.method.samples, r.method.warmup, r.method.block, r.method.gap_ms, r.payload_bytes.switch_max
    );
}

fn z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!(e)
}

async fn open(config: zenoh::Config) -> anyhow::Result<Session> {
    zenoh::open(config)
        .await
        .map_err(z)
        .context("opening a zenoh session")
}

/// The samples on one key, each with the instant it arrived, stamped in the
/// subscriber's callback: before any queue, task wake-up or decoding.
struct Arrivals {
    _subscriber: Subscriber<()>,
    rx: UnboundedReceiver<(Instant, Sample)>,
}

impl Arrivals {
    async fn declare(session: &Session, key: String) -> anyhow::Result<Arrivals> {
        let (tx, rx) = unbounded_channel();
        let subscriber = session
            .declare_subscriber(key)
            .callback(move |sample| {
                let _ = tx.send((Instant::now(), sample));
            })
            .await
            .map_err(z)?;
        Ok(Arrivals {
            _subscriber: subscriber,
            rx,
        })
    }

    /// The next sample, or an error saying what did not come in time.
    async fn next(&mut self, what: impl FnOnce() -> String) -> anyhow::Result<(Instant, Sample)> {
        tokio::time::timeout(ROUND_TRIP_TIMEOUT, self.rx.recv())
            .await
            .ok()
            .flatten()
            .with_context(|| format!("{} within {ROUND_TRIP_TIMEOUT:?}", what()))
    }

    /// A sample already here, if any.
    fn try_next(&mut self) -> Option<(Instant, Sample)> {
        self.rx.try_recv().ok()
    }
}

/// A raw ping-pong between two peers on ports `port` and `port + 1`: pings
/// of one size answered with pongs of another (both at least 8 bytes, the
/// sequence number).
struct PingPong {
    ping: Session,
    pong: Session,
    publisher: Publisher<'static>,
    pongs: Arrivals,
    /// The pong side's subscriber, which echoes.
    pings: Subscriber<()>,
    payload: Vec<u8>,
    seq: u64,
    gap: Duration,
}

impl PingPong {
    async fn open(
        prefix: &str,
        name: &str,
        port: u16,
        ping_bytes: usize,
        pong_bytes: usize,
        gap: Duration,
    ) -> anyhow::Result<PingPong> {
        let ping = open(loopback_peer(port, None)?).await?;
        let pong = open(loopback_peer(port + 1, Some(port))?).await?;
        let ping_key = format!("{prefix}/latency/{name}/ping");
        let pong_key = format!("{prefix}/latency/{name}/pong");

        // The pong side echoes in its subscriber's callback, as Zenoh's own
        // z_pong does and as navd answers a pose: a put from a callback
        // only queues bytes for the transmit task. Its publisher has the
        // QoS of navd's switch publisher, so that the two move alike.
        let echo = pong
            .declare_publisher(pong_key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .await
            .map_err(z)?;
        let pong_bytes = pong_bytes.max(8);
        let pings = pong
            .declare_subscriber(ping_key.clone())
            .callback(move |sample| {
                let mut reply = vec![0u8; pong_bytes];
                let bytes = sample.payload().to_bytes();
                let n = bytes.len().min(8);
                reply[..n].copy_from_slice(&bytes[..n]);
                if let Err(e) = echo.put(reply).wait() {
                    tracing::warn!(error = %e, "pong not sent");
                }
            })
            .await
            .map_err(z)?;
        let mut pp = PingPong {
            pongs: Arrivals::declare(&ping, pong_key).await?,
            publisher: ping.declare_publisher(ping_key).await.map_err(z)?,
            ping,
            pong,
            pings,
            payload: vec![0u8; ping_bytes.max(8)],
            seq: 0,
            gap,
        };
        pp.until_connected().await?;
        Ok(pp)
    }

    /// Until both sides see each other's subscriptions, pings go nowhere.
    async fn until_connected(&mut self) -> anyhow::Result<()> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            self.ping().await?;
            tokio::time::sleep(Duration::from_millis(100)).await;
            if self.pongs.try_next().is_some() {
                while self.pongs.try_next().is_some() {}
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!("no pong within 10 s: the two loopback peers did not connect");
            }
        }
    }

    async fn ping(&mut self) -> anyhow::Result<Instant> {
        self.seq += 1;
        self.payload[..8].copy_from_slice(&self.seq.to_le_bytes());
        let sent = Instant::now();
        self.publisher.put(self.payload.clone()).await.map_err(z)?;
        Ok(sent)
    }

    /// One round trip (µs), then the quiet pause.
    async fn round(&mut self) -> anyhow::Result<f64> {
        let sent = self.ping().await?;
        let seq = self.seq.to_le_bytes();
        let us = loop {
            let (arrived, sample) = self
                .pongs
                .next(|| format!("no pong for ping {}", self.seq))
                .await?;
            let bytes = sample.payload().to_bytes();
            if bytes.len() >= 8 && bytes[..8] == seq {
                break (arrived - sent).as_secs_f64() * 1e6;
            }
        };
        pause(self.gap).await;
        while self.pongs.try_next().is_some() {}
        Ok(us)
    }

    async fn close(self) -> anyhow::Result<()> {
        drop(self.publisher);
        drop(self.pongs);
        drop(self.pings);
        self.pong.close().await.map_err(z)?;
        self.ping.close().await.map_err(z)
    }
}

/// navd's service in-process, and this side playing its robot's executor.
struct NavdSide {
    session: Session,
    switches: Arrivals,
    pose_key: String,
    stand_in: StandIn,
    /// The last `start: now` switch taken.
    current: SwitchId,
    /// The newest switch taken, of any start.
    latest: SwitchId,
    /// The plan of the last switch sent ahead, since the last `start: now`.
    ahead: Option<SwitchPlan>,
    /// This side's key as an obstacle source.
    obstacle_key: String,
    rounds: usize,
    /// The last pose's size (bytes).
    pose_bytes: usize,
    gap: Duration,
    service: JoinHandle<anyhow::Result<()>>,
    stop: oneshot::Sender<()>,
}

impl NavdSide {
    /// Start navd, make it know the robot, give the robot the lab task and
    /// take its first switch.
    async fn start(prefix: &str, args: &Args) -> anyhow::Result<NavdSide> {
        let (navd_port, own_port) = (args.port + 2, args.port + 3);
        let config = ServiceConfig {
            prefix: prefix.to_owned(),
            map: args.map.clone(),
            palette_cache: args.cache.clone(),
            zenoh: ZenohConfig {
                listen: Some(vec![loopback(navd_port)]),
                connect: Some(vec![loopback(own_port)]),
                ..ZenohConfig::default()
            },
            ..ServiceConfig::default()
        };
        let session = open(loopback_peer(own_port, None)?).await?;
        let (stop, stopped) = oneshot::channel::<()>();
        let mut service = tokio::spawn(service::run(config, async {
            let _ = stopped.await;
        }));
        let keys = Keys::new(prefix)?;
        let serving = gracenav_link::wait_serving(&session, &keys, Duration::from_secs(60), || {
            service.is_finished().then(|| anyhow::anyhow!("its task ended"))
        })
        .await;
        if let Err(e) = serving {
            // The service's own error says why, if it ended with one.
            if service.is_finished() {
                if let Ok(Err(why)) = (&mut service).await {
                    return Err(why.context("navd stopped before serving"));
                }
            }
            return Err(e);
        }
        let robot = RobotId::new(ROBOT)?;
        let mut side = NavdSide {
            switches: Arrivals::declare(&session, keys.switch(&robot)).await?,
            pose_key: keys.pose(&robot),
            session,
            stand_in: StandIn::default(),
            current: SwitchId(0),
            latest: SwitchId(0),
            ahead: None,
            obstacle_key: keys.obstacles(&SourceId::new("latency")?),
            rounds: 0,
            pose_bytes: 0,
            gap: gap(args),
            service,
            stop,
        };
        side.until_known(&keys).await?;
        side.submit(&keys).await?;
        side.current = side.next_now(None).await.context("the task's first switch")?.0;
        Ok(side)
    }

    /// Poses until navd knows the robot (the first ones may go out before
    /// navd's subscription has reached this side).
    async fn until_known(&mut self, keys: &Keys) -> anyhow::Result<()> {
        let robot = RobotId::new(ROBOT)?;
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            self.put_pose([START[0], START[1], 0.0, 0.0]).await?;
            let r = gracenav_link::robot_status(&self.session, keys, &robot).await?;
            if let Some(Reply::Ok(_)) = r {
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!("navd never saw robot {robot}'s poses within 10 s: {r:?}");
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// The task, on the shortest tree: on the fastest, a robot captured at
    /// rest also gets a connector computed, to take it if it is sooner
    /// (milliseconds of verification, off the lock, timed by the connector
    /// benchmarks); this measures navd's pose path, not that planning.
    async fn submit(&self, keys: &Keys) -> anyhow::Result<()> {
        let submit = format!(
            r#"{{"schema":2,"robot":"{ROBOT}","goal":{{"kind":"point","x":{},"y":{}}},"optimality":"shortest"}}"#,
            GOAL[0], GOAL[1]
        );
        let status: Option<Reply<TaskStatus>> = query(
            &self.session,
            &keys.task_submit(),
            submit.into_bytes(),
            Duration::from_secs(10),
        )
        .await?;
        match status {
            Some(Reply::Ok(_)) => Ok(()),
            Some(Reply::Error(e)) => bail!("navd refused the task: {e}"),
            None => bail!("navd did not answer the submit within 10 s"),
        }
    }

    /// Put the next pose, at `state`; when it was put.
    async fn put_pose(&mut self, state: [f64; 4]) -> anyhow::Result<Instant> {
        let bytes = self.stand_in.pose(state)?;
        self.pose_bytes = bytes.len();
        let sent = Instant::now();
        self.session
            .put(&self.pose_key, bytes)
            .encoding(Encoding::APPLICATION_JSON)
            .await
            .map_err(z)?;
        Ok(sent)
    }

    /// One pose far from the running reference → re-capture switch round
    /// trip: its time (µs) and the switch's size, then the quiet pause.
    async fn round(&mut self) -> anyhow::Result<(f64, usize)> {
        let state = AWAY[self.rounds % 2];
        self.rounds += 1;
        let sent = self.put_pose(state).await?;
        let (id, size, arrived) = self
            .next_now(Some(self.current))
            .await
            .with_context(|| format!("round trip {}, pose at {state:?}", self.rounds))?;
        self.current = id;
        pause(self.gap).await;
        while let Some((_, sample)) = self.switches.try_next() {
            self.take(&sample)?;
        }
        Ok(((arrived - sent).as_secs_f64() * 1e6, size))
    }

    /// One obstacle update → switch round trip (µs), `None` if navd sent no
    /// switch within [`OBSTACLE_WAIT`]: the robot captured afresh at rest
    /// at the first of the two states (pose rounds, not timed), a person
    /// put on the way, clear of the robot and the goal, the first newer switch's
    /// arrival timed; then the person goes and the round settles.
    async fn obstacle_round(&mut self) -> anyhow::Result<Option<f64>> {
        // Always from the first state: from the second, the person stands
        // in the goal's way and navd can only hold the robot where it
        // rests, which sends nothing.
        self.round().await?;
        if self.rounds.is_multiple_of(2) {
            self.round().await?;
        }
        // One pose on, still at rest there, reporting the switch just
        // taken, as the robot's next pose would: navd plans the running
        // policy's way from the last pose.
        self.put_pose(AWAY[(self.rounds - 1) % 2]).await?;
        tokio::time::sleep(self.gap.max(Duration::from_millis(2))).await;
        while let Some((_, sample)) = self.switches.try_next() {
            self.take(&sample)?;
        }
        // The first point of the way (the running policy from now, then
        // the one sent ahead) clear of the robot and of the goal.
        let t = self.stand_in.t;
        let (_, elapsed, running) = self
            .stand_in
            .executor
            .running(t)
            .context("no policy runs after a re-capture")?;
        let robot = AWAY[(self.rounds - 1) % 2];
        let far = |p: [f64; 2], q: [f64; 2], d: f64| (p[0] - q[0]).hypot(p[1] - q[1]) >= d;
        let along = |plan: &SwitchPlan, from: f64| {
            let n = ((plan.duration() - from) / 0.1).max(0.0) as usize;
            (0..=n)
                .map(|k| {
                    let r = plan.reference(from + k as f64 * 0.1);
                    [r[0].pos, r[1].pos]
                })
                .collect::<Vec<_>>()
        };
        let mut way = along(running, elapsed);
        if let Some(ahead) = &self.ahead {
            way.extend(along(ahead, 0.0));
        }
        let center = way
            .into_iter()
            .find(|&p| far(p, [robot[0], robot[1]], CLEAR_OF_ROBOT) && far(p, GOAL, CLEAR_OF_GOAL))
            .context("no point of the way is clear of both the robot and the goal")?;
        let update = ObstacleUpdate {
            obstacles: vec![Obstacle {
                id: ObstacleId::new("person")?,
                shape: ObstacleShape::Circle {
                    center,
                    radius: PERSON,
                },
                velocity: [0.0; 2],
                ttl: Some(10.0),
            }],
        };
        let before = self.latest;
        let sent = Instant::now();
        self.put_obstacles(&update).await?;
        let deadline = tokio::time::Instant::now() + OBSTACLE_WAIT;
        let mut answer = None;
        while answer.is_none() {
            let Ok(Some((arrived, sample))) =
                tokio::time::timeout_at(deadline, self.switches.rx.recv()).await
            else {
                break;
            };
            if self.take(&sample)?.0.switch > before {
                answer = Some((arrived - sent).as_secs_f64() * 1e6);
            }
        }
        self.put_obstacles(&ObstacleUpdate::default()).await?;
        tokio::time::sleep(SETTLE).await;
        while let Some((_, sample)) = self.switches.try_next() {
            self.take(&sample)?;
        }
        Ok(answer)
    }

    async fn put_obstacles(&self, update: &ObstacleUpdate) -> anyhow::Result<()> {
        self.session
            .put(&self.obstacle_key, encode(update)?)
            .encoding(Encoding::APPLICATION_JSON)
            .await
            .map_err(z)
    }

    /// Take switches until the `start: now` one newer than `current`: its
    /// id, size and arrival.
    async fn next_now(&mut self, current: Option<SwitchId>) -> anyhow::Result<(SwitchId, usize, Instant)> {
        loop {
            let (arrived, sample) = self
                .switches
                .next(|| format!("no start-now switch after {current:?}"))
                .await?;
            let (s, size) = self.take(&sample)?;
            if s.start == SwitchStart::Now && current.is_none_or(|c| s.switch.0 > c.0) {
                return Ok((s.switch, size, arrived));
            }
        }
    }

    /// Decode a switch and hand it to the executor, as a robot would.
    fn take(&mut self, sample: &Sample) -> anyhow::Result<(PolicySwitch, usize)> {
        let bytes = sample.payload().to_bytes();
        let s: PolicySwitch = decode(&bytes).map_err(|e| anyhow::anyhow!("a switch from navd: {e}"))?;
        self.stand_in.executor.accept_switch(&s, self.stand_in.t);
        self.latest = self.latest.max(s.switch);
        match s.start {
            SwitchStart::After(_) => self.ahead = Some(SwitchPlan::from_switch(&s)),
            SwitchStart::Now => self.ahead = None,
        }
        Ok((s, bytes.len()))
    }

    async fn stop(self) -> anyhow::Result<()> {
        let NavdSide {
            session,
            switches,
            mut service,
            stop,
            ..
        } = self;
        drop(switches);
        let _ = stop.send(());
        match tokio::time::timeout(Duration::from_secs(5), &mut service).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => return Err(e.context("navd's service")),
            Ok(Err(e)) => bail!("navd's service task failed: {e}"),
            Err(_) => service.abort(),
        }
        session.close().await.map_err(z)
    }
}

/// Obstacle sources on a session of their own, each putting one person
/// walking to and fro in [`LOAD_AREA`] at [`SOURCE_HZ`], staggered, while
/// switched on; switched off, each puts an empty list once and goes quiet.
struct Load {
    session: Session,
    on: Arc<AtomicBool>,
    task: JoinHandle<anyhow::Result<()>>,
    /// Updates put so far.
    puts: Arc<AtomicU64>,
    /// How long the sources have been on, and since when if they are.
    on_for: Duration,
    on_since: Option<Instant>,
    keys: Vec<String>,
}

impl Load {
    async fn start(prefix: &str, listen: u16, navd: u16, sources: usize) -> anyhow::Result<Load> {
        let session = open(loopback_peer(listen, Some(navd))?).await?;
        let keys = Keys::new(prefix)?;
        let keys: Vec<String> = (0..sources)
            .map(|k| Ok(keys.obstacles(&SourceId::new(format!("load-{k}"))?)))
            .collect::<anyhow::Result<_>>()?;
        let on = Arc::new(AtomicBool::new(false));
        let puts = Arc::new(AtomicU64::new(0));
        let (publisher, switch, targets, count) = (session.clone(), on.clone(), keys.clone(), puts.clone());
        let person = ObstacleId::new("person")?;
        let task = tokio::spawn(async move {
            let mut tick =
                tokio::time::interval(Duration::from_secs_f64(1.0 / (SOURCE_HZ * targets.len() as f64)));
            let started = Instant::now();
            for turn in 0u64.. {
                tick.tick().await;
                if !switch.load(Ordering::Relaxed) {
                    continue;
                }
                let k = (turn % targets.len() as u64) as usize;
                // Walking along the area's diagonal and back, as `navd
                // walk` walks, each person a share of the way on.
                let [a, b] = LOAD_AREA;
                let round_trip = 2.0 * (b[0] - a[0]).hypot(b[1] - a[1]) / LOAD_SPEED;
                let t = started.elapsed().as_secs_f64() + round_trip * k as f64 / targets.len() as f64;
                let update = walker_update(&person, &LOAD_AREA, LOAD_SPEED, LOAD_RADIUS, t);
                publisher.put(&targets[k], encode(&update)?).await.map_err(z)?;
                count.fetch_add(1, Ordering::Relaxed);
            }
            Ok(())
        });
        Ok(Load {
            session,
            on,
            task,
            puts,
            on_for: Duration::ZERO,
            on_since: None,
            keys,
        })
    }

    /// Switch the sources on or off; off, their people go at once and the
    /// plans they caused settle before the next round.
    async fn set(&mut self, on: bool) -> anyhow::Result<()> {
        self.on.store(on, Ordering::Relaxed);
        if on {
            self.on_since = Some(Instant::now());
            // Every source heard from a few times: the rounds measure the
            // steady load, not the first plans around newcomers.
            tokio::time::sleep(WARM_LOAD).await;
        } else {
            self.on_for += self.on_since.take().map_or(Duration::ZERO, |t| t.elapsed());
            for key in &self.keys {
                self.session
                    .put(key, encode(&ObstacleUpdate::default())?)
                    .await
                    .map_err(z)?;
            }
            tokio::time::sleep(SETTLE).await;
        }
        Ok(())
    }

    /// Stop the sources: the updates they put per second while on.
    async fn stop(self) -> anyhow::Result<f64> {
        self.task.abort();
        match self.task.await {
            Ok(Err(e)) => return Err(e.context("a load source's put")),
            Ok(Ok(())) => {}
            // Aborted, as asked.
            Err(_) => {}
        }
        self.session.close().await.map_err(z)?;
        Ok(self.puts.load(Ordering::Relaxed) as f64 / self.on_for.as_secs_f64().max(1e-9))
    }
}

/// The executor this side plays: it takes navd's switches as a robot would
/// and reports the one it runs, but its state is put wherever the
/// measurement needs it, one pose period (10 ms of its clock) per pose.
#[derive(Default)]
struct StandIn {
    executor: Executor<SwitchPlan>,
    t: f64,
}

impl StandIn {
    /// The next pose's payload, at `state` and upright.
    fn pose(&mut self, state: [f64; 4]) -> anyhow::Result<Vec<u8>> {
        self.t += 0.01;
        encode(&self.executor.pose(self.t, state, [0.0, 0.0])).map_err(|e| anyhow::anyhow!("{e}"))
    }
}
