//! The executor's side of a switch stream, pure: which policy runs at a
//! given time, hand-over to a switch sent ahead, holding when none has
//! arrived, balancing in place; and the executor driving the simulated
//! ballbot ([`SimExecutor`]). The offline closed loop, `simbot` and the tests
//! all run this one loop, so tests exercise what robots run.
//!
//! It also owns the executor's two conversions to and from the wire: a
//! [`PolicySwitch`] becomes a [`SwitchPlan`] (the one reader of a switch's
//! reference, so its encoding can change here alone), and the executor's
//! state becomes a [`PoseUpdate`] ([`Executor::pose`]).
//!
//! Every hand-over from one running switch to another is recorded as a
//! [`Junction`], with the jump of the reference acceleration it made, so an
//! executor's log shows how smoothly its policies were composed.

use gracenav_proto::{self as proto, Executing, PolicySwitch, PoseUpdate, SwitchId, SwitchStart};
use serde::{Deserialize, Serialize};

use crate::feedback::FeedbackLaw;
use crate::model::BallbotParams;
use crate::primitive::AxisReference;
use crate::sim::{Ballbot, ClosedLoop, Disturbances, PositionState};
use crate::supervisor::StartWhen;

/// Balancing in place: upright and still wherever the ball is now. The
/// position error is always zero, so the feedback law only brakes the ball
/// and keeps the body up; where it comes to rest, it stays.
pub fn balance_reference(position: [f64; 2]) -> [AxisReference; 2] {
    [0, 1].map(|i| AxisReference {
        pos: position[i],
        ..AxisReference::default()
    })
}

/// Anything an executor can follow: a reference over [0, duration] and the
/// feedback law that tracks it.
pub trait Plan {
    /// t_f (s).
    fn duration(&self) -> f64;
    /// The reference at `t` since the start; past t_f, what the plan holds
    /// when no switch follows it.
    fn reference(&self, t: f64) -> [AxisReference; 2];
    /// The state feedback that tracks the reference.
    fn law(&self) -> FeedbackLaw;
}

#[derive(Debug, Clone)]
struct Running<P> {
    id: u64,
    plan: P,
    started: f64,
}

/// A hand-over the executor made from running switch `from` to `to`: at
/// `from`'s t_f to a switch sent ahead (`start: after`), or mid-policy to a
/// `start: now` switch. The reference acceleration jumps there by
///
/// Δσ̈ = ‖σ̈_to(0) − σ̈_from(t)‖ (m/s², both axes),
///
/// t being the time into `from` when it was left (its t_f for a hand-over
/// to a switch sent ahead: its last reference sample). A switch that starts
/// while the executor balances in place leaves no running switch and makes
/// no junction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Junction {
    /// When (s, the executor's clock).
    pub t: f64,
    /// The switch left.
    pub from: u64,
    /// The switch that took over.
    pub to: u64,
    /// Whether `to` was sent ahead and took over at `from`'s t_f.
    pub after: bool,
    /// Δσ̈ (m/s²).
    pub acc_jump: f64,
}

impl Junction {
    /// The junction of leaving `from` (switch `from_id`) `elapsed` into it
    /// for `to` (switch `to_id`) at `t`.
    fn between<P: Plan>(
        t: f64,
        (from_id, from, elapsed): (u64, &P, f64),
        (to_id, to): (u64, &P),
        after: bool,
    ) -> Self {
        let (a, b) = (from.reference(elapsed), to.reference(0.0));
        Junction {
            t,
            from: from_id,
            to: to_id,
            after,
            acc_jump: (b[0].acc - a[0].acc).hypot(b[1].acc - a[1].acc),
        }
    }
}

/// The switch executor.
#[derive(Debug, Clone)]
pub struct Executor<P> {
    active: Option<Running<P>>,
    queued: Vec<(u64, u64, P)>,
    junctions: Vec<Junction>,
}

impl<P> Default for Executor<P> {
    fn default() -> Self {
        Executor {
            active: None,
            queued: Vec::new(),
            junctions: Vec::new(),
        }
    }
}

