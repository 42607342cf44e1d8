//! Property tests of the codec: `decode(encode(m)) == m` for every message,
//! and no panic (and a short error) for any bytes on every decoder entry
//! point, from random bytes, random JSON and mutated real payloads.
//!
//! Each property runs 256 cases by default (a few seconds in all); for a
//! longer hunt set `PROPTEST_CASES`, e.g.
//! `PROPTEST_CASES=20000 cargo test -p gracenav-proto --test properties`.
//! A failure prints the shrunk input; add it as a regression test below.

mod fixtures;

use gracenav_proto::schema::MESSAGES;
use gracenav_proto::*;
use proptest::prelude::*;
use proptest::test_runner::Config;
use serde_json::Value;

/// The most characters an error message may have, however large the input:
/// each echoed value is cut to [`echo::ECHO_MAX_CHARS`], a parser's message
/// to [`echo::MESSAGE_MAX_CHARS`], plus the wording around them.
const MAX_ERROR_CHARS: usize = echo::MESSAGE_MAX_CHARS + 200;

fn config() -> Config {
    // `Config::default()` reads PROPTEST_CASES (256 when unset).
    Config {
        failure_persistence: None,
        ..Config::default()
    }
}

// ---- strategies -----------------------------------------------------------

fn finite() -> impl Strategy<Value = f64> {
    use prop::num::f64::*;
    POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO
}

fn non_negative() -> impl Strategy<Value = f64> {
    use prop::num::f64::*;
    POSITIVE | NORMAL | SUBNORMAL | ZERO
}

fn positive() -> impl Strategy<Value = f64> {
    use prop::num::f64::*;
    POSITIVE | NORMAL | SUBNORMAL
}

/// A value a single-precision field carries exactly: what reading back the
/// wire's text of an `f32` gives. (Rust's own shortest text of an `f32` may
/// round a tie the other way, e.g. -486791.125 to "-486791.12" where
/// serde_json writes "-486791.13": the same `f32`, not the same `f64`.)
fn single() -> impl Strategy<Value = f64> {
    use prop::num::f32::*;
    (POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO)
        .prop_map(|v| serde_json::from_str::<f64>(&serde_json::to_string(&v).unwrap()).unwrap())
}

/// Strictly increasing times from 0 or later: `n` in `len`.
fn times(len: std::ops::Range<usize>) -> impl Strategy<Value = Vec<f64>> {
    (0.0..10.0f64, prop::collection::vec(1e-3..10.0f64, len)).prop_map(|(t0, steps)| {
        steps
            .iter()
            .scan(t0, |t, s| {
                let now = *t;
                *t += s;
                Some(now)
            })
            .collect()
    })
}

const ID: &str = "[A-Za-z0-9_-]{1,64}";

fn robot_id() -> impl Strategy<Value = RobotId> {
    ID.prop_map(|s| RobotId::new(s).unwrap())
}

fn task_id() -> impl Strategy<Value = TaskId> {
    ID.prop_map(|s| TaskId::new(s).unwrap())
}

fn map_name() -> impl Strategy<Value = MapName> {
    ID.prop_map(|s| MapName::new(s).unwrap())
}

fn switch_id() -> impl Strategy<Value = SwitchId> {
    any::<u64>().prop_map(SwitchId)
}

fn state4() -> impl Strategy<Value = [f64; 4]> {
    [finite(), finite(), finite(), finite()]
}

fn pose() -> impl Strategy<Value = PoseUpdate> {
    (
        finite(),
        state4(),
        [finite(), finite()],
        prop::option::of(
            (switch_id(), non_negative()).prop_map(|(switch, elapsed)| Executing { switch, elapsed }),
        ),
    )
        .prop_map(|(time, state, lean, executing)| PoseUpdate {
            time,
            state,
            lean,
            executing,
        })
}

fn goal() -> impl Strategy<Value = Goal> {
    let point = (finite(), finite()).prop_map(|(x, y)| Goal::Point { x, y });
    let moving = state4().prop_map(MovingGoal::from);
    let loops = prop_oneof![(1..=u32::MAX).prop_map(Loops::Count), Just(Loops::Forever)];
    let patrol = (prop::collection::vec(moving, 1..=64), loops)
        .prop_map(|(goals, loops)| Goal::Patrol { goals, loops });
    prop_oneof![point, patrol]
}

