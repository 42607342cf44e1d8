//! The measures by which a run is compared with the baselines the paper
//! improves on (issue 5): arrival and time to goal, the jump of the
//! reference acceleration at nominal switches, the closed-loop jerk and the
//! peak lean. One algorithm, [`measure`], for the offline closed loop
//! ([`crate::offline::Outcome::metrics`]) and for an executor's log
//! ([`crate::simbot::log::metrics`]).

use serde::Serialize;

use crate::executor::Junction;

/// The robot at one pose period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time (s).
    pub t: f64,
    /// Ball velocity `[ẋ, ẏ]` (m/s).
    pub velocity: [f64; 2],
    /// Body lean `[φx, φy]` (rad).
    pub lean: [f64; 2],
}

impl Sample {
    /// The sample at `t` of a ball in position state `[x, y, ẋ, ẏ]` with
    /// body lean `lean`.
    pub fn of_state(t: f64, state: [f64; 4], lean: [f64; 2]) -> Sample {
        Sample {
            t,
            velocity: [state[2], state[3]],
            lean,
        }
    }
}

/// A [`Junction`] of a run and whether it was nominal: the composition's
/// own switch (a hand-over to a switch sent ahead, or the prepares-only
/// baseline's mid-policy start of a policy with a lower cost to go), not a
/// re-capture after a domain exit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassifiedJunction {
    /// The hand-over as the executor made it.
    pub junction: Junction,
    /// Not a re-capture.
    pub nominal: bool,
}

/// The part of a run that is measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Window {
    /// The first switch (s).
    pub start: f64,
    /// The arrival, or where the run stopped following policies (s).
    pub end: f64,
    /// Whether it ended arriving: the goal policy completed in its goal domain.
    pub reached: bool,
}

/// How a run went within its [`Window`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Whether the run arrived.
    pub reached: bool,
    /// From the start to the arrival (s).
    pub time_to_goal_s: Option<f64>,
    /// Nominal junctions in the window.
    pub nominal_junctions: usize,
    /// Junctions in the window that re-captured the robot.
    pub recapture_junctions: usize,
    /// The largest jump Δσ̈ of the reference acceleration at a nominal
    /// junction (m/s²); 0 with none.
    pub max_acc_jump: f64,
    /// Peak ‖jerk‖ of the ball (m/s³).
    pub peak_jerk: f64,
    /// RMS ‖jerk‖ of the ball (m/s³).
    pub rms_jerk: f64,
    /// Peak ‖lean‖ of the body (deg).
    pub max_lean_deg: f64,
}

/// The [`Metrics`] of a run of `samples` (at the pose rate, times
/// increasing) and `junctions`, of which only those within `window` count.
///
/// The closed-loop jerk is the second finite difference of the ball's
/// velocity at the pose rate, with samples k of the window:
///
/// a_k = (v_k − v_{k−1}) / (t_k − t_{k−1}),  j_k = ‖a_k − a_{k−1}‖ / (t_k − t_{k−1}),
///
/// its peak max_k j_k and its RMS √(Σ_k j_k² / n). The lean is ‖(φx, φy)‖.
pub fn measure(samples: &[Sample], window: Window, junctions: &[ClassifiedJunction]) -> Metrics {
    let within = |t: f64| window.start <= t && t <= window.end;
    let window_samples: Vec<&Sample> = samples.iter().filter(|s| within(s.t)).collect();
    let acc: Vec<(f64, [f64; 2])> = window_samples
        .windows(2)
        .map(|w| {
            let dt = w[1].t - w[0].t;
            (w[1].t, [0, 1].map(|i| (w[1].velocity[i] - w[0].velocity[i]) / dt))
        })
        .collect();
    let jerk: Vec<f64> = acc
        .windows(2)
        .map(|w| (w[1].1[0] - w[0].1[0]).hypot(w[1].1[1] - w[0].1[1]) / (w[1].0 - w[0].0))
        .collect();
    let peak_jerk = jerk.iter().fold(0.0, |m: f64, &j| m.max(j));
    let rms_jerk = (jerk.iter().map(|j| j * j).sum::<f64>() / jerk.len().max(1) as f64).sqrt();
    let (nominal, recaptures): (Vec<&ClassifiedJunction>, Vec<_>) = junctions
        .iter()
        .filter(|j| within(j.junction.t))
        .partition(|j| j.nominal);
    Metrics {
        reached: window.reached,
        time_to_goal_s: window.reached.then_some(window.end - window.start),
        nominal_junctions: nominal.len(),
        recapture_junctions: recaptures.len(),
        max_acc_jump: nominal.iter().fold(0.0, |m: f64, j| m.max(j.junction.acc_jump)),
        peak_jerk,
        rms_jerk,
        max_lean_deg: window_samples
            .iter()
            .fold(0.0, |m: f64, s| m.max(s.lean[0].hypot(s.lean[1]).to_degrees())),
    }
}

