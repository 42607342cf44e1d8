//! What navctl's tests share: the real `navd serve` as a child process on its
//! own loopback port and key prefix (killed when dropped, also when a test
//! panics), navctl run as the binary an operator would run, and robots for
//! navd to hear: one standing still, or a simulated one that moves.
//!
//! Ports: `tests/navctl.rs` keeps its 18000s; the other test binaries take
//! blocks of [`PORTS_PER_RUN`] from 28000, spread by process id, one port
//! per test by a distinct index across the binaries.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use gracenav_proto::{encode, Keys, PoseUpdate, RobotId};
use zenoh::bytes::Encoding;

/// Ports one run of the 28000s tests may use.
const PORTS_PER_RUN: u16 = 8;

/// The workspace root (navd's crate and its maps).
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A map of the workspace's `maps/`.
pub fn map(name: &str) -> PathBuf {
    workspace().join("maps").join(name)
}

/// navd's loopback port for test `index` (below [`PORTS_PER_RUN`]) of the
/// 28000s tests: 28000–29919.
pub fn port(index: u16) -> u16 {
    assert!(index < PORTS_PER_RUN);
    28000 + (std::process::id() % 240) as u16 * PORTS_PER_RUN + index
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

/// navd as a child process, killed when dropped (also when a test panics).
pub struct Navd {
    child: Child,
    log: PathBuf,
    /// Its key prefix.
    pub prefix: String,
    /// The loopback port it listens on.
    pub port: u16,
}

impl Navd {
    /// navd on the lab map, under `prefix`, listening on `port`.
    pub fn start(prefix: &str, port: u16) -> Navd {
        let log = std::env::temp_dir().join(format!("navctl-test-{prefix}.log"));
        let child = Command::new(navd_binary())
            .args(["serve", "--prefix", prefix, "--map"])
            .arg(map("lab.yaml"))
            .args(["--listen", &format!("tcp/127.0.0.1:{port}")])
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("cannot create navd's log"))
            .spawn()
            .expect("cannot start navd");
        Navd {
            child,
            log,
            prefix: prefix.to_owned(),
            port,
        }
    }

    /// navd's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Run navctl against this navd.
    pub fn navctl(&self, args: &[&str]) -> Output {
        navctl(&self.prefix, self.port, args)
    }

    /// navctl against this navd as a child process, its stdout piped.
    pub fn spawn_navctl(&self, args: &[&str]) -> Child {
        navctl_command(&self.prefix, self.port, args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("cannot start navctl")
    }

    /// Retry `args` until navctl succeeds, for at most `limit`.
    pub fn until_ok(&mut self, args: &[&str], limit: Duration) -> Output {
        let deadline = Instant::now() + limit;
        loop {
            let out = self.navctl(args);
            if out.status.success() {
                return out;
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("navd exited with {status}; its log:\n{}", self.log());
            }
            assert!(
                Instant::now() < deadline,
                "navctl {args:?} never succeeded: {}\nnavd's log:\n{}",
                text(&out),
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Wait until navd answers (it builds its palette and library first).
    pub fn ready(&mut self) {
        self.until_ok(&["status"], Duration::from_secs(30));
    }
}

impl Drop for Navd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_file(&self.log);
    }
}

fn navctl_command(prefix: &str, port: u16, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_navctl"));
    c.args(["--prefix", prefix, "--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(args);
    c
}

/// Run navctl with `args`, connected to `port` under `prefix`.
pub fn navctl(prefix: &str, port: u16, args: &[&str]) -> Output {
    navctl_command(prefix, port, args)
        .output()
        .expect("cannot run navctl")
}

/// Wait for a navctl started by [`Navd::spawn_navctl`], for at most
/// `limit`; past it the child is killed (by its id) and the test fails.
pub fn wait(child: Child, limit: Duration) -> Output {
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(child.wait_with_output()));
    match rx.recv_timeout(limit) {
        Ok(out) => out.expect("cannot wait for navctl"),
        Err(_) => {
            let _ = Command::new("kill").arg(pid.to_string()).status();
            let out = rx
                .recv()
                .expect("navctl's waiter is gone")
                .expect("cannot wait for navctl");
            panic!("navctl did not end within {limit:?}: {}", text(&out));
        }
    }
}

/// Read `child`'s stderr until a line contains `needle` (e.g. navctl says
/// it has subscribed); the handle gives all of its stderr once it closes.
pub fn await_stderr(child: &mut Child, needle: &str) -> std::thread::JoinHandle<String> {
    use std::io::{BufRead, BufReader};
    let stderr = child.stderr.take().expect("stderr is piped");
    let mut lines = BufReader::new(stderr).lines();
    let mut seen = String::new();
    for line in lines.by_ref() {
        let line = line.expect("navctl's stderr is text");
        seen.push_str(&line);
        seen.push('\n');
        if line.contains(needle) {
            // Keep draining, so navctl never blocks on a full pipe.
            return std::thread::spawn(move || {
                for line in lines.map_while(Result::ok) {
                    seen.push_str(&line);
                    seen.push('\n');
                }
                seen
            });
        }
    }
    let status = child.wait().expect("cannot wait for navctl");
    let mut out = String::new();
    if let Some(mut stdout) = child.stdout.take() {
        let _ = std::io::Read::read_to_string(&mut stdout, &mut out);
    }
    panic!("navctl's stderr ended without {needle:?}: {status}\nstderr:\n{seen}\nstdout:\n{out}");
}

/// A navctl run for an assertion message.
pub fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// navctl's stdout as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// navctl's stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A Zenoh peer connected to navd at `navd_port`, listening nowhere.
pub async fn peer(navd_port: u16) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", r#""peer""#).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &format!(r#"["tcp/127.0.0.1:{navd_port}"]"#))
        .unwrap();
    zenoh::open(c).await.unwrap()
}

/// Robot bb1 at rest at (0.5, 1.0) that navd hears: 100 Hz idle poses.
pub async fn idle_robot(prefix: &str, navd_port: u16) -> (zenoh::Session, tokio::task::JoinHandle<()>) {
    let session = peer(navd_port).await;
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
