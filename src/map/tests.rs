use std::path::PathBuf;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

fn shipped(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("maps").join(name)
}

fn load(name: &str) -> Map {
    Map::load(&shipped(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// Fraction of a regular 200 × 200 sample of the bounds that is free.
fn free_fraction(map: &Map) -> f64 {
    let [lo, hi] = map.bounds();
    let n = 200;
    let free = (0..n * n)
        .filter(|k| {
            let (i, j) = ((k % n) as f64 + 0.5, (k / n) as f64 + 0.5);
            let x = lo[0] + (hi[0] - lo[0]) * i / n as f64;
            let y = lo[1] + (hi[1] - lo[1]) * j / n as f64;
            map.is_free([x, y])
        })
        .count();
    free as f64 / (n * n) as f64
}

/// Uniform points over the bounds grown by 5 % on each side, so some fall outside.
fn random_points(map: &Map, count: usize, seed: u64) -> Vec<[f64; 2]> {
    let [lo, hi] = map.bounds();
    let margin = [0.05 * (hi[0] - lo[0]), 0.05 * (hi[1] - lo[1])];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            [
                rng.random_range(lo[0] - margin[0]..hi[0] + margin[0]),
                rng.random_range(lo[1] - margin[1]..hi[1] + margin[1]),
            ]
        })
        .collect()
}

/// The field is conservative and within one cell diagonal of parry's value
/// (plus the f32 rounding of the stored value).
fn assert_field_matches_exact(map: &Map, count: usize) {
    let [cx, cy] = map.field_cell();
    let diagonal = cx.hypot(cy);
    for p in random_points(map, count, 7) {
        let (field, exact) = (map.clearance(p), map.exact_clearance(p));
        assert!(
            field <= exact + 1e-9,
            "{}: at {p:?} field {field} > exact {exact}",
            map.name()
        );
        assert!(
            exact - field <= diagonal + 1e-5,
            "{}: at {p:?} field {field} is more than a cell diagonal {diagonal} below exact {exact}",
            map.name()
        );
        assert_eq!(map.is_free(p), exact > 0.0, "{}: at {p:?}", map.name());
        if !map.is_free(p) {
            assert!(
                field <= 0.0,
                "{}: {p:?} is not free but field is {field}",
                map.name()
            );
        }
    }
}

fn assert_names(err: MapError, file: &str, field: &str) {
    let message = err.to_string();
    assert!(
        message.starts_with(file),
        "message does not start with the file `{file}`: {message}"
    );
    assert!(
        message.contains(&format!("`{field}`")),
        "message does not name the field `{field}`: {message}"
    );
}

#[test]
fn shipped_shapes_maps_load_with_plausible_bounds_and_free_space() {
    let lab = load("lab.yaml");
    assert_eq!(lab.name(), "lab");
    assert_eq!(lab.bounds(), [[0.0, 0.0], [3.5, 3.5]]);
    assert_eq!(lab.obstacle_outlines().len(), 2);
    let blocked = 0.4 * 0.4 + std::f64::consts::PI * 0.2 * 0.2;
    assert!((free_fraction(&lab) - (1.0 - blocked / 12.25)).abs() < 0.01);
    let patrol = load("lab_patrol.yaml");
    assert_eq!(patrol.bounds(), [[0.0, 0.0], [3.5, 3.5]]);
    assert!((free_fraction(&patrol) - (1.0 - 0.25 / 12.25)).abs() < 0.01);
    assert_eq!(lab.field_cell(), [0.02, 0.02]);
}

#[test]
fn shipped_ros_maps_load_with_plausible_bounds_and_free_space() {
    let sandbox = load("tb3_sandbox.yaml");
    let [lo, hi] = sandbox.bounds();
    assert_eq!(lo, [-10.0, -10.0]);
    assert!((hi[0] - 9.2).abs() < 1e-9 && (hi[1] - 9.2).abs() < 1e-9, "{hi:?}");
    // The arena is about 5 m across in a 19.2 m square of mostly unknown.
    let f = free_fraction(&sandbox);
    assert!((0.02..0.2).contains(&f), "tb3_sandbox free fraction {f}");
    assert!(sandbox.is_free([0.0, 0.0]) || sandbox.is_free([0.5, 0.5]));

    let depot = load("depot.yaml");
    let [lo, hi] = depot.bounds();
    assert_eq!(lo, [0.0, 0.0]);
    assert!(
        (hi[0] - 30.2).abs() < 1e-9 && (hi[1] - 15.35).abs() < 1e-9,
        "{hi:?}"
    );
    // depot.yaml's free_thresh of 0.25 makes its gray (205: p = 0.196) free.
    let f = free_fraction(&depot);
    assert!((0.9..0.99).contains(&f), "depot free fraction {f}");
    for map in [&sandbox, &depot] {
        let outlines = map.obstacle_outlines().len();
        assert!(
            (1..5000).contains(&outlines),
            "{}: {outlines} outlines",
            map.name()
        );
        assert_eq!(map.field_cell(), [0.05, 0.05]);
    }
}

#[test]
fn version_is_the_sha256_of_the_file_and_stable() {
    let text = std::fs::read(shipped("lab.yaml")).unwrap();
    assert_eq!(load("lab.yaml").version(), sha256_hex(&text));
    assert_eq!(load("depot.yaml").version(), load("depot.yaml").version());
    assert_ne!(load("depot.yaml").version(), load("tb3_sandbox.yaml").version());
    assert_eq!(
        Map::synthetic(10.0, 5, 3).version(),
        Map::synthetic(10.0, 5, 3).version()
    );
    assert_ne!(
        Map::synthetic(10.0, 5, 3).version(),
        Map::synthetic(10.0, 5, 4).version()
    );
}

#[test]
fn field_agrees_with_exact_clearance_on_lab() {
    assert_field_matches_exact(&load("lab.yaml"), 4000);
}

#[test]
fn field_agrees_with_exact_clearance_on_a_synthetic_map() {
    assert_field_matches_exact(&Map::synthetic(20.0, 40, 11), 4000);
}

#[test]
fn field_agrees_with_exact_clearance_on_ros_maps() {
    assert_field_matches_exact(&load("depot.yaml"), 3000);
    assert_field_matches_exact(&load("tb3_sandbox.yaml"), 3000);
}

#[test]
fn field_agrees_with_exact_clearance_around_a_non_convex_polygon() {
    let text = "bounds: {min: [0, 0], max: [4, 4]}\nobstacles:\n  - polygon: {points: [[1, 1], [3, 1], [3, 3], [2.5, 3], [2.5, 1.5], [1, 1.5]]}\nfield_resolution: 0.05\n";
    let map = Map::from_shapes_yaml("l.yaml", text).unwrap();
    assert!(!map.is_free([2.0, 1.25]) && !map.is_free([2.75, 2.5]));
    // In the notch of the L, 0.25 m from its inner wall.
    assert!(map.is_free([2.25, 2.5]));
    assert!((map.exact_clearance([2.25, 2.5]) - 0.25).abs() < 1e-12);
    assert_field_matches_exact(&map, 3000);
}

#[test]
fn is_free_is_false_inside_each_obstacle_and_outside_the_bounds() {
    let lab = load("lab.yaml");
    let inside_box = [[1.25, 2.25], [1.06, 2.44], [1.44, 2.06]];
    let inside_circle = [[2.75, 1.25], [2.94, 1.25], [2.75, 1.06]];
    let outside = [
        [-0.01, 1.0],
        [3.51, 1.0],
        [1.0, -1e-9],
        [1.0, 3.5],
        [f64::NAN, 1.0],
    ];
    for p in inside_box.iter().chain(&inside_circle).chain(&outside) {
        assert!(!lab.is_free(*p), "{p:?} is free");
        assert!(
            lab.clearance(*p) <= 0.0,
            "{p:?} has clearance {}",
            lab.clearance(*p)
        );
        assert!(lab.exact_clearance(*p) <= 0.0);
    }
    assert!(lab.is_free([2.0, 2.0]));
    assert!((lab.exact_clearance([2.0, 2.25]) - 0.55).abs() < 1e-12);
    assert!((lab.exact_clearance([2.75, 1.75]) - 0.3).abs() < 1e-12);
}

#[test]
fn tiny_pgm_map_has_free_cells_where_the_image_is_white_and_origin_at_bottom_left() {
    // 3 × 2 pixels; row 0 (top) is black, white, white; row 1 is white, gray, white.
    let pgm = [b"P5\n3 2\n255\n".as_slice(), &[0, 255, 255, 255, 205, 255]].concat();
    let yaml = "image: t.pgm\nresolution: 1.0\norigin: [10.0, 20.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";
    let map = Map::from_ros("t.yaml", yaml, &pgm).unwrap();
    assert_eq!(map.bounds(), [[10.0, 20.0], [13.0, 22.0]]);
    let free = |x, y| map.is_free([x, y]);
    assert!(!free(10.5, 21.5), "top-left pixel is black");
    assert!(free(11.5, 21.5) && free(12.5, 21.5));
    assert!(free(10.5, 20.5) && free(12.5, 20.5));
    assert!(!free(11.5, 20.5), "bottom-middle pixel is unknown");
    // The free top-right cell is a half cell from the top and right edges.
    assert!((map.exact_clearance([12.5, 21.5]) - 0.5).abs() < 1e-12);
    assert!(map.clearance([12.5, 21.5]) <= 0.5);
    assert_eq!(map.obstacle_outlines().len(), 2);
}

#[test]
fn synthetic_map_is_deterministic_and_has_its_obstacles() {
    let a = Map::synthetic(30.0, 25, 42);
    let b = Map::synthetic(30.0, 25, 42);
    assert_eq!(a.obstacle_outlines(), b.obstacle_outlines());
    assert_eq!(a.obstacle_outlines().len(), 25);
    assert_ne!(
        a.obstacle_outlines(),
        Map::synthetic(30.0, 25, 43).obstacle_outlines()
    );
    assert_eq!(a.bounds(), [[0.0, 0.0], [30.0, 30.0]]);
    let f = free_fraction(&a);
    assert!((0.85..1.0).contains(&f), "free fraction {f}");
}

#[test]
fn synthetic_100_m_map_builds_with_a_5_cm_field() {
    let start = Instant::now();
    let map = Map::synthetic(100.0, 200, 1);
    let built = start.elapsed();
    let [cx, cy] = map.field_cell();
    assert!(
        (cx - 0.05).abs() < 1e-3 && (cy - 0.05).abs() < 1e-3,
        "{cx} × {cy}"
    );
    let points = random_points(&map, 1_000_000, 3);
    let start = Instant::now();
    let free = points.iter().filter(|p| map.clearance(**p) > 0.25).count();
    let lookups = start.elapsed();
    assert!(free > 0);
    eprintln!("Map::synthetic(100, 200, 1): built in {built:?}; 1e6 clearance lookups in {lookups:?}");
}

// Errors of the shapes format.

fn shapes_error(text: &str) -> MapError {
    Map::from_shapes_yaml("maps/x.yaml", text).expect_err("accepted a bad map")
}

#[test]
fn shapes_bounds_with_min_not_below_max_are_refused() {
    let err = shapes_error("bounds: {min: [0, 0], max: [3.5, 0]}\n");
    assert_names(err, "maps/x.yaml", "bounds");
    assert_names(
        shapes_error("bounds: {min: [0, 0], max: [3.5]}\n"),
        "maps/x.yaml",
        "bounds.max",
    );
}

#[test]
fn shapes_names_follow_the_id_rule_and_a_long_one_is_not_echoed_whole() {
    let long = "n".repeat(1 << 20);
    for name in [long.as_str(), "two words", "é"] {
        let err = shapes_error(&format!(
            "name: \"{name}\"\nbounds: {{min: [0, 0], max: [1, 1]}}\n"
        ));
        assert!(
            err.to_string().len() < 400,
            "{} bytes of error",
            err.to_string().len()
        );
        assert_names(err, "maps/x.yaml", "name");
    }
    let map =
        Map::from_shapes_yaml("maps/x.yaml", "name: a-b_9\nbounds: {min: [0, 0], max: [1, 1]}\n").unwrap();
    assert_eq!(map.name(), "a-b_9");
}

#[test]
fn shapes_negative_radius_is_refused() {
    let err = shapes_error("bounds: {min: [0, 0], max: [1, 1]}\nobstacles:\n  - box: {center: [0.5, 0.5], half_extents: [0.1, 0.1]}\n  - circle: {center: [0.5, 0.5], radius: -0.2}\n");
    assert_names(err, "maps/x.yaml", "obstacles[1].circle.radius");
}

#[test]
fn shapes_polygon_with_fewer_than_three_points_is_refused() {
    let err = shapes_error(
        "bounds: {min: [0, 0], max: [1, 1]}\nobstacles:\n  - polygon: {points: [[0, 0], [1, 1]]}\n",
    );
    assert_names(err, "maps/x.yaml", "obstacles[0].polygon.points");
}

#[test]
fn shapes_unknown_obstacle_kind_is_refused() {
    let err =
        shapes_error("bounds: {min: [0, 0], max: [1, 1]}\nobstacles:\n  - triangle: {center: [0.5, 0.5]}\n");
    assert!(err.to_string().contains("unknown variant `triangle`"), "{err}");
    assert_names(err, "maps/x.yaml", "obstacles[0]");
}

#[test]
fn shapes_unknown_fields_are_refused() {
    let err = shapes_error("bounds: {min: [0, 0], max: [1, 1]}\ncolour: red\n");
    assert_names(err, "maps/x.yaml", "colour");
    let err = shapes_error("bounds: {min: [0, 0], max: [1, 1]}\nobstacles:\n  - circle: {center: [0.5, 0.5], radius: 0.1, height: 2}\n");
    assert_names(err, "maps/x.yaml", "obstacles[0].circle.height");
}

#[test]
fn shapes_obstacles_covering_everything_are_refused() {
    let err = shapes_error("bounds: {min: [0, 0], max: [1, 1]}\nobstacles:\n  - box: {center: [0.5, 0.5], half_extents: [0.6, 0.6]}\n");
    assert_names(err, "maps/x.yaml", "obstacles");
}

#[test]
fn shapes_non_finite_numbers_are_refused() {
    for (text, field) in [
        ("bounds: {min: [0, .nan], max: [1, 1]}\n", "bounds.min"),
        ("bounds: {min: [0, 0], max: [.inf, 1]}\n", "bounds.max"),
        ("bounds: {min: [0, 0], max: [1, 1]}\nobstacles:\n  - box: {center: [.nan, 0.5], half_extents: [0.1, 0.1]}\n", "obstacles[0].box.center"),
        ("bounds: {min: [0, 0], max: [1, 1]}\nfield_resolution: .inf\n", "field_resolution"),
        ("bounds: {min: [0, 0], max: [1, 1]}\nfield_resolution: -0.02\n", "field_resolution"),
    ] {
        assert_names(shapes_error(text), "maps/x.yaml", field);
    }
}

#[test]
fn shapes_malformed_yaml_is_refused_with_its_position() {
    let err = shapes_error("bounds: {min: [0, 0], max: [1, 1]\n");
    let message = err.to_string();
    assert!(message.starts_with("maps/x.yaml: field `bounds`"), "{message}");
    assert!(message.contains("line 1"), "{message}");
    assert_names(
        shapes_error("bounds: {min: [0, 0], max: [1, x]}\n"),
        "maps/x.yaml",
        "bounds.max[1]",
    );
}

// Errors of the ROS format.

const ROS_YAML: &str = "image: m.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

fn white_pgm() -> Vec<u8> {
    [b"P5\n2 2\n255\n".as_slice(), &[255; 4]].concat()
}

fn ros_error(yaml: &str, image: &[u8]) -> MapError {
    Map::from_ros("maps/m.yaml", yaml, image).expect_err("accepted a bad map")
}

fn with_line(key: &str, line: &str) -> String {
    ROS_YAML
        .lines()
        .map(|l| {
            if l.starts_with(&format!("{key}:")) {
                line
            } else {
                l
            }
        })
        .filter(|l| !l.is_empty())
        .fold(String::new(), |text, l| text + l + "\n")
}

#[test]
fn ros_yaml_with_the_shipped_keys_parses() {
    assert!(Map::from_ros("maps/m.yaml", ROS_YAML, &white_pgm()).is_ok());
    let with_mode = ROS_YAML.to_owned() + "mode: scale\nunused_key: 3\n";
    assert!(Map::from_ros("maps/m.yaml", &with_mode, &white_pgm()).is_ok());
}

#[test]
fn ros_missing_image_file_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.yaml");
    std::fs::write(&path, ROS_YAML).unwrap();
    let err = Map::load(&path).unwrap_err();
    assert!(matches!(err, MapError::ReadImage { .. }), "{err:?}");
    assert!(err.to_string().contains("m.pgm"), "{err}");
    assert_names(err, &path.display().to_string(), "image");
}

