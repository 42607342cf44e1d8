//! What navctl's tests share: the real `navd serve` as a child process
//! (the workspace's test kit, [`gracenav_testkit`]: on a Unix socket in a
//! directory of the test's own, so tests and runs never meet, and ready
//! once its liveliness token shows), navctl run as the binary an operator
//! would run, and robots for navd to hear: one standing still, or a
//! simulated one that moves.

use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use gracenav_proto::{encode, Keys, PoseUpdate, RobotId};
use gracenav_testkit::NavdProcess;
// Each test binary uses a part of the kit too.
#[allow(unused_imports)]
pub use gracenav_testkit::{map, peer, session, Sockets};
use zenoh::bytes::Encoding;

/// navd as a child process, killed when dropped (also when a test panics).
pub struct Navd {
    process: NavdProcess,
    /// Its key prefix.
    pub prefix: String,
    /// The endpoint it listens on, a socket in `sockets`.
    pub endpoint: String,
    /// The session navd was seen ready on; navd stays connected to it.
    _session: zenoh::Session,
    _sockets: Sockets,
}

impl Navd {
    /// navd on the lab map, under `prefix`, on a socket of its own; returns
    /// once it serves (it builds its palette and library first).
    pub async fn start(prefix: &str) -> Navd {
        let sockets = Sockets::new();
        let session = session(&sockets.test()).await;
        let mut process = NavdProcess::serve(prefix).on(&sockets).spawn();
        process.wait_ready(&session, &Keys::new(prefix).unwrap()).await;
        Navd {
            process,
            prefix: prefix.to_owned(),
            endpoint: sockets.navd(),
            _session: session,
            _sockets: sockets,
        }
    }

    /// navd's log so far.
    pub fn log(&self) -> String {
        self.process.log()
    }

    /// Run navctl against this navd.
    pub fn navctl(&self, args: &[&str]) -> Output {
        navctl(&self.prefix, &self.endpoint, args)
    }

    /// navctl against this navd as a child process, its stdout piped.
    pub fn spawn_navctl(&self, args: &[&str]) -> Child {
        navctl_command(&self.prefix, &self.endpoint, args)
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
            self.process.assert_running();
            assert!(
                Instant::now() < deadline,
                "navctl {args:?} never succeeded: {}\nnavd's log:\n{}",
                text(&out),
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

fn navctl_command(prefix: &str, endpoint: &str, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_navctl"));
    c.args(["--prefix", prefix, "--connect", endpoint]).args(args);
    c
}

/// Run navctl with `args`, connected to `endpoint` under `prefix`.
pub fn navctl(prefix: &str, endpoint: &str, args: &[&str]) -> Output {
    navctl_command(prefix, endpoint, args)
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

/// Robot bb1 at rest at (0.5, 1.0) that navd at `navd` hears: 100 Hz
/// idle poses.
pub async fn idle_robot(prefix: &str, navd: &str) -> (zenoh::Session, tokio::task::JoinHandle<()>) {
    let session = peer(navd).await;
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
