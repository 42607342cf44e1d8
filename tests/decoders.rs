//! Property tests of the map decoders a map put reaches (`Map::from_ros`:
//! the ROS YAML and its PGM image; `Map::from_shapes_yaml`): no panic, and
//! an error that names the field and stays short, for any input. Inputs
//! come from random bytes, PGM images with random headers and data, ROS and
//! shapes YAML built from random values, and mutated real maps.
//!
//! Each property runs 256 cases by default (a few seconds in all); for a
//! longer hunt set `PROPTEST_CASES`, e.g.
//! `PROPTEST_CASES=20000 cargo test --test decoders`.
//! A failure prints the shrunk input; add it as a regression test below.

use gracenav::map::Map;
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::Config;

/// The longest error accepted (characters): every quoted value is cut to
/// 64 characters, a parser's message to 512, plus the map's name and field.
const MAX_ERROR_CHARS: usize = 1000;

fn config() -> Config {
    // `Config::default()` reads PROPTEST_CASES (256 when unset).
    Config {
        failure_persistence: None,
        ..Config::default()
    }
}

const ROS_YAML: &str =
    "image: scan.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

fn short_error(r: Result<Map, gracenav::map::MapError>) -> Result<(), TestCaseError> {
    if let Err(e) = r {
        let m = e.to_string();
        let chars = m.chars().count();
        prop_assert!(
            chars <= MAX_ERROR_CHARS,
            "an error of {} characters: {:.300}",
            chars,
            m
        );
        prop_assert!(m.starts_with("scan: "), "the error names no file: {:.300}", m);
    }
    Ok(())
}

/// A PNM image: a magic number, a header of random (often plausible) size
/// and maxval, and random data of about the size the header declares.
fn pgm() -> impl Strategy<Value = Vec<u8>> {
    let magic = prop::sample::select(vec!["P1", "P2", "P3", "P4", "P5", "P6", "P7", "P0", "P8"]);
    let dim = prop_oneof![4 => 0u64..12, 1 => Just(4097u64), 1 => Just(1 << 24), 1 => Just(u64::from(u32::MAX)), 1 => Just(1u64 << 33)];
    let maxval = prop::sample::select(vec![0u64, 1, 2, 15, 255, 256, 1000, 65535, 65536, 1 << 32]);
    let sep = prop::sample::select(vec![" ", "\n", "\t", "  ", "\n# comment\n", ""]);
    (
        magic,
        dim.clone(),
        dim,
        maxval,
        sep,
        any::<bool>(),
        -4i64..4,
        any::<u8>(),
    )
        .prop_flat_map(|(magic, w, h, maxval, sep, ascii, slack, fill)| {
            let samples = (w.min(64) * h.min(64)) as i64;
            let bytes_per = if maxval > 255 { 2 } else { 1 };
            let len = (samples * bytes_per + slack).clamp(0, 8192) as usize;
            prop::collection::vec(any::<u8>(), len).prop_map(move |mut data| {
                let mut out = if magic == "P7" {
                    format!(
                        "P7\nWIDTH {w}\nHEIGHT {h}\nDEPTH 1\nMAXVAL {maxval}\nTUPLTYPE GRAYSCALE\nENDHDR\n"
                    )
                    .into_bytes()
                } else {
                    format!("{magic}{sep}{w}{sep}{h}{sep}{maxval}\n").into_bytes()
                };
                if ascii {
                    let text: Vec<String> = data.iter().map(|b| (b ^ fill).to_string()).collect();
                    data = text.join(" ").into_bytes();
                }
                out.extend(data);
                out
            })
        })
}

/// A number, or something that is not quite one.
fn yaml_number() -> impl Strategy<Value = String> {
    prop_oneof![
        (-5.0..5.0f64).prop_map(|v| v.to_string()),
        (0.0..=1.0f64).prop_map(|v| v.to_string()),
        prop::sample::select(vec![
            "0", "1", "-1", "0.5", "1e999", "-1e999", ".nan", ".inf", "-.inf", "1e-320", "1e6", "2e6", "100",
            "101", "0x10", "~", "null", "yes", "'1'", "[]", "{}", "1_000", "0.0",
        ])
        .prop_map(str::to_owned),
    ]
}

/// Mostly a value of `good`, sometimes any [`yaml_number`].
fn mostly(good: impl Strategy<Value = String> + 'static) -> BoxedStrategy<String> {
    prop_oneof![6 => good, 1 => yaml_number()].boxed()
}

