//! One robot as navd sees it: its last pose, the task it runs with that
//! task's supervisor, and the conversion of the supervisor's decisions into
//! protocol messages. All decisions stay in [`Supervisor`]; this only
//! translates them into self-contained [`PolicySwitch`]es and [`Event`]s.

use std::sync::Arc;

use gracenav_proto as proto;
use proto::{
    Event, EventKind, Feedback, Funnel, PolicySwitch, PoseUpdate, Progress, Radii, Reference, ReferencePoint,
    RobotId, SwitchId, SwitchStart, TaskId, TaskState, TubeSample,
};

use crate::library::Library;
use crate::supervisor::{Decision, Observation, StartWhen, Supervisor, SwitchReason};
use crate::tree::Tree;

/// A message for the network, in the order it must go out.
#[derive(Debug, Clone, PartialEq)]
pub enum Outgoing {
    /// On the robot's switch key, reliably.
    Switch(PolicySwitch),
    /// On the robot's events key.
    Event(Event),
}

/// How a task ended, for the task registry.
#[derive(Debug, Clone, PartialEq)]
pub struct Ended {
    /// The task.
    pub task: TaskId,
    /// `done` or `cancelled`.
    pub state: TaskState,
}

/// The task a robot is running.
#[derive(Debug, Clone)]
struct Running {
    task: TaskId,
    tree: Arc<Tree>,
    supervisor: Supervisor,
    /// Switch ids sent for this task, so a pose's `executing` can be told
    /// apart from a previous task's switch.
    sent: Vec<SwitchId>,
}

/// One robot.
#[derive(Debug, Clone)]
pub struct Robot {
    id: RobotId,
    /// The last valid pose received.
    pub last_pose: Option<PoseUpdate>,
    /// The first switch id of the next task: ids count up for the robot's
    /// whole life in this navd, across tasks.
    next_switch: u64,
    running: Option<Running>,
}

impl Robot {
    /// A robot seen for the first time.
    pub fn new(id: RobotId) -> Self {
        Robot {
            id,
            last_pose: None,
            next_switch: 1,
            running: None,
        }
    }

    /// The task it runs, if any.
    pub fn running_task(&self) -> Option<&TaskId> {
        self.running.as_ref().map(|r| &r.task)
    }

    /// Start `task` along `tree` now, replacing (cancelling) any running
    /// task. With a known pose the first switch goes out at once rather than
    /// on the next pose.
    pub fn start(
        &mut self,
        task: TaskId,
        tree: Arc<Tree>,
        library: &Library,
        reference_period: f64,
        now: f64,
    ) -> (Vec<Outgoing>, Option<Ended>) {
        let mut out = Vec::new();
        let replaced = self.end(TaskState::Cancelled, now, &mut out);
        out.push(self.event(
            &task,
            now,
            EventKind::Accepted {
                state: TaskState::Running,
            },
        ));
        self.running = Some(Running {
            task,
            tree,
            supervisor: Supervisor::starting_at(self.next_switch),
            sent: Vec::new(),
        });
        if let Some(pose) = self.last_pose.clone() {
            self.observe(&pose, library, reference_period, now, &mut out);
        }
        (out, replaced)
    }

    /// Stop the running task if it is `task`; `None` if it is not running.
    pub fn cancel(&mut self, task: &TaskId, now: f64) -> Option<(Vec<Outgoing>, Ended)> {
        if self.running_task() != Some(task) {
            return None;
        }
        let mut out = Vec::new();
        let ended = self.end(TaskState::Cancelled, now, &mut out)?;
        Some((out, ended))
    }

    /// Take a decoded pose: run the supervisor and translate what it decides.
    pub fn on_pose(
        &mut self,
        pose: PoseUpdate,
        library: &Library,
        reference_period: f64,
        now: f64,
    ) -> (Vec<Outgoing>, Option<Ended>) {
        let mut out = Vec::new();
        let ended = self.observe(&pose, library, reference_period, now, &mut out);
        self.last_pose = Some(pose);
        (out, ended)
    }

    /// The running task's progress along its tree.
    pub fn progress(&self, library: &Library) -> Progress {
        let mut progress = Progress::default();
        if let Some(run) = &self.running {
            if let Some(node) = run.supervisor.current_policy() {
                let (policies, time) = to_go(library, &run.tree, node);
                progress.policies_to_go = Some(policies);
                progress.time_to_go = Some(time);
            }
        }
        progress
    }

