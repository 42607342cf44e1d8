//! `navd demo`: the paper's experiments (DESIGN §7) end to end on the
//! embedded default deployment, as a user would run them.
//!
//! One process holds what a site would spread over several: navd
//! ([`service::run`]) on a Zenoh peer listening on `tcp/127.0.0.1:7447`
//! (multicast scouting off), and simulated robots ([`crate::simbot`]) on a
//! second peer that connects to it over loopback TCP, so every message
//! crosses Zenoh as it would between machines. Two scenarios run in turn:
//!
//! 1. point to point on the lab map (two obstacles): four robots at once,
//!    from four seeded random servable starts (`--seed`, printed; standable
//!    and in the goal's component, [`Standable::sample_pairs_to`]) to the
//!    goal (2, 2) (Fig. 5);
//! 2. toward (2, 2) from (0.5, 1.0), dragged sideways mid-run as in the
//!    paper's Fig. 7, so that navd re-captures the robot;
//! 3. surveillance: a map put replaces the map with lab_patrol (one
//!    obstacle), and a second robot patrols four moving goals around it once.
//!
//! Progress (the seed and the starts too) goes to stderr; the summary to stdout (a table, or JSON with
//! `--json`); the figures, the robots' logs and `demo.mcap` into `--out`.
//! `demo.mcap` is what `navd record` would have written beside the run: a
//! recorder on the robots' session subscribed to every key of the demo's
//! navd, so it holds every pose, switch and event of every scenario as it
//! crossed Zenoh, and each map navd planned on.

mod figures;
pub(crate) mod scenario;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use gracenav_link::{navd_shows, query, session_config, watch_navd, Mode};
use gracenav_proto::{encode, Goal, Keys, Loops, MapFile, MapName, MapVersion, MovingGoal, Reply};
use tracing_subscriber::EnvFilter;
use zenoh::Session;

use super::loopback;
use crate::library::LibraryParams;
use crate::map::standable::{self, Standable};
use crate::map::Map;
use crate::record::Playback;
use crate::service::config::ZenohConfig;
use crate::service::{self, ServiceConfig};
use crate::sim::{Disturbance, Drag};

use scenario::{Outcome, Scenario};

pub(crate) const LAB: &str = include_str!("../../../maps/lab.yaml");
const LAB_PATROL: &str = include_str!("../../../maps/lab_patrol.yaml");

/// The surveillance experiment's goal on lab_patrol (DESIGN §7), `loops`
/// times: the ends of the four cruises of a 2 m square around the box,
/// counter-clockwise, each a moving goal at a trim state of the library's
/// half-grid, which the patrol keeps to.
pub fn surveillance_patrol(loops: Loops) -> Goal {
    const CRUISE_ENDS: [[f64; 4]; 4] = [
        [2.25, 0.75, 0.5, 0.0],
        [2.75, 2.25, 0.0, 0.5],
        [1.25, 2.75, -0.5, 0.0],
        [0.75, 1.25, 0.0, -0.5],
    ];
    Goal::Patrol {
        goals: CRUISE_ENDS.map(MovingGoal::from).to_vec(),
        loops,
    }
}

/// Arguments of `navd demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Folder for the figures and the robots' logs.
    #[arg(long, value_name = "DIR", default_value = "demo-out")]
    out: PathBuf,
    /// navd's loopback TCP port; the robots' peer listens on the next one.
    #[arg(long, value_name = "P", default_value_t = 7447)]
    port: u16,
    /// The palette file (default: $GRACENAV_CACHE/palette.json or ~/.cache/gracenav/palette.json).
    #[arg(long, value_name = "FILE")]
    cache: Option<PathBuf>,
    /// The seed of the point-to-point starts (printed, to replay a run).
    #[arg(long, value_name = "S", default_value_t = 1)]
    seed: u64,
}

/// What `navd demo` and `navd baselines` start with: logs on stderr at
/// `warn` (or as `RUST_LOG` says), the output folder `out`, and the
/// multi-thread runtime zenoh needs.
pub(crate) fn prepare(out: &Path) -> anyhow::Result<tokio::runtime::Runtime> {
    tracing_subscriber::fmt()
        .with_env_filter(EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("warn")))
        .with_writer(std::io::stderr)
        .init();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")
}

