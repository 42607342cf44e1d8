//! The command line: global connection flags and one subcommand per query.

use std::time::Duration;

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use gracenav_link::ZenohArgs;
use gracenav_proto::{MovingGoal, Optimality, RobotId, Start, TaskId};

use crate::when;

/// Talk to navd, the gracenav navigation service, over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "navctl", version)]
pub struct Cli {
    /// Key prefix navd serves under.
    #[arg(long, global = true, default_value = gracenav_proto::keys::DEFAULT_PREFIX)]
    pub prefix: String,
    /// How navctl reaches navd: `--connect` navd itself (peer mode) or a
    /// router (client mode).
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// How long to wait for navd (s).
    #[arg(long, global = true, value_name = "SECS", default_value = "5", value_parser = parse_timeout)]
    pub timeout: Duration,
    /// Print the JSON navd sent instead of text for people (`watch`: one event a line).
    #[arg(long, global = true)]
    pub json: bool,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

pub use gracenav_link::Mode;

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Send a robot to rest at a point; prints the new task's id.
    #[command(allow_negative_numbers = true)]
    Goal {
        /// Goal x in the map frame (m).
        x: f64,
        /// Goal y in the map frame (m).
        y: f64,
        /// The robot.
        #[arg(long, default_value = "bb1")]
        robot: RobotId,
        /// What the route minimises.
        #[arg(long, value_enum, default_value = "fastest")]
        criterion: Criterion,
        /// When to start.
        #[command(flatten)]
        when: When,
    },
    /// Send a robot through moving goals in order; prints the new task's id.
    Patrol {
        /// The robot.
        #[arg(long)]
        robot: RobotId,
        /// A goal to pass through, as X,Y,VX,VY (m, m/s); repeat in patrol order.
        #[arg(long = "goal", value_name = "X,Y,VX,VY", required = true, allow_hyphen_values = true, value_parser = parse_moving_goal)]
        goals: Vec<MovingGoal>,
        /// How many times to run through the goals.
        #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
        loops: u32,
        /// Run through the goals until cancelled.
        #[arg(long, conflicts_with = "loops")]
        forever: bool,
        /// What the route minimises.
        #[arg(long, value_enum, default_value = "fastest")]
        criterion: Criterion,
        /// When to start.
        #[command(flatten)]
        when: When,
    },
    /// Stop a task, running, queued or scheduled; prints its status afterwards.
    Cancel {
        /// The task id (from `navctl goal` or `navctl status`).
        task: TaskId,
    },
    /// Show where tasks stand, oldest first.
    Status {
        /// Only this task.
        #[arg(long)]
        task: Option<TaskId>,
        /// Only this robot's tasks.
        #[arg(long)]
        robot: Option<RobotId>,
    },
    /// Follow a task live: its progress and events, until it ends (exit 0
    /// when done, 1 when failed or cancelled). With neither --robot nor
    /// --task, print every robot's events until Ctrl-C.
    Watch {
        /// Follow this robot's task: the running (or paused) one, else the
        /// next of its waiting ones to start.
        #[arg(long)]
        robot: Option<RobotId>,
        /// Follow this task.
        #[arg(long)]
        task: Option<TaskId>,
        /// Stop after this many events.
        #[arg(long, value_name = "N")]
        count: Option<u64>,
    },
    /// Get or replace the map navd plans on.
    Map {
        /// What to do with the map.
        #[command(subcommand)]
        command: MapCommand,
    },
}

/// `navctl map …`.
#[derive(Debug, Subcommand)]
pub enum MapCommand {
    /// Print the map's name, version and format; with --out, write its file.
    Get {
        /// Write the map file here (a ROS map's image goes beside it, under
        /// the name its `image:` entry gives).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
    /// Replace navd's map with a shapes YAML or a ROS map YAML (its image is
    /// read from the `image:` entry, relative to the YAML); prints the new
    /// version. Tasks still to run are planned again on it.
    Put {
        /// The map's YAML file.
        file: PathBuf,
    },
}

/// `--at` / `--after-current`: when a task starts (at once by default,
/// replacing the robot's current task).
#[derive(Debug, Clone, Copy, Args)]
pub struct When {
    /// Start at TIME: RFC 3339 with a zone (2026-12-14T18:00:00Z), +90s /
    /// +5m / +1h30m from now, or POSIX seconds; the task is `scheduled`
    /// until then, and then replaces the robot's current task.
    #[arg(long, value_name = "TIME", value_parser = when::parse_at)]
    pub at: Option<f64>,
    /// Start when the robot's current task, and those queued before this
    /// one, have ended; the task is `queued` until then.
    #[arg(long, conflicts_with = "at")]
    pub after_current: bool,
}

impl When {
    /// The protocol's `start`.
    pub fn start(self) -> Start {
        match (self.at, self.after_current) {
            (Some(t), _) => Start::At(t),
            (None, true) => Start::AfterCurrent,
            (None, false) => Start::Now,
        }
    }
}

/// `--criterion`: what "best" means for the route.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Criterion {
    /// Least time to the goal.
    Fastest,
    /// Least path length to the goal.
    Shortest,
}

