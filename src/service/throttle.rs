//! Lines about dropped input, at most one per source per interval: a flood
//! of bad poses or obstacle updates costs one line per interval for each
//! source, each line with the count of those held back since its last.
//! Every drop is still counted ([`super::shared::Counters`]).

use std::collections::HashMap;
use std::time::{Duration, Instant};

/// How often a line about one source's dropped input is logged, at most.
pub const LOG_EVERY: Duration = Duration::from_secs(1);

/// The most sources remembered at once. Beyond them (a network inventing
/// names), those whose interval has passed are forgotten first; if none
/// has, the newcomer's drop is counted but not logged, so a flood of names
/// costs at most this many lines per interval.
const MAX_REMEMBERED: usize = 64;

/// When each source was last logged, and what was held back since.
#[derive(Debug, Default)]
pub struct Throttle {
    sources: HashMap<String, Logged>,
}

#[derive(Debug, Clone, Copy)]
struct Logged {
    at: Instant,
    held_back: u64,
}

impl Throttle {
    /// One more drop from `source` at `now`: `Some(held back)` if a line is
    /// due (with how many drops of `source` went unlogged since its last
    /// line), `None` to stay quiet.
    pub fn admit(&mut self, source: &str, now: Instant) -> Option<u64> {
        if let Some(logged) = self.sources.get_mut(source) {
            if now.saturating_duration_since(logged.at) < LOG_EVERY {
                logged.held_back += 1;
                return None;
            }
            let held_back = logged.held_back;
            *logged = Logged {
                at: now,
                held_back: 0,
            };
            return Some(held_back);
        }
        if self.sources.len() >= MAX_REMEMBERED {
            self.sources
                .retain(|_, logged| now.saturating_duration_since(logged.at) < LOG_EVERY);
            if self.sources.len() >= MAX_REMEMBERED {
                return None;
            }
        }
        self.sources.insert(
            source.to_owned(),
            Logged {
                at: now,
                held_back: 0,
            },
        );
        Some(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_source_per_interval_with_the_count_held_back() {
        let mut throttle = Throttle::default();
        let t0 = Instant::now();
        let ms = |m: u64| t0 + Duration::from_millis(m);
        assert_eq!(throttle.admit("cam", ms(0)), Some(0));
        assert_eq!(
            throttle.admit("lidar", ms(1)),
            Some(0),
            "another source has its own interval"
        );
        for m in 2..100 {
            assert_eq!(throttle.admit("cam", ms(m)), None);
        }
        assert_eq!(throttle.admit("cam", ms(1000)), Some(98));
        assert_eq!(throttle.admit("cam", ms(1001)), None);
        assert_eq!(throttle.admit("lidar", ms(1001)), Some(0));
    }

    #[test]
    fn a_flood_of_names_costs_at_most_the_remembered_lines_per_interval() {
        let mut throttle = Throttle::default();
        let t0 = Instant::now();
        let lines = (0..10_000)
            .filter(|k| throttle.admit(&format!("s{k}"), t0).is_some())
            .count();
        assert_eq!(lines, MAX_REMEMBERED);
        let later = t0 + LOG_EVERY;
        assert_eq!(
            throttle.admit("new", later),
            Some(0),
            "the interval passed: room again"
        );
        assert!(throttle.sources.len() <= MAX_REMEMBERED);
    }
}