impl<P: Plan> Executor<P> {
    /// Take switch `id`: at once, or queued behind the switch it follows,
    /// in place of any queued behind that one before. At once, it leaves
    /// whatever runs at `now` (a [`Junction`]).
    pub fn accept(&mut self, id: u64, when: StartWhen, plan: P, now: f64) {
        match when {
            StartWhen::Now => {
                self.advance(now);
                if let Some(run) = &self.active {
                    let from = (run.id, &run.plan, now - run.started);
                    self.junctions
                        .push(Junction::between(now, from, (id, &plan), false));
                }
                self.queued.clear();
                self.active = Some(Running {
                    id,
                    plan,
                    started: now,
                });
            }
            StartWhen::After(prev) => {
                // The last switch sent ahead of `prev` is the one to take:
                // navd re-routes by sending another.
                self.queued.retain(|(p, ..)| *p != prev);
                self.queued.push((prev, id, plan));
            }
        }
    }

    /// Stop following policies: balance in place (see [`balance_reference`]).
    pub fn balance(&mut self) {
        self.active = None;
        self.queued.clear();
    }

    /// Advance to `now`: hand over to a queued switch whose predecessor
    /// reached its t_f (starting it exactly at that t_f, so the reference is
    /// continuous); drop queued switches that follow nothing that runs.
    fn advance(&mut self, now: f64) {
        while let Some(run) = &self.active {
            let end = run.started + run.plan.duration();
            let Some(k) = self.queued.iter().position(|(prev, ..)| *prev == run.id) else {
                break;
            };
            if now < end {
                break;
            }
            let (_, id, plan) = self.queued.swap_remove(k);
            let from = (run.id, &run.plan, run.plan.duration());
            self.junctions
                .push(Junction::between(end, from, (id, &plan), true));
            self.active = Some(Running {
                id,
                plan,
                started: end,
            });
        }
    }

    /// The junctions made since the last call, in order.
    pub fn take_junctions(&mut self) -> Vec<Junction> {
        std::mem::take(&mut self.junctions)
    }

    /// The switch running at `now`, the time since it started (s) and its
    /// plan; `None` when balancing in place.
    pub fn running(&mut self, now: f64) -> Option<(u64, f64, &P)> {
        self.advance(now);
        self.active
            .as_ref()
            .map(|run| (run.id, now - run.started, &run.plan))
    }

    /// The reference to track at `now`, or `None` when balancing in place
    /// (before the first switch, or when told to).
    pub fn reference(&mut self, now: f64) -> Option<[AxisReference; 2]> {
        self.running(now)
            .map(|(_, elapsed, plan)| plan.reference(elapsed))
    }

    /// The switch being executed and for how long (s).
    pub fn executing(&mut self, now: f64) -> Option<(u64, f64)> {
        self.running(now).map(|(id, elapsed, _)| (id, elapsed))
    }

    /// The pose to report at `now` for a measured `state` and `lean`, with
    /// the switch being executed.
    pub fn pose(&mut self, now: f64, state: PositionState, lean: [f64; 2]) -> PoseUpdate {
        PoseUpdate {
            time: now,
            state,
            lean,
            executing: self.executing(now).map(|(id, elapsed)| Executing {
                switch: SwitchId(id),
                elapsed,
            }),
        }
    }
}

impl Executor<SwitchPlan> {
    /// Take a switch from navd at `now`: `start: now` at once, `after: N`
    /// queued behind switch N.
    pub fn accept_switch(&mut self, switch: &PolicySwitch, now: f64) {
        let when = match switch.start {
            SwitchStart::Now => StartWhen::Now,
            SwitchStart::After(prev) => StartWhen::After(prev.0),
        };
        self.accept(switch.switch.0, when, SwitchPlan::from_switch(switch), now);
    }
}

/// A [`PolicySwitch`] as the executor follows it: the reference linear
/// between its samples and, past its duration, the last sample's position
/// at rest (what the protocol asks of an executor that has no next switch).
#[derive(Debug, Clone, PartialEq)]
pub struct SwitchPlan {
    policy: String,
    duration: f64,
    law: FeedbackLaw,
    /// `(t, [x axis, y axis])`, times increasing from 0.
    samples: Vec<(f64, [AxisReference; 2])>,
}

