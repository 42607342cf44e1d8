//! `navctl` against the real `navd serve`: navd as a child process on its own
//! loopback port and key prefix, a stand-in robot publishing idle poses, and
//! navctl run as the binary an operator would run.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use gracenav_proto::{encode, Keys, PoseUpdate, RobotId};
use zenoh::bytes::Encoding;

/// The workspace root (navd's crate and its maps).
fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The navd binary beside navctl in the target directory; built once if missing.
fn navd_binary() -> PathBuf {
    if let Some(p) = std::env::var_os("NAVD_BIN") {
        return p.into();
    }
    let navctl = Path::new(env!("CARGO_BIN_EXE_navctl"));
    let navd = navctl.with_file_name(format!("navd{}", std::env::consts::EXE_SUFFIX));
    if !navd.exists() {
        let profile_dir = navctl.parent().expect("navctl lives in a directory");
        let target_dir = profile_dir.parent().expect("the profile directory has a parent");
        let status = Command::new(env!("CARGO"))
            .args(["build", "-p", "gracenav", "--bin", "navd"])
            .arg("--target-dir")
            .arg(target_dir)
            .current_dir(workspace())
            .status()
            .expect("cannot run cargo to build navd");
        assert!(status.success(), "building navd failed");
    }
    navd
}

/// Loopback ports for test `index`, in 18000–18959, spread by process id so
/// concurrent runs do not collide (and clear of tests/serve.rs's 17000s).
fn port(index: u16) -> u16 {
    18000 + (std::process::id() % 240) as u16 * 4 + index
}

/// navd as a child process, killed when dropped (also when a test panics).
struct Navd {
    child: Child,
    log: PathBuf,
}

impl Navd {
    fn start(prefix: &str, listen: u16) -> Navd {
        let log = std::env::temp_dir().join(format!("navctl-test-{prefix}.log"));
        let child = Command::new(navd_binary())
            .args(["serve", "--prefix", prefix, "--map"])
            .arg(workspace().join("maps/lab.yaml"))
            .args(["--listen", &format!("tcp/127.0.0.1:{listen}")])
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("cannot create navd's log"))
            .spawn()
            .expect("cannot start navd");
        Navd { child, log }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Navd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.log);
    }
}

/// Run navctl with `args`, connected to `port` under `prefix`.
fn navctl(prefix: &str, port: u16, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_navctl"))
        .args(["--prefix", prefix, "--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(args)
        .output()
        .expect("cannot run navctl")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Retry `args` until navctl succeeds, for at most `limit`.
fn until_ok(navd: &mut Navd, prefix: &str, port: u16, args: &[&str], limit: Duration) -> Output {
    let deadline = Instant::now() + limit;
    loop {
        let out = navctl(prefix, port, args);
        if out.status.success() {
            return out;
        }
        if let Ok(Some(status)) = navd.child.try_wait() {
            panic!("navd exited with {status}; its log:\n{}", navd.log());
        }
        assert!(
            Instant::now() < deadline,
            "navctl {args:?} never succeeded: {}\nnavd's log:\n{}",
            text(&out),
            navd.log()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A robot at rest at (0.5, 1.0) that navd hears: 100 Hz idle poses.
async fn idle_robot(prefix: &str, navd_port: u16) -> (zenoh::Session, tokio::task::JoinHandle<()>) {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", r#""peer""#).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &format!(r#"["tcp/127.0.0.1:{navd_port}"]"#))
        .unwrap();
    let session = zenoh::open(c).await.unwrap();
    let key = Keys::new(prefix).unwrap().pose(&RobotId::new("bb1").unwrap());
    let s = session.clone();
    let handle = tokio::spawn(async move {
        let mut tick = tokio::time::interval(Duration::from_millis(10));
        let mut t = 0.0;
        loop {
            tick.tick().await;
            let pose = PoseUpdate {
                time: t,
                state: [0.5, 1.0, 0.0, 0.0],
                lean: [0.0, 0.0],
                executing: None,
            };
            if s.put(&key, encode(&pose).unwrap())
                .encoding(Encoding::APPLICATION_JSON)
                .await
                .is_err()
            {
                return;
            }
            t += 0.01;
        }
    });
    (session, handle)
}

#[tokio::test(flavor = "multi_thread")]
async fn navctl_talks_to_navd() {
    let navd_port = port(0);
    let prefix = format!("navctl-{}", std::process::id());
    let mut navd = Navd::start(&prefix, navd_port);

    // Status answers (once navd has loaded), as navd's JSON envelope.
    let out = until_ok(
        &mut navd,
        &prefix,
        navd_port,
        &["--json", "status"],
        Duration::from_secs(20),
    );
    let reply: serde_json::Value = serde_json::from_slice(&out.stdout).expect("--json prints JSON");
    assert!(reply["ok"]["tasks"].is_array(), "{}", text(&out));

    // Before any pose, navd does not know the robot: refused, with a hint.
    let out = navctl(&prefix, navd_port, &["goal", "2", "2"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown_robot"),
        "{}",
        text(&out)
    );

    let (session, robot) = idle_robot(&prefix, navd_port).await;
    until_ok(
        &mut navd,
        &prefix,
        navd_port,
        &["status", "--robot", "bb1"],
        Duration::from_secs(5),
    );

    // A goal outside the map is refused with its code, and navctl fails.
    let out = navctl(&prefix, navd_port, &["goal", "5", "1"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("outside_map"), "{}", text(&out));
    assert!(stderr.contains("what to do"), "{}", text(&out));

    // A patrol through a moving goal no policy passes on the lab map: the
    // refusal names the goal and the code.
    let out = navctl(
        &prefix,
        navd_port,
        &["patrol", "--robot", "bb1", "--goal", "1,1,0.5,0"],
    );
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("goal 0"), "{}", text(&out));
    assert!(
        stderr.contains("not_covered") || stderr.contains("unreachable"),
        "{}",
        text(&out)
    );

    // Cancelling an unknown task names the code.
    let out = navctl(&prefix, navd_port, &["cancel", "t999"]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("unknown_task"),
        "{}",
        text(&out)
    );

    robot.abort();
    let _ = session.close().await;
}

#[test]
fn without_navd_navctl_fails_fast_and_says_why() {
    let dead = port(2);
    let start = Instant::now();
    let out = navctl("nobody-home", dead, &["--timeout", "1", "status"]);
    let took = start.elapsed();
    assert_ne!(out.status.code(), Some(0), "{}", text(&out));
    assert!(took < Duration::from_secs(3), "took {took:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no navd answered on nobody-home/task/status within 1s"),
        "{}",
        text(&out)
    );
    assert!(stderr.contains("--connect"), "{}", text(&out));

    // A client with nothing at its endpoint fails at once, and says what to do.
    let out = navctl("nobody-home", dead, &["--mode", "client", "status"]);
    assert_ne!(out.status.code(), Some(0), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("client mode") && stderr.contains("--mode peer"),
        "{}",
        text(&out)
    );
}
