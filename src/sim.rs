//! Closed-loop simulation of the two-axis ballbot: the nonlinear model of
//! each axis integrated with RK4, the feedback law sampled at its own period
//! with the torque held in between (as on the robot).
//!
//! Funnel verification, the offline closed loop and `simbot` all step the
//! robot through this one module, so what is verified is what is run.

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
        for (axis, tau) in self.axes.iter_mut().zip(torque) {
            *axis = model.rk4_step(axis, tau, dt);
        }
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

#[cfg(test)]
mod tests {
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
