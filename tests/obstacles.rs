//! Dynamic obstacles through the whole service (issue 14): `navd serve` and a
//! `simbot` process, and the test as an obstacle source on
//! `{p}/obstacles/{source}` with its liveliness token. A person steps onto
//! the robot's way as it sets off, or walks across it; navd re-routes the
//! robot around them or holds it back, and the robot arrives with its
//! footprint clear of the person all along and its reference acceleration
//! continuous at every nominal switch.

// Each test binary uses a part of the shared support.
#[allow(dead_code)]
mod support;

use std::time::{Duration, Instant};

use gracenav::executor::{Plan, SwitchPlan};
use gracenav::library::LibraryParams;
use gracenav::map::Map;
use gracenav::simbot::log::{metrics, LogLine};
use gracenav_proto::{decode, EventKind, PolicySwitch, PoseUpdate, RobotId, SourceId, SwitchStart};
use rand::{Rng, SeedableRng};

use support::{arrival_faults, assert_no_faults, clearance_faults, ends_task, next_event, Stage};

/// The lab's goal for this test: across the room from the starts.
const GOAL: [f64; 2] = [2.5, 2.75];
/// The person's radius (m).
const PERSON: f64 = 0.1;
/// The largest reference acceleration jump of a graceful junction (m/s²).
const CONTINUOUS: f64 = 1e-6;

