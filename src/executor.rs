//! The executor's side of a switch stream, pure: which policy runs at a
//! given time, hand-over to a switch sent ahead, holding when none has
//! arrived, balancing in place. The offline closed loop and `simbot` both
//! use it, so tests exercise what robots run.

use crate::primitive::AxisReference;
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

/// Anything an executor can follow: a reference over [0, duration].
pub trait Plan {
    /// t_f (s).
    fn duration(&self) -> f64;
    /// The reference at `t` since the start; past t_f, the end trim carried on.
    fn reference(&self, t: f64) -> [AxisReference; 2];
}

#[derive(Debug, Clone)]
struct Running<P> {
    id: u64,
    plan: P,
    started: f64,
}

/// The switch executor.
#[derive(Debug, Clone)]
pub struct Executor<P> {
    active: Option<Running<P>>,
    queued: Vec<(u64, u64, P)>,
}

impl<P> Default for Executor<P> {
    fn default() -> Self {
        Executor {
            active: None,
            queued: Vec::new(),
        }
    }
}

impl<P: Plan> Executor<P> {
    /// Take switch `id`: at once, or queued behind the switch it follows.
    pub fn accept(&mut self, id: u64, when: StartWhen, plan: P, now: f64) {
        match when {
            StartWhen::Now => {
                self.queued.clear();
                self.active = Some(Running {
                    id,
                    plan,
                    started: now,
                });
            }
            StartWhen::After(prev) => self.queued.push((prev, id, plan)),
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
            self.active = Some(Running {
                id,
                plan,
                started: end,
            });
        }
    }

    /// The reference to track at `now`, or `None` when balancing in place
    /// (before the first switch, or when told to).
    pub fn reference(&mut self, now: f64) -> Option<[AxisReference; 2]> {
        self.advance(now);
        self.active
            .as_ref()
            .map(|run| run.plan.reference(now - run.started))
    }

    /// The switch being executed and for how long (s).
    pub fn executing(&mut self, now: f64) -> Option<(u64, f64)> {
        self.advance(now);
        self.active.as_ref().map(|r| (r.id, now - r.started))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
