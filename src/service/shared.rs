//! What the pose callback and the service loop share: the [`Hub`] and the
//! [`Planner`] it plans on, behind one lock, and the session that publishes
//! what they decide.
//!
//! Poses take the short way: zenoh's subscriber callback decodes a pose,
//! runs the robot's supervisor and publishes the switch it decides on the
//! thread that received the pose. A hop to the service loop would add a
//! thread wake-up, tens of microseconds on a small machine, to every
//! re-capture after a push, which is what navd's latency is about. What it
//! may do there is short: decoding, a supervisor step, splicing a switch
//! from bodies encoded once, and puts, which only queue bytes for zenoh's
//! transmit task (a put is not a query: it waits for no reply, so it cannot
//! deadlock the thread it runs on). A store write happens on a pose only
//! when a goal is reached or a task ends.
//!
//! Everything that decides also publishes before it lets go of the lock, so
//! one robot's switches leave in the order they were decided, whichever
//! thread decided them: a switch sent ahead never overtakes the one it
//! follows. Switches go out on a publisher declared per robot, express
//! (never held back to fill a batch), and are spliced one by one as they
//! go, so the first is on its way before the next is built.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use gracenav_proto::{
    decode_with, encode, Echo, Event, Keys, Limits, PoseUpdate, RobotId, RobotTopic, SwitchPayload,
};
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use super::hub::Hub;
use super::robot::{Outgoing, SwitchOrder};
use super::state::Planner;

/// The state that decides: the task registry and the planner it plans on
/// (replaced whole by a map put).
pub struct Core {
    /// Robots and tasks.
    pub hub: Hub,
    /// The map, library and graph every decision is made on.
    pub planner: Arc<Planner>,
}

/// Counters for logs and for the shutdown summary.
#[derive(Debug, Default)]
pub struct Counters {
    /// Valid poses taken.
    pub poses: AtomicU64,
    /// Poses dropped: an unknown key, or a payload that does not decode.
    pub bad_poses: AtomicU64,
    /// Queries dropped because the loop's queue was full.
    pub dropped_queries: AtomicU64,
    /// Poses dropped because they came from a new robot while navd knew
    /// `max_robots` robots that could not be forgotten.
    pub refused_robots: AtomicU64,
}

/// The [`Core`] under its lock, with what publishes its decisions.
pub struct Shared {
    locked: Mutex<Locked>,
    keys: Keys,
    limits: Limits,
    /// What arrived and what was dropped.
    pub counters: Counters,
}

impl Shared {
    /// `core`, published to through `session` under `keys`; poses are
    /// decoded within `limits`.
    pub fn new(core: Core, session: Session, keys: Keys, limits: Limits) -> Shared {
        let outbox = Outbox {
            session,
            keys: keys.clone(),
            switch_publishers: HashMap::new(),
        };
        Shared {
            locked: Mutex::new(Locked { core, outbox }),
            keys,
            limits,
            counters: Counters::default(),
        }
    }

    /// Run `f` on the core and publish the messages it returns before
    /// anyone else may decide; `f`'s other result is returned.
    pub fn act<R>(&self, f: impl FnOnce(&mut Core) -> (R, Vec<Outgoing>)) -> R {
        // A panic while holding the lock is a bug, but the registry is
        // still the best record of the tasks: carry on with it.
        let mut locked = self.locked.lock().unwrap_or_else(PoisonError::into_inner);
        let Locked { core, outbox } = &mut *locked;
        let (result, out) = f(core);
        outbox.send(&core.planner, out);
        result
    }

    /// Run `f` on the core to read it: nothing is decided, so nothing is
    /// published.
    pub fn read<R>(&self, f: impl FnOnce(&Core) -> R) -> R {
        f(&self.locked.lock().unwrap_or_else(PoisonError::into_inner).core)
    }

    /// The planner as it is now.
    pub fn planner(&self) -> Arc<Planner> {
        self.read(|core| core.planner.clone())
    }

