//! `navctl watch`: follow one task live until it ends, or print every
//! robot's events.
//!
//! Following a task, navctl subscribes to the events first and asks for the
//! task's status second, so nothing happens unseen in between; the status
//! seeds a [`Tracker`] that the task's events move on. How it shows depends
//! on where stdout goes ([`View`]): a progress line redrawn in place on a
//! terminal (with the events worth reading printed above it), one plain line
//! per event otherwise, or the events' JSON with `--json`.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use anyhow::Context;
use gracenav_proto::{
    decode, Event, EventKind, Progress, RobotId, TaskId, TaskList, TaskState, TaskStatus, TaskStatusRequest,
    TaskTimes,
};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

use crate::args::Cli;
use crate::commands::{describe_event, event_line, state_text, status};
use crate::errors::{BadInput, Refused, Request, TaskEnded};
use crate::progress::Tracker;
use crate::session::Client;
use crate::when;

/// How often the live line is redrawn (its time to go counts down).
const REDRAW: Duration = Duration::from_millis(200);

/// The columns the live line fits in when `$COLUMNS` does not say.
const COLUMNS: usize = 80;

/// A subscription to event samples.
type Events = Subscriber<FifoChannelHandler<Sample>>;

/// Follow `task`, or `robot`'s current task; with neither, print every
/// robot's events. Stops after `count` events, at Ctrl-C, or when the task
/// ends: an error ([`TaskEnded`]) if it failed or was cancelled.
pub async fn watch(
    cli: &Cli,
    client: &Client,
    robot: Option<&RobotId>,
    task: Option<&TaskId>,
    count: Option<u64>,
) -> anyhow::Result<()> {
    let key = match robot {
        Some(r) => client.keys.events(r),
        None => client.keys.all_events(),
    };
    let events = client
        .session()
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("subscribing to {key}"))?;
    if robot.is_none() && task.is_none() {
        client.await_navd(&key).await?;
        eprintln!("watching {key} (Ctrl-C to stop)");
        return stream(cli.json, &events, count).await;
    }
    let request = TaskStatusRequest {
        task: task.cloned(),
        robot: robot.cloned(),
    };
    let list = status(client, &request)
        .await?
        .into_result()
        .map_err(|e| Refused::new(Request::Status, e))?;
    let followed = match pick(list, robot, task)? {
        Followed::Task(status) => status,
        Followed::NextOf(robot) => match next_start(&events, &robot).await? {
            Some(status) => status,
            None => return Ok(()),
        },
    };
    follow(cli.json, &events, followed, count).await
}

/// What `watch` follows.
#[derive(Debug)]
enum Followed {
    /// This task.
    Task(TaskStatus),
    /// Whichever of the robot's waiting tasks starts first (statuses carry
    /// no start time to tell which that will be).
    NextOf(RobotId),
}

/// What to follow among the tasks the status request matched: `task`, or
/// `robot`'s running (or paused) task, or the next of its waiting ones.
fn pick(list: TaskList, robot: Option<&RobotId>, task: Option<&TaskId>) -> Result<Followed, BadInput> {
    let robot_name = || robot.map_or("the robot".to_owned(), RobotId::to_string);
    if let Some(task) = task {
        return match list.tasks.into_iter().find(|t| &t.task == task) {
            Some(status) => Ok(Followed::Task(status)),
            None => Err(BadInput(format!(
                "task {task} is not {}'s\n  what to do: drop --robot, or see `navctl status --task {task}`",
                robot_name()
            ))),
        };
    }
    let current = |t: &TaskStatus| matches!(t.state, TaskState::Running | TaskState::Paused);
    let waiting = |t: &TaskStatus| matches!(t.state, TaskState::Queued | TaskState::Scheduled);
    if let Some(status) = list.tasks.iter().find(|t| current(t)) {
        return Ok(Followed::Task(status.clone()));
    }
    match (robot, list.tasks.iter().any(waiting)) {
        (Some(robot), true) => Ok(Followed::NextOf(robot.clone())),
        _ => Err(BadInput(format!(
            "{robot} runs no task and has none waiting\n  what to do: give it one \
             (`navctl goal X Y --robot {robot}`), or follow an ended one with --task ID (`navctl status`)",
            robot = robot_name()
        ))),
    }
}