    fn observe(
        &mut self,
        pose: &PoseUpdate,
        library: &Library,
        reference_period: f64,
        now: f64,
        out: &mut Vec<Outgoing>,
    ) -> Option<Ended> {
        let run = self.running.as_mut()?;
        let obs = Observation {
            t: pose.time,
            state: pose.state,
            executing: pose.executing.map(|e| (e.switch.0, e.elapsed)),
        };
        // The switch of this task the robot reports running: the one a
        // domain exit leaves.
        let ours = pose.executing.map(|e| e.switch).filter(|s| run.sent.contains(s));
        let decisions = run.supervisor.observe(library, &run.tree, &obs);
        let mut reached = false;
        let mut events = Vec::new();
        for d in decisions {
            match d {
                Decision::Switch {
                    id,
                    policy,
                    when,
                    reason,
                } => {
                    let switch = policy_switch(
                        library,
                        &self.id,
                        &run.task,
                        SwitchId(id),
                        policy,
                        when,
                        reference_period,
                    );
                    run.sent.push(switch.switch);
                    out.push(Outgoing::Switch(switch));
                    let (policies_to_go, time_to_go) = to_go(library, &run.tree, policy);
                    let name = library.policy(policy).name().to_owned();
                    match reason {
                        SwitchReason::Start => {
                            events.push(EventKind::Started);
                            events.push(EventKind::Switch {
                                switch: SwitchId(id),
                                policy: name,
                                policies_to_go,
                                time_to_go,
                            });
                        }
                        SwitchReason::Next => events.push(EventKind::Switch {
                            switch: SwitchId(id),
                            policy: name,
                            policies_to_go,
                            time_to_go,
                        }),
                        SwitchReason::Recapture | SwitchReason::Resume => {
                            if let (SwitchReason::Recapture, Some(left)) = (reason, ours) {
                                events.push(EventKind::DomainExit {
                                    switch: left,
                                    state: pose.state,
                                });
                            }
                            events.push(EventKind::Recaptured {
                                switch: SwitchId(id),
                                policy: name,
                                time_to_go,
                            });
                        }
                    }
                }
                Decision::Balance { state } => {
                    if let Some(left) = ours {
                        events.push(EventKind::DomainExit { switch: left, state });
                    }
                    events.push(EventKind::Balancing { state });
                }
                Decision::GoalReached { .. } => {
                    reached = true;
                    events.push(EventKind::GoalReached {
                        goal_index: 0,
                        loop_index: 0,
                    });
                }
            }
        }
        let task = run.task.clone();
        out.extend(events.into_iter().map(|kind| self.event(&task, now, kind)));
        if reached {
            return self.end(TaskState::Done, now, out);
        }
        None
    }

    /// End the running task in `state` (`done` or `cancelled`), with its event.
    fn end(&mut self, state: TaskState, now: f64, out: &mut Vec<Outgoing>) -> Option<Ended> {
        let run = self.running.take()?;
        self.next_switch = run.supervisor.next_switch_id();
        let kind = match state {
            TaskState::Done => EventKind::Done,
            _ => EventKind::Cancelled,
        };
        out.push(self.event(&run.task, now, kind));
        Some(Ended {
            task: run.task,
            state,
        })
    }

    fn event(&self, task: &TaskId, now: f64, kind: EventKind) -> Outgoing {
        Outgoing::Event(Event {
            robot: self.id.clone(),
            task: task.clone(),
            time: now,
            kind,
        })
    }
}

/// Policies after `node` and the time to run `node` and all of them (s): the
/// durations along the tree, whatever it minimises.
fn to_go(library: &Library, tree: &Tree, node: u32) -> (u32, f64) {
    let path = tree.path_from(node);
    let time = path.iter().map(|&n| library.policy(n).primitive.duration).sum();
    (path.len().saturating_sub(1) as u32, time)
}

/// Library node `node` as a self-contained switch: its world-frame reference
/// sampled every `period` over [0, duration] (the last sample exactly at the
/// duration), its feedback law and its funnel with the outer tube at the
/// funnel's own sample step.
pub fn policy_switch(
    library: &Library,
    robot: &RobotId,
    task: &TaskId,
    id: SwitchId,
    node: u32,
    when: StartWhen,
    period: f64,
) -> PolicySwitch {
    let policy = library.policy(node);
    let duration = policy.primitive.duration;
    // The tolerance keeps a duration that is a whole number of periods from
    // getting a second, nearly coincident last sample.
    let intervals = ((duration / period) - 1e-9).ceil().max(1.0) as usize;
    let samples = (0..intervals)
        .map(|k| k as f64 * period)
        .chain(std::iter::once(duration))
        .map(|t| {
            let [x, y] = library.reference(node, t).map(|r| proto::AxisReference {
                pos: r.pos,
                vel: r.vel,
                acc: r.acc,
                jerk: r.jerk,
                lean: r.lean,
                lean_rate: r.lean_rate,
                torque: r.torque,
            });
            ReferencePoint { t, x, y }
        })
        .collect();
    let f = &policy.funnel;
    let outer = f
        .outer
        .iter()
        .enumerate()
        .map(|(k, r)| TubeSample {
            t: k as f64 * f.step,
            pos: r[0],
            vel: r[1],
        })
        .collect();
    PolicySwitch {
        robot: robot.clone(),
        switch: id,
        task: task.clone(),
        policy: policy.name().to_owned(),
        start: match when {
            StartWhen::Now => SwitchStart::Now,
            StartWhen::After(n) => SwitchStart::After(SwitchId(n)),
        },
        duration,
        reference: Reference { period, samples },
        feedback: Feedback {
            gains: policy.law.gains,
            period: policy.law.period,
        },
        funnel: Funnel {
            start: Radii {
                pos: f.pos_radius,
                vel: f.vel_radius,
            },
            goal_ratio: f.goal_ratio,
            outer,
        },
    }
}