    /// A sample on a robot's pose key: decoded, then given to the robot's
    /// supervisor. A bad one is dropped, counted and logged.
    pub fn pose(&self, sample: &Sample) {
        let key = sample.key_expr().as_str();
        let Some(robot_key) = self.keys.parse_robot_key(key) else {
            tracing::warn!(key = %Echo(key), "pose on a key that names no valid robot: dropped");
            self.counters.bad_poses.fetch_add(1, Ordering::Relaxed);
            return;
        };
        if robot_key.topic != RobotTopic::Pose {
            return;
        }
        let pose = match decode_with::<PoseUpdate>(&sample.payload().to_bytes(), &self.limits) {
            Ok(pose) => pose,
            Err(e) => {
                let count = self.counters.bad_poses.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::warn!(robot = %robot_key.robot, code = %e.code, message = e.message, count, "bad pose dropped");
                return;
            }
        };
        self.counters.poses.fetch_add(1, Ordering::Relaxed);
        let now = super::now();
        let admitted = self.act(|core| {
            if !core.hub.admits(&robot_key.robot) {
                return (false, Vec::new());
            }
            let out = core
                .hub
                .on_pose(robot_key.robot.clone(), pose, &core.planner, now);
            (true, out)
        });
        if !admitted {
            let count = self.counters.refused_robots.fetch_add(1, Ordering::Relaxed) + 1;
            // A flood of new ids logs a line at 1, 2, 4, 8, … drops, not one each.
            if count.is_power_of_two() {
                tracing::warn!(robot = %robot_key.robot, count, "pose from a new robot dropped: navd knows max_robots robots, none idle");
            }
        }
    }
}

/// A switch payload as Zenoh bytes without copying its body: zenoh copies
/// both slices straight into its batch.
fn two_slices(payload: SwitchPayload) -> ZBytes {
    let mut bytes = ZBytes::writer();
    bytes.append(payload.head.into());
    bytes.append(payload.body.into());
    bytes.finish()
}

/// What the lock guards.
struct Locked {
    core: Core,
    outbox: Outbox,
}

/// Where decisions leave.
struct Outbox {
    session: Session,
    keys: Keys,
    /// One per robot that has been sent a switch, kept for navd's life
    /// (robots come and go rarely; a declaration costs a message each way).
    switch_publishers: HashMap<RobotId, Publisher<'static>>,
}

impl Outbox {
    /// Send switches and events, in order; switches spliced on `planner`,
    /// the one they were decided on.
    fn send(&mut self, planner: &Planner, out: Vec<Outgoing>) {
        for msg in out {
            match msg {
                Outgoing::Switch(order) => self.switch(planner, &order),
                Outgoing::Event(event) => self.event(&event),
            }
        }
    }

    /// Reliably, blocking on congestion: a lost switch strands the robot.
    fn switch(&mut self, planner: &Planner, order: &SwitchOrder) {
        let payload = match order.payload(planner) {
            Ok(payload) => payload,
            Err(e) => {
                return tracing::error!(robot = %order.robot, code = %e.code, message = e.message, "switch not sent")
            }
        };
        tracing::debug!(robot = %order.robot, switch = %order.id, bytes = payload.len(), "switch");
        let publisher = match self.switch_publisher(&order.robot) {
            Ok(publisher) => publisher,
            Err(e) => return tracing::warn!(robot = %order.robot, error = %e, "no switch publisher"),
        };
        if let Err(e) = publisher.put(two_slices(payload)).wait() {
            tracing::warn!(robot = %order.robot, error = %e, "publishing a switch failed");
        }
    }

    /// The robot's switch publisher, declared on its first switch. Declaring
    /// only queues a declaration for the peers and waits for no answer, so
    /// it is as safe in a callback as a put.
    fn switch_publisher(&mut self, robot: &RobotId) -> zenoh::Result<&Publisher<'static>> {
        if !self.switch_publishers.contains_key(robot) {
            let publisher = self
                .session
                .declare_publisher(self.keys.switch(robot))
                .encoding(Encoding::APPLICATION_JSON)
                .congestion_control(CongestionControl::Block)
                .express(true)
                .wait()?;
            self.switch_publishers.insert(robot.clone(), publisher);
        }
        Ok(&self.switch_publishers[robot])
    }

    /// Best effort: an event dropped under congestion is only a log line lost.
    fn event(&self, e: &Event) {
        tracing::debug!(robot = %e.robot, task = %e.task, kind = ?e.kind, "event");
        let key = self.keys.events(&e.robot);
        let bytes = match encode(e) {
            Ok(bytes) => bytes,
            Err(err) => return tracing::error!(key, error = %err, "cannot encode an event"),
        };
        let put = self
            .session
            .put(&key, bytes)
            .encoding(Encoding::APPLICATION_JSON)
            .congestion_control(CongestionControl::Drop)
            .wait();
        if let Err(e) = put {
            tracing::warn!(key, error = %e, "publishing an event failed");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_switch_in_two_slices_is_the_bytes_of_the_whole() {
        let payload = SwitchPayload {
            head: br#"{"schema":1,"switch":3,"#.to_vec(),
            body: bytes::Bytes::from_static(br#""duration":1.5}"#),
        };
        let zbytes = two_slices(payload.clone());
        assert_eq!(zbytes.to_bytes().as_ref(), payload.to_vec().as_slice());
    }
}