impl SwitchPlan {
    /// The plan of `switch`. Pure, and the only code that reads a switch's
    /// reference: a change of its wire encoding is made here.
    pub fn from_switch(switch: &PolicySwitch) -> SwitchPlan {
        let axis = |a: &proto::AxisReference, origin: f64| AxisReference {
            pos: origin + a.pos,
            vel: a.vel,
            acc: a.acc,
            jerk: a.jerk,
            lean: a.lean,
            lean_rate: a.lean_rate,
            // Not on the wire, and the feedback law does not use it.
            lean_acc: 0.0,
            torque: a.torque,
        };
        SwitchPlan {
            policy: switch.policy.clone(),
            duration: switch.duration,
            law: FeedbackLaw {
                gains: switch.feedback.gains,
                period: switch.feedback.period,
            },
            samples: switch
                .reference
                .samples
                .iter()
                .map(|p| (p.t, [axis(&p.x, switch.origin[0]), axis(&p.y, switch.origin[1])]))
                .collect(),
        }
    }

    /// The policy's name in navd's library.
    pub fn policy(&self) -> &str {
        &self.policy
    }
}

impl Plan for SwitchPlan {
    fn duration(&self) -> f64 {
        self.duration
    }

    fn reference(&self, t: f64) -> [AxisReference; 2] {
        let s = &self.samples;
        let Some(last) = s.last() else {
            return [AxisReference::default(); 2];
        };
        if t > self.duration {
            return balance_reference([last.1[0].pos, last.1[1].pos]);
        }
        let i = s.partition_point(|p| p.0 <= t);
        if i == 0 || i == s.len() {
            return if i == 0 { s[0].1 } else { last.1 };
        }
        let ((ta, a), (tb, b)) = (&s[i - 1], &s[i]);
        let u = (t - ta) / (tb - ta);
        [0, 1].map(|k| mix(&a[k], &b[k], u))
    }

    fn law(&self) -> FeedbackLaw {
        self.law
    }
}

/// `a + u (b − a)`, field by field.
fn mix(a: &AxisReference, b: &AxisReference, u: f64) -> AxisReference {
    let m = |p: f64, q: f64| p + u * (q - p);
    AxisReference {
        pos: m(a.pos, b.pos),
        vel: m(a.vel, b.vel),
        acc: m(a.acc, b.acc),
        jerk: m(a.jerk, b.jerk),
        lean: m(a.lean, b.lean),
        lean_rate: m(a.lean_rate, b.lean_rate),
        lean_acc: m(a.lean_acc, b.lean_acc),
        torque: m(a.torque, b.torque),
    }
}

/// What the feedback law last commanded.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Control {
    /// When it was computed (s).
    pub t: f64,
    /// The reference it tracked.
    pub reference: [AxisReference; 2],
    /// The torque held until the next update, after saturation (N m).
    pub torque: [f64; 2],
}

/// An executor driving the simulated ballbot, as on the robot: the model
/// integrated at the closed loop's step, the feedback law of the running
/// plan (the closed loop's own law while balancing in place) recomputed
/// every law period with the torque held in between, and disturbances
/// acting after every step. Time counts whole integration steps, so hours of
/// simulation do not drift off the control grid.
#[derive(Debug, Clone)]
pub struct SimExecutor<P> {
    /// What the robot follows.
    pub executor: Executor<P>,
    /// The simulated robot.
    pub robot: Ballbot,
    /// Pushes and drags to come.
    pub disturbances: Disturbances,
    closed_loop: ClosedLoop,
    steps: u64,
    next_update: u64,
    control: Control,
    held: bool,
}

impl<P: Plan> SimExecutor<P> {
    /// `robot` at time 0, following nothing yet: it balances with the law of
    /// `closed_loop` until a plan arrives.
    pub fn new(closed_loop: ClosedLoop, robot: Ballbot) -> Self {
        SimExecutor {
            executor: Executor::default(),
            robot,
            disturbances: Disturbances::default(),
            closed_loop,
            steps: 0,
            next_update: 0,
            control: Control::default(),
            held: false,
        }
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.steps as f64 * self.closed_loop.sim_step
    }

