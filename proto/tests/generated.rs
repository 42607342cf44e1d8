//! The committed JSON Schemas and README examples are what the code generates.
//!
//! After changing a message: `GRACENAV_BLESS=1 cargo test -p gracenav-proto --test generated`
//! rewrites `proto/schema/*.json` and the README's example blocks; review the
//! diff and commit it.

mod fixtures;

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

use gracenav_proto::schema::{self, MESSAGES};
use gracenav_proto::{ErrorCode, Keys, Query, RobotId, RobotTopic, SourceId, SCHEMA_VERSION};
use serde_json::Value;

const BLESS: &str = "GRACENAV_BLESS";
const MARKER: &str = "<!-- example ";

fn blessing() -> bool {
    std::env::var_os(BLESS).is_some_and(|v| v == "1")
}

fn proto_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn schema_path(name: &str) -> PathBuf {
    proto_dir().join("schema").join(format!("{name}.json"))
}

fn readme() -> String {
    fs::read_to_string(proto_dir().join("README.md")).expect("proto/README.md")
}

fn stale(what: &str) -> String {
    format!("{what} drifted from the code; run `{BLESS}=1 cargo test -p gracenav-proto --test generated`, review the diff and commit it")
}

#[test]
fn schema_files_match_the_code() {
    let dir = proto_dir().join("schema");
    let mut drifted = Vec::new();
    for spec in MESSAGES {
        let generated = (spec.schema)();
        let path = schema_path(spec.name);
        // Compared as JSON values, not text: key order depends on serde_json
        // features that other crates of the workspace may switch on.
        let committed: Option<Value> = fs::read_to_string(&path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        if committed.as_ref() != Some(&generated) {
            if blessing() {
                fs::create_dir_all(&dir).unwrap();
                let text = serde_json::to_string_pretty(&generated).unwrap() + "\n";
                fs::write(&path, text).unwrap();
            } else {
                drifted.push(spec.name);
            }
        }
    }
    let known: BTreeSet<String> = MESSAGES.iter().map(|m| format!("{}.json", m.name)).collect();
    for entry in fs::read_dir(&dir).into_iter().flatten().flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        if file.ends_with(".json") && !known.contains(&file) {
            if blessing() {
                fs::remove_file(entry.path()).unwrap();
            } else {
                drifted.push("(a schema file of no message)");
            }
        }
    }
    assert!(drifted.is_empty(), "{}: {drifted:?}", stale("proto/schema/"));
}

/// The README with every example block rewritten from the fixtures.
fn regenerate_readme(text: &str) -> String {
    let examples = fixtures::all();
    let mut out = String::new();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        out.push_str(line);
        out.push('\n');
        let Some(id) = line
            .trim()
            .strip_prefix(MARKER)
            .and_then(|r| r.strip_suffix(" -->"))
        else {
            continue;
        };
        let example = examples
            .iter()
            .find(|e| e.id() == id)
            .unwrap_or_else(|| panic!("README marks an example {id:?} that tests/fixtures does not have"));
        assert_eq!(
            lines.next(),
            Some("```json"),
            "the line after the {id} marker opens a json block"
        );
        for body in lines.by_ref() {
            if body == "```" {
                break;
            }
        }
        out.push_str("```json\n");
        out.push_str(&example.pretty);
        out.push_str("\n```\n");
    }
    out
}

#[test]
fn readme_examples_match_the_rust_types() {
    let text = readme();
    let generated = regenerate_readme(&text);
    if generated != text {
        if blessing() {
            fs::write(proto_dir().join("README.md"), generated).unwrap();
        } else {
            panic!("{}", stale("an example in proto/README.md"));
        }
    }
}

#[test]
fn readme_examples_decode() {
    // While blessing, the file is being rewritten by the test above: check
    // what it will hold.
    let text = if blessing() {
        regenerate_readme(&readme())
    } else {
        readme()
    };
    let lines: Vec<&str> = text.lines().collect();
    let mut decoded = 0;
    for (i, line) in lines.iter().enumerate() {
        if *line != "```json" {
            continue;
        }
        let id = i
            .checked_sub(1)
            .and_then(|p| lines[p].trim().strip_prefix(MARKER))
            .and_then(|r| r.strip_suffix(" -->"))
            .unwrap_or_else(|| panic!("README line {}: a json block without an example marker", i + 1));
        let message = id.split('/').next().unwrap();
        let spec = schema::find(message).unwrap_or_else(|| panic!("README: {id}: no message {message}"));
        let body: Vec<&str> = lines[i + 1..]
            .iter()
            .take_while(|l| **l != "```")
            .copied()
            .collect();
        (spec.check)(body.join("\n").as_bytes()).unwrap_or_else(|e| panic!("README example {id}: {e}"));
        decoded += 1;
    }
    assert!(decoded >= MESSAGES.len(), "only {decoded} README examples");
}

