//! Closed-loop simulation of the two-axis ballbot: the nonlinear model of
//! each axis integrated with RK4, the feedback law sampled at its own period
//! with the torque held in between (as on the robot).
//!
//! Funnel verification, the offline closed loop and `simbot` all step the
//! robot through this one module, so what is verified is what is run. It
//! also owns what is done to the robot from outside: pushes and drags
//! ([`Disturbances`]).

use serde::{Deserialize, Serialize};

use crate::feedback::FeedbackLaw;
use crate::model::{AxisState, BallbotParams};
use crate::primitive::AxisReference;

/// A position state `s = (x, y, ẋ, ẏ)` of the ball (m, m/s).
pub type PositionState = [f64; 4];

/// The simulated robot: one planar ballbot state per horizontal axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Ballbot {
    /// `[θ, φ, θ̇, φ̇]` of the x and y axes.
    pub axes: [AxisState; 2],
}

impl Ballbot {
    /// Upright and still (or moving with lean and lean rate zero) at position state `s`.
    pub fn upright(model: &BallbotParams, s: &PositionState) -> Self {
        Ballbot {
            axes: [0, 1].map(|i| model.from_control(&[s[i], 0.0, s[i + 2], 0.0])),
        }
    }

    /// The ball's position state `(x, y, ẋ, ẏ)`.
    pub fn position_state(&self, model: &BallbotParams) -> PositionState {
        let [zx, zy] = self.axes.map(|a| model.to_control(&a));
        [zx[0], zy[0], zx[2], zy[2]]
    }

    /// Body lean about each axis `[φx, φy]` (rad).
    pub fn lean(&self) -> [f64; 2] {
        [self.axes[0][1], self.axes[1][1]]
    }

    /// Control coordinates `[x, φ, ẋ, φ̇]` of axis `i`.
    pub fn control_state(&self, model: &BallbotParams, i: usize) -> [f64; 4] {
        model.to_control(&self.axes[i])
    }

    /// Integrate both axes over `dt` with `torque` held.
    pub fn step(&mut self, model: &BallbotParams, torque: [f64; 2], dt: f64) {
        self.axes = model.rk4_steps(&self.axes, &torque, dt);
    }

    /// A shove: the ball's velocity jumps by `dv` (m/s) while the body's lean
    /// and lean rate stay as they were.
    pub fn push(&mut self, model: &BallbotParams, dv: [f64; 2]) {
        for (axis, dv) in self.axes.iter_mut().zip(dv) {
            let mut z = model.to_control(axis);
            z[2] += dv;
            *axis = model.from_control(&z);
        }
    }
}

/// The robot held upright and moved: from `start` for `duration` seconds its
/// ball is carried in a straight line to `to`, then released upright and at
/// rest (the paper's Fig. 7).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Drag {
    /// When the drag starts (s).
    pub start: f64,
    /// How long it lasts (s).
    pub duration: f64,
    /// Where the ball is left (m).
    pub to: [f64; 2],
}

/// Something done to the robot from outside, at a time on the simulation's clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Disturbance {
    /// At `at` (s) the ball's velocity jumps by `velocity` (m/s); see [`Ballbot::push`].
    Push {
        /// When (s).
        at: f64,
        /// The velocity added (m/s).
        velocity: [f64; 2],
    },
    /// Held and carried; see [`Drag`].
    Drag(Drag),
}

/// Disturbances still to come or under way, applied as the simulation's
/// clock passes them; each acts once and is then forgotten.
#[derive(Debug, Clone, Default)]
pub struct Disturbances {
    pending: Vec<Pending>,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    what: Disturbance,
    /// Where a drag picked the ball up, once it has.
    from: Option<[f64; 2]>,
}

impl Disturbances {
    /// Schedule `what`.
    pub fn add(&mut self, what: Disturbance) {
        self.pending.push(Pending { what, from: None });
    }