/// Where `log`'s footprint met a person, if it did: `person(t)` is where
/// they were at log time t, `None` while there was no one.
fn person_faults(
    seed: u64,
    log: &[LogLine],
    radius: f64,
    person: impl Fn(f64) -> Option<[f64; 2]>,
) -> Vec<String> {
    let footprint = LibraryParams::default().robot_radius;
    log.iter()
        .filter_map(|l| {
            let p = person(l.t)?;
            Some((
                (l.state[0] - p[0]).hypot(l.state[1] - p[1]) - radius - footprint,
                l,
                p,
            ))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .filter(|w| w.0 < 0.0)
        .map(|(gap, l, p)| {
            format!(
                "seed {seed}: the footprint met the person at {p:.2?} by {:.3} m at t = {:.2} s, the robot at {:.2?} running {:?}",
                -gap, l.t, l.state, l.policy
            )
        })
        .into_iter()
        .collect()
}

/// Whether `kinds` has a re-route or a hold-back naming `label`.
fn answered(kinds: &[EventKind], label: &str) -> bool {
    kinds.iter().any(|k| match k {
        EventKind::Rerouted { obstacles, .. } | EventKind::Blocked { obstacles } => {
            obstacles.iter().any(|o| o == label)
        }
        _ => false,
    })
}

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
    let stage = Stage::start("obstacles", "lab.yaml", &[]).await;
    let source = SourceId::new("test-tracker").unwrap();
    let key = stage.keys.obstacles(&source);
    let token = stage.session.liveliness().declare_token(&key).await.unwrap();
    let switches = stage
        .session
        .declare_subscriber(stage.keys.switch(&RobotId::new("bb1").unwrap()))
        .await
        .unwrap();
    let bot = stage.robot("bb1", start, &[]).await;
    stage.submit(&bot, GOAL).await;
    // On the way navd sends: the policy it sends ahead of the first (which
    // starts where the first ends), at a seeded tenth of it that is clear
    // of the robot, of where the first ends (or its own funnel meets the
    // person and it is cut short) and of the goal (a person near it blocks
    // the task: it waits).
    let ahead = loop {
        let sample = tokio::time::timeout(Duration::from_secs(10), switches.recv_async())
            .await
            .expect("navd sends the first switches within 10 s")
            .unwrap();
        let s: PolicySwitch = decode(&sample.payload().to_bytes()).unwrap();
        if matches!(s.start, SwitchStart::After(_)) {
            break SwitchPlan::from_switch(&s);
        }
    };
    let at = |t: f64| {
        let r = ahead.reference(t);
        [r[0].pos, r[1].pos]
    };
    let far = |p: [f64; 2], q: [f64; 2], d: f64| (p[0] - q[0]).hypot(p[1] - q[1]) >= d;
    let open: Vec<[f64; 2]> = (1..10)
        .map(|k| at(ahead.duration() * f64::from(k) / 10.0))
        .filter(|&p| far(p, start, 0.6) && far(p, at(0.0), 0.6) && far(p, GOAL, 0.75))
        .collect();
    assert!(
        !open.is_empty(),
        "seed {seed}: no point of {} is clear of the robot, its start and the goal",
        ahead.policy()
    );
    let person = open[rng.random_range(0..open.len())];
    eprintln!(
        "seed {seed} (GRACENAV_SEED): start {start:?}, person at {person:?} on {}",
        ahead.policy()
    );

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
        let end = ends_task(&event.kind);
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
    faults.extend(person_faults(seed, &log, PERSON, |_| Some(person)));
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

/// `navd walk` as a user starts it: its updates decode, walk the segment at
/// about 10 Hz, and its token goes when it is told to stop.
#[tokio::test(flavor = "multi_thread")]
async fn navd_walk_puts_a_walking_person_and_its_token_goes_on_sigterm() {
    use gracenav_proto::{decode, ObstacleShape, ObstacleUpdate};
    use zenoh::sample::SampleKind;
    let sockets = support::Sockets::new();
    let session = support::session(&sockets.test()).await;
    let keys = gracenav_proto::Keys::new(&format!("test-{}-walk", std::process::id())).unwrap();
    let key = keys.obstacles(&SourceId::new("walker").unwrap());
    let updates = session.declare_subscriber(&key).await.unwrap();
    let alive = session
        .liveliness()
        .declare_subscriber(&key)
        .history(true)
        .await
        .unwrap();
    let mut walk = support::NavdProcess::run("walk")
        .args([
            "--via", "1,1", "--via", "2,1", "--speed", "0.5", "--source", "walker",
        ])
        .args(["--prefix", keys.prefix()])
        .connect(&sockets.test())
        .spawn();
    let first = Instant::now();
    let mut seen = Vec::new();
    while seen.len() < 10 {
        let sample = tokio::time::timeout(Duration::from_secs(10), updates.recv_async())
            .await
            .expect("navd walk puts updates")
            .unwrap();
        let update: ObstacleUpdate = decode(&sample.payload().to_bytes()).unwrap();
        let [o] = &update.obstacles[..] else {
            panic!("one person: {update:?}")
        };
        let ObstacleShape::Circle { center, radius } = o.shape else {
            panic!("a circle: {o:?}")
        };
        assert!(
            (1.0..=2.0).contains(&center[0]) && center[1] == 1.0 && radius == 0.3,
            "{o:?}"
        );
        assert!(
            (o.velocity[0].abs() - 0.5).abs() < 1e-9 && o.ttl == Some(0.5),
            "{o:?}"
        );
        seen.push(center[0]);
    }
    let rate = seen.len() as f64 / first.elapsed().as_secs_f64();
    assert!(rate > 5.0, "{rate:.1} updates/s");
    assert!(
        seen.windows(2).all(|w| w[1] >= w[0]),
        "walking on, not back yet: {seen:?}"
    );
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut put = false;
    let status = walk.signal("-TERM").expect("navd walk exits on SIGTERM");
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let sample = tokio::time::timeout(left, alive.recv_async())
            .await
            .expect("the token goes when navd walk stops")
            .unwrap();
        match sample.kind() {
            SampleKind::Put => put = true,
            SampleKind::Delete => break,
        }
    }
    assert!(put, "the token was there first");
    assert!(status.success(), "{status}");
}

/// A person walks across the robot's way, at a seeded place, speed and
/// side, from the moment the robot sets off, and leaves the room's picture
/// (an empty list) on the far side. Their position is known at every
/// instant of the test's clock; simbot's log is put on that clock through
/// the poses it publishes, so the footprint is checked against where the
/// person really was, not where navd last heard they were.
#[tokio::test(flavor = "multi_thread")]
async fn a_person_walking_across_the_way_is_let_by_or_gone_around_gracefully() {
    const WALKER: f64 = 0.15;
    let seed = seed();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let start = [0.5 + 0.25 * rng.random_range(0..3) as f64, 0.5];
    let u = rng.random_range(0.35..0.55);
    let speed = rng.random_range(0.3..0.5);
    let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let way = [GOAL[0] - start[0], GOAL[1] - start[1]];
    let length = way[0].hypot(way[1]);
    let across = [-side * way[1] / length, side * way[0] / length];
    let crossing = [start[0] + u * way[0], start[1] + u * way[1]];
    let from = [crossing[0] + across[0], crossing[1] + across[1]];
    let velocity = [-speed * across[0], -speed * across[1]];
    let walk = 2.0 / speed;
    let at = move |t: f64| [from[0] + velocity[0] * t, from[1] + velocity[1] * t];
    eprintln!(
        "seed {seed} (GRACENAV_SEED): start {start:?}, a person from {from:.2?} at {velocity:.2?} m/s for {walk:.1} s"
    );
    let stage = Stage::start("obstacles", "lab.yaml", &[]).await;
    let source = SourceId::new("test-tracker").unwrap();
    let key = stage.keys.obstacles(&source);
    let _token = stage.session.liveliness().declare_token(&key).await.unwrap();
    let bot = stage.robot("bb1", start, &[]).await;
    let poses = stage
        .session
        .declare_subscriber(stage.keys.pose(&RobotId::new("bb1").unwrap()))
        .await
        .unwrap();
    stage.submit(&bot, GOAL).await;

    let mut kinds = Vec::new();
    let mut walking: Option<(Instant, tokio::task::JoinHandle<()>)> = None;
    // The smallest (test clock − pose time) seen: simbot's clock offset,
    // plus the least delivery delay.
    let mut offset = f64::INFINITY;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        while let Ok(Some(sample)) = poses.try_recv() {
            if let (Some((t0, _)), Ok(pose)) = (&walking, decode::<PoseUpdate>(&sample.payload().to_bytes()))
            {
                offset = offset.min(t0.elapsed().as_secs_f64() - pose.time);
            }
        }
        let event = tokio::select! {
            event = next_event(&stage.events, deadline, &stage.navd, || {
                format!("seed {seed}: the task did not end within 60 s; events {kinds:?}")
            }) => event,
            _ = tokio::time::sleep(Duration::from_millis(20)) => continue,
        };
        if walking.is_none() && matches!(event.kind, EventKind::Switch { .. }) {
            let t0 = Instant::now();
            let (session, key) = (stage.session.clone(), key.clone());
            let task = tokio::spawn(async move {
                let mut tick = tokio::time::interval(Duration::from_millis(100));
                loop {
                    tick.tick().await;
                    let t = t0.elapsed().as_secs_f64();
                    if t > walk {
                        session.put(&key, r#"{"schema":2,"obstacles":[]}"#).await.unwrap();
                        return;
                    }
                    let p = at(t);
                    let update = format!(
                        r#"{{"schema":2,"obstacles":[{{"id":"person","shape":{{"circle":{{"center":[{},{}],"radius":{WALKER}}}}},"velocity":[{},{}],"ttl":0.5}}]}}"#,
                        p[0], p[1], velocity[0], velocity[1]
                    );
                    session.put(&key, update).await.unwrap();
                }
            });
            walking = Some((t0, task));
        }
        let end = ends_task(&event.kind);
        kinds.push(event.kind);
        if end {
            break;
        }
    }
    let (_, task) = walking.expect("the robot set off");
    task.await.unwrap();
    assert_eq!(kinds.last(), Some(&EventKind::Done), "seed {seed}: {kinds:?}");
    assert!(
        answered(&kinds, "test-tracker/person"),
        "seed {seed}: the person's way across was never answered (re-routed or held back): {kinds:?}"
    );
    assert!(
        offset.is_finite(),
        "seed {seed}: no pose arrived while the person walked"
    );
    let log = bot.stop();
    let map = Map::load(std::path::Path::new("maps/lab.yaml")).unwrap();
    let mut faults = arrival_faults("obstacles", "bb1", start, GOAL, &log);
    faults.extend(clearance_faults("obstacles", "bb1", &map, &log));
    // The scripted walker does not look where they go: one who walks into
    // the robot standing still (it stopped, or waits for a way) is
    // reported, and only a moving robot must keep clear.
    let (moving, still): (Vec<LogLine>, Vec<LogLine>) = log
        .iter()
        .cloned()
        .partition(|l| l.state[2].hypot(l.state[3]) > 0.02);
    let person = |t: f64| {
        let t = t + offset;
        (0.0..=walk).contains(&t).then(|| at(t))
    };
    for walked_into in person_faults(seed, &still, WALKER, person) {
        eprintln!("{walked_into} (the walker walked into the robot at rest)");
    }
    faults.extend(person_faults(seed, &moving, WALKER, person));
    // A nominal switch is a hand-over at t_f to a switch sent ahead. Where
    // the person left no graceful way on from the running policy (every
    // successor starts where it ends), navd starts another at once: a
    // re-route that jumps, as a re-capture does, and is reported apart.
    let junctions: Vec<_> = log
        .iter()
        .flat_map(|l| l.junctions.iter().map(move |j| (l, j)))
        .collect();
    let nominal: Vec<_> = junctions.iter().filter(|(_, j)| j.after).collect();
    let worst = nominal.iter().map(|(_, j)| j.acc_jump).fold(0.0, f64::max);
    let at_once = junctions.len() - nominal.len();
    eprintln!(
        "seed {seed}: {} nominal switches, largest jump {worst:.1e} m/s²; {at_once} started at once; peak lean {:.2}°",
        nominal.len(),
        metrics(&log).max_lean_deg
    );
    if worst > CONTINUOUS {
        let jumps: Vec<String> = nominal
            .iter()
            .filter(|(_, j)| j.acc_jump > CONTINUOUS)
            .map(|(l, j)| {
                format!(
                    "t {:.2}: {} -> {} ({:?}) by {:.3}",
                    j.t, j.from, j.to, l.policy, j.acc_jump
                )
            })
            .collect();
        let events: Vec<String> = log
            .iter()
            .flat_map(|l| l.events.iter().map(move |e| format!("t {:.2}: {e:?}", l.t)))
            .collect();
        faults.push(format!(
            "seed {seed}: the reference acceleration jumped by {worst:.3e} m/s² at a nominal switch: {jumps:?}; events {events:#?}"
        ));
    }
    assert_no_faults(&faults);
}

/// A broken or hostile network on the obstacle keys: every kind of bad
/// update the issue names (a negative radius, a number out of range, a box
/// larger than the map, too many obstacles, a payload far too large, a
/// wildcard or invalid source, not JSON, not JSON's encoding), at seeded
/// moments, while a robot crosses the lab. Each kind comes from its own
/// source, so that each reason is logged. Every one is dropped and counted,
/// each source gets at most one log line a second, and nothing changes:
/// the robot arrives without a re-route, as if nothing had been sent.
#[tokio::test(flavor = "multi_thread")]
async fn bad_obstacle_updates_are_dropped_counted_logged_once_a_second_and_change_nothing() {
    use zenoh::bytes::Encoding;
    use zenoh::qos::CongestionControl::Block;
    let seed = seed();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let start = [0.5 + 0.25 * rng.random_range(0..3) as f64, 0.5];
    let mut stage = Stage::start("obstacles", "lab.yaml", &[]).await;
    let key = |source: &str| format!("{}/obstacles/{source}", stage.keys.prefix());
    let disc = |center: String, radius: f64| {
        format!(r#"{{"id":"p","shape":{{"circle":{{"center":{center},"radius":{radius}}}}}}}"#)
    };
    let list = |obstacles: &[String]| format!(r#"{{"schema":2,"obstacles":[{}]}}"#, obstacles.join(","));
    let many = |n: usize| {
        let one =
            |i: usize| format!(r#"{{"id":"o{i}","shape":{{"circle":{{"center":[1.0,1.0],"radius":0.1}}}}}}"#);
        list(&(0..n).map(one).collect::<Vec<_>>())
    };
    let huge = many(100_000);
    // (source, what its log line says, key, payload, encoding)
    let kinds: Vec<(&str, &str, String, Vec<u8>, Encoding)> = vec![
        ("bad-radius", "must be positive", key("bad-radius"), list(&[disc("[1.0,1.0]".into(), -0.3)]).into_bytes(), Encoding::APPLICATION_JSON),
        ("bad-number", "not_finite", key("bad-number"), list(&[disc("[1e999,1.0]".into(), 0.3)]).into_bytes(), Encoding::APPLICATION_JSON),
        ("bad-size", "larger than the map", key("bad-size"), r#"{"schema":2,"obstacles":[{"id":"hall","shape":{"box":{"center":[2.0,2.0],"half_extents":[2.6,0.1]}}}]}"#.as_bytes().to_vec(), Encoding::APPLICATION_JSON),
        ("bad-count", "more than the limit of 256", key("bad-count"), many(300).into_bytes(), Encoding::APPLICATION_JSON),
        ("bad-huge", "bytes, more than the 262144", key("bad-huge"), huge.into_bytes(), Encoding::APPLICATION_JSON),
        ("(no valid source)", "names no valid source", key("bad.source"), list(&[]).into_bytes(), Encoding::APPLICATION_JSON),
        ("bad-text", "bad_json", key("bad-text"), b"\xff\xfe not json".to_vec(), Encoding::APPLICATION_JSON),
        ("bad-encoding", "application/cbor", key("bad-encoding"), list(&[]).into_bytes(), Encoding::APPLICATION_CBOR),
    ];
    // A put on a wildcard key, if zenoh lets one out, reaches navd's
    // subscriber as that key.
    let wildcard = key("*");
    let mut sent = 0;
    let mut by_source = std::collections::BTreeMap::<&str, usize>::new();
    let bot = stage.robot("bb4", start, &[]).await;
    stage.submit(&bot, GOAL).await;
    let flood = Instant::now();
    while flood.elapsed() < Duration::from_millis(1500) {
        let k = rng.random_range(0..kinds.len() + 1);
        // The 100,000 obstacles are 8 MB: a few of them, not hundreds.
        if k == 4 && by_source.get("bad-huge").is_some_and(|&n| n >= 3) {
            continue;
        }
        if k == kinds.len() {
            if stage
                .session
                .put(&wildcard, list(&[]))
                .congestion_control(Block)
                .await
                .is_ok()
            {
                sent += 1;
                *by_source.entry("(no valid source)").or_default() += 1;
            }
        } else {
            let (source, _, key, payload, encoding) = &kinds[k];
            stage
                .session
                .put(key, payload.clone())
                .encoding(encoding.clone())
                // Not dropped on the way under load: every put reaches navd.
                .congestion_control(Block)
                .await
                .unwrap();
            sent += 1;
            *by_source.entry(source).or_default() += 1;
        }
        tokio::time::sleep(Duration::from_millis(rng.random_range(1..10))).await;
    }
    let flood_s = flood.elapsed().as_secs_f64();
    eprintln!(
        "seed {seed} (GRACENAV_SEED): start {start:?}; {sent} bad updates in {flood_s:.2} s: {by_source:?}"
    );

    let events = support::task_events(
        &stage.events,
        Duration::from_secs(60),
        &stage.navd,
        &format!("seed {seed}"),
    )
    .await;
    assert_eq!(events.last(), Some(&EventKind::Done), "seed {seed}: {events:?}");
    assert!(
        !events
            .iter()
            .any(|k| matches!(k, EventKind::Rerouted { .. } | EventKind::Blocked { .. })),
        "seed {seed}: bad updates changed the plan: {events:?}"
    );
    let log = bot.stop();
    let map = Map::load(std::path::Path::new("maps/lab.yaml")).unwrap();
    let mut faults = arrival_faults("obstacles", "bb4", start, GOAL, &log);
    faults.extend(clearance_faults("obstacles", "bb4", &map, &log));
    assert_no_faults(&faults);

    stage.navd.terminate();
    let navd_log = stage.navd.log();
    let lines: Vec<&str> = navd_log
        .lines()
        .filter(|l| l.contains("bad obstacle update dropped"))
        .collect();
    // One line a second per source, and one more for where the seconds fall.
    let most = flood_s.ceil() as usize + 1;
    for (source, reason, ..) in &kinds {
        let Some(&n) = by_source.get(source) else { continue };
        let quoted = format!("source=\"{source}\"");
        let of_source: Vec<&&str> = lines.iter().filter(|l| l.contains(&quoted)).collect();
        assert!(
            !of_source.is_empty() && of_source.len() <= most,
            "seed {seed}: {} lines for {n} bad updates of {source}, not 1 to {most}:\n{}",
            of_source.len(),
            lines.join("\n")
        );
        assert!(
            of_source.iter().any(|l| l.contains(reason)),
            "seed {seed}: no line of {source} says {reason:?}:\n{}",
            lines.join("\n")
        );
    }
    let counter = |name: &str| -> usize {
        let summary = navd_log
            .lines()
            .find(|l| l.contains("navd shutting down"))
            .unwrap_or_else(|| panic!("no shutdown summary:\n{navd_log}"));
        let at = summary
            .find(&format!("{name}="))
            .unwrap_or_else(|| panic!("no {name} in {summary}"));
        summary[at + name.len() + 1..]
            .split(|c: char| !c.is_ascii_digit())
            .next()
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("{name} is no number in {summary}"))
    };
    assert_eq!(
        counter("bad_obstacle_updates") + counter("dropped_obstacle_updates"),
        sent,
        "seed {seed}: every bad update is counted"
    );
}

/// `navd latency`, the benchmark of obstacle update → switch and of poses
/// under obstacle load, runs as a user starts it (a few samples: its
/// figures are the benchmark's, not this test's) and reports every kind.
#[test]
fn navd_latency_measures_obstacle_rounds_and_poses_under_load() {
    // navd latency takes its first of seven loopback TCP ports and builds
    // its endpoints from it: seven the OS found free.
    let port = support::free_ports(7);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_navd"))
        .args([
            "latency",
            "--json",
            "--samples",
            "5",
            "--sources",
            "2",
            "--gap-ms",
            "1",
        ])
        .args(["--port", &port.to_string()])
        .output()
        .expect("cannot start navd latency");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{}: {stderr}", out.status);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for kind in ["pose_to_switch_us", "obstacle_to_switch_us"] {
        let p50 = report[kind]["p50"]
            .as_f64()
            .unwrap_or_else(|| panic!("no {kind}: {report}"));
        assert!(p50 > 0.0, "{kind}: {report}");
    }
    let load = &report["under_load"];
    assert_eq!(load["sources"], 2, "{report}");
    assert!(
        load["pose_to_switch_us"]["p99"].as_f64().unwrap() > 0.0,
        "{report}"
    );
    assert!(
        load["updates_per_s"].as_f64().unwrap() > 10.0,
        "2 sources at 10 Hz: {report}"
    );
    assert!(
        report["obstacle_unanswered"].as_u64().unwrap() < 5,
        "navd answered no obstacle round: {report}"
    );
}