fn submit() -> impl Strategy<Value = TaskSubmit> {
    let optimality = prop_oneof![Just(Optimality::Fastest), Just(Optimality::Shortest)];
    let start = prop_oneof![
        Just(Start::Now),
        Just(Start::AfterCurrent),
        non_negative().prop_map(Start::At)
    ];
    (robot_id(), goal(), optimality, start).prop_map(|(robot, goal, optimality, start)| TaskSubmit {
        robot,
        goal,
        optimality,
        start,
    })
}

fn error() -> impl Strategy<Value = ProtoError> {
    (prop::sample::select(ErrorCode::ALL.to_vec()), any::<String>())
        .prop_map(|(code, m)| ProtoError::new(code, m))
}

fn state() -> impl Strategy<Value = TaskState> {
    use TaskState::*;
    prop::sample::select(vec![Queued, Scheduled, Running, Paused, Done, Failed, Cancelled])
}

fn status() -> impl Strategy<Value = TaskStatus> {
    let progress = (
        any::<u32>(),
        any::<u32>(),
        prop::option::of(any::<u32>()),
        prop::option::of(non_negative()),
    )
        .prop_map(|(goal_index, loop_index, policies_to_go, time_to_go)| Progress {
            goal_index,
            loop_index,
            policies_to_go,
            time_to_go,
        });
    let times = (
        finite(),
        prop::option::of(finite()),
        prop::option::of(finite()),
        prop::option::of(finite()),
    )
        .prop_map(|(accepted, start_at, started, ended)| TaskTimes {
            accepted,
            start_at,
            started,
            ended,
        });
    (
        task_id(),
        robot_id(),
        state(),
        progress,
        times,
        prop::option::of(error()),
    )
        .prop_map(|(task, robot, state, progress, times, error)| TaskStatus {
            task,
            robot,
            // Only a failed task carries an error.
            state: if error.is_some() { TaskState::Failed } else { state },
            progress,
            times,
            error,
        })
}

fn map_file() -> impl Strategy<Value = MapFile> {
    let shapes = (map_name(), ".{1,200}").prop_map(|(name, text)| MapFile {
        name,
        format: MapFormat::Shapes,
        text,
        image: None,
    });
    let ros = (map_name(), ".{1,200}", prop::collection::vec(any::<u8>(), 0..300)).prop_map(
        |(name, text, image)| MapFile {
            name,
            format: MapFormat::Ros,
            text,
            image: Some(Base64Bytes(image)),
        },
    );
    prop_oneof![shapes, ros]
}

fn map_version() -> impl Strategy<Value = MapVersion> {
    (map_name(), "[0-9a-f]{1,64}").prop_map(|(name, version)| MapVersion { name, version })
}

fn axis() -> impl Strategy<Value = AxisReference> {
    [
        single(),
        single(),
        single(),
        single(),
        single(),
        single(),
        single(),
    ]
    .prop_map(|[pos, vel, acc, jerk, lean, lean_rate, torque]| AxisReference {
        pos,
        vel,
        acc,
        jerk,
        lean,
        lean_rate,
        torque,
    })
}

fn point(t: f64) -> impl Strategy<Value = ReferencePoint> {
    (axis(), axis()).prop_map(move |(x, y)| ReferencePoint { t, x, y })
}

fn policy_switch() -> impl Strategy<Value = PolicySwitch> {
    let start = prop_oneof![Just(SwitchStart::Now), switch_id().prop_map(SwitchStart::After)];
    let samples = times(1..20).prop_flat_map(|ts| ts.into_iter().map(point).collect::<Vec<_>>());
    let outer = times(1..20).prop_flat_map(|ts| {
        ts.into_iter()
            .map(|t| (positive(), positive()).prop_map(move |(pos, vel)| TubeSample { t, pos, vel }))
            .collect::<Vec<_>>()
    });
    let funnel =
        (positive(), positive(), 1e-9..=1.0f64, outer).prop_map(|(pos, vel, goal_ratio, outer)| Funnel {
            start: Radii { pos, vel },
            goal_ratio,
            outer,
        });
    let feedback = (state4(), positive()).prop_map(|(gains, period)| Feedback { gains, period });
    (
        (robot_id(), switch_id(), task_id(), any::<String>(), start),
        ([finite(), finite()], positive(), positive(), samples),
        (feedback, funnel),
    )
        .prop_map(
            |(
                (robot, switch, task, policy, start),
                (origin, duration, period, samples),
                (feedback, funnel),
            )| {
                PolicySwitch {
                    robot,
                    switch,
                    task,
                    policy,
                    start,
                    origin,
                    duration,
                    reference: Reference { period, samples },
                    feedback,
                    funnel,
                }
            },
        )
}