#[test]
fn ros_image_key_missing_is_refused() {
    let yaml = with_line("image", "");
    assert_names(ros_error(&yaml, &white_pgm()), "maps/m.yaml", "image");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.yaml");
    std::fs::write(&path, &yaml).unwrap();
    assert_names(
        Map::load(&path).unwrap_err(),
        &path.display().to_string(),
        "image",
    );
}

#[test]
fn ros_bad_resolution_is_refused() {
    for line in [
        "",
        "resolution: -0.05",
        "resolution: 0",
        "resolution: .nan",
        "resolution: .inf",
        "resolution: fine",
    ] {
        let err = ros_error(&with_line("resolution", line), &white_pgm());
        assert_names(err, "maps/m.yaml", "resolution");
    }
    let err = ros_error(&with_line("resolution", "resolution: -0.05"), &white_pgm());
    assert!(
        err.to_string().contains("must be a positive number (got -0.05)"),
        "{err}"
    );
}

#[test]
fn ros_bad_thresholds_are_refused() {
    for (key, line) in [
        ("occupied_thresh", "occupied_thresh: 1.5"),
        ("free_thresh", "free_thresh: -0.1"),
        ("free_thresh", "free_thresh: 0.7"),
        ("free_thresh", "free_thresh: 0.65"),
    ] {
        assert_names(ros_error(&with_line(key, line), &white_pgm()), "maps/m.yaml", key);
    }
}

