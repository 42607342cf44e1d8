//! simbot's log: one JSON object a line, one line a pose period, written as
//! it runs so a log cut short by a kill is still whole up to its last line.

use std::fs::File;
use std::io::{BufRead, BufReader, LineWriter, Write};
use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_log_reads_back_line_by_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bot.jsonl");
        let lines: Vec<LogLine> = (0..3)
            .map(|i| LogLine {
                t: i as f64 * 0.01,
                state: [1.0, 2.0, 0.1, 0.0],
                reference: [1.0, 2.0, 0.0, 0.0],
                switch: (i > 0).then_some(i),
                policy: (i > 0).then(|| "hold".to_owned()),
                lean: [0.01, 0.0],
                torque: [0.5, -0.5],
                held: i == 2,
            })
            .collect();
        let mut log = Log::create(&path).unwrap();
        for line in &lines {
            log.write(line).unwrap();
        }
        drop(log);
        assert_eq!(read(&path).unwrap(), lines);
    }
}
