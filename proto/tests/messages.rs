//! How payloads are encoded, decoded and rejected.

mod fixtures;

use gracenav_proto::schema::MESSAGES;
use gracenav_proto::*;
use serde_json::{json, Value};

fn code_of<T: Message + std::fmt::Debug>(payload: &[u8]) -> ErrorCode {
    decode::<T>(payload).expect_err("should be rejected").code
}

fn json_bytes(v: Value) -> Vec<u8> {
    serde_json::to_vec(&v).unwrap()
}

fn pose_json() -> Value {
    json!({"schema": 2, "time": 1.0, "state": [0.0, 0.0, 0.0, 0.0], "lean": [0.0, 0.0]})
}

#[test]
fn every_message_round_trips() {
    for example in fixtures::all() {
        (example.round_trip)();
    }
}

#[test]
fn every_message_has_an_example() {
    let examples = fixtures::all();
    for spec in MESSAGES {
        assert!(
            examples.iter().any(|e| e.message == spec.name),
            "{} has no example in tests/fixtures",
            spec.name
        );
    }
    for e in &examples {
        assert!(schema::find(e.message).is_some(), "{}: no such message", e.id());
    }
}

#[test]
fn every_payload_starts_with_the_schema_version() {
    for example in fixtures::all() {
        let v: Value = serde_json::from_str(&example.pretty).unwrap();
        assert_eq!(v["schema"], json!(SCHEMA_VERSION), "{}", example.id());
        assert!(
            example
                .pretty
                .starts_with(&format!("{{\n  \"schema\": {SCHEMA_VERSION}")),
            "{}",
            example.id()
        );
    }
    let bytes = encode(&TaskCancel {
        task: fixtures::task(),
    })
    .unwrap();
    assert_eq!(bytes, br#"{"schema":2,"task":"t7"}"#);
}

#[test]
fn a_wrong_schema_version_is_rejected_with_schema_version() {
    for version in [
        json!(SCHEMA_VERSION + 1),
        json!(1),
        json!(0),
        json!("2"),
        json!(2.5),
        json!(null),
    ] {
        let mut v = pose_json();
        v["schema"] = version.clone();
        let err = decode::<PoseUpdate>(&json_bytes(v)).unwrap_err();
        assert_eq!(err.code, ErrorCode::SchemaVersion, "{version}: {err}");
    }
    let mut v = pose_json();
    v.as_object_mut().unwrap().remove("schema");
    assert_eq!(code_of::<PoseUpdate>(&json_bytes(v)), ErrorCode::SchemaVersion);
}

#[test]
fn a_future_version_is_reported_as_such_even_if_its_shape_changed() {
    let v2 = json!({"schema": 99, "t": 1.0, "pose": {"x": 0.0}});
    assert_eq!(code_of::<PoseUpdate>(&json_bytes(v2)), ErrorCode::SchemaVersion);
}

#[test]
fn malformed_json_is_rejected_with_bad_json() {
    let cases: [&[u8]; 7] = [
        b"",
        b"{\"schema\":2,",
        b"not json",
        b"[1, 2]",
        b"\"schema\"",
        br#"{"schema":2,"time":"soon","state":[0,0,0,0],"lean":[0,0]}"#,
        br#"{"schema":2,"time":1,"state":[0,0,0],"lean":[0,0]}"#,
    ];
    for payload in cases {
        let err = decode::<PoseUpdate>(payload).unwrap_err();
        assert_eq!(
            err.code,
            ErrorCode::BadJson,
            "{:?}: {err}",
            String::from_utf8_lossy(payload)
        );
    }
}

#[test]
fn a_missing_field_is_bad_json() {
    let mut v = pose_json();
    v.as_object_mut().unwrap().remove("lean");
    let err = decode::<PoseUpdate>(&json_bytes(v)).unwrap_err();
    assert_eq!(err.code, ErrorCode::BadJson);
    assert!(err.message.contains("lean"), "{err}");
}

#[test]
fn an_overflowing_number_is_rejected_with_not_finite() {
    for literal in ["1e999", "-1e999", "1.5e400"] {
        let payload =
            format!(r#"{{"schema":2,"time":1.0,"state":[0.0,{literal},0.0,0.0],"lean":[0.0,0.0]}}"#);
        let err = decode::<PoseUpdate>(payload.as_bytes()).unwrap_err();
        assert_eq!(err.code, ErrorCode::NotFinite, "{literal}: {err}");
    }
}

#[test]
fn nan_and_infinity_tokens_are_reported_as_not_finite() {
    // What Python's json.dumps writes for float("nan") and float("-inf").
    for token in ["NaN", "Infinity", "-Infinity"] {
        let payload =
            format!("{{\"schema\":2,\n\"time\":1.0,\"state\":[0.0,{token},0.0,0.0],\"lean\":[0.0,0.0]}}");
        let err = decode::<PoseUpdate>(payload.as_bytes()).unwrap_err();
        assert_eq!(err.code, ErrorCode::NotFinite, "{token}: {err}");
    }
    assert_eq!(
        code_of::<PoseUpdate>(b"{\"schema\":2,\"time\":Nope}"),
        ErrorCode::BadJson
    );
}

#[test]
fn encoding_a_non_finite_number_fails_with_not_finite_and_names_it() {
    let mut switch = fixtures::policy_switch();
    switch.reference.samples[1].y.lean = f64::NAN;
    let err = encode(&switch).unwrap_err();
    assert_eq!(err.code, ErrorCode::NotFinite);
    assert!(err.message.contains("reference.samples[1].y.lean"), "{err}");

    let mut pose = PoseUpdate {
        time: 0.0,
        state: [0.0; 4],
        lean: [0.0; 2],
        executing: None,
    };
    pose.state[2] = f64::INFINITY;
    assert_eq!(encode_pretty(&pose).unwrap_err().code, ErrorCode::NotFinite);
}

#[test]
fn too_many_goals_are_rejected_with_too_many_goals() {
    let mut submit = fixtures::patrol_submit();
    let Goal::Patrol { goals, .. } = &mut submit.goal else {
        unreachable!()
    };
    let one = goals[0];
    goals.resize(Limits::default().max_goals + 1, one);
    let bytes = encode(&submit).unwrap();
    assert_eq!(code_of::<TaskSubmit>(&bytes), ErrorCode::TooManyGoals);

    let strict = Limits {
        max_goals: 3,
        ..Limits::default()
    };
    let four = encode(&fixtures::patrol_submit()).unwrap();
    assert!(decode::<TaskSubmit>(&four).is_ok());
    assert_eq!(
        decode_with::<TaskSubmit>(&four, &strict).unwrap_err().code,
        ErrorCode::TooManyGoals
    );
}

#[test]
fn an_empty_patrol_or_zero_loops_is_a_bad_request() {
    for goal in [
        json!({"kind": "patrol", "goals": [], "loops": 1}),
        json!({"kind": "patrol", "goals": [{"x": 1.0, "y": 1.0, "vx": 0.0, "vy": 0.0}], "loops": 0}),
    ] {
        let v = json!({"schema": 2, "robot": "bb1", "goal": goal});
        assert_eq!(
            code_of::<TaskSubmit>(&json_bytes(v)),
            ErrorCode::BadRequest,
            "{goal}"
        );
    }
}

#[test]
fn loops_are_a_count_or_forever() {
    let submit = |loops: Value| {
        let goal =
            json!({"kind": "patrol", "goals": [{"x": 1.0, "y": 1.0, "vx": 0.0, "vy": 0.0}], "loops": loops});
        decode::<TaskSubmit>(&json_bytes(json!({"schema": 2, "robot": "bb1", "goal": goal})))
    };
    let loops_of = |t: TaskSubmit| match t.goal {
        Goal::Patrol { loops, .. } => loops,
        Goal::Point { .. } => unreachable!(),
    };
    assert_eq!(loops_of(submit(json!(3)).unwrap()), Loops::Count(3));
    assert_eq!(loops_of(submit(json!("forever")).unwrap()), Loops::Forever);
    for bad in [
        json!(-1),
        json!("sometimes"),
        json!(2.5),
        json!(null),
        json!(5_000_000_000u64),
    ] {
        assert_eq!(submit(bad.clone()).unwrap_err().code, ErrorCode::BadJson, "{bad}");
    }
}

#[test]
fn optional_task_fields_take_their_defaults() {
    let v = json!({"schema": 2, "robot": "bb1", "goal": {"kind": "point", "x": 2.0, "y": 2.0}});
    let t = decode::<TaskSubmit>(&json_bytes(v)).unwrap();
    assert_eq!(t, fixtures::point_submit());
    assert_eq!(t.optimality, Optimality::Fastest);
    assert_eq!(t.start, Start::Now);
}

#[test]
fn invalid_ids_in_a_message_are_bad_json() {
    for robot in ["", "bb/1", "bb*", "robot with spaces"] {
        let v = json!({"schema": 2, "robot": robot, "goal": {"kind": "point", "x": 0.0, "y": 0.0}});
        let err = decode::<TaskSubmit>(&json_bytes(v)).unwrap_err();
        assert_eq!(err.code, ErrorCode::BadJson, "{robot:?}");
        assert!(err.message.contains("invalid robot id"), "{err}");
    }
}

#[test]
fn an_oversized_payload_is_rejected_before_parsing() {
    let limits = Limits {
        max_payload_bytes: 16,
        ..Limits::default()
    };
    let err = decode_with::<MapGet>(b"{\"schema\":2}      ", &limits).unwrap_err();
    assert_eq!(err.code, ErrorCode::BadRequest);
}

#[test]
fn unknown_fields_are_ignored() {
    let mut v = pose_json();
    v["added_in_a_later_minor"] = json!({"anything": [1, 2]});
    assert!(decode::<PoseUpdate>(&json_bytes(v)).is_ok());
}

#[test]
fn a_spliced_switch_decodes_as_the_switch_it_was_made_of() {
    let s = fixtures::policy_switch();
    let body = EncodedBody::new(s.duration, &s.reference, &s.feedback, &s.funnel).unwrap();
    let header = SwitchHeader {
        robot: &s.robot,
        switch: s.switch,
        task: &s.task,
        policy: &s.policy,
        start: s.start,
        origin: s.origin,
    };
    let bytes = encode_switch(&header, &body).unwrap().to_vec();
    assert!(
        bytes.starts_with(br#"{"schema":2,"#),
        "{}",
        String::from_utf8_lossy(&bytes)
    );
    assert_eq!(decode::<PolicySwitch>(&bytes).unwrap(), s);
    let whole: Value = serde_json::from_slice(&encode(&s).unwrap()).unwrap();
    assert_eq!(serde_json::from_slice::<Value>(&bytes).unwrap(), whole);
}

#[test]
fn spliced_switches_share_their_body_rather_than_copy_it() {
    let s = fixtures::policy_switch();
    let body = EncodedBody::new(s.duration, &s.reference, &s.feedback, &s.funnel).unwrap();
    let header = |switch| SwitchHeader {
        robot: &s.robot,
        switch,
        task: &s.task,
        policy: &s.policy,
        start: s.start,
        origin: s.origin,
    };
    let a = encode_switch(&header(SwitchId(1)), &body).unwrap();
    let b = encode_switch(&header(SwitchId(2)), &body).unwrap();
    assert_eq!(a.body.as_ptr(), b.body.as_ptr());
    assert_ne!(a.head, b.head);
    assert_eq!(a.len(), a.to_vec().len());
}

#[test]
fn a_spliced_switch_refuses_what_json_cannot_carry() {
    let mut s = fixtures::policy_switch();
    s.reference.samples[1].x.torque = f64::NAN;
    let err = EncodedBody::new(s.duration, &s.reference, &s.feedback, &s.funnel).unwrap_err();
    assert_eq!(err.code, ErrorCode::NotFinite);
}

#[test]
fn reference_values_are_written_with_single_precision() {
    let axis = AxisReference {
        pos: 0.1 + 1e-12,
        lean: std::f64::consts::PI,
        ..AxisReference::default()
    };
    let json = serde_json::to_string(&axis).unwrap();
    assert!(json.contains(r#""pos":0.1,"#), "{json}");
    assert!(json.contains(r#""lean":3.1415927,"#), "{json}");
    let back: AxisReference = serde_json::from_str(&json).unwrap();
    assert!((back.pos - axis.pos).abs() < 1e-7 && (back.lean - axis.lean).abs() < 1e-6);
}

#[test]
fn a_switch_with_unordered_or_too_many_samples_is_a_bad_request() {
    let mut s = fixtures::policy_switch();
    s.reference.samples.swap(0, 1);
    assert_eq!(
        code_of::<PolicySwitch>(&encode(&s).unwrap()),
        ErrorCode::BadRequest
    );

    let s = fixtures::policy_switch();
    let strict = Limits {
        max_reference_samples: 2,
        ..Limits::default()
    };
    let err = decode_with::<PolicySwitch>(&encode(&s).unwrap(), &strict).unwrap_err();
    assert_eq!(err.code, ErrorCode::BadRequest);

    let mut s = fixtures::policy_switch();
    s.funnel.goal_ratio = 1.5;
    assert_eq!(
        code_of::<PolicySwitch>(&encode(&s).unwrap()),
        ErrorCode::BadRequest
    );

    let mut s = fixtures::policy_switch();
    s.feedback.period = 0.0;
    assert_eq!(
        code_of::<PolicySwitch>(&encode(&s).unwrap()),
        ErrorCode::BadRequest
    );
}

#[test]
fn a_negative_elapsed_time_is_a_bad_request() {
    let mut v = pose_json();
    v["executing"] = json!({"switch": 3, "elapsed": -0.1});
    assert_eq!(code_of::<PoseUpdate>(&json_bytes(v)), ErrorCode::BadRequest);
}

#[test]
fn events_carry_their_kind_beside_the_common_fields() {
    let bytes = br#"{"schema":2,"robot":"bb1","task":"t7","time":5.0,"kind":"goal_reached","goal_index":2,"loop_index":1}"#;
    let e = decode::<Event>(bytes).unwrap();
    assert_eq!(
        e.kind,
        EventKind::GoalReached {
            goal_index: 2,
            loop_index: 1
        }
    );
    let unknown = br#"{"schema":2,"robot":"bb1","task":"t7","time":5.0,"kind":"exploded"}"#;
    assert_eq!(code_of::<Event>(unknown), ErrorCode::BadJson);
}

#[test]
fn an_error_reply_decodes_to_its_error() {
    let bytes = br#"{"schema":2,"error":{"code":"unknown_task","message":"no task t99"}}"#;
    let reply = decode::<Reply<TaskStatus>>(bytes).unwrap();
    let err = reply.into_result().unwrap_err();
    assert_eq!(err, ProtoError::new(ErrorCode::UnknownTask, "no task t99"));
    let unknown_code = br#"{"schema":2,"error":{"code":"oops","message":""}}"#;
    assert_eq!(code_of::<Reply<TaskStatus>>(unknown_code), ErrorCode::BadJson);
}

#[test]
fn a_decode_error_can_be_sent_back_as_a_reply() {
    let err = decode::<TaskCancel>(b"{").unwrap_err();
    let reply: Reply<TaskStatus> = Err(err.clone()).into();
    let back = decode::<Reply<TaskStatus>>(&encode(&reply).unwrap()).unwrap();
    assert_eq!(back.into_result(), Err(err));
}

#[test]
fn map_images_must_be_valid_base64_and_match_the_format() {
    let map = |format: &str, image: Option<&str>| {
        let mut v = json!({"schema": 2, "name": "m", "format": format, "text": "resolution: 0.05\n"});
        if let Some(i) = image {
            v["image"] = json!(i);
        }
        decode::<MapFile>(&json_bytes(v))
    };
    assert_eq!(
        map("ros", Some("UDU=")).unwrap().image,
        Some(Base64Bytes(b"P5".to_vec()))
    );
    // Well-formed JSON of the right shape, but an unusable map: bad_request,
    // like any map navd cannot read (issue 16).
    assert_eq!(
        map("ros", Some("not base64!")).unwrap_err().code,
        ErrorCode::BadRequest
    );
    assert_eq!(map("ros", None).unwrap_err().code, ErrorCode::BadRequest);
    assert_eq!(
        map("shapes", Some("UDU=")).unwrap_err().code,
        ErrorCode::BadRequest
    );
    assert_eq!(map("png", None).unwrap_err().code, ErrorCode::BadJson);
}

#[test]
fn an_oversized_map_is_a_bad_request() {
    let limits = Limits {
        max_map_bytes: 10,
        ..Limits::default()
    };
    let bytes = encode(&MapFile {
        name: MapName::new("m").unwrap(),
        format: MapFormat::Shapes,
        text: "x".repeat(11),
        image: None,
    })
    .unwrap();
    assert_eq!(
        decode_with::<MapFile>(&bytes, &limits).unwrap_err().code,
        ErrorCode::BadRequest
    );
}

#[test]
fn every_error_code_is_spelled_as_documented() {
    for code in ErrorCode::ALL {
        assert_eq!(serde_json::to_value(code).unwrap(), json!(code.as_str()));
        assert_eq!(code.to_string(), code.as_str());
    }
}

#[test]
fn a_reply_has_exactly_one_of_ok_and_error_and_may_grow_fields() {
    let both = br#"{"schema":2,"ok":{"name":"m","version":"v"},"error":{"code":"busy","message":""}}"#;
    assert_eq!(code_of::<Reply<MapVersion>>(both), ErrorCode::BadJson);
    assert_eq!(
        code_of::<Reply<MapVersion>>(br#"{"schema":2}"#),
        ErrorCode::BadJson
    );
    let extra = br#"{"schema":2,"ok":{"name":"m","version":"v"},"took":0.2}"#;
    assert!(matches!(decode::<Reply<MapVersion>>(extra), Ok(Reply::Ok(_))));
}

// ---- the README's promises (issue 16) -----------------------------------------

fn submit_json(start: Value) -> Value {
    json!({"schema": 2, "robot": "bb1", "goal": {"kind": "point", "x": 2.0, "y": 2.0}, "start": start})
}

fn patrol_json(loops: Value) -> Value {
    let goal =
        json!({"kind": "patrol", "goals": [{"x": 1.0, "y": 1.0, "vx": 0.0, "vy": 0.0}], "loops": loops});
    json!({"schema": 2, "robot": "bb1", "goal": goal})
}

#[test]
fn unknown_fields_inside_start_are_ignored() {
    let start = json!({"at": 1767225600.0, "extra": 1, "note": {"why": [1, "two"]}});
    let t = decode::<TaskSubmit>(&json_bytes(submit_json(start))).unwrap();
    assert_eq!(t.start, Start::At(1767225600.0));
    for (start, expected) in [
        (json!("now"), Start::Now),
        (json!("after_current"), Start::AfterCurrent),
        (json!({"at": 5.0}), Start::At(5.0)),
    ] {
        let t = decode::<TaskSubmit>(&json_bytes(submit_json(start.clone()))).unwrap();
        assert_eq!(t.start, expected, "{start}");
    }
    for bad in [
        json!("later"),
        json!({}),
        json!({"at": "soon"}),
        json!(5),
        json!(null),
    ] {
        let err = decode::<TaskSubmit>(&json_bytes(submit_json(bad.clone()))).unwrap_err();
        assert_eq!(err.code, ErrorCode::BadJson, "{bad}: {err}");
    }
    let err = decode::<TaskSubmit>(&json_bytes(submit_json(json!({"extra": 1})))).unwrap_err();
    assert!(err.message.contains("`at`"), "{err}");

    // The same holds for a switch's `start`.
    let mut switch: Value = serde_json::from_slice(&encode(&fixtures::policy_switch()).unwrap()).unwrap();
    switch["start"] = json!({"after": 42, "why": "sent ahead"});
    let s = decode::<PolicySwitch>(&json_bytes(switch)).unwrap();
    assert_eq!(s.start, SwitchStart::After(SwitchId(42)));
}

#[test]
fn an_overflowing_number_in_an_unknown_field_is_not_finite() {
    let mut top = pose_json();
    top["zz"] = json!(0.0);
    let nested =
        json!({"schema": 2, "robot": "bb1", "goal": {"kind": "point", "x": 2.0, "y": 2.0, "zz": 0.0}});
    let deep = json!({"schema": 2, "zz": {"a": [true, null, "s", {"b": 0.0}]}});
    for literal in ["1e999", "-1e999", "1.5e400"] {
        let write = |v: &Value| {
            serde_json::to_string(v)
                .unwrap()
                .replace("0.0}", &format!("{literal}}}"))
        };
        let top = write(&top);
        let err = decode::<PoseUpdate>(top.as_bytes()).unwrap_err();
        assert_eq!(err.code, ErrorCode::NotFinite, "{top}: {err}");
        let nested = serde_json::to_string(&nested)
            .unwrap()
            .replace("\"zz\":0.0", &format!("\"zz\":{literal}"));
        let err = decode::<TaskSubmit>(nested.as_bytes()).unwrap_err();
        assert_eq!(err.code, ErrorCode::NotFinite, "{nested}: {err}");
        let deep = write(&deep);
        let err = decode::<MapGet>(deep.as_bytes()).unwrap_err();
        assert_eq!(err.code, ErrorCode::NotFinite, "{deep}: {err}");
    }
    // Big but finite numbers in unknown fields stay ignored.
    let ok = br#"{"schema":2,"zz":[1e300,-1e300,123456789012345678901234567890]}"#;
    assert!(decode::<MapGet>(ok).is_ok());
    // NaN and Infinity are not JSON anywhere.
    let nan = br#"{"schema":2,"zz":{"a":NaN}}"#;
    assert_eq!(code_of::<MapGet>(nan), ErrorCode::NotFinite);
}

#[test]
fn a_start_time_in_the_past_means_now() {
    // The decoder keeps the time; navd starts a task whose time has come
    // (`at <= now`) at once, as the README says.
    for at in [-1.0, -1767225600.0, 0.0, 1.0] {
        let t = decode::<TaskSubmit>(&json_bytes(submit_json(json!({"at": at})))).unwrap();
        assert_eq!(t.start, Start::At(at));
    }
    let err = decode::<TaskSubmit>(
        br#"{"schema":2,"robot":"bb1","goal":{"kind":"point","x":2.0,"y":2.0},"start":{"at":-1e999}}"#,
    )
    .unwrap_err();
    assert_eq!(err.code, ErrorCode::NotFinite, "{err}");
}

#[test]
fn integer_fields_accept_integral_floats() {
    let mut v = pose_json();
    v["schema"] = json!(2.0);
    v["executing"] = json!({"switch": 42.0, "elapsed": 0.5});
    let pose = decode::<PoseUpdate>(&json_bytes(v)).unwrap();
    assert_eq!(pose.executing.unwrap().switch, SwitchId(42));

    let loops_of = |v: Value| match decode::<TaskSubmit>(&json_bytes(v)).unwrap().goal {
        Goal::Patrol { loops, .. } => loops,
        Goal::Point { .. } => unreachable!(),
    };
    assert_eq!(loops_of(patrol_json(json!(3.0))), Loops::Count(3));
    assert_eq!(loops_of(patrol_json(json!(4294967295.0))), Loops::Count(u32::MAX));
    let mut v = patrol_json(json!(1.0));
    v["schema"] = json!(2.0);
    assert_eq!(loops_of(v), Loops::Count(1));

    let mut switch: Value = serde_json::from_slice(&encode(&fixtures::policy_switch()).unwrap()).unwrap();
    switch["switch"] = json!(43.0);
    switch["start"] = json!({"after": 42.0});
    let s = decode::<PolicySwitch>(&json_bytes(switch)).unwrap();
    assert_eq!(
        (s.switch, s.start),
        (SwitchId(43), SwitchStart::After(SwitchId(42)))
    );
}

#[test]
fn integer_fields_refuse_fractions_clearly() {
    for loops in [json!(1.5), json!(-1.0), json!(4294967296.0), json!(1e300)] {
        let err = decode::<TaskSubmit>(&json_bytes(patrol_json(loops.clone()))).unwrap_err();
        assert_eq!(err.code, ErrorCode::BadJson, "{loops}: {err}");
        assert!(err.message.contains("whole number"), "{loops}: {err}");
    }
    let err = decode::<TaskSubmit>(&json_bytes(patrol_json(json!(0.0)))).unwrap_err();
    assert_eq!(err.code, ErrorCode::BadRequest, "{err}");

    let mut v = pose_json();
    v["schema"] = json!(1.5);
    let err = decode::<PoseUpdate>(&json_bytes(v)).unwrap_err();
    assert_eq!(err.code, ErrorCode::SchemaVersion);
    assert!(err.message.contains("1.5"), "{err}");

    let mut v = pose_json();
    v["executing"] = json!({"switch": 42.5, "elapsed": 0.5});
    let err = decode::<PoseUpdate>(&json_bytes(v)).unwrap_err();
    assert_eq!(err.code, ErrorCode::BadJson);
    assert!(err.message.contains("42.5"), "{err}");
}

#[test]
fn errors_quote_a_bounded_prefix_of_any_value() {
    let huge = "x".repeat(1 << 20);
    let payloads = [
        submit_json(json!(huge)),
        submit_json(json!({"at": huge})),
        patrol_json(json!(huge)),
        json!({"schema": huge}),
        json!({"schema": 2, "robot": huge, "goal": {"kind": "point", "x": 0.0, "y": 0.0}}),
        json!({"schema": 2, "robot": "bb1", "goal": {"kind": huge}}),
    ];
    for v in payloads {
        let bytes = json_bytes(v);
        for spec in MESSAGES {
            if let Err(e) = (spec.check)(&bytes) {
                assert!(
                    e.message.chars().count() < 700,
                    "{}: {:.200}",
                    spec.name,
                    e.message
                );
            }
        }
    }
}

// ---- dynamic obstacles (issue 14) ---------------------------------------------

fn person() -> Value {
    json!({"id": "person-1", "shape": {"circle": {"center": [1.0, 2.0], "radius": 0.3}}, "velocity": [0.5, 0.0], "ttl": 1.0})
}

fn cart() -> Value {
    json!({"id": "cart", "shape": {"box": {"center": [2.0, 1.0], "half_extents": [0.4, 0.25]}}})
}

fn update_of(obstacles: Vec<Value>) -> Result<ObstacleUpdate, ProtoError> {
    decode::<ObstacleUpdate>(&json_bytes(json!({"schema": 2, "obstacles": obstacles})))
}

/// `person()` with `edit` applied.
fn person_with(edit: impl FnOnce(&mut Value)) -> Result<ObstacleUpdate, ProtoError> {
    let mut p = person();
    edit(&mut p);
    update_of(vec![p])
}

#[track_caller]
fn refused(r: Result<ObstacleUpdate, ProtoError>, code: ErrorCode, needle: &str) {
    let err = r.expect_err("should be refused");
    assert_eq!(err.code, code, "{err}");
    assert!(err.message.contains(needle), "{needle:?} not in: {err}");
}

#[test]
fn an_obstacle_update_decodes_as_documented() {
    let u = update_of(vec![person(), cart()]).unwrap();
    assert_eq!(u, fixtures::obstacle_update());
    // Absent velocity and ttl: at rest, navd's default ttl.
    assert_eq!((u.obstacles[1].velocity, u.obstacles[1].ttl), ([0.0, 0.0], None));
    assert_eq!(u.obstacles[1].shape.center(), [2.0, 1.0]);
    // An empty list clears the source's obstacles; the list itself is required.
    assert_eq!(update_of(vec![]).unwrap(), ObstacleUpdate::default());
    assert_eq!(code_of::<ObstacleUpdate>(br#"{"schema":2}"#), ErrorCode::BadJson);
    let bytes = encode(&fixtures::obstacle_update()).unwrap();
    let text = String::from_utf8(bytes).unwrap();
    assert!(
        !text.contains("\"velocity\":[0.0,0.0]") && !text.contains("\"ttl\":null"),
        "{text}"
    );
}

#[test]
fn the_largest_valid_obstacle_update_fits_the_size_limit_with_room() {
    // The longest ids, boxes, every number a 17-digit mantissa with an
    // exponent, pretty-printed: the most a valid update can need.
    let long = -1.2345678901234567e-300_f64;
    let obstacles: Vec<Value> = (0..MAX_OBSTACLES)
        .map(|i| {
            json!({
                "id": format!("{i:0>64}"),
                "shape": {"box": {"center": [long, long], "half_extents": [1.2345678901234567, 1.2345678901234567]}},
                "velocity": [long, long],
                "ttl": 1.2345678901234567
            })
        })
        .collect();
    let text = serde_json::to_string_pretty(&json!({"schema": 2, "obstacles": obstacles})).unwrap();
    assert!(decode::<ObstacleUpdate>(text.as_bytes()).is_ok());
    assert!(
        2 * text.len() < MAX_OBSTACLE_UPDATE_BYTES,
        "{} bytes: the limit of {MAX_OBSTACLE_UPDATE_BYTES} leaves less than half spare",
        text.len()
    );
}

#[test]
fn unknown_fields_in_an_obstacle_are_ignored() {
    let mut p = person();
    p["confidence"] = json!(0.9);
    p["shape"]["label"] = json!("adult");
    p["shape"]["circle"]["z"] = json!(1.7);
    let u = decode::<ObstacleUpdate>(&json_bytes(json!({"schema": 2, "obstacles": [p], "seq": 7}))).unwrap();
    assert_eq!(u.obstacles[0], fixtures::obstacle_update().obstacles[0]);
}

#[test]
fn an_obstacle_shape_is_exactly_one_of_circle_and_box() {
    let box_ = json!({"center": [0.0, 0.0], "half_extents": [1.0, 1.0]});
    refused(
        person_with(|p| p["shape"]["box"] = box_),
        ErrorCode::BadJson,
        "both `circle` and `box`",
    );
    for shape in [
        json!({}),
        json!({"polygon": {"points": [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]}}),
        json!({"circle": null}),
    ] {
        refused(
            person_with(|p| p["shape"] = shape.clone()),
            ErrorCode::BadJson,
            "needs `circle`",
        );
    }
    refused(
        person_with(|p| p["shape"] = json!("circle")),
        ErrorCode::BadJson,
        "",
    );
    refused(
        person_with(|p| p["shape"] = json!({"circle": {"center": [1.0, 2.0]}})),
        ErrorCode::BadJson,
        "radius",
    );
    refused(
        person_with(|p| p["shape"] = json!({"box": {"center": [1.0, 2.0], "half_extents": [1.0]}})),
        ErrorCode::BadJson,
        "",
    );
    refused(
        person_with(|p| {
            p.as_object_mut().unwrap().remove("shape");
        }),
        ErrorCode::BadJson,
        "shape",
    );
}

#[test]
fn obstacle_ids_follow_the_id_rule_and_are_unique_in_an_update() {
    for id in ["", "a/b", "p*", "person 1", &"x".repeat(65)] {
        refused(
            person_with(|p| p["id"] = json!(id)),
            ErrorCode::BadJson,
            "invalid obstacle id",
        );
    }
    let mut twin = cart();
    twin["id"] = json!("person-1");
    refused(
        update_of(vec![person(), cart(), twin]),
        ErrorCode::BadRequest,
        "obstacles[2] has the id \"person-1\" of obstacles[0]",
    );
}

#[test]
fn obstacle_sizes_are_positive_and_at_most_50_m() {
    for r in [0.0, -0.0, -0.3] {
        refused(
            person_with(|p| p["shape"]["circle"]["radius"] = json!(r)),
            ErrorCode::BadRequest,
            "obstacles[0] (\"person-1\"): shape.circle.radius must be positive",
        );
    }
    for r in [50.001, 1e9] {
        refused(
            person_with(|p| p["shape"]["circle"]["radius"] = json!(r)),
            ErrorCode::BadRequest,
            "larger than the limit of 50 m",
        );
    }
    assert!(person_with(|p| p["shape"]["circle"]["radius"] = json!(50.0)).is_ok());
    let cart_with = |h: Value| {
        let mut c = cart();
        c["shape"]["box"]["half_extents"] = h;
        update_of(vec![c])
    };
    refused(
        cart_with(json!([0.4, 0.0])),
        ErrorCode::BadRequest,
        "shape.box.half_extents[1] must be positive",
    );
    refused(
        cart_with(json!([51.0, 0.25])),
        ErrorCode::BadRequest,
        "shape.box.half_extents[0] = 51 m is larger",
    );
    assert!(cart_with(json!([50.0, 1e-6])).is_ok());
}

#[test]
fn obstacle_centres_are_within_a_million_metres() {
    assert!(person_with(|p| p["shape"]["circle"]["center"] = json!([1e6, -1e6])).is_ok());
    refused(
        person_with(|p| p["shape"]["circle"]["center"] = json!([1.0, -1.5e6])),
        ErrorCode::BadRequest,
        "shape.circle.center[1] = -1500000 m is farther than 1000000 m",
    );
    let mut c = cart();
    c["shape"]["box"]["center"] = json!([2e6, 0.0]);
    refused(update_of(vec![c]), ErrorCode::BadRequest, "shape.box.center[0]");
}

#[test]
fn obstacle_speeds_are_at_most_10_m_s_per_axis() {
    assert!(person_with(|p| p["velocity"] = json!([10.0, -10.0])).is_ok());
    refused(
        person_with(|p| p["velocity"] = json!([10.5, 0.0])),
        ErrorCode::BadRequest,
        "velocity[0] = 10.5 m/s is faster than the limit of 10 m/s",
    );
    refused(
        person_with(|p| p["velocity"] = json!([0.0, -12.0])),
        ErrorCode::BadRequest,
        "velocity[1]",
    );
    refused(
        person_with(|p| p["velocity"] = json!([1.0])),
        ErrorCode::BadJson,
        "",
    );
}

#[test]
fn an_obstacle_ttl_is_in_0_to_3600_s() {
    for ttl in [1e-3, 2.0, 3600.0] {
        let u = person_with(|p| p["ttl"] = json!(ttl)).unwrap();
        assert_eq!(u.obstacles[0].ttl, Some(ttl));
    }
    for ttl in [0.0, -1.0, 3600.5, 1e9] {
        refused(
            person_with(|p| p["ttl"] = json!(ttl)),
            ErrorCode::BadRequest,
            "obstacles[0] (\"person-1\"): ttl",
        );
    }
    let u = person_with(|p| {
        p.as_object_mut().unwrap().remove("ttl");
    })
    .unwrap();
    assert_eq!(u.obstacles[0].ttl, None);
}

#[test]
fn obstacle_numbers_must_be_finite() {
    for literal in ["1e999", "NaN", "-Infinity"] {
        let payload = format!(
            "{{\"schema\":2,\"obstacles\":[{{\"id\":\"a\",\"shape\":{{\"circle\":{{\"center\":[0.0,0.0],\"radius\":{literal}}}}}}}]}}"
        );
        let err = decode::<ObstacleUpdate>(payload.as_bytes()).unwrap_err();
        assert_eq!(err.code, ErrorCode::NotFinite, "{literal}: {err}");
    }
    let mut u = fixtures::obstacle_update();
    u.obstacles[1].velocity[1] = f64::NAN;
    let err = encode(&u).unwrap_err();
    assert_eq!(err.code, ErrorCode::NotFinite);
    assert!(err.message.contains("obstacles[1].velocity[1]"), "{err}");
    let mut u = fixtures::obstacle_update();
    u.obstacles[0].shape = ObstacleShape::Circle {
        center: [f64::INFINITY, 0.0],
        radius: 1.0,
    };
    let err = encode(&u).unwrap_err();
    assert!(
        err.message.contains("obstacles[0].shape.circle.center[0]"),
        "{err}"
    );
}

#[test]
fn an_update_holds_at_most_256_obstacles() {
    let many = |n: usize| ObstacleUpdate {
        obstacles: (0..n)
            .map(|i| Obstacle {
                id: ObstacleId::new(format!("obstacle-{i:0>55}")).unwrap(),
                shape: ObstacleShape::Box {
                    center: [-123456.789012345, 987654.321098765],
                    half_extents: [49.999999999999, 0.123456789012345],
                },
                velocity: [-9.99999999999999, 9.99999999999999],
                ttl: Some(3599.99999999999),
            })
            .collect(),
    };
    let full = encode(&many(MAX_OBSTACLES)).unwrap();
    assert_eq!(decode::<ObstacleUpdate>(&full).unwrap(), many(MAX_OBSTACLES));
    // Even the largest update is far below the payload limit.
    assert!(full.len() < 128 << 10, "{} bytes", full.len());
    let err = decode::<ObstacleUpdate>(&encode(&many(MAX_OBSTACLES + 1)).unwrap()).unwrap_err();
    assert_eq!(err.code, ErrorCode::BadRequest);
    assert!(
        err.message
            .starts_with("257 obstacles in one update, more than the limit of 256"),
        "{err}"
    );
}

#[test]
fn rerouted_and_blocked_events_name_at_most_16_obstacles() {
    let bytes = br#"{"schema":2,"robot":"bb1","task":"t7","time":5.0,"kind":"rerouted","switch":46,"policy":"cruise_7","time_to_go":12.5,"obstacles":["cam-1/person-1"]}"#;
    assert_eq!(
        decode::<Event>(bytes).unwrap().kind,
        EventKind::Rerouted {
            switch: SwitchId(46),
            policy: "cruise_7".into(),
            time_to_go: 12.5,
            obstacles: vec!["cam-1/person-1".into()],
        }
    );
    let blocked = |n: usize| Event {
        robot: fixtures::robot(),
        task: fixtures::task(),
        time: 1.0,
        kind: EventKind::Blocked {
            obstacles: (0..n).map(|i| format!("cam-1/o{i}")).collect(),
        },
    };
    for n in [0, MAX_LISTED_OBSTACLES] {
        assert_eq!(
            decode::<Event>(&encode(&blocked(n)).unwrap()).unwrap(),
            blocked(n)
        );
    }
    let err = decode::<Event>(&encode(&blocked(MAX_LISTED_OBSTACLES + 1)).unwrap()).unwrap_err();
    assert_eq!(err.code, ErrorCode::BadRequest);
    assert!(err.message.contains("17 obstacles"), "{err}");
    let no_list = br#"{"schema":2,"robot":"bb1","task":"t7","time":5.0,"kind":"blocked"}"#;
    assert_eq!(code_of::<Event>(no_list), ErrorCode::BadJson);
}

#[test]
fn events_name_an_obstacle_by_its_source_and_id() {
    let source = SourceId::new("cam-1").unwrap();
    let id = ObstacleId::new("person-1").unwrap();
    assert_eq!(obstacle_name(&source, &id), "cam-1/person-1");
    let keys = Keys::default();
    assert_eq!(keys.obstacles(&source), "gracenav/obstacles/cam-1");
    assert_eq!(keys.parse_obstacle_key("gracenav/obstacles/cam-1"), Some(source));
}

/// The lifecycle's shape: a final state goes nowhere, every other state can
/// still be cancelled or fail, and every state navd creates a task in
/// (`queued`, `scheduled`, `running`) reaches `done` only through `running`.
#[test]
fn the_task_lifecycle_ends_at_final_states_and_done_only_follows_running() {
    use TaskState::*;
    let all = [Queued, Scheduled, Running, Paused, Done, Failed, Cancelled];
    for from in all {
        for to in all {
            if from.is_final() {
                assert!(!from.may_become(to), "{from:?} → {to:?}");
            }
            if to == Done {
                assert_eq!(from.may_become(to), from == Running, "{from:?} → done");
            }
            if matches!(to, Queued | Scheduled) {
                assert!(
                    !from.may_become(to),
                    "a task never goes back to waiting: {from:?} → {to:?}"
                );
            }
        }
        if !from.is_final() {
            assert!(from.may_become(Cancelled) && from.may_become(Failed), "{from:?}");
        }
    }
}