#[test]
fn the_readme_shows_and_links_every_message() {
    let text = readme();
    for spec in MESSAGES {
        assert!(
            text.contains(&format!("{MARKER}{}/", spec.name)),
            "README has no example of {}",
            spec.name
        );
        assert!(
            text.contains(&format!("](schema/{}.json)", spec.name)),
            "README does not link schema/{}.json",
            spec.name
        );
    }
}

#[test]
fn the_readme_documents_every_key() {
    let text = readme();
    let keys = Keys::new("{p}").unwrap();
    let id = RobotId::new("ID").unwrap();
    let mut expected = vec![keys.navd_alive(), keys.all_events(), keys.all_poses()];
    expected.extend(RobotTopic::ALL.map(|t| keys.robot(&id, t).replace("/ID/", "/{id}/")));
    expected.extend(Query::ALL.map(|q| keys.query(q)));
    let source = SourceId::new("SOURCE").unwrap();
    expected.push(keys.obstacles(&source).replace("SOURCE", "{source}"));
    expected.push(keys.all_obstacles());
    for key in expected {
        assert!(
            text.contains(&format!("`{key}`")),
            "README does not document `{key}`"
        );
    }
}

#[test]
fn the_readme_documents_every_error_code() {
    let text = readme();
    for code in ErrorCode::ALL {
        assert!(
            text.contains(&format!("| `{code}` |")),
            "README's error table lacks `{code}`"
        );
    }
}

#[test]
fn error_code_all_lists_every_variant() {
    // The schema enumerates the enum's variants from its definition, so a
    // variant missing from ALL shows up here.
    let schema = serde_json::to_value(schemars::schema_for!(ErrorCode)).unwrap();
    let mut variants: Vec<&str> = schema["oneOf"]
        .as_array()
        .expect("a documented unit enum is a oneOf of consts")
        .iter()
        .map(|v| v["const"].as_str().unwrap())
        .collect();
    let mut all: Vec<&str> = ErrorCode::ALL.iter().map(|c| c.as_str()).collect();
    variants.sort_unstable();
    all.sort_unstable();
    assert_eq!(variants, all);
}

#[test]
fn every_example_validates_against_its_published_schema() {
    for example in fixtures::all() {
        let spec = schema::find(example.message).unwrap();
        let validator = jsonschema::validator_for(&(spec.schema)())
            .unwrap_or_else(|e| panic!("{}: the schema does not compile: {e}", spec.name));
        let instance: Value = serde_json::from_str(&example.pretty).unwrap();
        let errors: Vec<String> = validator
            .iter_errors(&instance)
            .map(|e| format!("{} at {}", e, e.instance_path))
            .collect();
        assert!(
            errors.is_empty(),
            "{} does not match schema/{}.json: {errors:#?}",
            example.id(),
            spec.name
        );
    }
}