/// Run `navd demo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let runtime = prepare(&args.out)?;
    let lab = Map::from_shapes_yaml("lab.yaml", LAB)?;
    let starts = point_to_point(&lab, args.seed)?;
    let recording = args.out.join(RECORDING);
    let (outcomes, recorded) = runtime.block_on(demo(&args, &lab, &starts, &recording))?;
    let figures = figures::write(&outcomes, &args.out)?;
    let bytes = std::fs::metadata(&recording).map(|m| m.len()).unwrap_or(0);
    if args.json {
        let scenarios: Vec<&Outcome> = outcomes.iter().map(|(o, _)| o).collect();
        let starts: Vec<_> = starts
            .iter()
            .map(|s| serde_json::json!({ "scenario": s.name, "robot": s.robot, "start": s.start }))
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "seed": args.seed,
                "point_to_point_starts": starts,
                "scenarios": scenarios,
                "recording": {
                    "file": recording,
                    "bytes": bytes,
                    "messages": recorded.messages,
                    "channels": recorded.channels,
                },
            }))?
        );
    } else {
        print_table(&outcomes);
        println!("\n{}", starts_line(&starts, args.seed));
        println!("\nfigures and logs in {}:", args.out.display());
        for f in figures {
            println!("  {}", f.display());
        }
        println!(
            "  {} ({} messages on {} channels, {bytes} bytes: open it in Foxglove, or navd replay it)",
            recording.display(),
            recorded.messages,
            recorded.channels
        );
    }
    if outcomes.iter().any(|(o, _)| !o.reached) {
        bail!("a scenario did not reach its goal; see the summary");
    }
    Ok(())
}

/// The recording of every scenario's messages, in `--out`.
const RECORDING: &str = "demo.mcap";

/// What the demo's recording holds, read back from the file.
struct Recorded {
    messages: usize,
    channels: usize,
}

impl Recorded {
    fn read(recording: &Path) -> anyhow::Result<Recorded> {
        let playback = Playback::open(recording)?;
        let mut channels = std::collections::BTreeSet::new();
        let mut messages = 0;
        for m in playback.messages() {
            channels.insert(m?.channel.id);
            messages += 1;
        }
        Ok(Recorded {
            messages,
            channels: channels.len(),
        })
    }
}

/// Run the scenarios, recorded into `recording` by navd itself (`navd
/// serve --record`, so the trees are drawn too); their outcomes and what
/// the recording holds.
async fn demo(
    args: &Args,
    lab: &Map,
    starts: &[Scenario],
    recording: &Path,
) -> anyhow::Result<(Vec<(Outcome, Map)>, Recorded)> {
    let lab_path = args.out.join("lab.yaml");
    std::fs::write(&lab_path, LAB)?;
    let config = ServiceConfig {
        map: lab_path,
        palette_cache: args.cache.clone(),
        record: Some(recording.to_path_buf()),
        ..ServiceConfig::default()
    };
    eprintln!(
        "starting navd on tcp/127.0.0.1:{} (the palette is built and cached on the first run: a few seconds)",
        args.port
    );
    let deployment = Deployment::start("demo", config, args.port).await?;
    let (session, keys) = (&deployment.session, &deployment.keys);

    let mut outcomes = Vec::new();
    eprintln!("{}", starts_line(starts, args.seed));
    let runs = starts
        .iter()
        .map(|s| scenario::run(session, keys, lab, s, &args.out));
    for outcome in futures::future::join_all(runs).await {
        outcomes.push((outcome?, lab.clone()));
    }
    outcomes.push((
        scenario::run(session, keys, lab, &drag(), &args.out).await?,
        lab.clone(),
    ));
    outcomes.push((
        scenario::run(session, keys, lab, &crossing(), &args.out).await?,
        lab.clone(),
    ));
    put_map(session, keys, "lab_patrol", LAB_PATROL).await?;
    let patrol_map = Map::from_shapes_yaml("lab_patrol.yaml", LAB_PATROL)?;
    outcomes.push((
        scenario::run(session, keys, &patrol_map, &surveillance(), &args.out).await?,
        patrol_map,
    ));

    deployment.stop().await?;
    Ok((outcomes, Recorded::read(recording)?))
}

/// navd ([`service::run`]) in this process on a Zenoh peer listening on
/// `tcp/127.0.0.1:{port}`, and the robots' Zenoh peer listening on the next
/// port and connected to it: every message crosses loopback TCP.
pub(crate) struct Deployment {
    /// The robots' session.
    pub session: Session,
    /// navd's keys.
    pub keys: Keys,
    stop: tokio::sync::oneshot::Sender<()>,
    navd: tokio::task::JoinHandle<anyhow::Result<()>>,
}

