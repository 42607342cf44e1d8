//! Where decisions leave: one ordered lane per robot.
//!
//! Whatever decides (the pose callback, the service loop) queues a robot's
//! switches and events on that robot's lane while it still holds the core's
//! lock, so they leave in the order they were decided whichever thread
//! decided them. Each lane is drained by its own task, which splices the
//! switches and puts both reliably, blocking on congestion: a slow or
//! congested link delays its own robot's messages, never a pose callback,
//! another robot or a query. A switch is spliced only when its turn comes,
//! so the first of two is on its way before the next is built.
//!
//! A message is stamped with the store's last write issued for its robot's
//! tasks when it is queued, and leaves only once that write is done
//! ([`written_up_to`]): a client that sees an event finds its change in the
//! database, whatever happens to navd after.
//!
//! The hop from the deciding thread to the lane's task costs a thread
//! wake-up on the pose → switch path (measured by `navd latency`); it buys a
//! lock held for the decision only, not for the puts.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use gracenav_proto::{encode, Event, Keys, RobotId, SwitchPayload};
use tokio::runtime::Handle;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::Session;

use super::robot::{Outgoing, SwitchOrder};
use super::state::Planner;
use super::store::written_up_to;

/// Messages a robot's lane holds before it refuses more: far above what a
/// supervisor decides between two puts (a switch and a few events per
/// pose), so only a link stalled for seconds fills it.
const LANE_CAPACITY: usize = 1024;

/// A message on its lane, with the planner it was decided on (a switch is
/// spliced on that one, even if a map put has replaced it since) and the
/// store's write it waits for.
struct Queued {
    planner: Arc<Planner>,
    msg: Outgoing,
    stamp: u64,
}

/// The lanes, one per robot that has been sent something.
pub struct Outbox {
    session: Session,
    keys: Keys,
    runtime: Handle,
    /// The store's writes done ([`super::store::Journal::written`]).
    written: watch::Receiver<u64>,
    lanes: HashMap<RobotId, Lane>,
}

struct Lane {
    tx: mpsc::Sender<Queued>,
    task: JoinHandle<()>,
}

impl Outbox {
    /// Lanes publishing on `session` under `keys`, their tasks spawned on
    /// `runtime`, each message after the store's write it was stamped with
    /// is done (`written`).
    pub fn new(session: Session, keys: Keys, runtime: Handle, written: watch::Receiver<u64>) -> Outbox {
        Outbox {
            session,
            keys,
            runtime,
            written,
            lanes: HashMap::new(),
        }
    }

    /// Queue `out`, in order, each on its robot's lane, to leave once the
    /// store's write `stamp(robot)` is done; a message its full lane
    /// refuses is counted in `dropped`. Never blocks.
    pub fn send(
        &mut self,
        planner: &Arc<Planner>,
        out: Vec<Outgoing>,
        stamp: impl Fn(&RobotId) -> u64,
        dropped: &AtomicU64,
    ) {
        for msg in out {
            let robot = match &msg {
                Outgoing::Switch(order) => order.robot.clone(),
                Outgoing::Event(event) => event.robot.clone(),
            };
            let lane = match self.lanes.get(&robot) {
                Some(lane) if !lane.tx.is_closed() => lane,
                _ => {
                    let lane = self.open(robot.clone());
                    self.lanes.entry(robot.clone()).insert_entry(lane).into_mut()
                }
            };
            let queued = Queued {
                planner: planner.clone(),
                msg,
                stamp: stamp(&robot),
            };
            if lane.tx.try_send(queued).is_err() {
                let count = dropped.fetch_add(1, Ordering::Relaxed) + 1;
                // A stalled link logs a line at 1, 2, 4, 8, … drops, not one each.
                if count.is_power_of_two() {
                    tracing::warn!(%robot, count, "robot's outgoing lane full: message dropped");
                }
            }
        }
    }

    /// Close the lanes of robots `keep` says no, once what they hold has
    /// left.
    pub fn retain(&mut self, keep: impl Fn(&RobotId) -> bool) {
        self.lanes.retain(|id, _| keep(id));
    }

    /// Close every lane; the tasks end when what they hold has left.
    pub fn close(&mut self) -> Vec<JoinHandle<()>> {
        self.lanes.drain().map(|(_, lane)| lane.task).collect()
    }

    fn open(&self, robot: RobotId) -> Lane {
        let (tx, rx) = mpsc::channel(LANE_CAPACITY);
        let drain = drain(
            self.session.clone(),
            self.keys.clone(),
            robot,
            rx,
            self.written.clone(),
        );
        Lane {
            tx,
            task: self.runtime.spawn(drain),
        }
    }
}

/// A robot's lane: declare its publishers, then put what arrives, in order,
/// each once its stamp is written, until the lane is closed.
async fn drain(
    session: Session,
    keys: Keys,
    robot: RobotId,
    mut rx: mpsc::Receiver<Queued>,
    mut written: watch::Receiver<u64>,
) {
    // Express: a switch is never held back to fill a batch.
    let switches = session
        .declare_publisher(keys.switch(&robot))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .await;
    // Reliable too: a client waiting for `done` must see it.
    let events = session
        .declare_publisher(keys.events(&robot))
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Block)
        .await;
    let (switches, events) = match (switches, events) {
        (Ok(s), Ok(e)) => (s, e),
        (Err(e), _) | (_, Err(e)) => {
            return tracing::error!(%robot, error = %e, "cannot declare the robot's publishers: its switches and events are lost")
        }
    };
    while let Some(Queued { planner, msg, stamp }) = rx.recv().await {
        written_up_to(&mut written, stamp).await;
        match msg {
            Outgoing::Switch(order) => switch(&switches, &planner, &order),
            Outgoing::Event(event) => self::event(&events, &event),
        }
    }
}

/// A switch, spliced on the planner it was decided on.
fn switch(publisher: &Publisher<'_>, planner: &Planner, order: &SwitchOrder) {
    let payload = match order.payload(planner) {
        Ok(payload) => payload,
        Err(e) => {
            return tracing::error!(robot = %order.robot, code = %e.code, message = e.message, "switch not sent")
        }
    };
    tracing::debug!(robot = %order.robot, switch = %order.id, bytes = payload.len(), "switch");
    // `wait`, not `.await`: a put only queues bytes for zenoh's transmit
    // task, and blocks only while the link is congested.
    if let Err(e) = zenoh::Wait::wait(publisher.put(two_slices(payload))) {
        tracing::warn!(robot = %order.robot, error = %e, "publishing a switch failed");
    }
}

fn event(publisher: &Publisher<'_>, e: &Event) {
    tracing::debug!(robot = %e.robot, task = %e.task, kind = ?e.kind, "event");
    let bytes = match encode(e) {
        Ok(bytes) => bytes,
        Err(err) => return tracing::error!(robot = %e.robot, error = %err, "cannot encode an event"),
    };
    if let Err(err) = zenoh::Wait::wait(publisher.put(bytes)) {
        tracing::warn!(robot = %e.robot, error = %err, "publishing an event failed");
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_switch_in_two_slices_is_the_bytes_of_the_whole() {
        let payload = SwitchPayload {
            head: br#"{"schema":2,"switch":3,"#.to_vec(),
            body: bytes::Bytes::from_static(br#""duration":1.5}"#),
        };
        let zbytes = two_slices(payload.clone());
        assert_eq!(zbytes.to_bytes().as_ref(), payload.to_vec().as_slice());
    }
}