fn event() -> impl Strategy<Value = Event> {
    use EventKind::*;
    let kind = prop_oneof![
        state().prop_map(|state| Accepted { state }),
        Just(Started),
        (switch_id(), any::<String>(), any::<u32>(), finite()).prop_map(
            |(switch, policy, policies_to_go, time_to_go)| {
                Switch {
                    switch,
                    policy,
                    policies_to_go,
                    time_to_go,
                }
            }
        ),
        (any::<u32>(), any::<u32>()).prop_map(|(goal_index, loop_index)| GoalReached {
            goal_index,
            loop_index
        }),
        any::<u32>().prop_map(|loop_index| LoopDone { loop_index }),
        (switch_id(), state4()).prop_map(|(switch, state)| DomainExit { switch, state }),
        (switch_id(), any::<String>(), finite()).prop_map(|(switch, policy, time_to_go)| Recaptured {
            switch,
            policy,
            time_to_go
        }),
        (state4(), prop::option::of(any::<String>())).prop_map(|(state, why)| Balancing { state, why }),
        (
            switch_id(),
            any::<String>(),
            finite(),
            prop::collection::vec(any::<String>(), 0..=MAX_LISTED_OBSTACLES)
        )
            .prop_map(|(switch, policy, time_to_go, obstacles)| Rerouted {
                switch,
                policy,
                time_to_go,
                obstacles
            }),
        prop::collection::vec(any::<String>(), 0..=MAX_LISTED_OBSTACLES)
            .prop_map(|obstacles| Blocked { obstacles }),
        any::<String>().prop_map(|reason| Paused { reason }),
        Just(Resumed),
        Just(Done),
        error().prop_map(|e| Failed {
            code: e.code,
            message: e.message
        }),
        Just(Cancelled),
    ];
    (robot_id(), task_id(), finite(), kind).prop_map(|(robot, task, time, kind)| Event {
        robot,
        task,
        time,
        kind,
    })
}

fn obstacle(id: String) -> impl Strategy<Value = Obstacle> {
    let coordinate = || -MAX_OBSTACLE_COORDINATE..=MAX_OBSTACLE_COORDINATE;
    let extent = || 1e-9..=MAX_OBSTACLE_EXTENT;
    let speed = || -MAX_OBSTACLE_SPEED..=MAX_OBSTACLE_SPEED;
    let circle = ([coordinate(), coordinate()], extent())
        .prop_map(|(center, radius)| ObstacleShape::Circle { center, radius });
    let rect = ([coordinate(), coordinate()], [extent(), extent()])
        .prop_map(|(center, half_extents)| ObstacleShape::Box { center, half_extents });
    let velocity = prop_oneof![Just([0.0, 0.0]), [speed(), speed()]];
    let ttl = prop::option::of(1e-9..=MAX_OBSTACLE_TTL);
    (prop_oneof![circle, rect], velocity, ttl).prop_map(move |(shape, velocity, ttl)| Obstacle {
        id: ObstacleId::new(id.clone()).unwrap(),
        shape,
        velocity,
        ttl,
    })
}

fn obstacle_update() -> impl Strategy<Value = ObstacleUpdate> {
    // Ids unique within an update, as the decoder requires.
    prop::collection::btree_set(ID, 0..40)
        .prop_flat_map(|ids| ids.into_iter().map(obstacle).collect::<Vec<_>>())
        .prop_map(|obstacles| ObstacleUpdate { obstacles })
}

fn reply<T: std::fmt::Debug>(ok: impl Strategy<Value = T>) -> impl Strategy<Value = Reply<T>> {
    prop_oneof![ok.prop_map(Reply::Ok), error().prop_map(Reply::Error)]
}

