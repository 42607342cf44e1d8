//! The shapes format as `maps/README.md` documents it is the format the core
//! reads: every `yaml` block of its "The shapes format" section parses with
//! [`Map::from_shapes_yaml`], every key of its table is one the parser knows,
//! and what the section promises (no robot radius key, unknown keys refused,
//! the version hashes the file's bytes) holds. The shapes map and its version
//! shown in `proto/README.md` are checked against the core too.

use std::path::Path;

use gracenav::map::Map;

fn workspace_file(path: &str) -> String {
    let full = Path::new(env!("CARGO_MANIFEST_DIR")).join(path);
    std::fs::read_to_string(&full).unwrap_or_else(|e| panic!("{}: {e}", full.display()))
}

/// The text of `maps/README.md` from `## The shapes format` to the next `## `.
fn shapes_section() -> String {
    let text = workspace_file("maps/README.md");
    let start = text
        .find("\n## The shapes format\n")
        .expect("maps/README.md has a section `## The shapes format`");
    let rest = &text[start + 1..];
    let end = rest[3..].find("\n## ").map_or(rest.len(), |i| i + 3);
    rest[..end].to_owned()
}

/// The contents of the fenced blocks of `lang` in `text`.
fn blocks(text: &str, lang: &str) -> Vec<String> {
    let open = format!("```{lang}");
    let mut out = Vec::new();
    let mut lines = text.lines();
    while let Some(line) = lines.next() {
        if line.trim() == open {
            let body: Vec<&str> = lines.by_ref().take_while(|l| l.trim() != "```").collect();
            out.push(body.join("\n") + "\n");
        }
    }
    out
}

fn parse(text: &str) -> Map {
    Map::from_shapes_yaml("doc.yaml", text).unwrap_or_else(|e| panic!("{e}\n{text}"))
}

#[test]
fn every_documented_example_parses() {
    let examples = blocks(&shapes_section(), "yaml");
    assert!(!examples.is_empty(), "the shapes section shows no yaml example");
    for text in &examples {
        let map = parse(text);
        assert_eq!(map.name(), "lab", "{text}");
        assert_eq!(map.bounds(), [[0.0, 0.0], [3.5, 3.5]]);
        // A documented obstacle is not free; an open spot is.
        assert!(!map.is_free([1.25, 2.25]));
        assert!(!map.is_free([2.75, 1.25]));
        assert!(map.is_free([3.0, 3.0]));
    }
}

#[test]
fn every_key_of_the_table_is_in_an_example_and_the_parser_knows_it() {
    let section = shapes_section();
    let examples = blocks(&section, "yaml").concat();
    let keys: Vec<String> = section
        .lines()
        .filter_map(|l| l.strip_prefix("| `"))
        .filter_map(|l| l.split_once('`').map(|(k, _)| k.to_owned()))
        .collect();
    assert!(keys.len() >= 7, "the shapes table lists only {keys:?}");
    for key in &keys {
        // `obstacles[i].box` → `box`.
        let leaf = key.rsplit('.').next().unwrap();
        assert!(
            examples.contains(&format!("{leaf}:")),
            "the example shows no `{key}`"
        );
    }
}

#[test]
fn the_documented_rules_hold() {
    let base = "bounds: {min: [0.0, 0.0], max: [3.5, 3.5]}\n";
    // A minimal map: only `bounds`, named after its file.
    let map = Map::from_shapes_yaml("maps/site.yaml", base).unwrap();
    assert_eq!(map.name(), "site");
    // No robot radius key; unknown keys are errors, at any level.
    for bad in [
        format!("{base}robot_radius: 0.25\n"),
        "bounds: {min: [0.0, 0.0], max: [3.5, 3.5], margin: 1}\n".to_owned(),
        format!("{base}obstacles:\n  - circle: {{center: [1.0, 1.0], radius: 0.2, height: 1}}\n"),
        // min below max; positive lengths; at least 3 polygon points.
        "bounds: {min: [1.0, 0.0], max: [0.0, 3.5]}\n".to_owned(),
        format!("{base}obstacles:\n  - circle: {{center: [1.0, 1.0], radius: -0.2}}\n"),
        format!("{base}obstacles:\n  - polygon: {{points: [[0.0, 0.0], [1.0, 0.0]]}}\n"),
        format!("{base}field_resolution: 0\n"),
        // Obstacles must leave free space.
        format!("{base}obstacles:\n  - box: {{center: [1.75, 1.75], half_extents: [5.0, 5.0]}}\n"),
    ] {
        assert!(
            Map::from_shapes_yaml("bad.yaml", &bad).is_err(),
            "accepted:\n{bad}"
        );
    }
    // The version hashes the bytes: a comment changes it, the same bytes do not.
    let a = parse(base);
    assert_eq!(a.version().len(), 64);
    assert_eq!(parse(base).version(), a.version());
    assert_ne!(parse(&format!("# a comment\n{base}")).version(), a.version());
}

#[test]
fn the_protocol_readme_shows_a_real_shapes_map_and_its_real_version() {
    let readme = workspace_file("proto/README.md");
    let marker = "<!-- example map_get_reply/ok -->\n```json\n";
    let start = readme
        .find(marker)
        .expect("proto/README.md shows map_get_reply/ok")
        + marker.len();
    let body = &readme[start..start + readme[start..].find("\n```").unwrap()];
    let reply: serde_json::Value = serde_json::from_str(body).unwrap();
    let ok = &reply["ok"];
    assert_eq!(ok["format"], "shapes");
    let text = ok["text"].as_str().unwrap();
    let map = parse(text);
    assert_eq!(ok["version"].as_str(), Some(map.version()), "{text}");
    assert_eq!(Some(map.name()), ok["name"].as_str());
}
