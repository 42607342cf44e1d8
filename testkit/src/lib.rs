//! What gracenav's multi-process tests share, the server's (`tests/`) and
//! navctl's (`clients/navctl/tests/`): navd and simbot as child processes,
//! readiness by navd's liveliness token, and the endpoints they meet on.
//!
//! # Layout
//!
//! - [`Sockets`]: a test's own temporary directory of Unix sockets. Every
//!   endpoint of a test is a socket there, so tests of one run, and
//!   concurrent runs, never meet and need no port of their own: no port
//!   registry. [`session`] and [`peer`] open the test's Zenoh sessions on them.
//! - [`NavdProcess`]: a navd subcommand as a child process, made by a
//!   builder ([`NavdProcess::serve`], [`NavdProcess::run`]); its
//!   [`wait_ready`](NavdProcess::wait_ready) waits for navd's liveliness
//!   token, which navd declares last, once it serves.
//! - [`SimbotProcess`]: simbot as a child process, made by
//!   [`SimbotProcess::builder`].
//! - [`Process`]: what both are: killed when dropped (also when a test
//!   panics), stderr in a file for failure messages, signals.
//! - [`free_ports`]: loopback TCP ports the OS picked, for what cannot take
//!   a socket path (a Foxglove address, TLS, a subcommand that takes a port).
//!
//! ```no_run
//! # async fn example() {
//! use gracenav_proto::Keys;
//! use gracenav_testkit::{session, NavdProcess, Sockets};
//! let sockets = Sockets::new();
//! let keys = Keys::new("test-reach").unwrap();
//! let session = session(&sockets.test()).await;
//! let mut navd = NavdProcess::serve(keys.prefix())
//!     .map("lab_patrol.yaml")
//!     .on(&sockets)
//!     .args(["--pose-timeout", "0.3"])
//!     .spawn();
//! navd.wait_ready(&session, &keys).await;
//! # }
//! ```

use std::ffi::{OsStr, OsString};
use std::net::{Ipv4Addr, TcpListener};
use std::ops::{Deref, DerefMut};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use gracenav_link::{navd_shows, session_config, watch_navd, Mode};
use gracenav_proto::Keys;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

/// How long navd may take to serve: it loads its palette and library in
/// well under a second, but builds the palette first when its cache is
/// missing or stale.
const READY_WITHIN: Duration = Duration::from_secs(25);

/// A test's directory of Unix sockets, removed when dropped.
///
/// Under `/tmp` rather than `$TMPDIR`: a socket's path must fit in about
/// 108 bytes.
pub struct Sockets {
    dir: tempfile::TempDir,
}

impl Sockets {
    /// A fresh directory of the test's own.
    #[allow(clippy::new_without_default)]
    pub fn new() -> Sockets {
        let dir = tempfile::Builder::new()
            .prefix("gracenav-")
            .tempdir_in("/tmp")
            .expect("cannot make a directory for the test's sockets in /tmp");
        Sockets { dir }
    }

    /// `unixsock-stream/{dir}/{name}`: a Zenoh endpoint of this test only.
    pub fn endpoint(&self, name: &str) -> String {
        format!("unixsock-stream/{}", self.dir.path().join(name).display())
    }

    /// navd's socket: the one [`NavdBuilder::on`] has navd listen on.
    pub fn navd(&self) -> String {
        self.endpoint("navd")
    }

    /// The test session's socket: the one [`NavdBuilder::on`] has navd
    /// connect to, and [`session`] listens on.
    pub fn test(&self) -> String {
        self.endpoint("test")
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        self.dir.path()
    }
}

/// The test's peer: listens on `listen` (navd connects to it at once),
/// configured as navd configures its own session.
pub async fn session(listen: &str) -> Session {
    let config = session_config(Mode::Peer, &[listen.to_owned()], &[]).unwrap();
    zenoh::open(config).await.unwrap()
}

/// A peer that connects to `connect` and listens nowhere: a robot's or a
/// client's own session.
pub async fn peer(connect: &str) -> Session {
    let config = session_config(Mode::Peer, &[], &[connect.to_owned()]).unwrap();
    zenoh::open(config).await.unwrap()
}

