//! `navctl map get` and `navctl map put` against the real navd: the lab map
//! comes back as it is on disk, a put replaces it with a new version that a
//! get then shows, a ROS map travels with its image and lands beside its
//! YAML, and bad map files are refused with what to fix.

#[allow(dead_code)]
mod support;

use std::path::Path;

use support::{map, stderr, stdout, text, Navd};

/// `map get`'s text: its `name`, `version` and `format` lines.
fn fields(out: &str) -> [String; 3] {
    ["name", "version", "format"].map(|key| {
        out.lines()
            .find_map(|l| l.strip_prefix(key).map(|v| v.trim().to_owned()))
            .unwrap_or_else(|| panic!("no {key} line in {out:?}"))
    })
}

/// A temporary directory of this test run, removed when dropped.
struct TempDir(std::path::PathBuf);

impl TempDir {
    fn new() -> TempDir {
        let dir = std::env::temp_dir().join(format!("navctl-map-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    fn path(&self, name: &str) -> String {
        self.0.join(name).display().to_string()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn read(path: impl AsRef<Path>) -> Vec<u8> {
    std::fs::read(path.as_ref()).unwrap_or_else(|e| panic!("{}: {e}", path.as_ref().display()))
}

#[tokio::test(flavor = "multi_thread")]
async fn maps_go_in_and_out_and_bad_ones_are_refused_with_what_to_fix() {
    let prefix = format!("navctl-map-{}", std::process::id());
    let navd = Navd::start(&prefix).await;
    let tmp = TempDir::new();

    // The lab map, and with --out its file exactly as navd loaded it.
    let out_file = tmp.path("lab.yaml");
    let out = navd.navctl(&["map", "get", "--out", &out_file]);
    assert!(out.status.success(), "{}", text(&out));
    let [name, lab_version, format] = fields(&stdout(&out));
    assert_eq!(
        (name.as_str(), format.as_str()),
        ("lab", "shapes"),
        "{}",
        text(&out)
    );
    assert!(lab_version.len() >= 16 && lab_version.chars().all(|c| c.is_ascii_hexdigit()));
    assert_eq!(read(&out_file), read(map("lab.yaml")));
    assert!(
        stderr(&out).contains(&format!("wrote {out_file}")),
        "{}",
        text(&out)
    );

    // Put the patrol lab: a new version, which map get then shows.
    let patrol = map("lab_patrol.yaml").display().to_string();
    let out = navd.navctl(&["map", "put", &patrol]);
    assert!(out.status.success(), "{}", text(&out));
    let version = stdout(&out).trim().to_owned();
    assert_ne!(version, lab_version);
    assert!(
        stderr(&out).contains("navd now plans on map lab_patrol"),
        "{}",
        text(&out)
    );
    let out = navd.navctl(&["map", "get"]);
    assert_eq!(
        fields(&stdout(&out)),
        ["lab_patrol".to_owned(), version, "shapes".to_owned()],
        "{}",
        text(&out)
    );

    // A ROS map: its image travels with it, and comes back beside the YAML.
    let ros = map("tb3_sandbox.yaml").display().to_string();
    let out = navd.navctl(&["map", "put", &ros]);
    assert!(out.status.success(), "{}", text(&out));
    let out_file = tmp.path("site.yaml");
    let out = navd.navctl(&["map", "get", "--out", &out_file]);
    assert_eq!(fields(&stdout(&out))[2], "ros", "{}", text(&out));
    assert_eq!(read(&out_file), read(&ros));
    assert_eq!(read(tmp.path("tb3_sandbox.pgm")), read(map("tb3_sandbox.pgm")));

    // A file that is not even YAML is refused before navd is asked (exit 2).
    let broken = tmp.path("broken.yaml");
    std::fs::write(&broken, "name: broken\nbounds: {min: [0, 0], max: [3, 3]\n").unwrap();
    let out = navd.navctl(&["map", "put", &broken]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        stderr(&out).contains("broken.yaml") && stderr(&out).contains("what to do: fix the map file"),
        "{}",
        text(&out)
    );

    // A map navd's parser refuses (navctl parses no map) is navd's refusal
    // (exit 1), naming the field at fault.
    let incomplete = tmp.path("incomplete.yaml");
    std::fs::write(
        &incomplete,
        "name: incomplete\nbounds: {min: [0, 0], max: [3, 3]}\nobstacles: [{box: {center: [1, 1]}}]\n",
    )
    .unwrap();
    let out = navd.navctl(&["map", "put", &incomplete]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        stderr(&out).contains("bad_request")
            && stderr(&out).contains("obstacles[0]")
            && stderr(&out).contains("what to do: fix the map file"),
        "{}",
        text(&out)
    );

    // One that parses but leaves no room for a policy is navd's refusal
    // (exit 1), and the map in use stays.
    let tiny = tmp.path("tiny.yaml");
    std::fs::write(&tiny, "name: tiny\nbounds: {min: [0, 0], max: [0.3, 0.3]}\n").unwrap();
    let out = navd.navctl(&["map", "put", &tiny]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        stderr(&out).contains("bad_request") && stderr(&out).contains("what to do: fix the map file"),
        "{}",
        text(&out)
    );
    let out = navd.navctl(&["map", "get"]);
    assert_eq!(fields(&stdout(&out))[0], "tb3_sandbox", "{}", text(&out));
}
