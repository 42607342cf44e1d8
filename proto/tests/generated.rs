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
use gracenav_proto::{ErrorCode, Keys, Query, RobotId, RobotTopic};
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
        serde_json::json!({"schema": 1, "robot": "bb1", "goal": {"kind": "point", "x": 0.0, "y": 0.0}});
    let mut bad_id = submit.clone();
    bad_id["robot"] = "bb/1".into();
    check("task_submit", bad_id);
    let mut no_version = submit.clone();
    no_version.as_object_mut().unwrap().remove("schema");
    check("task_submit", no_version);
    let mut v2 = submit.clone();
    v2["schema"] = 2.into();
    check("task_submit", v2);
    let mut bad_loops = submit;
    bad_loops["goal"] = serde_json::json!({"kind": "patrol", "goals": [], "loops": "sometimes"});
    check("task_submit", bad_loops);
    check(
        "task_cancel_reply",
        serde_json::json!({"schema": 1, "error": {"code": "oops", "message": ""}}),
    );
    check("task_cancel_reply", serde_json::json!({"schema": 1}));
}