fn round_trips<T: Message + PartialEq + std::fmt::Debug>(m: &T) -> Result<(), TestCaseError> {
    let bytes = encode(m).map_err(|e| TestCaseError::fail(format!("encode: {e}")))?;
    let back: T = decode(&bytes).map_err(|e| TestCaseError::fail(format!("decode: {e}")))?;
    prop_assert_eq!(&back, m);
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn pose_updates_round_trip(m in pose()) { round_trips(&m)?; }

    #[test]
    fn task_submits_round_trip(m in submit()) { round_trips(&m)?; }

    #[test]
    fn task_cancels_round_trip(task in task_id()) { round_trips(&TaskCancel { task })?; }

    #[test]
    fn task_status_requests_round_trip(task in prop::option::of(task_id()), robot in prop::option::of(robot_id())) {
        round_trips(&TaskStatusRequest { task, robot })?;
    }

    #[test]
    fn task_status_replies_round_trip(m in reply(status())) { round_trips(&m)?; }

    #[test]
    fn task_list_replies_round_trip(m in reply(prop::collection::vec(status(), 0..8).prop_map(|tasks| TaskList { tasks }))) {
        round_trips(&m)?;
    }

    #[test]
    fn map_puts_round_trip(m in map_file()) { round_trips(&m)?; }

    #[test]
    fn map_get_replies_round_trip(m in reply((map_file(), "[0-9a-f]{64}").prop_map(|(map, version)| MapData { version, map }))) {
        round_trips(&m)?;
        round_trips(&MapGet {})?;
    }

    #[test]
    fn map_put_replies_round_trip(m in reply(map_version())) { round_trips(&m)?; }

    #[test]
    fn events_round_trip(m in event()) { round_trips(&m)?; }

    #[test]
    fn obstacle_updates_round_trip(m in obstacle_update()) { round_trips(&m)?; }

    #[test]
    fn policy_switches_round_trip(m in policy_switch()) {
        round_trips(&m)?;
        // navd sends a switch as a header and a body encoded apart.
        let body = EncodedBody::new(m.duration, &m.reference, &m.feedback, &m.funnel).unwrap();
        let header = SwitchHeader {
            robot: &m.robot,
            switch: m.switch,
            task: &m.task,
            policy: &m.policy,
            start: m.start,
            origin: m.origin,
        };
        let bytes = encode_switch(&header, &body).unwrap().to_vec();
        prop_assert_eq!(decode::<PolicySwitch>(&bytes).unwrap(), m);
    }

    #[test]
    fn reference_samples_round_trip(robot in robot_id(), switch in switch_id(), point in (0.0..1e6f64).prop_flat_map(point)) {
        round_trips(&ReferenceSample { robot, switch, point })?;
    }
}

// ---- no panic, short errors -------------------------------------------------

/// Every decoder entry point (every published message) on `bytes`: no panic,
/// and an error short whatever the input.
fn decodes_calmly(bytes: &[u8]) -> Result<(), TestCaseError> {
    for spec in MESSAGES {
        if let Err(e) = (spec.check)(bytes) {
            let chars = e.message.chars().count();
            prop_assert!(
                chars <= MAX_ERROR_CHARS,
                "{}: an error of {} characters: {:.300}",
                spec.name,
                chars,
                e.message
            );
        }
    }
    Ok(())
}

/// Field names of every message, so random JSON hits real fields.
const FIELDS: &[&str] = &[
    "schema",
    "robot",
    "task",
    "goal",
    "kind",
    "x",
    "y",
    "vx",
    "vy",
    "goals",
    "loops",
    "optimality",
    "start",
    "at",
    "time",
    "state",
    "lean",
    "executing",
    "switch",
    "elapsed",
    "name",
    "format",
    "text",
    "image",
    "version",
    "ok",
    "error",
    "code",
    "message",
    "tasks",
    "progress",
    "times",
    "policy",
    "origin",
    "duration",
    "reference",
    "period",
    "samples",
    "t",
    "pos",
    "vel",
    "feedback",
    "gains",
    "funnel",
    "goal_ratio",
    "outer",
    "accepted",
    "obstacles",
    "id",
    "shape",
    "circle",
    "box",
    "center",
    "radius",
    "half_extents",
    "velocity",
    "ttl",
];