    /// Act on `robot` at time `t`: pushes whose time has come, drags under
    /// way. Returns whether a drag is holding the robot.
    pub fn apply(&mut self, robot: &mut Ballbot, model: &BallbotParams, t: f64) -> bool {
        let mut held = false;
        self.pending.retain_mut(|p| match p.what {
            Disturbance::Push { at, velocity } => {
                let due = t >= at;
                if due {
                    robot.push(model, velocity);
                }
                !due
            }
            Disturbance::Drag(drag) => {
                let carrying = drag.carry(robot, model, t, &mut p.from);
                held |= carrying;
                carrying || t < drag.start
            }
        });
        held
    }
}

impl Drag {
    /// Carry the ball along the drag's line at `t`; at the end (or any time
    /// after it) leave it at `to`, upright and at rest. Returns whether the
    /// drag is still under way.
    fn carry(&self, robot: &mut Ballbot, model: &BallbotParams, t: f64, from: &mut Option<[f64; 2]>) -> bool {
        if t < self.start {
            return false;
        }
        let origin = *from.get_or_insert_with(|| {
            let s = robot.position_state(model);
            [s[0], s[1]]
        });
        let u = (t - self.start) / self.duration;
        if u.is_nan() || u >= 1.0 {
            *robot = Ballbot::upright(model, &[self.to[0], self.to[1], 0.0, 0.0]);
            return false;
        }
        let at = |i: usize| origin[i] + u * (self.to[i] - origin[i]);
        let velocity = |i: usize| (self.to[i] - origin[i]) / self.duration;
        *robot = Ballbot::upright(model, &[at(0), at(1), velocity(0), velocity(1)]);
        true
    }
}

/// The physical side of the closed loop: the model, the feedback law, the
/// integration step and the actuator's torque limit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoop {
    /// The plant.
    pub model: BallbotParams,
    /// The state feedback (its period is the control period).
    pub law: FeedbackLaw,
    /// Integration step (s); the control period must be a whole multiple of it.
    pub sim_step: f64,
    /// Motor torque saturation (N m).
    pub torque_limit: f64,
}

/// What one control update saw and did, handed to the observer of [`ClosedLoop::follow`].
#[derive(Debug, Clone, Copy)]
pub struct ControlSample {
    /// Time since the start of the reference (s).
    pub t: f64,
    /// The robot before this control period.
    pub robot: Ballbot,
    /// The reference at `t`.
    pub reference: [AxisReference; 2],
    /// The commanded torque before saturation (N m).
    pub command: [f64; 2],
}

impl ClosedLoop {
    /// Steps per control period.
    pub fn substeps(&self) -> usize {
        (self.law.period / self.sim_step).round().max(1.0) as usize
    }

    /// The saturated torque for `robot` tracking `reference`, and the command before saturation.
    pub fn control(&self, robot: &Ballbot, reference: &[AxisReference; 2]) -> ([f64; 2], [f64; 2]) {
        let command: [f64; 2] = std::array::from_fn(|i| {
            self.law
                .torque(&reference[i], &robot.control_state(&self.model, i))
        });
        (
            command.map(|c| c.clamp(-self.torque_limit, self.torque_limit)),
            command,
        )
    }

    /// Track `reference(t)` for t from 0 to `duration`, one control period at a
    /// time. `observe` sees every control update and may stop the run by
    /// returning `false`; the robot is left where the run ended.
    pub fn follow(
        &self,
        robot: &mut Ballbot,
        duration: f64,
        reference: impl Fn(f64) -> [AxisReference; 2],
        mut observe: impl FnMut(&ControlSample) -> bool,
    ) {
        let periods = (duration / self.law.period).round() as usize;
        let substeps = self.substeps();
        for n in 0..=periods {
            let t = n as f64 * self.law.period;
            let r = reference(t);
            let (torque, command) = self.control(robot, &r);
            let sample = ControlSample {
                t,
                robot: *robot,
                reference: r,
                command,
            };
            if !observe(&sample) || n == periods {
                return;
            }
            for _ in 0..substeps {
                robot.step(&self.model, torque, self.sim_step);
            }
        }
    }
}