#[test]
fn ros_rotated_origin_raw_mode_and_bad_negate_are_refused() {
    let err = ros_error(&with_line("origin", "origin: [0.0, 0.0, 0.5]"), &white_pgm());
    assert!(err.to_string().contains("yaw must be 0"), "{err}");
    assert_names(err, "maps/m.yaml", "origin");
    let raw = ROS_YAML.to_owned() + "mode: raw\n";
    assert_names(ros_error(&raw, &white_pgm()), "maps/m.yaml", "mode");
    assert_names(
        ros_error(&with_line("negate", "negate: 2"), &white_pgm()),
        "maps/m.yaml",
        "negate",
    );
}

#[test]
fn ros_image_that_is_not_a_pgm_is_refused() {
    let truncated = [b"P5\n4 4\n255\n".as_slice(), &[255; 5]].concat();
    for bytes in [b"GIF89a....".as_slice(), b"", &truncated, b"P5\n4 4\n"] {
        let err = ros_error(ROS_YAML, bytes);
        assert!(err.to_string().contains("m.pgm"), "{err}");
        assert_names(err, "maps/m.yaml", "image");
    }
    let colour = [b"P6\n1 1\n255\n".as_slice(), &[255, 255, 255]].concat();
    assert_names(ros_error(ROS_YAML, &colour), "maps/m.yaml", "image");
}