/// Values that mean something somewhere.
const WORDS: &[&str] = &[
    "point",
    "patrol",
    "forever",
    "fastest",
    "shortest",
    "now",
    "after_current",
    "shapes",
    "ros",
    "bb1",
    "t1",
    "lab",
    "UDUK",
    "",
    "QQ==",
    "!!!",
    "bad_json",
    "failed",
    "running",
    "rerouted",
    "blocked",
    "person-1",
];

fn json() -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        finite().prop_map(Value::from),
        Just(Value::from(1)),
        prop::sample::select(WORDS).prop_map(Value::from),
        ".{0,20}".prop_map(Value::from),
    ];
    leaf.prop_recursive(4, 64, 8, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..8).prop_map(Value::Array),
            prop::collection::vec((prop::sample::select(FIELDS), inner), 0..8)
                .prop_map(|kv| Value::Object(kv.into_iter().map(|(k, v)| (k.to_owned(), v)).collect())),
        ]
    })
}

/// A JSON object of message fields, `"schema": 2` mostly included, so that
/// decoding gets past the envelope to the message's shape and rules.
fn message_json() -> impl Strategy<Value = Vec<u8>> {
    (
        prop::collection::vec((prop::sample::select(FIELDS), json()), 0..10),
        any::<u8>(),
    )
        .prop_map(|(kv, dice)| {
            let mut object: serde_json::Map<String, Value> =
                kv.into_iter().map(|(k, v)| (k.to_owned(), v)).collect();
            if dice < 230 {
                object.insert("schema".into(), Value::from(1));
            }
            serde_json::to_vec(&Value::Object(object)).unwrap()
        })
}

/// Raw tokens, some of them not JSON, for splicing into payloads.
const TOKENS: &[&str] = &[
    "1e999",
    "-1e999",
    "NaN",
    "Infinity",
    "-0",
    "1.0",
    "1e-400",
    "18446744073709551616",
    "-1",
    "null",
    "\"",
    "\\",
    "\\u0000",
    "\\ud800",
    "{",
    "}",
    "[",
    "]",
    ",",
    ":",
    "\"schema\":2,",
    "\"kind\":\"patrol\"",
    "\u{fffd}",
    "\u{1}",
];

/// One edit of a payload: cut it, drop a range, or splice a token or bytes in.
fn mutated(seed: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let n = seed.len();
    let edit = prop_oneof![
        (0..=n).prop_map(|i| (i, i, Vec::new(), true)),
        (0..=n, 0..=n).prop_map(|(a, b)| (a.min(b), a.max(b), Vec::new(), false)),
        (0..=n, 0..=n, prop::sample::select(TOKENS)).prop_map(|(a, b, t)| (
            a.min(b),
            a.max(b),
            t.as_bytes().to_vec(),
            false
        )),
        (0..=n, prop::collection::vec(any::<u8>(), 1..8)).prop_map(move |(a, bytes)| (
            a,
            (a + 1).min(n),
            bytes,
            false
        )),
    ];
    prop::collection::vec(edit, 1..4).prop_map(move |edits| {
        let mut bytes = seed.clone();
        for (a, b, insert, truncate) in edits {
            let (a, b) = (a.min(bytes.len()), b.min(bytes.len()));
            if truncate {
                bytes.truncate(a);
            } else {
                bytes.splice(a..b, insert);
            }
        }
        bytes
    })
}

fn example_payloads() -> Vec<Vec<u8>> {
    fixtures::all()
        .into_iter()
        .map(|e| e.pretty.into_bytes())
        .chain(corpus().into_iter().map(|(_, bytes)| bytes))
        .collect()
}

/// The checked-in corpus, `tests/corpus/`: a payload per file, each a kind
/// of hostile input met before (a 0 × 0 PGM, 1e999 in an unknown field, a
/// 20,000-deep array, CBOR, …). Replayed whole by
/// `every_decoder_takes_the_corpus_calmly` and the seeds of the mutations.
fn corpus() -> Vec<(String, Vec<u8>)> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
        .into_iter()
        .map(|f| {
            (
                f.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&f).unwrap(),
            )
        })
        .collect()
}