/// The first of `n` consecutive loopback TCP ports that were free just now:
/// the OS picks the first (a listener bound to port 0) and the others are
/// bound too, then all are released. For what needs TCP, each caller
/// saying why; a port released can be taken again before its user binds
/// it, which a socket path in [`Sockets`] never is.
pub fn free_ports(n: u16) -> u16 {
    for _ in 0..100 {
        let first = TcpListener::bind((Ipv4Addr::LOCALHOST, 0)).expect("cannot bind a loopback port");
        let base = first.local_addr().unwrap().port();
        let Some(last) = base.checked_add(n - 1) else {
            continue;
        };
        let rest: Result<Vec<TcpListener>, _> = (base + 1..=last)
            .map(|port| TcpListener::bind((Ipv4Addr::LOCALHOST, port)))
            .collect();
        if rest.is_ok() {
            return base;
        }
    }
    panic!("no {n} consecutive free loopback ports in 100 tries");
}

/// A binary of the workspace, beside the test's own in the target
/// directory (`target/<profile>/deps/<test>` runs it); built if missing,
/// which only a package that does not own it (navctl) can find.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test's own path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("a test runs from target/<profile>/deps");
    let path = profile_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    if !path.exists() {
        let target_dir = profile_dir.parent().expect("the profile directory has a parent");
        let status = Command::new(env!("CARGO"))
            .args(["build", "--profile", "test", "-p", "gracenav", "--bin", name])
            .arg("--target-dir")
            .arg(target_dir)
            .current_dir(workspace())
            .status()
            .unwrap_or_else(|e| panic!("cannot run cargo to build {name}: {e}"));
        assert!(status.success(), "building {name} failed");
    }
    path
}

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A map of the workspace's `maps/`.
pub fn map(name: &str) -> PathBuf {
    workspace().join("maps").join(name)
}

/// A child process, killed when dropped (also when a test panics), its
/// stderr in a temporary file.
pub struct Process {
    name: String,
    child: Child,
    stderr: tempfile::NamedTempFile,
}

impl Process {
    /// Start `command` as `name` (for messages), its stdout to `stdout`.
    fn spawn(name: String, mut command: Command, stdout: Stdio) -> Process {
        let stderr = tempfile::NamedTempFile::new().unwrap();
        let child = command
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(stdout)
            .stderr(stderr.reopen().unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Process { name, child, stderr }
    }

    /// What it has logged to stderr so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.stderr.path()).unwrap_or_default()
    }

    /// Its exit status, once it has exited.
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Whether it still runs.
    pub fn running(&mut self) -> bool {
        self.exited().is_none()
    }

    /// Panics with its log if it has exited.
    pub fn assert_running(&mut self) {
        if let Some(status) = self.exited() {
            panic!("{} exited with {status}; its log:\n{}", self.name, self.log());
        }
    }

