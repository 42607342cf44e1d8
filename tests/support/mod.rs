//! What the multi-process tests share: navd as a child process (killed when
//! dropped, also when a test panics), readiness by navd's liveliness token,
//! the test's own Zenoh peer and one query with its reply.
//!
//! Every test has its own key prefix and a block of two loopback ports
//! (navd's and the test session's), so tests run in parallel without
//! hearing each other.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gracenav::service::config::session_config;
use gracenav::service::Mode;
use gracenav_proto::{Keys, Reply};
use zenoh::sample::SampleKind;
use zenoh::Session;

/// The two loopback ports of test `index` of a test binary whose tests own
/// `tests_per_binary` blocks from `first`: navd's and the test session's.
/// Spread by process id so concurrent runs of the binary do not collide.
pub fn ports(first: u16, tests_per_binary: u16, index: u16) -> (u16, u16) {
    let base = first + (std::process::id() % 240) as u16 * 2 * tests_per_binary + index * 2;
    (base, base + 1)
}

/// The test's peer: listens on its own loopback port (navd connects to it
/// at once), configured as navd configures its own session.
pub async fn session(listen: u16) -> Session {
    let config = session_config(Mode::Peer, &[endpoint(listen)], &[]).unwrap();
    zenoh::open(config).await.unwrap()
}

/// `tcp/127.0.0.1:{port}`.
pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// One query, its one reply decoded; `None` if nothing answered in time.
pub async fn query<T>(session: &Session, key: &str, payload: Vec<u8>, timeout: Duration) -> Option<Reply<T>>
where
    Reply<T>: gracenav_proto::Message,
{
    gracenav::service::query(session, key, payload, timeout)
        .await
        .expect("navd answers errors in the envelope, and every reply it sends decodes")
}

/// Wait until navd knows `robot` (it has had its poses); panics after 5 s.
pub async fn wait_robot_known(session: &Session, keys: &Keys, robot: &str) {
    let robot = gracenav_proto::RobotId::new(robot).unwrap();
    gracenav::service::wait_robot_known(session, keys, &robot, Duration::from_secs(5))
        .await
        .unwrap_or_else(|e| panic!("{e}"));
}

/// navd as a child process.
pub struct Navd {
    child: Child,
    log: tempfile::NamedTempFile,
}

impl Navd {
    /// `navd serve` on the lab map under `prefix`, listening on `listen` and
    /// connecting to the test session at `connect`.
    pub fn start(prefix: &str, listen: u16, connect: u16) -> Navd {
        Navd::start_on("lab.yaml", prefix, listen, connect)
    }

    /// [`Navd::start`] on `maps/{map}`.
    pub fn start_on(map: &str, prefix: &str, listen: u16, connect: u16) -> Navd {
        Navd::start_with(map, prefix, listen, connect, &[])
    }

    /// [`Navd::start_on`] with `extra` flags for `navd serve`.
    pub fn start_with(map: &str, prefix: &str, listen: u16, connect: u16, extra: &[&str]) -> Navd {
        let log = tempfile::NamedTempFile::new().unwrap();
        let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("maps").join(map);
        let child = Command::new(env!("CARGO_BIN_EXE_navd"))
            .args(["serve", "--prefix", prefix, "--map"])
            .arg(map)
            .args(["--listen", &endpoint(listen), "--connect", &endpoint(connect)])
            .args(extra)
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::null())
            .stderr(log.reopen().unwrap())
            .spawn()
            .expect("cannot start navd");
        Navd { child, log }
    }

    /// What navd has logged so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(self.log.path()).unwrap_or_default()
    }

    /// Wait until navd's liveliness token shows on `session`: navd declares
    /// it last, once it serves. Panics with navd's log if navd exits first
    /// or takes longer than 25 s.
    pub async fn wait_ready(&mut self, session: &Session, keys: &Keys) {
        let alive = session
            .liveliness()
            .declare_subscriber(keys.navd_alive())
            .history(true)
            .await
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(25);
        loop {
            if let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_millis(200), alive.recv_async()).await
            {
                if sample.kind() == SampleKind::Put {
                    return;
                }
            }
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!(
                    "navd exited with {status} before serving; its log:\n{}",
                    self.log()
                );
            }
            assert!(
                Instant::now() < deadline,
                "navd's liveliness token did not show within 25 s; its log:\n{}",
                self.log()
            );
        }
    }
}

impl Drop for Navd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
