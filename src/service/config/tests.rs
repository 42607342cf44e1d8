use super::*;

/// The configuration of a file's text laid over the defaults.
fn parse(text: &str) -> anyhow::Result<ServiceConfig> {
    ServiceConfig::extract(
        Figment::from(Serialized::defaults(ServiceConfig::default())).merge(Toml::string(text)),
    )
}

/// The whole chain of causes, as navd prints it.
fn message(e: anyhow::Error) -> String {
    format!("{e:#}")
}

#[test]
fn the_default_config_builds_a_zenoh_config() {
    let c = ServiceConfig::default();
    c.validate().unwrap();
    c.zenoh_config().unwrap();
}

#[test]
fn no_file_and_no_flags_are_the_defaults() {
    let c = ServiceConfig::layered(None, Figment::new()).unwrap();
    assert_eq!(c, ServiceConfig::default());
    assert_eq!(c.zenoh.listen(), ["tcp/127.0.0.1:7447"]);
    assert!(c.zenoh.connect().is_empty());
    assert_eq!(c.zenoh.mode().unwrap(), Mode::Peer);
    assert_eq!(c.database, None);
    assert_eq!(c.limits.wire(), Limits::default());
    assert_eq!(c.limits.map_budget(), MapBudget::default());
    let z = c.zenoh_config().unwrap();
    assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");
}

#[test]
fn a_file_sets_every_key_and_relative_paths_follow_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("navd.toml");
    std::fs::write(
        &path,
        r#"
prefix = "site-a/gracenav"
map = "maps/depot.yaml"
palette_cache = "/var/cache/gracenav/palette.json"
database = "navd.sqlite"
record = "navd.mcap"
foxglove = "127.0.0.1:8765"
reference_period = 0.02

[planner]
repertoire = "stop_and_go"
composition = "prepares"

[limits]
max_finished_tasks = 10
max_waiting_tasks = 5
max_goals = 8
max_trees = 3
max_tree_bytes = 1000000
max_payload_bytes = 65536
max_robots = 7
max_map_cells = 1000
max_policies = 2000
pose_timeout = 0.25

[obstacles]
ttl = 1.5
horizon = 0.5

[zenoh]
mode = "client"
connect = ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
"#,
    )
    .unwrap();
    let c = ServiceConfig::layered(Some(&path), Figment::new()).unwrap();
    let expected = ServiceConfig {
        prefix: "site-a/gracenav".into(),
        map: dir.path().join("maps/depot.yaml"),
        palette_cache: Some(PathBuf::from("/var/cache/gracenav/palette.json")),
        database: Some(dir.path().join("navd.sqlite")),
        record: Some(dir.path().join("navd.mcap")),
        foxglove: Some("127.0.0.1:8765".parse().unwrap()),
        reference_period: 0.02,
        planner: PlannerConfig {
            repertoire: Repertoire::StopAndGo,
            composition: Composition::Prepares,
        },
        limits: LimitsConfig {
            max_finished_tasks: 10,
            max_waiting_tasks: 5,
            max_goals: 8,
            max_trees: 3,
            max_tree_bytes: 1_000_000,
            max_payload_bytes: 65536,
            max_robots: 7,
            max_map_cells: 1000,
            max_policies: 2000,
            pose_timeout: 0.25,
        },
        obstacles: ObstacleParams {
            ttl: 1.5,
            horizon: 0.5,
        },
        zenoh: ZenohConfig {
            mode: Some(Mode::Client),
            listen: None,
            connect: Some(vec!["tcp/10.0.0.1:7447".into(), "tcp/10.0.0.2:7447".into()]),
            config: None,
        },
    };
    assert_eq!(c, expected);
    let z = c.zenoh_config().unwrap();
    assert_eq!(z.get_json("mode").unwrap(), r#""client""#);
}

#[test]
fn flags_override_the_file_key_by_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("navd.toml");
    std::fs::write(
        &path,
        r#"
prefix = "from-file"
map = "file.yaml"
[limits]
max_trees = 3
pose_timeout = 2.0
[zenoh]
listen = ["tcp/127.0.0.1:7001"]
connect = ["tcp/127.0.0.1:7002"]
"#,
    )
    .unwrap();
    let flags = Figment::new()
        .merge(Serialized::default("prefix", "from-flags"))
        .merge(Serialized::default("limits.pose_timeout", 0.3))
        .merge(Serialized::default("zenoh.listen", ["tcp/127.0.0.1:7003"]))
        .merge(Serialized::default("database", "tasks.sqlite"));
    let c = ServiceConfig::layered(Some(&path), flags).unwrap();
    assert_eq!(c.prefix, "from-flags");
    assert_eq!(c.map, dir.path().join("file.yaml"));
    assert_eq!(c.limits.max_trees, 3);
    assert_eq!(c.limits.pose_timeout, 0.3);
    assert_eq!(c.zenoh.listen(), ["tcp/127.0.0.1:7003"]);
    assert_eq!(c.zenoh.connect(), ["tcp/127.0.0.1:7002"]);
    assert_eq!(
        c.database,
        Some(PathBuf::from("tasks.sqlite")),
        "a flag's path is the working directory's"
    );
}

#[test]
fn an_unknown_key_is_an_error_naming_it() {
    for (text, key) in [
        ("prefx = \"gracenav\"", "prefx"),
        ("[limits]\nmax_tree = 3", "max_tree"),
        ("[zenoh]\nlisten_endpoints = []", "listen_endpoints"),
        ("[storage]\npath = \"x\"", "storage"),
        ("[planner]\nrepertory = \"graceful\"", "repertory"),
    ] {
        let e = message(parse(text).unwrap_err());
        assert!(
            e.contains("unknown field") && e.contains(&format!("`{key}`")),
            "{text}: {e}"
        );
    }
}

