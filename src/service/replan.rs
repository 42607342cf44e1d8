//! Planning around obstacles off the loop: on a thread of its own, one run
//! at a time, and at most [`REPLAN_DUTY`] of one core. Updates that arrive
//! while a run is in flight or resting are planned around together by the
//! next run, so a busy or hostile network costs a bounded share of the
//! machine, each run plans around the latest obstacles, and an update after
//! a quiet spell is planned around at once.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::{mpsc as std_mpsc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use tokio::sync::mpsc;

use super::Input;

/// The largest share of one core planning around obstacles takes: after a
/// run of d seconds the next starts no sooner than d (1/duty − 1) later.
pub const REPLAN_DUTY: f64 = 0.25;

/// A planning run: what it brings back to the loop.
pub type Job = Box<dyn FnOnce() -> Input + Send>;

/// The planning thread and when it may run next.
pub struct Replanner {
    state: Mutex<State>,
    jobs: std_mpsc::Sender<Job>,
    /// The loop's inputs, for [`Input::ReplanDue`].
    tx: mpsc::Sender<Input>,
}

#[derive(Debug, Default)]
struct State {
    /// When the run in flight started.
    running: Option<Instant>,
    /// Updates arrived that no run has taken yet.
    again: bool,
    /// No run before this; an [`Input::ReplanDue`] is on its way while
    /// `again` and nothing runs.
    rest_until: Option<Instant>,
}

impl Replanner {
    /// The planning thread, sending what its runs bring on `tx` (the
    /// loop's inputs). It ends when the replanner is dropped.
    pub fn start(tx: mpsc::Sender<Input>) -> std::io::Result<Replanner> {
        let (jobs, queue) = std_mpsc::channel::<Job>();
        let results = tx.clone();
        std::thread::Builder::new()
            .name("gracenav-obstacles".into())
            .spawn(move || {
                for job in queue {
                    // Whatever becomes of the run, the loop hears of it, or
                    // no run would ever start again.
                    let input = catch_unwind(AssertUnwindSafe(job)).unwrap_or(Input::ReplanFailed);
                    if results.blocking_send(input).is_err() {
                        return; // the loop has ended
                    }
                }
            })?;
        Ok(Replanner {
            state: Mutex::default(),
            jobs,
            tx,
        })
    }

    /// Plan now if a run may start: the job `make` returns runs on the
    /// planning thread and comes back as an input. If one runs, or the last
    /// rests, the request is kept for the next run and `make` is not called.
    pub fn request(&self, make: impl FnOnce() -> Job) {
        if self.may_start() && self.jobs.send(make()).is_err() {
            // Only if the thread died, which catch_unwind rules out.
            tracing::error!("the obstacle planning thread is gone: obstacles are no longer planned around");
        }
    }

    /// Whether a run may start now; if it may not, the request is kept.
    fn may_start(&self) -> bool {
        let mut state = self.lock();
        let now = Instant::now();
        let resting = state.rest_until.filter(|&t| t > now);
        if state.running.is_some() || resting.is_some() {
            if let (Some(due), false, None) = (resting, state.again, state.running) {
                let tx = self.tx.clone();
                tokio::spawn(async move {
                    tokio::time::sleep_until(due.into()).await;
                    let _ = tx.send(Input::ReplanDue).await;
                });
            }
            state.again = true;
            return false;
        }
        // The run plans around the board as it is now: whatever asked
        // before is taken by it.
        state.running = Some(now);
        state.again = false;
        true
    }

    /// A run failed: the board it was for is planned around again after
    /// the rest.
    pub fn failed(&self) -> bool {
        self.lock().again = true;
        self.done()
    }

    /// A run came back: whether another must start (updates arrived
    /// meanwhile). The rest it earned starts now.
    pub fn done(&self) -> bool {
        let mut state = self.lock();
        let ran = state.running.take().map_or(Duration::ZERO, |t| t.elapsed());
        state.rest_until = Some(Instant::now() + ran.mul_f64(1.0 / REPLAN_DUTY - 1.0));
        std::mem::take(&mut state.again)
    }

    /// The rest is over: whether a run must start.
    pub fn due(&self) -> bool {
        std::mem::take(&mut self.lock().again)
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ask for a run of `job`: whether it started.
    fn ask(replanner: &Replanner, job: impl FnOnce() -> Input + Send + 'static) -> bool {
        let mut started = false;
        replanner.request(|| {
            started = true;
            Box::new(job)
        });
        started
    }

    /// A run that reports back at once.
    fn quick() -> Input {
        Input::Tick
    }

    #[tokio::test]
    async fn one_run_at_a_time_then_a_rest_then_what_arrived_meanwhile() {
        let (tx, mut rx) = mpsc::channel(16);
        let replanner = Replanner::start(tx).unwrap();
        let slow = || {
            std::thread::sleep(Duration::from_millis(20));
            Input::Tick
        };
        assert!(
            ask(&replanner, slow),
            "the first update is planned around at once"
        );
        assert!(!ask(&replanner, quick), "one runs");
        assert!(!ask(&replanner, quick));
        assert!(matches!(rx.recv().await, Some(Input::Tick)));
        let asked = Instant::now();
        assert!(
            replanner.done(),
            "updates arrived while it ran: another run is due"
        );
        // The 20 ms run earned a 60 ms rest: a request now waits for it.
        assert!(!ask(&replanner, quick));
        assert!(!ask(&replanner, quick), "asked twice, woken once");
        assert!(matches!(rx.recv().await, Some(Input::ReplanDue)));
        let rested = asked.elapsed();
        assert!(rested >= Duration::from_millis(50), "rested {rested:?}");
        assert!(replanner.due());
        assert!(ask(&replanner, quick), "the rest is over");
        assert!(matches!(rx.recv().await, Some(Input::Tick)));
        assert!(!replanner.done(), "nothing arrived meanwhile");
        assert!(
            tokio::time::timeout(Duration::from_millis(100), rx.recv())
                .await
                .is_err(),
            "no wake-up without a request"
        );
    }

    #[tokio::test]
    async fn a_run_that_panics_is_reported_and_the_thread_goes_on() {
        let (tx, mut rx) = mpsc::channel(16);
        let replanner = Replanner::start(tx).unwrap();
        assert!(ask(&replanner, || panic!("a bug in planning")));
        assert!(matches!(rx.recv().await, Some(Input::ReplanFailed)));
        assert!(replanner.failed(), "the failed run's board is planned again");
        // Unwinding took a while, and earned its rest.
        if !ask(&replanner, quick) {
            assert!(matches!(rx.recv().await, Some(Input::ReplanDue)));
            assert!(replanner.due());
            assert!(ask(&replanner, quick));
        }
        assert!(matches!(rx.recv().await, Some(Input::Tick)));
    }
}
