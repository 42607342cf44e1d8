//! simbot's log: one JSON object a line, one line a pose period, written as
//! it runs so a log cut short by a kill is still whole up to its last line.
//!
//! Besides the state, each line carries the hand-overs the executor made
//! in the period (with their reference acceleration jumps) and navd's
//! events that arrived in it, so that [`metrics`] measures a run from its
//! log alone.

use std::collections::HashSet;
use std::fs::File;
use std::io::{BufRead, BufReader, LineWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use gracenav_proto::EventKind;
use serde::{Deserialize, Serialize};

use crate::executor::Junction;
use crate::metrics::{self, ClassifiedJunction, Metrics, Sample, Window};

/// What the robot did in one pose period.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Simulated time (s).
    pub t: f64,
    /// The true position state `[x, y, ẋ, ẏ]` (m, m/s); the published pose
    /// may carry measurement noise on top.
    pub state: [f64; 4],
    /// The reference's position state `[x, y, ẋ, ẏ]`: the running switch's,
    /// or the ball itself at rest while balancing in place.
    pub reference: [f64; 4],
    /// The reference's acceleration `[ẍ, ÿ]` (m/s²).
    pub reference_acc: [f64; 2],
    /// The switch running, if any.
    pub switch: Option<u64>,
    /// Its policy's name.
    pub policy: Option<String>,
    /// Body lean `[φx, φy]` (rad).
    pub lean: [f64; 2],
    /// The motor torque held on each axis (N m).
    pub torque: [f64; 2],
    /// Whether a drag is holding the robot.
    pub held: bool,
    /// The hand-overs from one running switch to another since the last
    /// line, in order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub junctions: Vec<Junction>,
    /// navd's events about this robot that arrived since the last line.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub events: Vec<EventKind>,
}

/// The log file being written.
pub struct Log {
    out: LineWriter<File>,
}

impl Log {
    /// Create (or truncate) the log at `path`.
    pub fn create(path: &Path) -> anyhow::Result<Log> {
        let file = File::create(path).with_context(|| format!("creating the log {}", path.display()))?;
        Ok(Log {
            out: LineWriter::new(file),
        })
    }

    /// Append `line`.
    pub fn write(&mut self, line: &LogLine) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.out, line)?;
        self.out.write_all(b"\n").context("writing the log")
    }
}

/// Every line of the log at `path`, in order.
pub fn read(path: &Path) -> anyhow::Result<Vec<LogLine>> {
    let file = File::open(path).with_context(|| format!("opening the log {}", path.display()))?;
    BufReader::new(file)
        .lines()
        .enumerate()
        .map(|(i, line)| {
            let line = line.with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str(&line).with_context(|| format!("{} line {}", path.display(), i + 1))
        })
        .collect()
}

/// A reader of a log being written, for a client waiting for navd's events
/// to be logged: each poll reads only the whole lines written since the
/// last (a line being written is read once it is whole). A robot hears
/// navd's events about when its clients do, and logs them with its next
/// pose period: a client that stops it should wait for the last one it
/// heard.
#[derive(Debug)]
pub struct Tail {
    path: PathBuf,
    file: Option<BufReader<File>>,
    partial: String,
    events: Vec<EventKind>,
}

impl Tail {
    /// A tail of the log at `path`, which need not exist yet.
    pub fn new(path: &Path) -> Tail {
        Tail {
            path: path.to_owned(),
            file: None,
            partial: String::new(),
            events: Vec::new(),
        }
    }

    /// Whether the whole lines of the log so far hold an event that `pred`
    /// accepts.
    pub fn logged(&mut self, pred: impl Fn(&EventKind) -> bool) -> bool {
        self.read_new_lines();
        self.events.iter().any(pred)
    }

    fn read_new_lines(&mut self) {
        if self.file.is_none() {
            self.file = File::open(&self.path).ok().map(BufReader::new);
        }
        let Some(file) = self.file.as_mut() else {
            return;
        };
        while matches!(file.read_line(&mut self.partial), Ok(n) if n > 0) {
            if !self.partial.ends_with('\n') {
                return;
            }
            if let Ok(line) = serde_json::from_str::<LogLine>(&self.partial) {
                self.events.extend(line.events);
            }
            self.partial.clear();
        }
    }
}