fn ros_yaml() -> impl Strategy<Value = String> {
    let key = |k: &'static str, good: BoxedStrategy<String>| {
        prop::option::weighted(0.97, mostly(good).prop_map(move |v| format!("{k}: {v}\n")))
    };
    let text = |v: Vec<&'static str>| prop::sample::select(v).prop_map(str::to_owned).boxed();
    let coordinate = || mostly((-5.0..5.0f64).prop_map(|v| v.to_string()));
    (
        prop::option::weighted(
            0.97,
            prop::sample::select(vec!["scan.pgm", "scan.pgm", "scan.pgm", "", "x", "[a]"]),
        ),
        key("resolution", (0.01..1.0f64).prop_map(|v| v.to_string()).boxed()),
        prop::option::weighted(0.97, [coordinate(), coordinate(), mostly(Just("0.0".to_owned()))]),
        key("negate", text(vec!["0", "1", "true", "false"])),
        key(
            "occupied_thresh",
            (0.5..=1.0f64).prop_map(|v| v.to_string()).boxed(),
        ),
        key("free_thresh", (0.0..0.5f64).prop_map(|v| v.to_string()).boxed()),
        prop::option::of(prop::sample::select(vec![
            "trinary", "scale", "raw", "other", "1",
        ])),
    )
        .prop_map(|(image, resolution, origin, negate, occupied, free, mode)| {
            let mut s = String::new();
            if let Some(i) = image {
                s += &format!("image: {i}\n");
            }
            s += &resolution.unwrap_or_default();
            if let Some([x, y, yaw]) = origin {
                s += &format!("origin: [{x}, {y}, {yaw}]\n");
            }
            s += &negate.unwrap_or_default();
            s += &occupied.unwrap_or_default();
            s += &free.unwrap_or_default();
            if let Some(m) = mode {
                s += &format!("mode: {m}\n");
            }
            s
        })
}

/// A shapes map of random bounds, obstacles and keys; small enough (bounds
/// within ±3 m, field cells ≥ 0.05 m) that a valid one builds quickly.
fn shapes_yaml() -> impl Strategy<Value = String> {
    let n = || mostly((0.05..0.5f64).prop_map(|v| v.to_string()));
    let pair = || (n(), n()).prop_map(|(a, b)| format!("[{a}, {b}]"));
    let corner = |lo: f64, hi: f64| {
        let c = move || mostly((lo..hi).prop_map(|v| v.to_string()));
        (c(), c()).prop_map(|(a, b)| format!("[{a}, {b}]"))
    };
    let obstacle = prop_oneof![
        (pair(), pair()).prop_map(|(c, h)| format!("  - box: {{center: {c}, half_extents: {h}}}\n")),
        (pair(), n()).prop_map(|(c, r)| format!("  - circle: {{center: {c}, radius: {r}}}\n")),
        prop::collection::vec(pair(), 0..8)
            .prop_map(|ps| format!("  - polygon: {{points: [{}]}}\n", ps.join(", "))),
        Just("  - triangle: {}\n".to_owned()),
        Just("  - 7\n".to_owned()),
    ];
    let resolution = prop::option::of(prop_oneof![
        prop::sample::select(vec!["0.05", "0.1", "0.5", "0", "-1", ".nan", "1e999", "x"])
            .prop_map(str::to_owned),
        (0.05..1.0f64).prop_map(|v| v.to_string()),
    ]);
    (
        prop::option::of(prop::sample::select(vec!["lab", "", "[1]", "x y"])),
        prop::option::weighted(0.95, (corner(-3.0, 0.0), corner(0.5, 3.0))),
        prop::option::weighted(0.8, prop::collection::vec(obstacle, 0..6)),
        resolution,
        prop::option::weighted(0.1, Just("unknown_key: 1\n")),
    )
        .prop_map(|(name, bounds, obstacles, resolution, extra)| {
            let mut s = String::new();
            if let Some(name) = name {
                s += &format!("name: {name}\n");
            }
            if let Some((lo, hi)) = bounds {
                s += &format!("bounds: {{min: {lo}, max: {hi}}}\n");
            }
            if let Some(obstacles) = obstacles {
                s += "obstacles:\n";
                s += &obstacles.concat();
            }
            if let Some(r) = resolution {
                s += &format!("field_resolution: {r}\n");
            }
            s += extra.unwrap_or_default();
            s
        })
}

/// Raw tokens for splicing into YAML text.
const TOKENS: &[&str] = &[
    "{",
    "}",
    "[",
    "]",
    ",",
    ":",
    "- ",
    "\n",
    "  ",
    "&a ",
    "*a",
    "!!str ",
    "'",
    "\"",
    "#",
    "|",
    ">",
    "? ",
    "---\n",
    "...\n",
    "%YAML 1.2\n",
    "\t",
    "\u{0}",
    "\u{feff}",
    "é",
    "1e999",
    ".nan",
    "0",
    "-1",
];