/// `rows` as a text table, one named run a line, under a two-line header.
pub fn table(rows: &[(&str, &Metrics)]) -> String {
    let mut out = format!(
        "{:<12} {:>7} {:>8} {:>8} {:>13} {:>10} {:>9} {:>7} {:>10}\n{:<12} {:>7} {:>8} {:>8} {:>13} {:>10} {:>9} {:>7} {:>10}\n",
        "run", "reached", "time s", "nominal", "max jump", "peak jerk", "RMS jerk", "lean °", "recapture",
        "", "", "to goal", "switches", "m/s²", "m/s³", "m/s³", "peak", "switches"
    );
    for (name, m) in rows {
        out += &format!(
            "{:<12} {:>7} {:>8} {:>8} {:>13.2e} {:>10.2} {:>9.3} {:>7.2} {:>10}\n",
            name,
            if m.reached { "yes" } else { "no" },
            m.time_to_goal_s.map_or("-".to_owned(), |t| format!("{t:.2}")),
            m.nominal_junctions,
            m.max_acc_jump,
            m.peak_jerk,
            m.rms_jerk,
            m.max_lean_deg,
            m.recapture_junctions
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn junction(t: f64, acc_jump: f64, nominal: bool) -> ClassifiedJunction {
        ClassifiedJunction {
            junction: Junction {
                t,
                from: 1,
                to: 2,
                after: nominal,
                acc_jump,
            },
            nominal,
        }
    }

    #[test]
    fn constant_acceleration_has_no_jerk_and_a_step_has_one_in_its_period() {
        // v = a t with a = 1 m/s² on x, then 2 m/s² from t = 0.5 s.
        let samples: Vec<Sample> = (0..=100)
            .map(|k| {
                let t = k as f64 * 0.01;
                let v = if t <= 0.5 { t } else { 0.5 + 2.0 * (t - 0.5) };
                Sample {
                    t,
                    velocity: [v, 0.0],
                    lean: [0.0, 0.01 * k as f64 / 100.0],
                }
            })
            .collect();
        let run = |end| Window {
            start: 0.0,
            end,
            reached: true,
        };
        let m = measure(&samples, run(1.0), &[]);
        // One jerk sample of 99 sees the step of 1 m/s² over 0.01 s.
        assert!((m.peak_jerk - 100.0).abs() < 1e-6, "{m:?}");
        assert!(
            (m.rms_jerk - (100.0f64.powi(2) / 99.0).sqrt()).abs() < 1e-6,
            "{m:?}"
        );
        assert!((m.max_lean_deg - 0.01f64.to_degrees()).abs() < 1e-12);
        assert_eq!((m.reached, m.time_to_goal_s), (true, Some(1.0)));
        let before = measure(&samples, run(0.5), &[]);
        assert!(
            before.peak_jerk < 1e-6,
            "the step comes after the arrival: {before:?}"
        );
    }

    #[test]
    fn only_nominal_junctions_within_the_run_count_for_the_jump() {
        let samples: Vec<Sample> = (0..=10)
            .map(|k| Sample {
                t: 1.0 + k as f64,
                velocity: [0.0; 2],
                lean: [0.0; 2],
            })
            .collect();
        let junctions = [
            junction(0.5, 9.0, true),
            junction(2.0, 0.25, true),
            junction(3.0, 5.0, false),
            junction(4.0, 0.5, true),
            junction(12.0, 7.0, true),
        ];
        let stranded = Window {
            start: 1.0,
            end: 11.0,
            reached: false,
        };
        let m = measure(&samples, stranded, &junctions);
        assert_eq!((m.nominal_junctions, m.recapture_junctions), (2, 1));
        assert_eq!(m.max_acc_jump, 0.5);
        assert_eq!((m.reached, m.time_to_goal_s), (false, None));
        let arrived = Window {
            reached: true,
            ..stranded
        };
        let m = measure(&samples, arrived, &junctions);
        assert_eq!(m.nominal_junctions, 2, "before the start and after the end: out");
        assert_eq!(m.time_to_goal_s, Some(10.0));
    }
}