impl Deployment {
    /// Start navd with `config` under a prefix of its own (`gracenav-{name}-{pid}`)
    /// on `port`, and wait until it serves.
    pub async fn start(name: &str, config: ServiceConfig, port: u16) -> anyhow::Result<Deployment> {
        let prefix = format!("gracenav-{name}-{}", std::process::id());
        let keys = Keys::new(&prefix)?;
        let navd_endpoint = loopback(port);
        let config = ServiceConfig {
            prefix,
            zenoh: ZenohConfig {
                listen: Some(vec![navd_endpoint.clone()]),
                ..config.zenoh
            },
            ..config
        };
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let navd = tokio::spawn(service::run(config, async {
            let _ = stopped.await;
        }));
        let robots = loopback(port + 1);
        let session = zenoh::open(session_config(
            Mode::Peer,
            &[robots],
            std::slice::from_ref(&navd_endpoint),
        )?)
        .await
        .map_err(|e| anyhow::anyhow!(e))
        .context("opening the robots' Zenoh session")?;
        wait_for_navd(&session, &keys, &navd, &navd_endpoint).await?;
        Ok(Deployment {
            session,
            keys,
            stop,
            navd,
        })
    }

    /// Stop navd and wait for it.
    pub async fn stop(self) -> anyhow::Result<()> {
        let _ = self.stop.send(());
        self.navd.await.context("navd panicked")?
    }
}

/// The point-to-point experiment's goal on the lab (DESIGN §7).
const POINT_TO_POINT_GOAL: [f64; 2] = [2.0, 2.0];

/// How far from the goal a point-to-point start is at least (m).
const MIN_START_DISTANCE: f64 = 1.0;
/// Starts drawn, of which the first four that far from the goal are taken.
const DRAWN_STARTS: usize = 64;

/// The point-to-point scenarios and their robots, one start each.
const POINT_TO_POINT: [(&str, &str); 4] = [
    ("point_to_point_a", "bb1"),
    ("point_to_point_b", "bb2"),
    ("point_to_point_c", "bb3"),
    ("point_to_point_d", "bb4"),
];

/// The point-to-point experiment of DESIGN §7 on `lab` (goal (2, 2), two
/// obstacles): four robots at once, from four seeded random servable starts
/// (standable for navd's robot and in the goal's component, drawn as `navd
/// coverage` draws its pairs, [`Standable::sample_pairs_to`]) a metre or
/// more from the goal.
fn point_to_point(lab: &Map, seed: u64) -> anyhow::Result<Vec<Scenario>> {
    let standable = Standable::new(lab, LibraryParams::default().robot_radius, standable::MARGIN);
    // Starts a metre or more from the goal, so that each run moves.
    let [x, y] = POINT_TO_POINT_GOAL;
    let pairs: Vec<_> = standable
        .sample_pairs_to(lab, POINT_TO_POINT_GOAL, DRAWN_STARTS, seed)
        .into_iter()
        .filter(|(s, _)| (s[0] - x).hypot(s[1] - y) >= MIN_START_DISTANCE)
        .take(POINT_TO_POINT.len())
        .collect();
    if pairs.len() < POINT_TO_POINT.len() {
        bail!(
            "only {} servable starts to {:?} drawn on {} (seed {seed})",
            pairs.len(),
            POINT_TO_POINT_GOAL,
            lab.name()
        );
    }
    Ok(POINT_TO_POINT
        .iter()
        .zip(pairs)
        .map(|(&(name, robot), (start, _))| Scenario {
            name,
            robot,
            start,
            goal: Goal::Point { x, y },
            disturbances: Vec::new(),
            limit: Duration::from_secs(60),
            end_when_stranded: false,
            walker: None,
        })
        .collect())
}

/// One line naming the seed and the point-to-point starts, to replay a run.
fn starts_line(starts: &[Scenario], seed: u64) -> String {
    let starts: Vec<String> = starts
        .iter()
        .map(|s| format!("{} ({:.3}, {:.3})", s.robot, s.start[0], s.start[1]))
        .collect();
    format!(
        "point to point: seed {seed} (--seed {seed} replays it), starts {}, goal ({}, {})",
        starts.join(", "),
        POINT_TO_POINT_GOAL[0],
        POINT_TO_POINT_GOAL[1]
    )
}

/// The disturbance experiment: toward (2, 2) from (0.5, 1), held and
/// dragged sideways to (1.6, 1.1) over 1.5 s, 4 s into the run (Fig. 7).
fn drag() -> Scenario {
    Scenario {
        name: "drag",
        robot: "bb5",
        start: [0.5, 1.0],
        goal: Goal::Point { x: 2.0, y: 2.0 },
        disturbances: vec![Disturbance::Drag(Drag {
            start: 4.0,
            duration: 1.5,
            to: [1.6, 1.1],
        })],
        limit: Duration::from_secs(60),
        end_when_stranded: false,
        walker: None,
    }
}