/// Wait for `robot`'s next task to start: its status as it starts, or
/// `None` at Ctrl-C.
async fn next_start(events: &Events, robot: &RobotId) -> anyhow::Result<Option<TaskStatus>> {
    eprintln!("waiting for {robot}'s next task to start; Ctrl-C to stop");
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    loop {
        let sample = tokio::select! {
            s = events.recv_async() => s.map_err(|e| anyhow::anyhow!("the event subscription ended: {e}"))?,
            _ = &mut ctrl_c => return Ok(None),
        };
        if let Some((event, _)) = read_event(&sample) {
            if &event.robot == robot && matches!(event.kind, EventKind::Started) {
                // As far as the event tells: it was accepted by the time it
                // started (watch shows neither time).
                let times = TaskTimes {
                    accepted: event.time,
                    started: Some(event.time),
                    ..TaskTimes::default()
                };
                return Ok(Some(TaskStatus {
                    task: event.task,
                    robot: event.robot,
                    state: TaskState::Running,
                    progress: Progress::default(),
                    times,
                    error: None,
                }));
            }
        }
    }
}

/// Every event on the subscription, until Ctrl-C or `count` of them.
async fn stream(json: bool, events: &Events, count: Option<u64>) -> anyhow::Result<()> {
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    let mut seen = 0u64;
    while count.is_none_or(|n| seen < n) {
        let sample = tokio::select! {
            s = events.recv_async() => s.map_err(|e| anyhow::anyhow!("the event subscription ended: {e}"))?,
            _ = &mut ctrl_c => break,
        };
        if let Some((event, raw)) = read_event(&sample) {
            println!("{}", if json { raw } else { event_line(&event) });
            seen += 1;
        }
    }
    Ok(())
}

/// Follow one task until it ends, Ctrl-C, or `count` of its events.
async fn follow(json: bool, events: &Events, status: TaskStatus, count: Option<u64>) -> anyhow::Result<()> {
    let mut tracker = Tracker::new(&status, Instant::now());
    let view = View::choose(json);
    // On stderr, so it stays out of --json's lines; it also tells scripts
    // that nothing of the task goes unseen from here on.
    eprintln!(
        "following {} of {} ({}); Ctrl-C to stop",
        status.task,
        status.robot,
        state_text(status.state)
    );
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    let mut redraw = tokio::time::interval(REDRAW);
    let mut seen = 0u64;
    while !tracker.state().is_final() && count.is_none_or(|n| seen < n) {
        tokio::select! {
            s = events.recv_async() => {
                let sample = s.map_err(|e| anyhow::anyhow!("the event subscription ended: {e}"))?;
                let Some((event, raw)) = read_event(&sample) else { continue };
                if event.task == tracker.task {
                    tracker.apply(&event, Instant::now());
                    view.event(&event, &raw, &tracker);
                    seen += 1;
                }
            }
            _ = redraw.tick() => view.redraw(&tracker),
            _ = &mut ctrl_c => break,
        }
    }
    view.finish(&tracker);
    outcome(&tracker)
}

/// Done (or still going when watching stopped) is success; failed and
/// cancelled are [`TaskEnded`].
fn outcome(tracker: &Tracker) -> anyhow::Result<()> {
    match tracker.state() {
        state @ (TaskState::Failed | TaskState::Cancelled) => Err(TaskEnded {
            task: tracker.task.clone(),
            state,
            error: tracker.error().cloned(),
        }
        .into()),
        _ => Ok(()),
    }
}

/// An event sample decoded, with its JSON as sent; an unreadable one is
/// reported and skipped.
fn read_event(sample: &Sample) -> Option<(Event, String)> {
    let bytes = sample.payload().to_bytes();
    match decode::<Event>(&bytes) {
        Ok(event) => Some((event, String::from_utf8_lossy(&bytes).into_owned())),
        Err(e) => {
            eprintln!(
                "navctl: skipping an unreadable event on {}: {e} (navctl and navd may be different releases)",
                sample.key_expr()
            );
            None
        }
    }
}

/// How a followed task shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum View {
    /// `--json`: each event's JSON as navd sent it, one a line.
    Json,
    /// stdout is no terminal: one plain line per event.
    Lines,
    /// A terminal: the progress line redrawn in place, with every event but
    /// switches (which the line shows) printed above it, at its UTC time.
    Live,
}