#[test]
fn ros_image_without_a_free_cell_is_refused() {
    let gray = [b"P5\n2 2\n255\n".as_slice(), &[205; 4]].concat();
    let err = ros_error(ROS_YAML, &gray);
    assert!(err.to_string().contains("no free cell"), "{err}");
    assert_names(err, "maps/m.yaml", "image");
}

#[test]
fn ros_malformed_yaml_is_refused() {
    let err = ros_error("image: m.pgm\norigin: [0, 0\n", &white_pgm());
    assert!(err.to_string().starts_with("maps/m.yaml: "), "{err}");
    assert!(err.to_string().contains("line"), "{err}");
    assert_names(ros_error("image: [m.pgm\n", &white_pgm()), "maps/m.yaml", "image");
}

#[test]
fn load_refuses_a_missing_file_and_a_file_of_both_formats() {
    let err = Map::load(Path::new("maps/does_not_exist.yaml")).unwrap_err();
    assert!(matches!(err, MapError::Read { .. }));
    assert!(err.to_string().starts_with("maps/does_not_exist.yaml: "), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("both.yaml");
    std::fs::write(&path, "image: m.pgm\nbounds: {min: [0, 0], max: [1, 1]}\n").unwrap();
    assert_names(
        Map::load(&path).unwrap_err(),
        &path.display().to_string(),
        "image",
    );
}

#[test]
fn geometry_ignores_names_comments_and_key_order_but_not_a_moved_obstacle() {
    let text = "name: a\nbounds: {min: [0.0, 0.0], max: [3.5, 3.5]}\nobstacles:\n  - circle: {center: [2.75, 1.25], radius: 0.2}\n";
    let same = "# the same room\nbounds: {max: [3.5, 3.5], min: [0.0, 0.0]}\nname: b\nobstacles:\n  - circle: {radius: 0.2, center: [2.75, 1.25]}\n";
    let moved = text.replace("2.75, 1.25", "2.75, 1.30");
    let a = Map::from_shapes_yaml("a", text).unwrap();
    let b = Map::from_shapes_yaml("b", same).unwrap();
    let c = Map::from_shapes_yaml("c", &moved).unwrap();
    assert_ne!(a.version(), b.version(), "the file changed");
    assert_eq!(a.geometry(), b.geometry(), "the room did not");
    assert_ne!(a.geometry(), c.geometry(), "5 cm is a change");
    let ros = |negate: u8| {
        let pgm = [b"P5 2 2 255\n".as_slice(), &[255, 0, 255, 255]].concat();
        let yaml = format!("image: m.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: {negate}\noccupied_thresh: 0.65\nfree_thresh: 0.196\n");
        Map::from_ros("m", &yaml, &pgm).unwrap()
    };
    let with_comment = {
        let pgm = [b"P5 2 2 255\n".as_slice(), &[255, 0, 255, 255]].concat();
        Map::from_ros(
            "m",
            "# saved by map_saver\nimage: m.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
            &pgm,
        )
        .unwrap()
    };
    assert_eq!(ros(0).geometry(), with_comment.geometry());
    assert_ne!(ros(0).version(), with_comment.version());
    assert_ne!(
        ros(0).geometry(),
        ros(1).geometry(),
        "negated, the free cells are others"
    );
}
