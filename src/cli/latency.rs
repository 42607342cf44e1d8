//! `navd latency`: pose → switch latency through Zenoh on loopback, beside a
//! raw Zenoh ping-pong measured in the same run on the same machine.
//!
//! Two measurements, one process, one tokio runtime, TCP on `127.0.0.1`
//! with multicast scouting off and explicit endpoints (the Zenoh
//! configuration of [`ServiceConfig::zenoh_config`], reused):
//!
//! 1. **Raw ping-pong** (the baseline): two peer sessions connected over
//!    TCP loopback. A "pong" task receives each 64-byte ping from a
//!    subscriber and republishes it (64 bytes); the ping side times the round trip
//!    from its put to the echo's arrival.
//! 2. **navd pose → switch**: navd's service ([`service::run`]) runs
//!    in-process on its own session with a fresh key prefix and ports; this
//!    side plays the executor on a second session, with the executor's own
//!    bookkeeping ([`Executor`] of [`SwitchPlan`]s) but no physics. After a
//!    point goal is submitted, each measured pose reports the switch navd last
//!    started (one pose period into it) but a state far from its reference: at rest,
//!    alternately at (1.0, 1.5) and (1.5, 1.0) on the lab map, each inside
//!    some start domain. The supervisor sees a domain exit and re-captures
//!    with a `start: now` switch; the time from the pose's put to that
//!    switch's arrival is one sample. It covers a pose's trip to navd,
//!    decoding, the supervisor, building and encoding the switch, and the
//!    switch's trip back (timed on arrival, before this side decodes it).
//!
//! 3. **Raw ping-pong, switch-sized**: as 1, but a pose-sized ping answered
//!    with a pong the size of the median switch just measured, so that moving
//!    the bytes can be told apart from navd's own work.
//!
//! All are round trips over the same kind of link in the same run on the
//! same machine, so navd's added latency is reported as
//! `pose_to_switch − raw_ping_pong` at p50 and at p99 (`navd_added_us`), and
//! `pose_to_switch − raw_switch_sized` beside it. Note the payloads differ: a
//! ping is 64 bytes, while a re-capture switch carries its policy's full
//! reference (hundreds of samples at the default 10 ms period) and its
//! funnel, so it is a JSON document of about a hundred kilobytes; the sizes
//! (`payload_bytes`) are reported beside the timings.
//! navd shares the CPU with the measuring side (in-process), as a robot's
//! executor would not; on a small, noisy machine compare the two figures of
//! one run, not figures across runs.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use gracenav_proto::{
    decode, encode, Keys, PolicySwitch, Reply, RobotId, SwitchId, SwitchStart, TaskList, TaskStatus,
};
use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

use crate::executor::{Executor, SwitchPlan};
use crate::service::{self, query, ServiceConfig};

/// Round trips before measuring, on each side.
const WARMUP: usize = 100;
/// The robot this side plays.
const ROBOT: &str = "lat1";
/// The ping payload size (bytes).
const PING_BYTES: usize = 64;
/// How long one round trip may take before the run is called failed.
const ROUND_TRIP_TIMEOUT: Duration = Duration::from_secs(2);
/// The point goal of the task (the paper's lab goal).
const GOAL: [f64; 2] = [2.0, 2.0];
/// Where the robot stands before the task starts.
const START: [f64; 2] = [0.5, 1.0];
/// The two states the measured poses alternate between: at rest, each in
/// some start domain of the lab tree, each far outside the other's funnel.
const AWAY: [[f64; 4]; 2] = [[1.0, 1.5, 0.0, 0.0], [1.5, 1.0, 0.0, 0.0]];

/// Arguments of `navd latency`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Measured round trips on each side (default: 2000 raw ping-pongs and
    /// 500 pose → switch round trips), after a warm-up of 100 each.
    #[arg(long, value_name = "N")]
    samples: Option<usize>,
    /// First of six loopback TCP ports used (P, P+1 for the ping-pong;
    /// P+2 for navd, P+3 for the executor side; P+4, P+5 for the
    /// switch-sized ping-pong).
    #[arg(long, value_name = "P", default_value_t = 7470)]
    port: u16,
    /// The map navd plans on.
    #[arg(long, value_name = "FILE", default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/maps/lab.yaml"))]
    map: PathBuf,
    /// The palette file (default: $GRACENAV_CACHE/palette.json or ~/.cache/gracenav/palette.json).
    #[arg(long, value_name = "FILE")]
    cache: Option<PathBuf>,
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

