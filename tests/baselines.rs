//! Graceful navigation against the two baselines the paper improves on
//! (issue 5), on the same task, as a user would run them: for each, a
//! `navd serve` process configured for it and a `simbot` process, on
//! loopback, the lab map, from (0.5, 1) to rest at (2, 2) (the offline
//! closed loop's task, `offline::tests`).
//!
//! - graceful: the gracefully prepares graph (the default);
//! - prepares: `--composition prepares`, sequential composition on the
//!   prepares relation alone: a policy with a lower cost to go starts as
//!   soon as its start domain holds the state, its reference from its own
//!   start state;
//! - stop_and_go: `--repertoire stop_and_go`, a palette of hold and
//!   rest→rest moves only.
//!
//! The three run at once. Each ends when navd reports the task done or
//! failed, or the robot stranded (told to balance in place right after a
//! domain exit: no start domain holds its state), or after [`LIMIT`]; everything checked is measured from simbot's log alone
//! (`gracenav::simbot::log::metrics`), and the table of all three is
//! printed. With the graceful graph, and with stop-and-go (whose moves all
//! join at rest), the reference acceleration jumps by at most 1e-6 m/s² at
//! every nominal switch; the prepares baseline restarts references
//! mid-motion, so it jumps by more than 0.1 m/s², and its closed loop is
//! the jerkier.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::time::{Duration, Instant};

use gracenav::metrics::{self, Metrics};
use gracenav::simbot::log;
use gracenav_proto::{decode, Event, EventKind};

use support::Stage;

/// The task.
const START: [f64; 2] = [0.5, 1.0];
const GOAL: [f64; 2] = [2.0, 2.0];
/// Wall-clock limit of a run (the graceful one takes about 13 s).
const LIMIT: Duration = Duration::from_secs(60);
/// The largest reference acceleration jump of a continuous junction (m/s²).
const CONTINUOUS: f64 = 1e-6;
/// The smallest jump that shows a restarted reference (m/s²).
const RESTARTED: f64 = 0.1;

/// A run: its name and the flags of `navd serve` that make it.
const RUNS: [(&str, &[&str]); 3] = [
    ("graceful", &[]),
    ("prepares", &["--composition", "prepares"]),
    ("stop_and_go", &["--repertoire", "stop_and_go"]),
];

/// How a run ended, and what its log measures.
struct Run {
    name: &'static str,
    ended: String,
    metrics: Metrics,
}

/// Run the task on `stage`: submit it, wait for its end, let the robot log
/// navd's last word, stop the robot and measure its log.
async fn run(stage: &Stage) -> Run {
    let bot = stage.robot("bb1", START, &[]).await;
    let task = stage.submit(&bot, GOAL).await.task;
    let deadline = Instant::now() + LIMIT;
    let mut exited = false;
    let last = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let Ok(Ok(sample)) = tokio::time::timeout(left, stage.events.recv_async()).await else {
            break None;
        };
        let event: Event = decode(&sample.payload().to_bytes()).unwrap();
        if event.task != task {
            continue;
        }
        // Stranded: balancing right after a domain exit (a pause's
        // balancing, for want of poses, follows none and passes).
        let stranded = exited && matches!(event.kind, EventKind::Balancing { .. });
        exited = matches!(event.kind, EventKind::DomainExit { .. });
        if stranded || matches!(event.kind, EventKind::Done | EventKind::Failed { .. }) {
            break Some(event.kind);
        }
    };
    let ended = match &last {
        Some(kind) => {
            // simbot hears it about when we do and logs it with its next pose.
            let logged = Instant::now() + Duration::from_secs(5);
            let mut tail = log::Tail::new(&bot.log);
            while !tail.logged(|k| k == kind) && Instant::now() < logged {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            format!("{kind:?}")
        }
        None => format!("nothing within {LIMIT:?}"),
    };
    Run {
        name: stage.name,
        ended,
        metrics: log::metrics(&bot.stop()),
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn graceful_and_stop_and_go_switches_keep_the_reference_acceleration_and_prepares_only_does_not() {
    // Every navd serves before any robot moves: a palette being built
    // would take the CPU from the robots' control loops.
    let stages = futures::future::join_all(
        RUNS.iter()
            .map(|&(name, flags)| Stage::start(name, "lab.yaml", flags)),
    )
    .await;
    let runs = futures::future::join_all(stages.iter().map(run)).await;
    let rows: Vec<(&str, &Metrics)> = runs.iter().map(|r| (r.name, &r.metrics)).collect();
    println!("{}", metrics::table(&rows));
    for r in &runs {
        println!("{}: ended with {}", r.name, r.ended);
    }
    let [graceful, prepares, stop] = [0, 1, 2].map(|i| &runs[i]);
    let mut faults = Vec::new();
    for r in [graceful, stop] {
        let m = &r.metrics;
        if !m.reached {
            faults.push(format!(
                "{}: did not reach {GOAL:?}; ended with {}",
                r.name, r.ended
            ));
        }
        if m.nominal_junctions == 0 {
            faults.push(format!("{}: no nominal switch to measure", r.name));
        }
        if m.max_acc_jump > CONTINUOUS {
            faults.push(format!(
                "{}: the reference acceleration jumped by {:.3e} m/s² at a nominal switch (limit {CONTINUOUS:e})",
                r.name, m.max_acc_jump
            ));
        }
    }
    let (g, p) = (&graceful.metrics, &prepares.metrics);
    if p.max_acc_jump <= RESTARTED {
        faults.push(format!(
            "prepares: its largest nominal reference acceleration jump is {:.3e} m/s², not above {RESTARTED} m/s² ({} nominal switches; ended with {})",
            p.max_acc_jump, p.nominal_junctions, prepares.ended
        ));
    }
    if p.peak_jerk <= g.peak_jerk {
        faults.push(format!(
            "prepares: peak closed-loop jerk {:.2} m/s³, not above graceful's {:.2} m/s³",
            p.peak_jerk, g.peak_jerk
        ));
    }
    assert!(faults.is_empty(), "{}", faults.join("\n"));
}