#[test]
fn bad_values_are_errors_naming_them() {
    for (text, needle) in [
        ("[zenoh]\nmode = \"router\"", "router"),
        ("reference_period = \"fast\"", "reference_period"),
        ("[limits]\nmax_trees = -1", "max_trees"),
        ("[limits]\nmax_trees = 0", "max_trees"),
        ("reference_period = -0.01", "period"),
        ("[limits]\npose_timeout = 0.0", "pose_timeout"),
        ("[limits]\npose_timeout = nan", "pose_timeout"),
        ("[obstacles]\nttl = 0.0", "ttl"),
        ("prefix = \"a/*\"", "prefix"),
        ("prefix = ", "TOML"),
    ] {
        let e = message(parse(text).unwrap_err());
        assert!(e.contains(needle), "{text}: {e}");
    }
}

#[test]
fn the_planner_table_picks_a_baseline_key_by_key_and_a_bad_value_names_the_choices() {
    let c = parse("[planner]\nrepertoire = \"stop_and_go\"\n").unwrap();
    assert_eq!(
        c.planner,
        PlannerConfig {
            repertoire: Repertoire::StopAndGo,
            composition: Composition::Graceful
        }
    );
    for (text, choices) in [
        (
            "[planner]\nrepertoire = \"stop-and-go\"",
            "`graceful` or `stop_and_go`",
        ),
        (
            "[planner]\ncomposition = \"sequential\"",
            "`graceful` or `prepares`",
        ),
    ] {
        let e = message(parse(text).unwrap_err());
        assert!(e.contains(choices), "{text}: {e}");
    }
}

#[test]
fn a_bad_endpoint_is_an_error_naming_it() {
    for text in [
        "[zenoh]\nlisten = [\"nonsense\"]",
        "[zenoh]\nconnect = [\"tcp/127.0.0.1:7447\", \"nonsense\"]",
    ] {
        let e = message(parse(text).unwrap_err());
        assert!(e.contains("\"nonsense\""), "{text}: {e}");
    }
    let e = message(parse("[zenoh]\nmode = \"client\"").unwrap_err());
    assert!(e.contains("a client needs a router"), "{e}");
}

#[test]
fn a_zenoh_file_is_the_base_and_given_keys_go_over_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("zenoh.json5");
    std::fs::write(
            &path,
            r#"{ mode: "client", connect: { endpoints: ["tcp/10.0.0.9:7447"] }, scouting: { multicast: { enabled: true } } }"#,
        )
        .unwrap();
    let file = format!("[zenoh]\nconfig = {:?}\n", path.display().to_string());
    let c = parse(&file).unwrap();
    assert_eq!(c.zenoh.mode().unwrap(), Mode::Client, "the file's mode");
    assert!(
        c.zenoh.listen().is_empty() && c.zenoh.connect().is_empty(),
        "{c:?}"
    );
    let z = c.zenoh_config().unwrap();
    assert!(z.get_json("connect/endpoints").unwrap().contains("10.0.0.9"));
    assert_eq!(z.get_json("scouting/multicast/enabled").unwrap(), "false");

    let c = parse(&format!("{file}connect = [\"tcp/10.0.0.1:7447\"]\n")).unwrap();
    let connect = c.zenoh_config().unwrap().get_json("connect/endpoints").unwrap();
    assert!(
        connect.contains("10.0.0.1") && !connect.contains("10.0.0.9"),
        "{connect}"
    );

    let missing = dir.path().join("absent.json5");
    let e = message(
        parse(&format!(
            "[zenoh]\nconfig = {:?}\n",
            missing.display().to_string()
        ))
        .unwrap_err(),
    );
    assert!(e.contains("absent.json5"), "{e}");
}

#[test]
fn a_missing_config_file_is_an_error_naming_it() {
    let e = message(
        ServiceConfig::layered(Some(Path::new("/nonexistent/navd.toml")), Figment::new()).unwrap_err(),
    );
    assert!(e.contains("/nonexistent/navd.toml"), "{e}");
}

/// The example documents every key, and the keys it sets are the
/// defaults: an operator who copies it gets what navd does without it.
#[test]
fn the_example_config_is_exactly_the_defaults_and_names_every_key() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("navd.example.toml");
    let mut c = ServiceConfig::layered(Some(&path), Figment::new()).unwrap();
    // The file's relative map is its directory's; the default is the
    // working directory's. Both name maps/lab.yaml.
    assert_eq!(c.map, path.parent().unwrap().join("maps/lab.yaml"));
    c.map = ServiceConfig::default().map;
    assert_eq!(c, ServiceConfig::default());

    // Every key, the options set so that they serialize.
    let every = ServiceConfig {
        palette_cache: Some("p".into()),
        database: Some("d".into()),
        record: Some("r".into()),
        foxglove: Some("127.0.0.1:8765".parse().unwrap()),
        zenoh: ZenohConfig {
            mode: Some(Mode::Peer),
            listen: Some(Vec::new()),
            connect: Some(Vec::new()),
            config: Some("z".into()),
        },
        ..ServiceConfig::default()
    };
    let text = std::fs::read_to_string(&path).unwrap();
    let mut data = Serialized::defaults(every).data().unwrap();
    for (key, value) in data.remove(&figment::Profile::Default).unwrap() {
        let keys: Vec<String> = match value.into_dict() {
            Some(table) => {
                assert!(
                    text.contains(&format!("\n[{key}]\n")),
                    "the example has no [{key}] table"
                );
                table.into_keys().collect()
            }
            None => vec![key],
        };
        for key in keys {
            assert!(
                text.contains(&format!("\n{key} = ")) || text.contains(&format!("\n# {key} = ")),
                "navd.example.toml does not document `{key}`"
            );
        }
    }
}
