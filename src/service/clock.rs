//! navd's two clocks. What is stamped and scheduled is POSIX time (event
//! times, `start.at`, a task's times), which an NTP step may move. Intervals
//! are measured on a monotonic clock: how long ago a robot was heard, so
//! that a step of the wall clock neither pauses every running task nor
//! keeps a silent robot live, and an obstacle's lifetime and motion, so
//! that a step forward does not drop every obstacle at once.

use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// One moment on both clocks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Now {
    /// POSIX time (s): for stamps and schedules.
    pub posix: f64,
    /// Monotonic time (s since the [`Clock`] started): for intervals.
    pub mono: f64,
}

/// Where navd reads [`Now`].
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    epoch: Instant,
}

impl Default for Clock {
    fn default() -> Self {
        Clock {
            epoch: Instant::now(),
        }
    }
}

impl Clock {
    /// The moment it is.
    pub fn now(&self) -> Now {
        Now {
            posix: posix(),
            mono: self.epoch.elapsed().as_secs_f64(),
        }
    }
}

/// POSIX time now (s); 0 if the clock is before 1970.
fn posix() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
