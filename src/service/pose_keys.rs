//! Each known robot's pose key, declared on navd's session, so that Zenoh
//! routes its poses on a cached route.
//!
//! navd subscribes to every robot's poses with one wildcard. Zenoh's router
//! caches a route on a *resource*, a key expression declared on the
//! session: a sample on a key that is not one (a robot's executor cannot
//! declare it for us: a declaration stays in the session that made it) is
//! matched against the whole resource tree on arrival
//! (`Resource::get_matches`), on every sample. With 100 robots at 100 Hz
//! that matching was about a third of navd's CPU per pose
//! (`navd fleet-bench`, README). Declaring each robot's pose key turns that
//! into a lookup.
//!
//! A declaration is not free either: Zenoh matches the new key against the
//! resources already declared, so declaring a key for each of the 4,096
//! made-up ids a flood gets admitted kept navd at a core for 4 s after a
//! 20,000-id flood (`tests/fleet.rs`). So a robot's key is declared only
//! once it has kept sending, [`DECLARE_AFTER`] poses (1 s at 100 Hz); a
//! made-up id of a flood sends one. A declaration takes Zenoh's routing
//! tables for writing, which the pose callback must not wait for (it may
//! run with them held), so it runs on a task of its own; it lives until the
//! robot is forgotten ([`PoseKeys::retain`]). Only admitted robots are
//! counted, so at most `max_robots` keys are declared.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use gracenav_proto::{Keys, RobotId};
use tokio::runtime::Handle;
use tokio::sync::oneshot;
use zenoh::Session;

/// The poses a robot sends before its key is declared.
pub const DECLARE_AFTER: u32 = 100;

/// A robot's pose key: its poses counted, or declared.
enum Key {
    Counting(u32),
    /// Held by the task that holds the declaration: dropping it ends the
    /// task, which undeclares the key.
    Declared {
        _held: oneshot::Sender<()>,
    },
}

/// The pose keys of the robots heard from, by robot.
pub struct PoseKeys {
    session: Session,
    keys: Keys,
    runtime: Handle,
    robots: HashMap<RobotId, Key>,
    /// Declarations made and not yet undeclared.
    live: Arc<AtomicUsize>,
}

impl PoseKeys {
    /// Pose keys under `keys`, declared on `session` by tasks on `runtime`.
    pub fn new(session: Session, keys: Keys, runtime: Handle) -> PoseKeys {
        PoseKeys {
            session,
            keys,
            runtime,
            robots: HashMap::new(),
            live: Arc::default(),
        }
    }

    /// A pose from `robot` was taken: count it, and declare its key at the
    /// [`DECLARE_AFTER`]th. Never blocks; the declaration follows on its
    /// task, and the poses that arrive before it are routed the slow way.
    pub fn heard(&mut self, robot: &RobotId) {
        let count = match self.robots.get_mut(robot) {
            Some(Key::Declared { .. }) => return,
            Some(Key::Counting(n)) => {
                *n += 1;
                *n
            }
            None => {
                self.robots.insert(robot.clone(), Key::Counting(1));
                1
            }
        };
        if count >= DECLARE_AFTER {
            let hold = self.declare(robot);
            self.robots.insert(robot.clone(), Key::Declared { _held: hold });
        }
    }

    /// Declare `robot`'s key on a task that holds it until the returned
    /// sender is dropped.
    fn declare(&self, robot: &RobotId) -> oneshot::Sender<()> {
        let (hold, released) = oneshot::channel::<()>();
        let session = self.session.clone();
        let key = self.keys.pose(robot);
        let live = self.live.clone();
        self.runtime.spawn(async move {
            match session.declare_keyexpr(key).await {
                Ok(declared) => {
                    live.fetch_add(1, Ordering::Relaxed);
                    // Err once the sender is dropped: the robot is forgotten.
                    let _ = released.await;
                    drop(declared);
                    live.fetch_sub(1, Ordering::Relaxed);
                }
                // Only the route's cache is lost: its poses still arrive.
                Err(e) => tracing::debug!(error = %e, "cannot declare a robot's pose key"),
            }
        });
        hold
    }

    /// Forget the robots `keep` says no, undeclaring their keys.
    pub fn retain(&mut self, keep: impl Fn(&RobotId) -> bool) {
        self.robots.retain(|id, _| keep(id));
    }

    /// How many keys are declared now (their tasks have declared them and
    /// not yet undeclared).
    #[cfg(test)]
    pub fn live(&self) -> usize {
        self.live.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;

    async fn until(what: &str, mut f: impl FnMut() -> bool) {
        for _ in 0..200 {
            if f() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("timed out waiting until {what}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_robot_that_keeps_sending_is_declared_once_and_undeclared_when_forgotten() {
        // Listening and connecting nowhere: the declarations are its own.
        let config = gracenav_link::session_config(gracenav_link::Mode::Peer, &[], &[]).unwrap();
        let session = zenoh::open(config).await.unwrap();
        let keys = Keys::new("pose-keys-test").unwrap();
        let mut pose_keys = PoseKeys::new(session, keys, Handle::current());
        let (a, b) = (RobotId::new("a").unwrap(), RobotId::new("b").unwrap());
        for _ in 0..DECLARE_AFTER - 1 {
            pose_keys.heard(&a);
            pose_keys.heard(&b);
        }
        // A flood's made-up ids send a pose each.
        for i in 0..1000 {
            pose_keys.heard(&RobotId::new(format!("flood{i}")).unwrap());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(pose_keys.live(), 0, "declared before the robot kept sending");
        for _ in 0..3 {
            pose_keys.heard(&a);
        }
        pose_keys.heard(&b);
        until("both keys are declared", || pose_keys.live() == 2).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(pose_keys.live(), 2, "a robot declared more than once");
        pose_keys.retain(|id| id == &b);
        until("a's key is undeclared", || pose_keys.live() == 1).await;
        pose_keys.retain(|_| false);
        until("every key is undeclared", || pose_keys.live() == 0).await;
    }
}