    /// Send `signal` (`-TERM`, `-KILL`) and wait for it to exit; its exit
    /// status, or `None` if it still runs after 10 s.
    pub fn signal(&mut self, signal: &str) -> Option<ExitStatus> {
        let id = self.child.id().to_string();
        let sent = Command::new("kill").args([signal, &id]).status().unwrap();
        assert!(sent.success(), "cannot send {signal} to {} ({id})", self.name);
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Some(status) = self.exited() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// Stop it as an operator would (SIGTERM) and wait for it to exit
    /// (10 s at most); its exit status.
    pub fn terminate(&mut self) -> ExitStatus {
        self.signal("-TERM")
            .unwrap_or_else(|| panic!("{} ignored SIGTERM for 10 s:\n{}", self.name, self.log()))
    }

    /// Wait until its log holds `needle` (a line it writes once it works);
    /// panics with the log if it exits first or `within` passes.
    pub fn wait_log(&mut self, needle: &str, within: Duration) {
        let deadline = Instant::now() + within;
        while !self.log().contains(needle) {
            self.assert_running();
            assert!(
                Instant::now() < deadline,
                "{} did not log {needle:?} within {within:?}; its log:\n{}",
                self.name,
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Its resident memory now (bytes), from `/proc/{pid}/status`.
    pub fn rss(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        let kb = status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .expect("VmRSS in /proc/{pid}/status");
        kb * 1024
    }

    /// SIGKILL, and wait for it to exit.
    fn kill(&mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What [`NavdProcess::spawn`](NavdBuilder::spawn) starts: a subcommand of
/// navd and its flags.
pub struct NavdBuilder {
    name: String,
    args: Vec<OsString>,
    map: Option<PathBuf>,
}

impl NavdBuilder {
    /// `--map maps/{file}`: navd serve's map, the lab's unless told.
    pub fn map(mut self, file: &str) -> NavdBuilder {
        self.map = Some(map(file));
        self
    }

    /// On the test's `sockets`: listening on [`Sockets::navd`] and
    /// connected to the test session on [`Sockets::test`].
    pub fn on(self, sockets: &Sockets) -> NavdBuilder {
        self.listen(&sockets.navd()).connect(&sockets.test())
    }

    /// `--listen {endpoint}`.
    pub fn listen(self, endpoint: &str) -> NavdBuilder {
        self.args(["--listen", endpoint])
    }

    /// `--connect {endpoint}`.
    pub fn connect(self, endpoint: &str) -> NavdBuilder {
        self.args(["--connect", endpoint])
    }

    /// One more flag or value.
    pub fn arg(mut self, arg: impl AsRef<OsStr>) -> NavdBuilder {
        self.args.push(arg.as_ref().to_owned());
        self
    }

    /// More flags and values.
    pub fn args<S: AsRef<OsStr>>(mut self, args: impl IntoIterator<Item = S>) -> NavdBuilder {
        self.args.extend(args.into_iter().map(|a| a.as_ref().to_owned()));
        self
    }

    /// Start it.
    pub fn spawn(self) -> NavdProcess {
        let mut command = Command::new(binary("navd"));
        command.args(&self.args);
        if let Some(map) = &self.map {
            command.arg("--map").arg(map);
        }
        NavdProcess {
            process: Process::spawn(self.name, command, Stdio::null()),
            alive: None,
        }
    }
}

/// navd as a child process: [`Process`] with navd's readiness.
pub struct NavdProcess {
    process: Process,
    /// navd's token as the session [`NavdProcess::wait_ready`] saw it on
    /// sees it, kept for [`NavdProcess::kill`].
    alive: Option<Subscriber<FifoChannelHandler<Sample>>>,
}

impl NavdProcess {
    /// `navd serve --prefix {prefix}`, on the lab map unless
    /// [`map`](NavdBuilder::map) says otherwise.
    pub fn serve(prefix: &str) -> NavdBuilder {
        NavdBuilder {
            name: "navd serve".to_owned(),
            args: ["serve", "--prefix", prefix].map(OsString::from).to_vec(),
            map: Some(map("lab.yaml")),
        }
    }

    /// Another subcommand: `navd router`, `navd record`, `navd walk`.
    pub fn run(subcommand: &str) -> NavdBuilder {
        NavdBuilder {
            name: format!("navd {subcommand}"),
            args: vec![subcommand.into()],
            map: None,
        }
    }

    /// Wait until navd's liveliness token under `keys` shows on `session`:
    /// navd declares it last, once it serves. Panics with navd's log if navd
    /// exits first or takes longer than 25 s.
    pub async fn wait_ready(&mut self, session: &Session, keys: &Keys) {
        let alive = watch_navd(session, keys).await.unwrap();
        let process = &mut self.process;
        let shown = navd_shows(&alive, keys, READY_WITHIN, || {
            process
                .exited()
                .map(|status| anyhow::anyhow!("navd exited with {status}"))
        })
        .await;
        if let Err(e) = shown {
            panic!("{e:#}; its log:\n{}", self.log());
        }
        self.alive = Some(alive);
    }

    /// SIGKILL, as the OOM killer or a power switch would: no shutdown code
    /// runs. Once navd has exited, waits (10 s at most) until the session
    /// [`wait_ready`](NavdProcess::wait_ready) saw it on sees its token go,
    /// so that a navd started next is never taken for this one.
    pub async fn kill(&mut self) {
        self.process.kill();
        let Some(alive) = self.alive.take() else {
            return;
        };
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        loop {
            let sample = tokio::time::timeout_at(deadline, alive.recv_async()).await;
            let Ok(Ok(sample)) = sample else {
                panic!("navd's token stayed 10 s after SIGKILL");
            };
            if sample.kind() == SampleKind::Delete {
                return;
            }
        }
    }
}

impl Deref for NavdProcess {
    type Target = Process;
    fn deref(&self) -> &Process {
        &self.process
    }
}

impl DerefMut for NavdProcess {
    fn deref_mut(&mut self) -> &mut Process {
        &mut self.process
    }
}

/// What [`SimbotProcess::builder`] starts: simbot playing a robot.
pub struct SimbotBuilder {
    robot: String,
    args: Vec<OsString>,
    start: [f64; 2],
    log: Option<PathBuf>,
}

impl SimbotBuilder {
    /// Where the robot stands at first, at rest ((0.5, 1) unless told).
    pub fn at(mut self, start: [f64; 2]) -> SimbotBuilder {
        self.start = start;
        self
    }

    /// `--connect {endpoint}`: navd's, say.
    pub fn connect(self, endpoint: &str) -> SimbotBuilder {
        self.args(["--connect", endpoint])
    }

    /// `--log {dir}/{robot}.jsonl`: its log of every step (JSON lines).
    pub fn log_in(mut self, dir: &Path) -> SimbotBuilder {
        self.log = Some(dir.join(format!("{}.jsonl", self.robot)));
        self
    }

    /// More flags and values.
    pub fn args<S: AsRef<OsStr>>(mut self, args: impl IntoIterator<Item = S>) -> SimbotBuilder {
        self.args.extend(args.into_iter().map(|a| a.as_ref().to_owned()));
        self
    }

    /// Start it.
    pub fn spawn(self) -> SimbotProcess {
        let mut command = Command::new(binary("simbot"));
        command
            .args(["--robot", &self.robot])
            .args(["--start", &format!("{},{}", self.start[0], self.start[1])])
            .args(&self.args);
        if let Some(log) = &self.log {
            command.arg("--log").arg(log);
        }
        let name = format!("simbot {}", self.robot);
        SimbotProcess {
            process: Process::spawn(name, command, Stdio::piped()),
            id: self.robot,
            start: self.start,
            log_file: self.log,
        }
    }
}

/// simbot as a child process: [`Process`] with its robot.
pub struct SimbotProcess {
    process: Process,
    /// The robot it plays.
    pub id: String,
    /// Where it stood at first.
    pub start: [f64; 2],
    /// Its log of every step (JSON lines), if it keeps one.
    pub log_file: Option<PathBuf>,
}

impl SimbotProcess {
    /// simbot playing `robot` under `prefix`.
    pub fn builder(robot: &str, prefix: &str) -> SimbotBuilder {
        SimbotBuilder {
            robot: robot.to_owned(),
            args: ["--prefix", prefix].map(OsString::from).to_vec(),
            start: [0.5, 1.0],
            log: None,
        }
    }

    /// Stop it as an operator would (SIGTERM); its clean exit and its
    /// summary line (JSON, naming its robot) are part of the check. The
    /// summary.
    pub fn stop(mut self) -> serde_json::Value {
        let status = self
            .signal("-TERM")
            .unwrap_or_else(|| panic!("simbot {} ignored SIGTERM for 10 s", self.id));
        let mut summary = String::new();
        let mut stdout = self
            .process
            .child
            .stdout
            .take()
            .expect("simbot's stdout is piped");
        std::io::Read::read_to_string(&mut stdout, &mut summary).unwrap();
        assert!(
            status.success(),
            "simbot {} exited with {status}: {}",
            self.id,
            self.log()
        );
        let summary: serde_json::Value = serde_json::from_str(summary.trim())
            .unwrap_or_else(|e| panic!("simbot {}'s summary line {summary:?}: {e}", self.id));
        assert_eq!(summary["robot"], self.id.as_str());
        summary
    }
}

impl Deref for SimbotProcess {
    type Target = Process;
    fn deref(&self) -> &Process {
        &self.process
    }
}

impl DerefMut for SimbotProcess {
    fn deref_mut(&mut self) -> &mut Process {
        &mut self.process
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_short_sockets_of_the_test_only() {
        let (a, b) = (Sockets::new(), Sockets::new());
        let endpoint = a.endpoint("navd");
        let path = endpoint.strip_prefix("unixsock-stream/").unwrap();
        assert!(path.starts_with("/tmp/gracenav-") && path.len() < 100, "{path}");
        assert_ne!(endpoint, b.endpoint("navd"));
        gracenav_link::check_endpoints("listen", &[endpoint]).unwrap();
    }

    #[test]
    fn free_ports_are_consecutive_and_free() {
        let base = free_ports(3);
        for port in base..base + 3 {
            TcpListener::bind((Ipv4Addr::LOCALHOST, port)).unwrap();
        }
    }
}