impl ClosedLoop {
    /// [`ClosedLoop::follow`] for `N` one-axis runs side by side: the two
    /// axes of the model are independent planar ballbots with their own
    /// torque, so a two-axis run is exactly two one-axis runs, and a
    /// verification can combine the runs of either axis freely. Lane `l`
    /// tracks `reference(l, t)` from `states[l]`, exactly as it would
    /// alone; the lanes only share the clock, which keeps the integrator's
    /// pipelines full ([`BallbotParams::rk4_steps`]). `observe` sees the
    /// time, the lanes' states before each control period and their
    /// commands before saturation, and may stop every lane by returning
    /// `false`.
    pub fn follow_axes<const N: usize>(
        &self,
        states: &mut [AxisState; N],
        duration: f64,
        reference: impl Fn(usize, f64) -> AxisReference,
        mut observe: impl FnMut(f64, &[AxisState; N], &[f64; N]) -> bool,
    ) {
        let periods = (duration / self.law.period).round() as usize;
        let substeps = self.substeps();
        for n in 0..=periods {
            let t = n as f64 * self.law.period;
            let command: [f64; N] = std::array::from_fn(|l| {
                self.law
                    .torque(&reference(l, t), &self.model.to_control(&states[l]))
            });
            if !observe(t, states, &command) || n == periods {
                return;
            }
            let torque = command.map(|c| c.clamp(-self.torque_limit, self.torque_limit));
            for _ in 0..substeps {
                *states = self.model.rk4_steps(states, &torque, self.sim_step);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::feedback::LqrWeights;

    fn closed_loop() -> ClosedLoop {
        let model = BallbotParams::CMU;
        ClosedLoop {
            model,
            law: FeedbackLaw::lqr(&model, &LqrWeights::default()).unwrap(),
            sim_step: 0.001,
            torque_limit: 60.0,
        }
    }

    #[test]
    fn closed_loop_from_a_perturbed_state_converges_to_rest() {
        let cl = closed_loop();
        let model = cl.model;
        let mut robot = Ballbot::upright(&model, &[0.2, -0.15, 0.2, 0.1]);
        robot.axes[0][1] = 0.03;
        let rest = [AxisReference::trim(&model, 0.0, 0.0); 2];
        let mut peak: f64 = 0.0;
        cl.follow(
            &mut robot,
            8.0,
            |_| rest,
            |s| {
                peak = peak.max(s.robot.lean()[0].abs()).max(s.robot.lean()[1].abs());
                true
            },
        );
        let s = robot.position_state(&model);
        assert!(
            s.iter().all(|v| v.abs() < 1e-3),
            "still off rest after 8 s: {s:?}"
        );
        assert!(robot.lean().iter().all(|l| l.abs() < 1e-3));
        assert!(peak > 0.01, "the loop must have leaned to move the ball");
    }

    #[test]
    fn a_push_changes_the_ball_velocity_and_leaves_the_body_alone() {
        let model = BallbotParams::CMU;
        let mut robot = Ballbot::upright(&model, &[1.0, 2.0, 0.1, 0.0]);
        robot.axes[1] = model.from_control(&[2.0, 0.02, 0.0, 0.0]);
        let mut d = Disturbances::default();
        d.add(Disturbance::Push {
            at: 0.5,
            velocity: [0.3, -0.2],
        });
        assert!(!d.apply(&mut robot, &model, 0.4));
        assert_eq!(robot.position_state(&model)[2], 0.1, "not before its time");
        d.apply(&mut robot, &model, 0.5);
        d.apply(&mut robot, &model, 0.6);
        let s = robot.position_state(&model);
        assert!((s[2] - 0.4).abs() < 1e-12 && (s[3] + 0.2).abs() < 1e-12, "{s:?}");
        assert!((s[0] - 1.0).abs() < 1e-12 && (s[1] - 2.0).abs() < 1e-12, "{s:?}");
        assert_eq!(robot.lean(), [0.0, 0.02], "once only, and the body as it was");
    }

    #[test]
    fn a_drag_carries_the_ball_in_a_line_and_leaves_it_at_rest_at_its_end() {
        let model = BallbotParams::CMU;
        let mut robot = Ballbot::upright(&model, &[0.5, 1.0, 0.4, 0.0]);
        robot.axes[0] = model.from_control(&[0.5, 0.05, 0.4, 0.0]);
        let mut d = Disturbances::default();
        d.add(Disturbance::Drag(Drag {
            start: 1.0,
            duration: 2.0,
            to: [1.5, 2.0],
        }));
        assert!(d.apply(&mut robot, &model, 1.0), "held from its start");
        assert!(d.apply(&mut robot, &model, 2.0));
        let s = robot.position_state(&model);
        assert!(
            (s[0] - 1.0).abs() < 1e-12 && (s[1] - 1.5).abs() < 1e-12,
            "halfway: {s:?}"
        );
        assert!((s[2] - 0.5).abs() < 1e-12 && (s[3] - 0.5).abs() < 1e-12, "{s:?}");
        assert_eq!(robot.lean(), [0.0, 0.0], "held upright");
        // A step that lands past the end still releases the robot at the end point.
        assert!(!d.apply(&mut robot, &model, 3.0004));
        let end = robot.position_state(&model);
        let expected = [1.5, 2.0, 0.0, 0.0];
        assert!(
            end.iter().zip(expected).all(|(a, b)| (a - b).abs() < 1e-12),
            "{end:?}"
        );
        let mut moved = robot;
        moved.push(&model, [0.1, 0.0]);
        assert!(!d.apply(&mut moved, &model, 4.0), "done: it acts no more");
        assert!(moved.position_state(&model)[2] > 0.0);
    }

    #[test]
    fn a_two_axis_run_is_two_one_axis_runs() {
        let cl = closed_loop();
        let model = cl.model;
        let mut robot = Ballbot::upright(&model, &[0.1, -0.2, 0.3, 0.05]);
        robot.axes[1][1] = 0.02;
        let axes = robot.axes;
        let reference = |t: f64| {
            [
                AxisReference::trim(&model, 0.2 * t, 0.2),
                AxisReference::trim(&model, 0.0, 0.0),
            ]
        };
        cl.follow(&mut robot, 1.5, reference, |_| true);
        for (i, axis) in axes.into_iter().enumerate() {
            let mut alone = [axis];
            cl.follow_axes(&mut alone, 1.5, |_, t| reference(t)[i], |_, _, _| true);
            assert_eq!(alone[0], robot.axes[i], "axis {i}");
        }
    }

    #[test]
    fn runs_side_by_side_are_each_the_run_alone() {
        let cl = closed_loop();
        let model = cl.model;
        let mut rng = ChaCha8Rng::seed_from_u64(15);
        let starts: [AxisState; 4] = std::array::from_fn(|_| {
            let z = [0.0, 0.0, 0.0, 0.0].map(|_: f64| rng.random_range(-0.05..0.05));
            model.from_control(&z)
        });
        let speeds: [f64; 4] = std::array::from_fn(|_| rng.random_range(-0.3..0.3));
        eprintln!("seed 15: starts {starts:?}, speeds {speeds:?}");
        let reference = |l: usize, t: f64| AxisReference::trim(&model, speeds[l] * t, speeds[l]);
        let mut together = starts;
        let mut seen = Vec::new();
        cl.follow_axes(&mut together, 1.0, reference, |t, x, c| {
            seen.push((t, *x, *c));
            true
        });
        for l in 0..4 {
            let mut alone = [starts[l]];
            let mut k = 0;
            cl.follow_axes(
                &mut alone,
                1.0,
                |_, t| reference(l, t),
                |t, x, c| {
                    assert_eq!(
                        (t, x[0], c[0]),
                        (seen[k].0, seen[k].1[l], seen[k].2[l]),
                        "lane {l}, period {k}"
                    );
                    k += 1;
                    true
                },
            );
            assert_eq!(k, seen.len());
            assert_eq!(alone[0], together[l], "lane {l}");
        }
    }

    #[test]
    fn open_loop_the_body_falls() {
        let model = BallbotParams::CMU;
        let mut robot = Ballbot::upright(&model, &[0.0; 4]);
        robot.axes[0][1] = 0.01;
        for _ in 0..1000 {
            robot.step(&model, [0.0; 2], 0.001);
        }
        assert!(robot.lean()[0] > 0.1, "lean {}", robot.lean()[0]);
    }
}
