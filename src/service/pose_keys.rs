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
//! (`navd fleet-bench`, README). Declaring each robot's pose key once it is
//! heard from turns that into a lookup.
//!
//! A declaration takes Zenoh's routing tables for writing, which the pose
//! callback must not wait for (it may run with them held), so it runs on a
//! task of its own; the declaration lives until the robot is forgotten
//! ([`PoseKeys::retain`]). Only admitted robots are declared, so a flood of
//! made-up ids declares at most `max_robots` keys.

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use gracenav_proto::{Keys, RobotId};
use tokio::runtime::Handle;
use tokio::sync::oneshot;
use zenoh::Session;

/// The pose keys declared, by robot.
pub struct PoseKeys {
    session: Session,
    keys: Keys,
    runtime: Handle,
    /// Dropping a robot's sender ends the task that holds its declaration,
    /// which undeclares it.
    declared: HashMap<RobotId, oneshot::Sender<()>>,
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
            declared: HashMap::new(),
            live: Arc::default(),
        }
    }

    /// A pose from `robot` was taken: declare its key if it is not yet.
    /// Never blocks; the declaration follows on its task, and the poses
    /// that arrive before it are routed the slow way.
    pub fn heard(&mut self, robot: &RobotId) {
        if self.declared.contains_key(robot) {
            return;
        }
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
        self.declared.insert(robot.clone(), hold);
    }

    /// Undeclare the keys of the robots `keep` says no.
    pub fn retain(&mut self, keep: impl Fn(&RobotId) -> bool) {
        self.declared.retain(|id, _| keep(id));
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
    async fn a_robot_heard_again_is_declared_once_and_undeclared_when_forgotten() {
        // Listening and connecting nowhere: the declarations are its own.
        let config = gracenav_link::session_config(gracenav_link::Mode::Peer, &[], &[]).unwrap();
        let session = zenoh::open(config).await.unwrap();
        let keys = Keys::new("pose-keys-test").unwrap();
        let mut pose_keys = PoseKeys::new(session, keys, Handle::current());
        let (a, b) = (RobotId::new("a").unwrap(), RobotId::new("b").unwrap());
        for _ in 0..3 {
            pose_keys.heard(&a);
        }
        pose_keys.heard(&b);
        until("both keys are declared", || pose_keys.live() == 2).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(
            pose_keys.live(),
            2,
            "a robot heard three times declared more than once"
        );
        pose_keys.retain(|id| id == &b);
        until("a's key is undeclared", || pose_keys.live() == 1).await;
        pose_keys.retain(|_| false);
        until("every key is undeclared", || pose_keys.live() == 0).await;
    }
}