impl From<Criterion> for Optimality {
    fn from(c: Criterion) -> Self {
        match c {
            Criterion::Fastest => Optimality::Fastest,
            Criterion::Shortest => Optimality::Shortest,
        }
    }
}

/// A positive, finite number of seconds.
fn parse_timeout(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .parse()
        .map_err(|e| format!("{s:?} is not a number of seconds: {e}"))?;
    if secs.is_finite() && secs > 0.0 {
        Duration::try_from_secs_f64(secs).map_err(|e| e.to_string())
    } else {
        Err(format!(
            "the timeout must be a positive number of seconds, got {s}"
        ))
    }
}

/// `X,Y,VX,VY` as a moving goal; every number finite.
fn parse_moving_goal(s: &str) -> Result<MovingGoal, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [x, y, vx, vy] = parts.as_slice() else {
        return Err(format!("{s:?}: expected four numbers X,Y,VX,VY"));
    };
    let num = |name: &str, v: &str| -> Result<f64, String> {
        match v.parse::<f64>() {
            Ok(n) if n.is_finite() => Ok(n),
            _ => Err(format!("{s:?}: {name} = {v:?} is not a finite number")),
        }
    };
    Ok(MovingGoal {
        x: num("X", x)?,
        y: num("Y", y)?,
        vx: num("VX", vx)?,
        vy: num("VY", vy)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_goals_parse_and_bad_ones_are_named() {
        let g = parse_moving_goal("1,-2.5, 0.5,0").unwrap();
        assert_eq!((g.x, g.y, g.vx, g.vy), (1.0, -2.5, 0.5, 0.0));
        assert!(parse_moving_goal("1,2,3").unwrap_err().contains("four numbers"));
        assert!(parse_moving_goal("1,2,3,inf").unwrap_err().contains("VY"));
    }

    #[test]
    fn timeouts_must_be_positive() {
        assert_eq!(parse_timeout("1.5"), Ok(Duration::from_millis(1500)));
        for bad in ["0", "-1", "NaN", "soon"] {
            assert!(parse_timeout(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        Cli::command().debug_assert();
        let cli = Cli::try_parse_from(["navctl", "goal", "-1", "2", "--robot", "r2"]).unwrap();
        assert!(matches!(cli.command, Command::Goal { x, y, .. } if x == -1.0 && y == 2.0));
        let when = |args: &[&str]| match Cli::try_parse_from(args).map(|c| c.command) {
            Ok(Command::Goal { when, .. }) => Ok(when.start()),
            Ok(other) => panic!("{other:?}"),
            Err(e) => Err(e.kind()),
        };
        assert_eq!(when(&["navctl", "goal", "1", "2"]), Ok(Start::Now));
        assert_eq!(
            when(&["navctl", "goal", "1", "2", "--after-current"]),
            Ok(Start::AfterCurrent)
        );
        assert_eq!(
            when(&["navctl", "goal", "1", "2", "--at", "1797271200"]),
            Ok(Start::At(1_797_271_200.0))
        );
        assert_eq!(
            when(&["navctl", "goal", "1", "2", "--at", "+5m", "--after-current"]),
            Err(clap::error::ErrorKind::ArgumentConflict)
        );
        assert_eq!(
            when(&["navctl", "goal", "1", "2", "--at", "teatime"]),
            Err(clap::error::ErrorKind::ValueValidation)
        );
        assert!(Cli::try_parse_from(["navctl", "map", "put", "maps/lab.yaml"]).is_ok());
        assert!(Cli::try_parse_from([
            "navctl",
            "patrol",
            "--robot",
            "a",
            "--goal",
            "1,1,0,0",
            "--loops",
            "2",
            "--forever"
        ])
        .is_err());
    }
}