/// One to three edits of `seed`: a cut, a dropped range, or a token spliced in.
fn mutated(seed: String) -> impl Strategy<Value = String> {
    let n = seed.chars().count();
    let edit = prop_oneof![
        (0..=n).prop_map(|i| (i, i, "", true)),
        (0..=n, 0..=n).prop_map(|(a, b)| (a.min(b), a.max(b), "", false)),
        (0..=n, 0..4usize, prop::sample::select(TOKENS)).prop_map(|(a, len, t)| (a, a + len, t, false)),
    ];
    prop::collection::vec(edit, 1..4).prop_map(move |edits| {
        let mut chars: Vec<char> = seed.chars().collect();
        for (a, b, token, truncate) in edits {
            let (a, b) = (a.min(chars.len()), b.min(chars.len()));
            if truncate {
                chars.truncate(a);
            } else {
                chars.splice(a..b, token.chars());
            }
        }
        chars.into_iter().collect()
    })
}

fn map_texts() -> Vec<String> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("maps");
    ["lab.yaml", "lab_patrol.yaml", "tb3_sandbox.yaml", "depot.yaml"]
        .iter()
        .map(|f| std::fs::read_to_string(dir.join(f)).unwrap())
        .chain([ROS_YAML.to_owned()])
        .collect()
}

/// A tiny valid image: 6 × 4 pixels, free but for a wall on the left.
fn tiny_pgm() -> Vec<u8> {
    let mut bytes = b"P5\n6 4\n255\n".to_vec();
    for _ in 0..4 {
        bytes.extend_from_slice(&[0, 254, 254, 254, 254, 254]);
    }
    bytes
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn ros_maps_never_panic_on_any_image_bytes(image in prop::collection::vec(any::<u8>(), 0..512)) {
        short_error(Map::from_ros("scan", ROS_YAML, &image))?;
    }

    #[test]
    fn ros_maps_never_panic_on_any_pgm(image in pgm()) {
        short_error(Map::from_ros("scan", ROS_YAML, &image))?;
    }

    #[test]
    fn ros_maps_never_panic_on_any_yaml(yaml in ros_yaml(), image in prop_oneof![Just(tiny_pgm()), pgm()]) {
        short_error(Map::from_ros("scan", &yaml, &image))?;
    }

    #[test]
    fn shapes_maps_never_panic_on_any_yaml(yaml in shapes_yaml()) {
        short_error(Map::from_shapes_yaml("scan", &yaml))?;
    }

    #[test]
    fn no_panic_on_mutated_map_files(yaml in prop::sample::select(map_texts()).prop_flat_map(mutated)) {
        short_error(Map::from_shapes_yaml("scan", &yaml))?;
        short_error(Map::from_ros("scan", &yaml, &tiny_pgm()))?;
    }

    #[test]
    fn no_panic_on_any_text(yaml in ".{0,200}", bytes in prop::collection::vec(any::<u8>(), 0..64)) {
        short_error(Map::from_shapes_yaml("scan", &yaml))?;
        short_error(Map::from_ros("scan", &yaml, &bytes))?;
        let lossy = String::from_utf8_lossy(&bytes);
        short_error(Map::from_shapes_yaml("scan", &lossy))?;
    }
}

#[test]
fn the_tiny_pgm_is_a_valid_map() {
    // The generators' valid base case really is valid.
    let map = Map::from_ros("scan", ROS_YAML, &tiny_pgm()).unwrap();
    let [lo, hi] = map.bounds();
    assert_eq!(lo, [0.0, 0.0]);
    assert!(
        (hi[0] - 0.3).abs() < 1e-12 && (hi[1] - 0.2).abs() < 1e-12,
        "{hi:?}"
    );
}

/// How many of `cases` inputs drawn from `strategy` `decode` accepts.
fn accepted<T: std::fmt::Debug>(
    strategy: impl Strategy<Value = T>,
    cases: usize,
    decode: impl Fn(&T) -> bool,
) -> usize {
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    (0..cases)
        .filter(|_| decode(&strategy.new_tree(&mut runner).unwrap().current()))
        .count()
}

#[test]
fn the_generators_reach_valid_maps_too() {
    // A generator that only ever made errors would test only the first check.
    let pgms = accepted(pgm(), 400, |image| Map::from_ros("scan", ROS_YAML, image).is_ok());
    let ros = accepted(ros_yaml(), 400, |yaml| {
        Map::from_ros("scan", yaml, &tiny_pgm()).is_ok()
    });
    let shapes = accepted(shapes_yaml(), 400, |yaml| {
        Map::from_shapes_yaml("scan", yaml).is_ok()
    });
    eprintln!("accepted of 400: {pgms} PGM images, {ros} ROS YAML, {shapes} shapes YAML");
    assert!(pgms > 0 && ros > 0 && shapes > 0, "{pgms} {ros} {shapes}");
}