#[test]
fn every_decoder_takes_the_corpus_calmly() {
    let corpus = corpus();
    assert!(corpus.len() >= 19, "{} files", corpus.len());
    for (name, bytes) in corpus {
        if let Err(e) = decodes_calmly(&bytes) {
            panic!("{name}: {e}");
        }
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn no_panic_for_any_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        decodes_calmly(&bytes)?;
    }

    #[test]
    fn no_panic_for_any_json(bytes in message_json()) {
        decodes_calmly(&bytes)?;
    }

    #[test]
    fn no_panic_for_mutated_payloads(bytes in prop::sample::select(example_payloads()).prop_flat_map(mutated)) {
        decodes_calmly(&bytes)?;
    }
}

// ---- bounded echoes and regressions -----------------------------------------

#[test]
fn a_megabyte_field_value_gives_a_short_error() {
    let big = "x".repeat(1 << 20);
    let payloads = [
        format!(r#"{{"schema":2,"robot":"{big}","goal":{{"kind":"point","x":1,"y":1}}}}"#),
        format!(r#"{{"schema":2,"robot":"bb1","goal":{{"kind":"{big}","x":1,"y":1}}}}"#),
        format!(r#"{{"schema":2,"robot":"bb1","goal":{{"kind":"point","x":"{big}","y":1}}}}"#),
        format!(r#"{{"schema":"{big}"}}"#),
        format!(r#"{{"schema":[{}1]}}"#, "1,".repeat(1 << 19)),
        format!(r#"{{"schema":2,"task":"{big}"}}"#),
        format!(r#"{{"schema":2,"name":"m","format":"{big}","text":"x"}}"#),
        format!(r#"{{"schema":2,"name":"m","format":"ros","text":"x","image":"{big}!"}}"#),
        format!(
            r#"{{"schema":2,"time":1,"state":[0,0,0,0],"lean":[0,0],"executing":{{"switch":"{big}","elapsed":0}}}}"#
        ),
        format!(
            r#"{{"schema":2,"obstacles":[{{"id":"{big}","shape":{{"circle":{{"center":[0,0],"radius":1}}}}}}]}}"#
        ),
        format!(r#"{{"schema":2,"obstacles":[{{"id":"a","shape":{{"{big}":{{}}}}}}]}}"#),
    ];
    for payload in &payloads {
        for spec in MESSAGES {
            if let Err(e) = (spec.check)(payload.as_bytes()) {
                assert!(
                    e.message.chars().count() <= MAX_ERROR_CHARS,
                    "{}: {} characters: {:.300}",
                    spec.name,
                    e.message.len(),
                    e.message
                );
            }
        }
    }
    let e = decode::<TaskSubmit>(payloads[0].as_bytes()).unwrap_err();
    assert_eq!(e.code, ErrorCode::BadJson);
    assert!(e.message.contains("invalid robot id \"xxxx"), "{}", e.message);
    assert!(e.message.contains("… (1048576 bytes)"), "{}", e.message);
    let e = decode::<TaskSubmit>(payloads[1].as_bytes()).unwrap_err();
    assert!(
        e.message.contains("expected `point` or `patrol`"),
        "{}",
        e.message
    );
}

#[test]
fn an_image_that_is_not_base64_is_a_bad_request() {
    for image in ["!!!!", "QR==", "QQ", " QQ==", "QQ==\\n", "QUFBQQ==QQ==", "Q==="] {
        let payload = format!(r#"{{"schema":2,"name":"m","format":"ros","text":"x","image":"{image}"}}"#);
        let e = decode::<MapFile>(payload.as_bytes()).expect_err(image);
        assert_eq!(e.code, ErrorCode::BadRequest, "{image}: {e}");
        assert!(e.message.starts_with("the image is not base64 ("), "{image}: {e}");
        assert!(e.message.contains("b64encode"), "{image}: {e}");
    }
    // Not an image at all is still a shape error.
    let payload = br#"{"schema":2,"name":"m","format":"ros","text":"x","image":7}"#;
    assert_eq!(decode::<MapFile>(payload).unwrap_err().code, ErrorCode::BadJson);
}