    /// The plant.
    pub fn model(&self) -> &BallbotParams {
        &self.closed_loop.model
    }

    /// The ball's position state now.
    pub fn state(&self) -> PositionState {
        self.robot.position_state(&self.closed_loop.model)
    }

    /// What the feedback law last commanded.
    pub fn control(&self) -> &Control {
        &self.control
    }

    /// Whether a drag held the robot after the last step.
    pub fn held(&self) -> bool {
        self.held
    }

    /// The reference the law tracks now: the running plan's, or the ball's
    /// own position at rest when balancing in place.
    pub fn reference(&mut self) -> [AxisReference; 2] {
        self.target(self.time()).0
    }

    /// Run for `duration` (s, rounded to whole integration steps).
    pub fn advance(&mut self, duration: f64) {
        let steps = (duration / self.closed_loop.sim_step).round() as u64;
        for _ in 0..steps {
            if self.steps >= self.next_update {
                self.update_law();
            }
            let cl = &self.closed_loop;
            self.robot.step(&cl.model, self.control.torque, cl.sim_step);
            self.steps += 1;
            let t = self.time();
            self.held = self
                .disturbances
                .apply(&mut self.robot, &self.closed_loop.model, t);
        }
    }

    fn update_law(&mut self) {
        let t = self.time();
        let (reference, law) = self.target(t);
        let cl = ClosedLoop {
            law,
            ..self.closed_loop
        };
        let (torque, _) = cl.control(&self.robot, &reference);
        self.control = Control { t, reference, torque };
        self.next_update = self.steps + cl.substeps() as u64;
    }