/// Measured round trips per side.
#[derive(Debug, Serialize)]
struct Samples {
    raw: usize,
    navd: usize,
    warmup: usize,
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
    raw_ping_pong_us: Percentiles,
    pose_to_switch_us: Percentiles,
    navd_added_us: Percentiles,
    /// A raw round trip shaped like navd's: a pose-sized ping answered with
    /// a switch-sized pong (measured after navd, on ports P+4 and P+5).
    raw_switch_sized_us: Percentiles,
    /// `pose_to_switch − raw_switch_sized`: navd's cost beyond moving the bytes.
    navd_added_beyond_transfer_us: Percentiles,
    samples: Samples,
    payload_bytes: Payloads,
}

/// Run `navd latency` on a multi-thread runtime (zenoh needs one).
pub fn run(args: Args) -> anyhow::Result<()> {
    let raw_n = args.samples.unwrap_or(2000).max(1);
    let navd_n = args.samples.unwrap_or(500).max(1);
    anyhow::ensure!(args.port <= u16::MAX - 5, "--port leaves no room for six ports");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let prefix = format!("gracenav-latency-{}", std::process::id());
    let (raw, (navd, pose_bytes, mut switch_bytes), sized) = runtime.block_on(async {
        let raw = raw_ping_pong(&prefix, args.port, raw_n, PING_BYTES, PING_BYTES)
            .await
            .context("raw ping-pong")?;
        let navd = pose_to_switch(&prefix, &args, navd_n)
            .await
            .context("navd pose → switch")?;
        let mut sizes = navd.2.clone();
        sizes.sort_unstable();
        let sized = raw_ping_pong(&prefix, args.port + 4, navd_n, navd.1, sizes[sizes.len() / 2])
            .await
            .context("raw switch-sized ping-pong")?;
        anyhow::Ok((raw, navd, sized))
    })?;
    switch_bytes.sort_unstable();
    let raw = Percentiles::of(raw);
    let navd = Percentiles::of(navd);
    let sized = Percentiles::of(sized);
    let report = Report {
        raw_ping_pong_us: raw,
        pose_to_switch_us: navd,
        navd_added_us: navd.minus(raw),
        raw_switch_sized_us: sized,
        navd_added_beyond_transfer_us: navd.minus(sized),
        samples: Samples {
            raw: raw_n,
            navd: navd_n,
            warmup: WARMUP,
        },
        payload_bytes: Payloads {
            ping: PING_BYTES,
            pose: pose_bytes,
            switch_p50: switch_bytes[switch_bytes.len() / 2],
            switch_max: switch_bytes.last().copied().unwrap_or(0),
        },
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

fn print_table(r: &Report) {
    println!("round trip on tcp/127.0.0.1        p50 (µs)   p99 (µs)   samples   payload (B)");
    println!(
        "raw zenoh ping-pong              {:>10.1} {:>10.1} {:>9} {:>13}",
        r.raw_ping_pong_us.p50, r.raw_ping_pong_us.p99, r.samples.raw, r.payload_bytes.ping
    );
    println!(
        "navd pose → re-capture switch    {:>10.1} {:>10.1} {:>9} {:>13}",
        r.pose_to_switch_us.p50,
        r.pose_to_switch_us.p99,
        r.samples.navd,
        format!("{} → {}", r.payload_bytes.pose, r.payload_bytes.switch_p50)
    );
    println!(
        "navd added                       {:>10.1} {:>10.1}",
        r.navd_added_us.p50, r.navd_added_us.p99
    );
    println!(
        "raw ping-pong, switch-sized      {:>10.1} {:>10.1} {:>9} {:>13}",
        r.raw_switch_sized_us.p50,
        r.raw_switch_sized_us.p99,
        r.samples.navd,
        format!("{} → {}", r.payload_bytes.pose, r.payload_bytes.switch_p50)
    );
    println!(
        "navd added beyond the transfer   {:>10.1} {:>10.1}",
        r.navd_added_beyond_transfer_us.p50, r.navd_added_beyond_transfer_us.p99
    );
    println!(
        "(same run, same machine; {} warm-up round trips each; largest switch {} B)",
        r.samples.warmup, r.payload_bytes.switch_max
    );
}

/// A loopback peer's Zenoh configuration, built as navd builds its own.
fn peer_config(listen: u16, connect: Option<u16>) -> anyhow::Result<zenoh::Config> {
    ServiceConfig {
        listen: vec![endpoint(listen)],
        connect: connect.map(endpoint).into_iter().collect(),
        ..ServiceConfig::default()
    }
    .zenoh_config()
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

async fn open(config: zenoh::Config) -> anyhow::Result<Session> {
    zenoh::open(config)
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("opening a zenoh session")
}

/// `n` raw round trips (µs) between two peers on ports `port` and `port + 1`:
/// pings of `ping_bytes` answered with pongs of `pong_bytes` (both at least 8,
/// the sequence number).
async fn raw_ping_pong(
    prefix: &str,
    port: u16,
    n: usize,
    ping_bytes: usize,
    pong_bytes: usize,
) -> anyhow::Result<Vec<f64>> {
    let (ping_bytes, pong_bytes) = (ping_bytes.max(8), pong_bytes.max(8));
    let ping = open(peer_config(port, None)?).await?;
    let pong = open(peer_config(port + 1, Some(port))?).await?;
    let ping_key = format!("{prefix}/latency/ping");
    let pong_key = format!("{prefix}/latency/pong");
    let z = |e: zenoh::Error| anyhow::anyhow!(e);

    // The pong side: no network call inside a callback (ZENOH.md), so a task
    // receives and republishes.
    let pings = pong.declare_subscriber(ping_key.clone()).await.map_err(z)?;
    let echo = pong.declare_publisher(pong_key.clone()).await.map_err(z)?;
    let echoer = tokio::spawn(async move {
        let mut reply = vec![0u8; pong_bytes];
        while let Ok(sample) = pings.recv_async().await {
            let bytes = sample.payload().to_bytes();
            let n = bytes.len().min(8);
            reply[..n].copy_from_slice(&bytes[..n]);
            if echo.put(reply.clone()).await.is_err() {
                break;
            }
        }
    });

    let pongs = ping.declare_subscriber(&pong_key).await.map_err(z)?;
    let publisher = ping.declare_publisher(&ping_key).await.map_err(z)?;
    let mut payload = vec![0u8; ping_bytes];
    // Until both sides see each other's subscriptions, pings go nowhere.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut seq: u64 = 0;
    loop {
        seq += 1;
        payload[..8].copy_from_slice(&seq.to_le_bytes());
        publisher.put(payload.clone()).await.map_err(z)?;
        if tokio::time::timeout(Duration::from_millis(100), pongs.recv_async())
            .await
            .is_ok()
        {
            break;
        }
        if Instant::now() > deadline {
            bail!("no pong within 10 s: the two loopback peers did not connect");
        }
    }
    while pongs.try_recv().ok().flatten().is_some() {}

    let mut times = Vec::with_capacity(n);
    for i in 0..WARMUP + n {
        seq += 1;
        payload[..8].copy_from_slice(&seq.to_le_bytes());
        let sent = Instant::now();
        publisher.put(payload.clone()).await.map_err(z)?;
        loop {
            let sample = tokio::time::timeout(ROUND_TRIP_TIMEOUT, pongs.recv_async())
                .await
                .with_context(|| format!("no pong for ping {i} within {ROUND_TRIP_TIMEOUT:?}"))?
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let bytes = sample.payload().to_bytes();
            if bytes.len() >= 8 && bytes[..8] == seq.to_le_bytes() {
                break;
            }
        }
        if i >= WARMUP {
            times.push(sent.elapsed().as_secs_f64() * 1e6);
        }
    }
    drop(publisher);
    drop(pongs);
    pong.close().await.map_err(z)?;
    let _ = echoer.await;
    ping.close().await.map_err(z)?;
    Ok(times)
}

/// Start navd in-process, play the executor, and time `n` pose → re-capture
/// switch round trips (µs). Also returns the pose's size and every measured
/// switch's size (bytes).
async fn pose_to_switch(
    prefix: &str,
    args: &Args,
    n: usize,
) -> anyhow::Result<(Vec<f64>, usize, Vec<usize>)> {
    let (navd_port, own_port) = (args.port + 2, args.port + 3);
    let config = ServiceConfig {
        prefix: prefix.to_owned(),
        map: args.map.clone(),
        palette_cache: args.cache.clone(),
        listen: vec![endpoint(navd_port)],
        connect: vec![endpoint(own_port)],
        ..ServiceConfig::default()
    };
    let session = open(peer_config(own_port, None)?).await?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let mut navd = tokio::spawn(service::run(config, async {
        let _ = stopped.await;
    }));
    let measured = drive(&session, prefix, n, &mut navd).await;
    let _ = stop.send(());
    match tokio::time::timeout(Duration::from_secs(5), &mut navd).await {
        Ok(Ok(Ok(()))) => {}
        Ok(Ok(Err(e))) => return Err(e.context("navd's service")),
        Ok(Err(e)) => bail!("navd's service task failed: {e}"),
        Err(_) => navd.abort(),
    }
    session.close().await.map_err(|e| anyhow::anyhow!(e))?;
    measured
}

/// The executor's side of [`pose_to_switch`] against a running navd.
async fn drive(
    session: &Session,
    prefix: &str,
    n: usize,
    navd: &mut tokio::task::JoinHandle<anyhow::Result<()>>,
) -> anyhow::Result<(Vec<f64>, usize, Vec<usize>)> {
    let keys = Keys::new(prefix)?;
    let robot = RobotId::new(ROBOT)?;
    let z = |e: zenoh::Error| anyhow::anyhow!(e);

    // navd answers a status query once it has loaded and is serving.
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let r: Option<Reply<TaskList>> = query(
            session,
            &keys.task_status(),
            br#"{"schema":1}"#.to_vec(),
            Duration::from_millis(300),
        )
        .await?;
        if r.is_some() {
            break;
        }
        if navd.is_finished() {
            match navd.await {
                Ok(Err(e)) => return Err(e.context("navd stopped before serving")),
                other => bail!("navd stopped before serving: {other:?}"),
            }
        }
        if Instant::now() > deadline {
            bail!("navd did not answer a status query within 60 s");
        }
    }

    let switches = session.declare_subscriber(keys.switch(&robot)).await.map_err(z)?;
    let pose_key = keys.pose(&robot);
    let mut stand_in = StandIn::default();

    // Poses until navd knows the robot, then the task.
    let robot_status = format!(r#"{{"schema":1,"robot":"{ROBOT}"}}"#).into_bytes();
    let at_rest = [START[0], START[1], 0.0, 0.0];
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let bytes = stand_in.pose(at_rest)?;
        session
            .put(&pose_key, bytes)
            .encoding(Encoding::APPLICATION_JSON)
            .await
            .map_err(z)?;
        let r: Option<Reply<TaskList>> = query(
            session,
            &keys.task_status(),
            robot_status.clone(),
            Duration::from_secs(1),
        )
        .await?;
        if let Some(Reply::Ok(_)) = r {
            break;
        }
        if Instant::now() > deadline {
            bail!("navd never saw the robot's poses: {r:?}");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let submit = format!(
        r#"{{"schema":1,"robot":"{ROBOT}","goal":{{"kind":"point","x":{},"y":{}}}}}"#,
        GOAL[0], GOAL[1]
    );
    let status: Option<Reply<TaskStatus>> = query(
        session,
        &keys.task_submit(),
        submit.into_bytes(),
        Duration::from_secs(10),
    )
    .await?;
    match status {
        Some(Reply::Ok(_)) => {}
        Some(Reply::Error(e)) => bail!("navd refused the task: {e}"),
        None => bail!("navd did not answer the submit within 10 s"),
    }

    let (mut current, _, _) = stand_in
        .next_now(&switches, None)
        .await
        .context("the task's first switch")?;

    let mut times = Vec::with_capacity(n);
    let mut sizes = Vec::with_capacity(n);
    let mut pose_bytes = 0;
    for i in 0..WARMUP + n {
        let bytes = stand_in.pose(AWAY[i % 2])?;
        pose_bytes = bytes.len();
        let sent = Instant::now();
        session
            .put(&pose_key, bytes)
            .encoding(Encoding::APPLICATION_JSON)
            .await
            .map_err(z)?;
        let (id, size, arrived) = stand_in
            .next_now(&switches, Some(current))
            .await
            .with_context(|| format!("round trip {i}, pose at {:?}", AWAY[i % 2]))?;
        if i >= WARMUP {
            times.push((arrived - sent).as_secs_f64() * 1e6);
            sizes.push(size);
        }
        current = id;
    }
    Ok((times, pose_bytes, sizes))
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

    /// Wait for the `start: now` switch newer than `current`, taking every
    /// switch on the way: its id, size and arrival (taken before decoding,
    /// which is the executor's cost, not navd's).
    async fn next_now(
        &mut self,
        switches: &Subscriber<FifoChannelHandler<Sample>>,
        current: Option<SwitchId>,
    ) -> anyhow::Result<(SwitchId, usize, Instant)> {
        loop {
            let sample = tokio::time::timeout(ROUND_TRIP_TIMEOUT, switches.recv_async())
                .await
                .with_context(|| {
                    format!("no start-now switch after {current:?} within {ROUND_TRIP_TIMEOUT:?}")
                })?
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let arrived = Instant::now();
            let bytes = sample.payload().to_bytes();
            let s: PolicySwitch = decode(&bytes).map_err(|e| anyhow::anyhow!("a switch from navd: {e}"))?;
            self.executor.accept_switch(&s, self.t);
            if s.start == SwitchStart::Now && current.is_none_or(|c| s.switch.0 > c.0) {
                return Ok((s.switch, bytes.len(), arrived));
            }
        }
    }
}