impl View {
    fn choose(json: bool) -> View {
        if json {
            View::Json
        } else if std::io::stdout().is_terminal() {
            View::Live
        } else {
            View::Lines
        }
    }

    fn event(self, event: &Event, raw: &str, tracker: &Tracker) {
        match self {
            View::Json => println!("{raw}"),
            View::Lines => println!("{}", event_line(event)),
            View::Live => {
                if !matches!(event.kind, EventKind::Switch { .. }) {
                    print!("\r\x1b[2K{} {}\n", when::clock(event.time), describe_event(event));
                }
                draw(tracker);
            }
        }
    }

    fn redraw(self, tracker: &Tracker) {
        if self == View::Live {
            draw(tracker);
        }
    }

    /// Leave the last progress line on screen.
    fn finish(self, tracker: &Tracker) {
        if self == View::Live {
            draw(tracker);
            println!();
        }
    }
}

/// Redraw the progress line in place, cut to the terminal's width so it
/// never wraps (a wrapped line would not be redrawn in place).
fn draw(tracker: &Tracker) {
    let width = std::env::var("COLUMNS")
        .ok()
        .and_then(|c| c.parse::<usize>().ok())
        .unwrap_or(COLUMNS);
    let line: String = tracker
        .line(Instant::now())
        .chars()
        .take(width.saturating_sub(1))
        .collect();
    let mut out = std::io::stdout().lock();
    // A closed stdout ends navctl at the next println; nothing to do here.
    let _ = write!(out, "\r\x1b[2K{line}");
    let _ = out.flush();
}

#[cfg(test)]
mod tests {
    use super::*;
    use gracenav_proto::{ErrorCode, Progress, ProtoError};

    fn task(id: &str, state: TaskState) -> TaskStatus {
        TaskStatus {
            task: TaskId::new(id).unwrap(),
            robot: RobotId::new("bb1").unwrap(),
            state,
            progress: Progress::default(),
            times: TaskTimes::default(),
            error: None,
        }
    }

    #[test]
    fn the_running_task_is_followed_else_the_next_to_start() {
        let bb1 = RobotId::new("bb1").unwrap();
        let list = |states: &[TaskState]| TaskList {
            tasks: states
                .iter()
                .enumerate()
                .map(|(i, s)| task(&format!("t{i}"), *s))
                .collect(),
        };
        use TaskState::*;
        let picked = |states: &[TaskState]| pick(list(states), Some(&bb1), None);
        assert!(
            matches!(picked(&[Done, Scheduled, Running]), Ok(Followed::Task(t)) if t.task.as_str() == "t2")
        );
        assert!(matches!(picked(&[Done, Queued, Scheduled]), Ok(Followed::NextOf(r)) if r == bb1));
        let none = picked(&[Done, Cancelled]).unwrap_err().to_string();
        assert!(
            none.contains("bb1 runs no task") && none.contains("navctl goal"),
            "{none}"
        );
        let t9 = TaskId::new("t9").unwrap();
        let other = pick(list(&[Running]), Some(&bb1), Some(&t9))
            .unwrap_err()
            .to_string();
        assert!(other.contains("task t9 is not bb1's"), "{other}");
        assert!(matches!(
            pick(list(&[Done]), None, Some(&TaskId::new("t0").unwrap())),
            Ok(Followed::Task(_))
        ));
    }

    #[test]
    fn only_done_or_unfinished_tasks_succeed() {
        let now = Instant::now();
        assert!(outcome(&Tracker::new(&task("t1", TaskState::Done), now)).is_ok());
        assert!(outcome(&Tracker::new(&task("t1", TaskState::Running), now)).is_ok());
        let mut failed = task("t1", TaskState::Failed);
        failed.error = Some(ProtoError::new(ErrorCode::Unreachable, "no chain"));
        let e = outcome(&Tracker::new(&failed, now)).unwrap_err();
        assert!(
            e.to_string().starts_with("task t1 failed: unreachable: no chain"),
            "{e}"
        );
        assert!(outcome(&Tracker::new(&task("t1", TaskState::Cancelled), now)).is_err());
    }
}
