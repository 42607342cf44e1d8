//! Dynamic obstacles through the whole service (issue 14): `navd serve` and a
//! `simbot` process, and the test as an obstacle source on
//! `{p}/obstacles/{source}` with its liveliness token. A person steps onto
//! the robot's way as it sets off; navd re-routes it around them, and the
//! robot arrives with its footprint clear of the person all along.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::time::{Duration, Instant};

use gracenav::library::LibraryParams;
use gracenav::map::Map;
use gracenav_proto::{EventKind, SourceId};
use rand::{Rng, SeedableRng};

use support::{arrival_faults, assert_no_faults, clearance_faults, next_event, Stage};

/// The lab's goal for this test: across the room from the starts.
const GOAL: [f64; 2] = [2.5, 2.75];
/// The person's radius (m).
const PERSON: f64 = 0.1;

fn seed() -> u64 {
    std::env::var("GRACENAV_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3)
}

#[tokio::test(flavor = "multi_thread")]
async fn a_person_on_the_way_is_gone_around_and_forgotten_with_its_source() {
    let seed = seed();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let start = [0.5 + 0.25 * rng.random_range(0..3) as f64, 0.5];
    // On the straight line from the start to the goal, near its middle:
    // where the fastest way runs.
    let u = rng.random_range(0.4..0.5);
    let person = [
        start[0] + u * (GOAL[0] - start[0]),
        start[1] + u * (GOAL[1] - start[1]),
    ];
    eprintln!("seed {seed} (GRACENAV_SEED): start {start:?}, person at {person:?}");
    let stage = Stage::start("obstacles", support::ports(28000, 1, 0), "lab.yaml", &[]).await;
    let source = SourceId::new("test-tracker").unwrap();
    let key = stage.keys.obstacles(&source);
    let token = stage.session.liveliness().declare_token(&key).await.unwrap();
    let bot = stage.robot("bb1", start, &[]).await;
    stage.submit(&bot, GOAL).await;

    let update = format!(
        r#"{{"schema":2,"obstacles":[{{"id":"person","shape":{{"circle":{{"center":[{},{}],"radius":{PERSON}}}}},"ttl":120.0}}]}}"#,
        person[0], person[1]
    );
    let mut kinds = Vec::new();
    let mut put = false;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let event = next_event(&stage.events, deadline, &stage.navd, || {
            format!("seed {seed}: the task did not end within 60 s; events {kinds:?}")
        })
        .await;
        if !put && matches!(event.kind, EventKind::Switch { .. }) {
            stage.session.put(&key, update.clone()).await.unwrap();
            put = true;
        }
        let end = matches!(
            event.kind,
            EventKind::Done | EventKind::Failed { .. } | EventKind::Cancelled
        );
        kinds.push(event.kind);
        if end {
            break;
        }
    }
    assert_eq!(kinds.last(), Some(&EventKind::Done), "seed {seed}: {kinds:?}");
    assert!(
        kinds.iter().any(|k| matches!(
            k,
            EventKind::Rerouted { obstacles, .. } if obstacles == &["test-tracker/person".to_owned()]
        )),
        "seed {seed}: no re-route around the person: {kinds:?}"
    );
    let log = bot.stop();
    let map = Map::load(std::path::Path::new("maps/lab.yaml")).unwrap();
    let mut faults = arrival_faults("obstacles", "bb1", start, GOAL, &log);
    faults.extend(clearance_faults("obstacles", "bb1", &map, &log));
    let radius = LibraryParams::default().robot_radius;
    if let Some(worst) = log
        .iter()
        .map(|l| {
            (
                (l.state[0] - person[0]).hypot(l.state[1] - person[1]) - PERSON - radius,
                l.t,
            )
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .filter(|w| w.0 < 0.0)
    {
        faults.push(format!(
            "seed {seed}: the footprint met the person by {:.3} m at t = {:.2} s",
            -worst.0, worst.1
        ));
    }
    assert_no_faults(&faults);

    // The source goes: navd forgets its obstacles at once.
    drop(token);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !stage.navd.log().contains("obstacle source gone") {
        assert!(
            Instant::now() < deadline,
            "navd did not forget the source: {}",
            stage.navd.log()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