/// The [`Metrics`] of the task a log shows: from the line with navd's
/// `started` event (or the first line running a switch) until the line
/// with its `done` event, or, if none came, until the last line running a
/// switch (a robot balancing in place, stranded, follows no policy). A
/// junction is nominal unless navd's `recaptured` event names the switch
/// that took over (a re-capture after a domain exit, or a resumption after
/// balancing).
pub fn metrics(log: &[LogLine]) -> Metrics {
    let events = || log.iter().flat_map(|l| l.events.iter().map(move |e| (l.t, e)));
    let running = || log.iter().filter(|l| l.switch.is_some()).map(|l| l.t);
    let start = events()
        .find(|(_, e)| matches!(e, EventKind::Started))
        .map(|(t, _)| t)
        .or_else(|| running().next())
        .unwrap_or(f64::INFINITY);
    let arrival = events()
        .find(|(_, e)| matches!(e, EventKind::Done))
        .map(|(t, _)| t);
    let window = Window {
        start,
        end: arrival.or_else(|| running().next_back()).unwrap_or(start),
        reached: arrival.is_some(),
    };
    let recaptured: HashSet<u64> = events()
        .filter_map(|(_, e)| match e {
            EventKind::Recaptured { switch, .. } => Some(switch.0),
            _ => None,
        })
        .collect();
    let junctions: Vec<ClassifiedJunction> = log
        .iter()
        .flat_map(|l| &l.junctions)
        .map(|&junction| ClassifiedJunction {
            junction,
            nominal: !recaptured.contains(&junction.to),
        })
        .collect();
    let samples: Vec<Sample> = log
        .iter()
        .map(|l| Sample::of_state(l.t, l.state, l.lean))
        .collect();
    metrics::measure(&samples, window, &junctions)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gracenav_proto::SwitchId;

    #[test]
    fn a_written_log_reads_back_line_by_line_and_a_tail_sees_each_whole_line_once() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bot.jsonl");
        let lines: Vec<LogLine> = (0..3)
            .map(|i| LogLine {
                t: i as f64 * 0.01,
                state: [1.0, 2.0, 0.1, 0.0],
                reference: [1.0, 2.0, 0.0, 0.0],
                reference_acc: [0.0, 0.1],
                switch: (i > 0).then_some(i),
                policy: (i > 0).then(|| "hold".to_owned()),
                lean: [0.01, 0.0],
                torque: [0.5, -0.5],
                held: i == 2,
                junctions: if i == 2 {
                    vec![junction(0.015, 2, true, 1e-9)]
                } else {
                    Vec::new()
                },
                events: if i == 1 {
                    vec![EventKind::Started]
                } else {
                    Vec::new()
                },
            })
            .collect();
        let mut log = Log::create(&path).unwrap();
        for line in &lines {
            log.write(line).unwrap();
        }
        drop(log);
        assert_eq!(read(&path).unwrap(), lines);
        let mut tail = Tail::new(&path);
        assert!(tail.logged(|e| *e == EventKind::Started));
        assert!(!tail.logged(|e| *e == EventKind::Done));
        let mut done = lines[2].clone();
        done.events = vec![EventKind::Done];
        let done = serde_json::to_string(&done).unwrap();
        let (head, rest) = done.split_at(done.len() / 2);
        let mut file = std::fs::OpenOptions::new().append(true).open(&path).unwrap();
        file.write_all(head.as_bytes()).unwrap();
        assert!(
            !tail.logged(|e| *e == EventKind::Done),
            "a line being written is not read"
        );
        writeln!(file, "{rest}").unwrap();
        assert!(tail.logged(|e| *e == EventKind::Done));
        assert!(
            tail.logged(|e| *e == EventKind::Started),
            "what was read stays seen"
        );
    }

    /// A line at `t` (s), at rest, running `switch`.
    fn line(t: f64, switch: u64) -> LogLine {
        LogLine {
            t,
            state: [0.0; 4],
            reference: [0.0; 4],
            reference_acc: [0.0; 2],
            switch: Some(switch),
            policy: None,
            lean: [0.0; 2],
            torque: [0.0; 2],
            held: false,
            junctions: Vec::new(),
            events: Vec::new(),
        }
    }

    fn junction(t: f64, to: u64, after: bool, acc_jump: f64) -> Junction {
        Junction {
            t,
            from: to - 1,
            to,
            after,
            acc_jump,
        }
    }

    #[test]
    fn a_logs_metrics_run_from_started_to_done_and_leave_recaptures_out_of_the_jump() {
        let mut log: Vec<LogLine> = (0..=40).map(|k| line(k as f64 * 0.01, 1 + k / 10)).collect();
        log[5].events.push(EventKind::Started);
        log[12].junctions.push(junction(0.11, 2, true, 0.0));
        log[22].junctions.push(junction(0.215, 3, false, 0.75));
        log[32].junctions.push(junction(0.315, 4, false, 2.5));
        log[33].events.push(EventKind::Recaptured {
            switch: SwitchId(4),
            policy: "hold".into(),
            time_to_go: 1.0,
        });
        log[35].events.push(EventKind::Done);
        // A kick in the velocity after the arrival is no part of the run.
        log[38].state[2] = 1.0;
        let m = metrics(&log);
        assert!(m.reached, "{m:?}");
        assert!((m.time_to_goal_s.unwrap() - 0.30).abs() < 1e-9, "{m:?}");
        assert_eq!((m.nominal_junctions, m.recapture_junctions), (2, 1));
        assert_eq!(m.max_acc_jump, 0.75, "the re-capture's 2.5 is not nominal");
        assert_eq!(m.peak_jerk, 0.0);

        log[35].events.clear();
        let m = metrics(&log);
        assert_eq!((m.reached, m.time_to_goal_s), (false, None));
        assert!(
            m.peak_jerk > 0.0,
            "without an arrival the run lasts while a switch runs"
        );
        for l in &mut log[37..] {
            l.switch = None;
        }
        let m = metrics(&log);
        assert_eq!(m.peak_jerk, 0.0, "balancing in place is no part of the run");
    }
}