#[test]
fn the_schemas_reject_what_the_decoder_rejects_by_shape() {
    let check = |name: &str, instance: Value| {
        let validator = jsonschema::validator_for(&(schema::find(name).unwrap().schema)()).unwrap();
        let decoded = (schema::find(name).unwrap().check)(&serde_json::to_vec(&instance).unwrap());
        assert!(
            !validator.is_valid(&instance),
            "{name}: the schema accepts {instance}"
        );
        assert!(decoded.is_err(), "{name}: the decoder accepts {instance}");
    };
    let submit =
        serde_json::json!({"schema": 2, "robot": "bb1", "goal": {"kind": "point", "x": 0.0, "y": 0.0}});
    let mut bad_id = submit.clone();
    bad_id["robot"] = "bb/1".into();
    check("task_submit", bad_id);
    let mut no_version = submit.clone();
    no_version.as_object_mut().unwrap().remove("schema");
    check("task_submit", no_version);
    let mut other_version = submit.clone();
    other_version["schema"] = (SCHEMA_VERSION + 1).into();
    check("task_submit", other_version);
    let mut bad_loops = submit;
    bad_loops["goal"] = serde_json::json!({"kind": "patrol", "goals": [], "loops": "sometimes"});
    check("task_submit", bad_loops);
    check(
        "task_cancel_reply",
        serde_json::json!({"schema": 2, "error": {"code": "oops", "message": ""}}),
    );
    check("task_cancel_reply", serde_json::json!({"schema": 2}));
    let obstacles = |obstacle: Value| serde_json::json!({"schema": 2, "obstacles": [obstacle]});
    let circle = serde_json::json!({"center": [1.0, 2.0], "radius": 0.3});
    let rect = serde_json::json!({"center": [1.0, 2.0], "half_extents": [0.3, 0.2]});
    check(
        "obstacle_update",
        obstacles(serde_json::json!({"id": "p1", "shape": {"circle": circle, "box": rect}})),
    );
    check(
        "obstacle_update",
        obstacles(serde_json::json!({"id": "p1", "shape": {}})),
    );
    check(
        "obstacle_update",
        obstacles(serde_json::json!({"id": "p/1", "shape": {"circle": circle}})),
    );
    check(
        "obstacle_update",
        obstacles(serde_json::json!({"id": "p1", "shape": {"circle": circle}, "velocity": [1.0]})),
    );
    check("obstacle_update", serde_json::json!({"schema": 2}));
    // What both accept: unknown fields beside the shape and inside it.
    let open =
        obstacles(serde_json::json!({"id": "p1", "shape": {"box": rect, "label": "cart"}, "seen_by": 2}));
    let spec = schema::find("obstacle_update").unwrap();
    assert!(jsonschema::validator_for(&(spec.schema)())
        .unwrap()
        .is_valid(&open));
    (spec.check)(&serde_json::to_vec(&open).unwrap()).unwrap();
}

// ---- the README's promises (issue 16) -----------------------------------------

/// The README's text from the heading `start` to the next heading of the
/// same or a higher level.
fn section(text: &str, start: &str) -> String {
    let level = start.chars().take_while(|&c| c == '#').count();
    let mut lines = text.lines().skip_while(|l| *l != start);
    let first = lines
        .next()
        .unwrap_or_else(|| panic!("README has no heading {start:?}"));
    let rest = lines.take_while(|l| {
        let hashes = l.chars().take_while(|&c| c == '#').count();
        !(hashes > 0 && hashes <= level && l[hashes..].starts_with(' '))
    });
    std::iter::once(first).chain(rest).collect::<Vec<_>>().join("\n")
}

#[test]
fn the_schemas_and_the_decoder_agree_on_integral_floats() {
    let submit = |schema: Value, loops: Value| {
        serde_json::json!({
            "schema": schema,
            "robot": "bb1",
            "goal": {"kind": "patrol", "goals": [{"x": 1.0, "y": 1.0, "vx": 0.0, "vy": 0.0}], "loops": loops},
            "start": {"at": -5.0, "added_later": 1}
        })
    };
    let spec = schema::find("task_submit").unwrap();
    let validator = jsonschema::validator_for(&(spec.schema)()).unwrap();
    for (instance, ok) in [
        (submit(2.into(), 2.into()), true),
        (submit(2.0.into(), 2.0.into()), true),
        (submit(2.into(), 1.5.into()), false),
        (submit(2.5.into(), 2.into()), false),
    ] {
        let decoded = (spec.check)(&serde_json::to_vec(&instance).unwrap());
        assert_eq!(validator.is_valid(&instance), ok, "schema on {instance}");
        assert_eq!(decoded.is_ok(), ok, "decoder on {instance}: {decoded:?}");
    }
    let switch = fixtures::all()
        .into_iter()
        .find(|e| e.id() == "policy_switch/after")
        .unwrap();
    let mut instance: Value = serde_json::from_str(&switch.pretty).unwrap();
    instance["start"] = serde_json::json!({"after": 42.0, "added_later": true});
    let spec = schema::find("policy_switch").unwrap();
    assert!(jsonschema::validator_for(&(spec.schema)())
        .unwrap()
        .is_valid(&instance));
    (spec.check)(&serde_json::to_vec(&instance).unwrap()).unwrap();
}