    fn target(&mut self, t: f64) -> ([AxisReference; 2], FeedbackLaw) {
        let s = self.robot.position_state(&self.closed_loop.model);
        match self.executor.running(t) {
            Some((_, elapsed, plan)) => (plan.reference(elapsed), plan.law()),
            None => (balance_reference([s[0], s[1]]), self.closed_loop.law),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::feedback::LqrWeights;
    use gracenav_proto::{Feedback, Funnel, Radii, Reference, ReferencePoint, RobotId, TaskId, TubeSample};

    /// No feedback: the stubs' references alone are under test.
    const OPEN_LOOP: FeedbackLaw = FeedbackLaw {
        gains: [0.0; 4],
        period: 0.002,
    };

    #[derive(Debug, Clone)]
    struct Ramp(f64, f64);
    impl Plan for Ramp {
        fn duration(&self) -> f64 {
            self.1
        }
        fn reference(&self, t: f64) -> [AxisReference; 2] {
            let r = AxisReference {
                pos: self.0 + t.min(self.1),
                ..Default::default()
            };
            [r, r]
        }
        fn law(&self) -> FeedbackLaw {
            OPEN_LOOP
        }
    }

    /// A switch whose x reference moves at 1 m/s from 0 to 1 m over 1 s,
    /// sampled every 0.5 s; y stays at 2 m. Positions travel relative to
    /// the origin (0.5, 1.5).
    fn ramp_switch(id: u64, start: SwitchStart) -> PolicySwitch {
        let sample = |t: f64| ReferencePoint {
            t,
            x: proto::AxisReference {
                pos: t - 0.5,
                vel: 1.0,
                torque: 4.0 * t,
                ..Default::default()
            },
            y: proto::AxisReference {
                pos: 0.5,
                ..Default::default()
            },
        };
        PolicySwitch {
            robot: RobotId::new("bb1").unwrap(),
            switch: SwitchId(id),
            task: TaskId::new("t1").unwrap(),
            policy: "cruise_1".into(),
            start,
            origin: [0.5, 1.5],
            duration: 1.0,
            reference: Reference {
                period: 0.5,
                samples: [0.0, 0.5, 1.0].map(sample).to_vec(),
            },
            feedback: Feedback {
                gains: [-1.0, 2.0, -3.0, 4.0],
                period: 0.002,
            },
            funnel: Funnel {
                start: Radii { pos: 0.1, vel: 0.1 },
                goal_ratio: 0.5,
                outer: vec![TubeSample {
                    t: 0.0,
                    pos: 0.2,
                    vel: 0.2,
                }],
            },
        }
    }

    #[test]
    fn a_switch_plan_is_linear_between_samples_and_at_rest_past_its_end() {
        let plan = SwitchPlan::from_switch(&ramp_switch(1, SwitchStart::Now));
        assert_eq!(plan.policy(), "cruise_1");
        assert_eq!(plan.law().gains, [-1.0, 2.0, -3.0, 4.0]);
        let [x, y] = plan.reference(0.25);
        assert!(
            (x.pos - 0.25).abs() < 1e-12 && (x.torque - 1.0).abs() < 1e-12,
            "{x:?}"
        );
        assert_eq!((x.vel, y.pos), (1.0, 2.0));
        assert_eq!(plan.reference(1.0)[0].vel, 1.0, "the last sample at t_f itself");
        let [x, y] = plan.reference(1.5);
        assert_eq!((x.pos, x.vel, x.torque, y.pos), (1.0, 0.0, 0.0, 2.0));
    }

    #[test]
    fn switches_from_the_wire_start_now_or_after_the_one_they_follow() {
        let mut ex = Executor::default();
        ex.accept_switch(&ramp_switch(7, SwitchStart::Now), 3.0);
        ex.accept_switch(&ramp_switch(8, SwitchStart::After(SwitchId(7))), 3.1);
        let pose = ex.pose(3.5, [0.5, 2.0, 1.0, 0.0], [0.0, 0.0]);
        let executing = pose.executing.unwrap();
        assert_eq!((executing.switch, executing.elapsed), (SwitchId(7), 0.5));
        assert_eq!(ex.executing(4.25), Some((8, 0.25)));
        ex.balance();
        assert_eq!(ex.pose(5.0, [0.0; 4], [0.0; 2]).executing, None);
    }

    #[test]
    fn a_pushed_robot_with_no_plan_is_braked_to_rest_upright() {
        let model = BallbotParams::CMU;
        let closed_loop = ClosedLoop {
            model,
            law: FeedbackLaw::lqr(&model, &LqrWeights::default()).unwrap(),
            sim_step: 0.001,
            torque_limit: 40.0,
        };
        let mut sim: SimExecutor<SwitchPlan> =
            SimExecutor::new(closed_loop, Ballbot::upright(&model, &[1.0, 1.0, 0.0, 0.0]));
        sim.disturbances.add(crate::sim::Disturbance::Push {
            at: 0.1,
            velocity: [0.3, -0.2],
        });
        sim.advance(0.2);
        assert!(sim.state()[2] > 0.1, "pushed: {:?}", sim.state());
        sim.advance(10.0);
        let s = sim.state();
        assert!(s[2].hypot(s[3]) < 1e-3, "still moving: {s:?}");
        assert!(sim.robot.lean().iter().all(|l| l.abs() < 1e-3));
        assert!(
            s[0] > 1.0 && s[1] < 1.0,
            "it rests where the push carried it: {s:?}"
        );
        assert_eq!(sim.reference()[0].pos, s[0], "balancing tracks the ball itself");
        assert!((sim.time() - 10.2).abs() < 1e-9);
    }

    #[test]
    fn switch_sent_ahead_takes_over_exactly_at_t_f() {
        let mut ex = Executor::default();
        ex.accept(1, StartWhen::Now, Ramp(0.0, 1.0), 10.0);
        ex.accept(2, StartWhen::After(1), Ramp(1.0, 1.0), 10.1);
        assert_eq!(ex.executing(10.5), Some((1, 0.5)));
        let (id, elapsed) = ex.executing(11.25).unwrap();
        assert_eq!(id, 2);
        assert!((elapsed - 0.25).abs() < 1e-12);
        assert!((ex.reference(11.25).unwrap()[0].pos - 1.25).abs() < 1e-12);
    }

    /// Reference acceleration `a0 + k t` on both axes over [0, duration].
    #[derive(Debug, Clone)]
    struct Accelerating {
        a0: f64,
        k: f64,
        duration: f64,
    }
    impl Plan for Accelerating {
        fn duration(&self) -> f64 {
            self.duration
        }
        fn reference(&self, t: f64) -> [AxisReference; 2] {
            let r = AxisReference {
                acc: self.a0 + self.k * t.min(self.duration),
                ..Default::default()
            };
            [r, r]
        }
        fn law(&self) -> FeedbackLaw {
            OPEN_LOOP
        }
    }

    #[test]
    fn every_hand_over_is_a_junction_with_its_reference_acceleration_jump() {
        let plan = |a0, k| Accelerating { a0, k, duration: 1.0 };
        let mut ex = Executor::default();
        ex.accept(1, StartWhen::Now, plan(0.0, 1.0), 0.0);
        ex.accept(2, StartWhen::After(1), plan(1.0, -2.0), 0.0);
        assert!(
            ex.take_junctions().is_empty(),
            "a start from balancing leaves nothing"
        );
        assert_eq!(ex.executing(1.5).map(|e| e.0), Some(2));
        ex.accept(3, StartWhen::Now, plan(0.5, 0.0), 1.5);
        let j = ex.take_junctions();
        assert_eq!(j.len(), 2, "{j:?}");
        // At 1's t_f both accelerations are 1 m/s²: no jump.
        assert_eq!((j[0].t, j[0].from, j[0].to, j[0].after), (1.0, 1, 2, true));
        assert!(j[0].acc_jump.abs() < 1e-12, "{:?}", j[0]);
        // 0.5 s into 2 its acceleration is 0 on both axes; 3 starts at 0.5.
        assert_eq!((j[1].t, j[1].from, j[1].to, j[1].after), (1.5, 2, 3, false));
        assert!((j[1].acc_jump - 0.5 * 2f64.sqrt()).abs() < 1e-12, "{:?}", j[1]);
        assert!(ex.take_junctions().is_empty(), "taken once");
        ex.balance();
        ex.accept(4, StartWhen::Now, plan(2.0, 0.0), 2.0);
        assert!(ex.take_junctions().is_empty(), "nothing ran while balancing");
    }

    #[test]
    fn a_switch_now_after_a_missed_hand_over_leaves_the_switch_sent_ahead() {
        let plan = |a0| Accelerating {
            a0,
            k: 0.0,
            duration: 1.0,
        };
        let mut ex = Executor::default();
        ex.accept(1, StartWhen::Now, plan(0.0), 0.0);
        ex.accept(2, StartWhen::After(1), plan(0.0), 0.0);
        // Nothing asked the executor between 1's t_f and this switch.
        ex.accept(3, StartWhen::Now, plan(1.0), 1.2);
        let j: Vec<(u64, u64, bool)> = ex
            .take_junctions()
            .iter()
            .map(|j| (j.from, j.to, j.after))
            .collect();
        assert_eq!(j, [(1, 2, true), (2, 3, false)]);
    }

    #[test]
    fn without_a_next_switch_the_last_reference_is_held() {
        let mut ex = Executor::default();
        ex.accept(1, StartWhen::Now, Ramp(0.0, 1.0), 0.0);
        assert_eq!(ex.executing(5.0), Some((1, 5.0)));
        assert_eq!(ex.reference(5.0).unwrap()[0].pos, 1.0);
    }

    #[test]
    fn a_switch_now_replaces_the_running_one_and_its_queue() {
        let mut ex = Executor::default();
        ex.accept(1, StartWhen::Now, Ramp(0.0, 1.0), 0.0);
        ex.accept(2, StartWhen::After(1), Ramp(1.0, 1.0), 0.0);
        ex.accept(3, StartWhen::Now, Ramp(5.0, 1.0), 0.5);
        assert_eq!(ex.executing(2.0).unwrap().0, 3);
        ex.balance();
        assert_eq!(ex.executing(3.0), None);
        assert!(ex.reference(3.0).is_none());
        assert_eq!(balance_reference([0.3, 0.4])[1].pos, 0.4);
    }
}
