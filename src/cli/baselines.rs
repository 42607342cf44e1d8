//! `navd baselines`: graceful navigation against the two baselines the
//! paper improves on (issue 5), on the same task: the lab map, from
//! (0.5, 1) to rest at (2, 2).
//!
//! - **graceful**: the gracefully prepares graph, the next policy sent
//!   ahead and taking over at t_f;
//! - **prepares**: sequential composition on the prepares relation alone
//!   (`composition = "prepares"`): as soon as the state enters the start
//!   domain of a policy with a lower cost to go, that policy starts, its
//!   reference from its own start state;
//! - **stop_and_go**: a palette of hold and rest→rest moves only
//!   (`repertoire = "stop_and_go"`).
//!
//! Each runs as `navd demo` runs its scenarios: navd in this process on the
//! embedded default deployment (a Zenoh peer on loopback, configured as
//! `navd serve --repertoire … --composition …` would be) and a simulated
//! robot on a peer of its own connected to it; the three at once, each on
//! its own two ports (`--port P`: P, P+1; P+2, P+3; P+4, P+5) and key
//! prefix. A run ends when navd reports the task done or failed, or the
//! robot stranded (told to balance in place right after a domain exit: no
//! start domain holds its state), or after 60 s. Everything reported is measured from the robot's own log
//! ([`crate::simbot::log::metrics`]): time to goal, the largest reference
//! acceleration jump at a nominal switch, the peak and RMS closed-loop
//! jerk, the peak lean.

use std::path::PathBuf;
use std::time::Duration;

use gracenav_proto::Goal;
use serde::Serialize;

use crate::map::Map;
use crate::metrics::{self, Metrics};
use crate::primitive::Repertoire;
use crate::service::config::{PlannerConfig, ServiceConfig};
use crate::simbot::log;
use crate::supervisor::Composition;

use super::demo::scenario::{self, Scenario};
use super::demo::{Deployment, LAB};

/// Arguments of `navd baselines`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Folder for the robots' logs (JSON lines, one a pose period).
    #[arg(long, value_name = "DIR", default_value = "baselines-out")]
    out: PathBuf,
    /// The first of six loopback TCP ports: navd of the i-th run listens on
    /// P + 2i, its robot's peer on P + 2i + 1.
    #[arg(long, value_name = "P", default_value_t = 7460)]
    port: u16,
}

/// One of the three runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Baseline {
    /// Its name in the report and its log's file name.
    pub name: &'static str,
    /// The palette's primitives.
    pub repertoire: Repertoire,
    /// How the supervisor composes them.
    pub composition: Composition,
}

/// Graceful navigation, then the two baselines.
pub const BASELINES: [Baseline; 3] = [
    Baseline {
        name: "graceful",
        repertoire: Repertoire::Graceful,
        composition: Composition::Graceful,
    },
    Baseline {
        name: "prepares",
        repertoire: Repertoire::Graceful,
        composition: Composition::Prepares,
    },
    Baseline {
        name: "stop_and_go",
        repertoire: Repertoire::StopAndGo,
        composition: Composition::Graceful,
    },
];

/// The task: the offline closed loop's (`offline::tests`), on the lab map.
const START: [f64; 2] = [0.5, 1.0];
const GOAL: [f64; 2] = [2.0, 2.0];

/// A row of the report.
#[derive(Debug, Clone, Serialize)]
struct Row {
    #[serde(flatten)]
    baseline: Baseline,
    #[serde(flatten)]
    metrics: Metrics,
    /// The robot's log.
    log: PathBuf,
}

/// Run `navd baselines`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let runtime = super::demo::prepare(&args.out)?;
    let rows = runtime.block_on(compare(&args))?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({ "baselines": rows }))?
        );
    } else {
        let table: Vec<(&str, &Metrics)> = rows.iter().map(|r| (r.baseline.name, &r.metrics)).collect();
        println!("\n{}\nlogs in {}", metrics::table(&table), args.out.display());
    }
    Ok(())
}

async fn compare(args: &Args) -> anyhow::Result<Vec<Row>> {
    let lab_path = args.out.join("lab.yaml");
    std::fs::write(&lab_path, LAB)?;
    let lab = Map::from_shapes_yaml("lab.yaml", LAB)?;
    eprintln!(
        "starting three navds on ports {}..={} (a palette missing from the cache is built first: a few seconds)",
        args.port,
        args.port + 5
    );
    // Every navd serves before any robot moves: a palette being built would
    // take the CPU from the robots' control loops.
    let deployments = futures::future::join_all(BASELINES.iter().zip(0u16..).map(|(b, i)| {
        let config = ServiceConfig {
            map: lab_path.clone(),
            planner: PlannerConfig {
                repertoire: b.repertoire,
                composition: b.composition,
            },
            ..ServiceConfig::default()
        };
        Deployment::start(b.name, config, args.port + 2 * i)
    }))
    .await
    .into_iter()
    .collect::<anyhow::Result<Vec<_>>>()?;
    let scenarios: Vec<Scenario> = BASELINES
        .iter()
        .map(|b| Scenario {
            name: b.name,
            robot: "bb1",
            start: START,
            goal: Goal::Point {
                x: GOAL[0],
                y: GOAL[1],
            },
            disturbances: Vec::new(),
            limit: Duration::from_secs(60),
            end_when_stranded: true,
            walker: None,
        })
        .collect();
    let runs = deployments
        .iter()
        .zip(&scenarios)
        .map(|(d, s)| scenario::run(&d.session, &d.keys, &lab, s, &args.out));
    let outcomes = futures::future::join_all(runs).await;
    for d in deployments {
        d.stop().await?;
    }
    BASELINES
        .iter()
        .zip(&scenarios)
        .zip(outcomes)
        .map(|((&baseline, s), outcome)| {
            Ok(Row {
                baseline,
                metrics: log::metrics(&outcome?.trace.log),
                log: scenario::log_file(&args.out, s),
            })
        })
        .collect()
}