/// DESIGN §7: four moving goals around one obstacle; one loop here.
/// Someone walks up and down the middle of the lab, across the robot's
/// way (issue 14): navd hears of them as a tracker would tell it, and goes
/// around them or lets them by.
fn crossing() -> Scenario {
    Scenario {
        name: "crossing",
        robot: "bb7",
        start: [0.5, 1.5],
        goal: Goal::Point { x: 3.0, y: 2.0 },
        disturbances: Vec::new(),
        limit: Duration::from_secs(60),
        end_when_stranded: false,
        walker: Some(scenario::Walker {
            source: "demo-tracker",
            via: vec![[2.0, 0.4], [2.0, 3.1]],
            speed: 0.4,
            radius: 0.2,
        }),
    }
}

fn surveillance() -> Scenario {
    Scenario {
        name: "surveillance",
        robot: "bb6",
        start: [0.75, 0.75],
        goal: surveillance_patrol(Loops::Count(1)),
        disturbances: Vec::new(),
        limit: Duration::from_secs(90),
        end_when_stranded: false,
        walker: None,
    }
}

/// Wait for navd's liveliness token; fail if navd stops first.
async fn wait_for_navd(
    session: &Session,
    keys: &Keys,
    navd: &tokio::task::JoinHandle<anyhow::Result<()>>,
    endpoint: &str,
) -> anyhow::Result<()> {
    let alive = watch_navd(session, keys).await?;
    navd_shows(&alive, keys, Duration::from_secs(120), || {
        navd.is_finished()
            .then(|| anyhow::anyhow!("is {endpoint} taken? try --port"))
    })
    .await
}

async fn put_map(session: &Session, keys: &Keys, name: &str, text: &str) -> anyhow::Result<()> {
    let file = MapFile::shapes(MapName::new(name)?, text);
    let reply: Option<Reply<MapVersion>> =
        query(session, &keys.map_put(), encode(&file)?, Duration::from_secs(60)).await?;
    match reply {
        Some(Reply::Ok(v)) => {
            eprintln!("map put: navd now plans on {} (version {})", v.name, v.version);
            Ok(())
        }
        Some(Reply::Error(e)) => bail!("navd refused the map {name}: {e}"),
        None => bail!("navd did not answer the map put"),
    }
}

fn print_table(outcomes: &[(Outcome, Map)]) {
    println!(
        "\n{:<22} {:>7} {:>9} {:>13} {:>9} {:>8} {:>10} {:>10}",
        "scenario", "reached", "error m", "clearance m", "lean °", "switches", "recaptures", "duration s"
    );
    for (o, _) in outcomes {
        println!(
            "{:<22} {:>7} {:>9.3} {:>13.3} {:>9.2} {:>8} {:>10} {:>10.1}",
            o.scenario,
            if o.reached { "yes" } else { "NO" },
            o.final_error_m,
            o.min_clearance_m,
            o.max_lean_deg,
            o.switches,
            o.recaptures,
            o.duration_s
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_to_point_starts_are_seeded_servable_and_named() {
        let lab = Map::from_shapes_yaml("lab.yaml", LAB).unwrap();
        let standable = Standable::new(&lab, LibraryParams::default().robot_radius, standable::MARGIN);
        let a = point_to_point(&lab, 1).unwrap();
        let names: Vec<_> = a.iter().map(|s| (s.name, s.robot)).collect();
        assert_eq!(names, POINT_TO_POINT);
        for s in &a {
            assert!(standable.is_servable(&lab, s.start, POINT_TO_POINT_GOAL), "{s:?}");
            let [x, y] = POINT_TO_POINT_GOAL;
            assert!(
                (s.start[0] - x).hypot(s.start[1] - y) >= MIN_START_DISTANCE,
                "{s:?}"
            );
            assert_eq!(s.goal, Goal::Point { x: 2.0, y: 2.0 });
        }
        let starts = |v: &[Scenario]| v.iter().map(|s| s.start).collect::<Vec<_>>();
        assert_eq!(starts(&a), starts(&point_to_point(&lab, 1).unwrap()));
        assert_ne!(starts(&a), starts(&point_to_point(&lab, 2).unwrap()));
        let line = starts_line(&a, 1);
        assert!(line.contains("seed 1") && line.contains("bb4 ("), "{line}");
    }
}