#[test]
fn every_error_example_uses_a_code_its_query_documents() {
    let text = readme();
    // What every query may fail with, listed once above the queries.
    let common = ["bad_json", "schema_version", "bad_request", "internal"];
    for (reply, heading) in [
        ("task_submit_reply", "### `{p}/task/submit`"),
        ("task_cancel_reply", "### `{p}/task/cancel`"),
        ("task_status_reply", "### `{p}/task/status`"),
        ("map_put_reply", "### `{p}/map/put`"),
        ("map_get_reply", "### `{p}/map/get`"),
    ] {
        let section = section(&text, heading);
        let errors = section
            .split("\n\n")
            .find(|p| p.starts_with("Errors:"))
            .unwrap_or_else(|| panic!("{heading} lists no errors"));
        for example in fixtures::all().iter().filter(|e| e.message == reply) {
            let v: Value = serde_json::from_str(&example.pretty).unwrap();
            let Some(code) = v["error"]["code"].as_str() else {
                continue;
            };
            assert!(
                common.contains(&code) || errors.contains(&format!("`{code}`")),
                "{}: `{code}` is not among the errors of {heading}: {errors}",
                example.id()
            );
        }
    }
    // `busy` comes from one place only: a submit over navd's waiting limit.
    let busy = section(&text, "### `{p}/map/put`");
    assert!(!busy.contains("`busy`"), "map put does not answer busy");
    let submit = section(&text, "### `{p}/task/submit`");
    assert!(submit.contains("`busy` (navd's limit of waiting tasks"));
}

#[test]
fn map_versions_are_shown_as_sha256_hex() {
    let text = readme();
    assert!(!text.contains("changes exactly when the map does"));
    let mut seen = 0;
    for example in fixtures::all() {
        let v: Value = serde_json::from_str(&example.pretty).unwrap();
        if let Some(version) = v["ok"]["version"].as_str() {
            assert_eq!(version.len(), 64, "{}: {version}", example.id());
            assert!(
                version
                    .bytes()
                    .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)),
                "{}: {version}",
                example.id()
            );
            seen += 1;
        }
    }
    assert!(seen >= 2, "no map version examples");
    assert!(section(&text, "### `{p}/map/get`").contains("SHA-256"));
}

#[test]
fn the_limits_table_lists_every_limit_navd_configures() {
    let text = readme();
    let limits = section(&text, "## Limits");
    // navd's `[limits]` table, as its example configuration documents it.
    let example = fs::read_to_string(proto_dir().join("../navd.example.toml")).expect("navd.example.toml");
    let keys: Vec<&str> = example
        .lines()
        .skip_while(|l| l.trim() != "[limits]")
        .skip(1)
        .take_while(|l| !l.trim_start().starts_with('['))
        .filter_map(|l| l.split_once('=').map(|(k, _)| k.trim()))
        .filter(|k| !k.starts_with('#'))
        .collect();
    assert!(keys.len() >= 9, "found only {keys:?} in navd.example.toml");
    for key in keys {
        assert!(
            limits.contains(&format!("`[limits] {key}`")),
            "README's Limits table lacks navd's `[limits] {key}`"
        );
    }
    let d = gracenav_proto::Limits::default();
    for (what, figure) in [
        ("goals per patrol", d.max_goals.to_string()),
        ("reference samples", "20 000".to_owned()),
        ("outer-tube samples", "20 000".to_owned()),
    ] {
        let row = limits
            .lines()
            .find(|l| l.starts_with(&format!("| {what}")))
            .unwrap_or_else(|| panic!("no row for {what}"));
        assert!(row.contains(&format!("| {figure} |")), "{row}");
    }
    assert_eq!((d.max_reference_samples, d.max_tube_samples), (20_000, 20_000));
    assert_eq!((d.max_payload_bytes, d.max_map_bytes), (32 << 20, 16 << 20));
}

#[test]
fn the_shapes_format_is_documented_where_the_readme_points() {
    let text = readme();
    assert!(
        !text.contains("robot radius,\n"),
        "a shapes map has no robot radius"
    );
    assert!(text.contains("](../maps/README.md#the-shapes-format)"));
    let maps = fs::read_to_string(proto_dir().join("../maps/README.md")).expect("maps/README.md");
    assert!(maps.contains("\n## The shapes format\n"));
}
