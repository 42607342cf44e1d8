//! The task commands (goal, patrol, cancel, status), the dispatch to the
//! others, and how results are printed: text for people by default, navd's
//! JSON with `--json`.

use anyhow::Context;
use gracenav_proto::{
    encode_pretty, Event, EventKind, Goal, Loops, Message, Reply, Start, TaskCancel, TaskList, TaskState,
    TaskStatus, TaskStatusRequest, TaskSubmit,
};

use crate::args::{Cli, Command, MapCommand};
use crate::errors::{Refused, Request};
use crate::session::Client;
use crate::{map, watch, when};

/// Run the command `cli` names.
pub async fn run(cli: Cli) -> anyhow::Result<()> {
    let client = Client::open(&cli).await?;
    let result = dispatch(&cli, &client).await;
    client.close().await;
    result
}

async fn dispatch(cli: &Cli, client: &Client) -> anyhow::Result<()> {
    match &cli.command {
        Command::Goal {
            x,
            y,
            robot,
            criterion,
            when,
        } => {
            let submit = TaskSubmit {
                robot: robot.clone(),
                goal: Goal::Point { x: *x, y: *y },
                optimality: (*criterion).into(),
                start: when.start(),
            };
            submit_task(cli, client, &submit).await
        }
        Command::Patrol {
            robot,
            goals,
            loops,
            forever,
            criterion,
            when,
        } => {
            let submit = TaskSubmit {
                robot: robot.clone(),
                goal: Goal::Patrol {
                    goals: goals.clone(),
                    loops: if *forever {
                        Loops::Forever
                    } else {
                        Loops::Count(*loops)
                    },
                },
                optimality: (*criterion).into(),
                start: when.start(),
            };
            submit_task(cli, client, &submit).await
        }
        Command::Cancel { task } => {
            let reply: Reply<TaskStatus> = client
                .query(&client.keys.task_cancel(), &TaskCancel { task: task.clone() })
                .await?;
            let status = answer(cli, Request::Cancel, reply)?;
            if !cli.json {
                println!("{} is {}", status.task, state_name(&status));
            }
            Ok(())
        }
        Command::Status { task, robot } => {
            let request = TaskStatusRequest {
                task: task.clone(),
                robot: robot.clone(),
            };
            let list = answer(cli, Request::Status, status(client, &request).await?)?;
            if !cli.json {
                print!("{}", table(&list));
            }
            Ok(())
        }
        Command::Watch { robot, task, count } => {
            watch::watch(cli, client, robot.as_ref(), task.as_ref(), *count).await
        }
        Command::Map { command } => match command {
            MapCommand::Get { out } => map::get(cli, client, out.as_deref()).await,
            MapCommand::Put { file } => map::put(cli, client, file).await,
        },
    }
}

/// Ask navd where the tasks `request` names stand.
pub async fn status(client: &Client, request: &TaskStatusRequest) -> anyhow::Result<Reply<TaskList>> {
    client.query(&client.keys.task_status(), request).await
}

/// Submit a task; print its id (or navd's JSON), and on stderr when a
/// waiting task will start.
async fn submit_task(cli: &Cli, client: &Client, submit: &TaskSubmit) -> anyhow::Result<()> {
    let reply: Reply<TaskStatus> = client.query(&client.keys.task_submit(), submit).await?;
    // An `outside_map` refusal names the map's bounds itself: nothing to
    // add from the map, which navctl does not parse.
    let status = answer(cli, Request::Submit, reply)?;
    if !cli.json {
        println!("{}", status.task);
        if let Some(note) = start_note(&status, submit.start) {
            eprintln!("{note}");
        }
    }
    Ok(())
}

/// For a task that waits: when it starts.
fn start_note(status: &TaskStatus, start: Start) -> Option<String> {
    match (status.state, start) {
        (TaskState::Scheduled, Start::At(t)) => Some(format!(
            "{} is scheduled: it starts at {} ({})",
            status.task,
            when::format_time(t),
            when::from_now(t)
        )),
        (TaskState::Queued, _) => Some(format!(
            "{} is queued: it starts when {}'s current and earlier queued tasks have ended",
            status.task, status.robot
        )),
        _ => None,
    }
}

/// With `--json`, print the reply as navd sent it; then the result, or
/// [`Refused`] (with what to do about a refusal of `request`).
pub fn answer<T>(cli: &Cli, request: Request, reply: Reply<T>) -> anyhow::Result<T>
where
    Reply<T>: Message,
{
    if cli.json {
        println!("{}", encode_pretty(&reply).context("printing the reply")?);
    }
    reply.into_result().map_err(|e| Refused::new(request, e).into())
}

/// A task state as the protocol spells it.
pub fn state_text(state: TaskState) -> &'static str {
    match state {
        TaskState::Queued => "queued",
        TaskState::Scheduled => "scheduled",
        TaskState::Running => "running",
        TaskState::Paused => "paused",
        TaskState::Done => "done",
        TaskState::Failed => "failed",
        TaskState::Cancelled => "cancelled",
    }
}

/// A task's state as text, with the failure's code when it failed.
fn state_name(s: &TaskStatus) -> String {
    match &s.error {
        Some(e) => format!("{} ({})", state_text(s.state), e.code),
        None => state_text(s.state).to_owned(),
    }
}

/// The status table: one row per task, oldest first.
fn table(list: &TaskList) -> String {
    if list.tasks.is_empty() {
        return "no tasks\n".to_owned();
    }
    let header = [
        "TASK",
        "ROBOT",
        "STATE",
        "STARTS",
        "GOAL",
        "LOOP",
        "POLICIES",
        "TIME_TO_GO",
        "ERROR",
    ];
    let rows: Vec<[String; 9]> = list.tasks.iter().map(row).collect();
    let mut widths = header.map(str::len);
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut out = String::new();
    let mut line = |cells: &[&str]| {
        let padded: Vec<String> = cells
            .iter()
            .zip(widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        out.push_str(padded.join("  ").trim_end());
        out.push('\n');
    };
    line(&header);
    for row in &rows {
        line(&row.each_ref().map(String::as_str));
    }
    out
}

/// One task's cells in the status table.
fn row(t: &TaskStatus) -> [String; 9] {
    let p = &t.progress;
    [
        t.task.to_string(),
        t.robot.to_string(),
        state_text(t.state).to_owned(),
        starts(t),
        p.goal_index.to_string(),
        p.loop_index.to_string(),
        p.policies_to_go.map_or("-".to_owned(), |n| n.to_string()),
        p.time_to_go.map_or("-".to_owned(), |s| format!("{s:.1}s")),
        t.error
            .as_ref()
            .map_or("-".to_owned(), |e| format!("{}: {}", e.code, e.message)),
    ]
}

/// When a task starts (a scheduled one) or started, to the second in UTC;
/// `-` for one that waits its turn in the queue.
fn starts(t: &TaskStatus) -> String {
    match (t.times.started, t.times.start_at) {
        (Some(at), _) => when::format_time(at),
        (None, Some(at)) => format!("{} ({})", when::format_time(at), when::from_now(at)),
        (None, None) => "-".to_owned(),
    }
}

/// An event's kind as the protocol spells it.
pub fn kind_text(kind: &EventKind) -> &'static str {
    match kind {
        EventKind::Accepted { .. } => "accepted",
        EventKind::Started => "started",
        EventKind::Switch { .. } => "switch",
        EventKind::GoalReached { .. } => "goal_reached",
        EventKind::LoopDone { .. } => "loop_done",
        EventKind::DomainExit { .. } => "domain_exit",
        EventKind::Recaptured { .. } => "recaptured",
        EventKind::Balancing { .. } => "balancing",
        EventKind::Rerouted { .. } => "rerouted",
        EventKind::Blocked { .. } => "blocked",
        EventKind::Paused { .. } => "paused",
        EventKind::Resumed => "resumed",
        EventKind::Done => "done",
        EventKind::Failed { .. } => "failed",
        EventKind::Cancelled => "cancelled",
    }
}

/// One event as a line: POSIX time, robot, task, kind and the kind's fields.
pub fn event_line(e: &Event) -> String {
    format!("{:.3} {}", e.time, describe_event(e))
}

/// An event without its time: robot, task, kind and the kind's fields.
pub fn describe_event(e: &Event) -> String {
    let details = match &e.kind {
        EventKind::Accepted { state } => format!("state={}", state_text(*state)),
        EventKind::Switch {
            switch,
            policy,
            policies_to_go,
            time_to_go,
        } => format!(
            "switch={} policy={policy} policies_to_go={policies_to_go} time_to_go={time_to_go:.2}s",
            switch.0
        ),
        EventKind::GoalReached {
            goal_index,
            loop_index,
        } => format!("goal={goal_index} loop={loop_index}"),
        EventKind::LoopDone { loop_index } => format!("loop={loop_index}"),
        EventKind::DomainExit { switch, state } => format!("switch={} state={state:?}", switch.0),
        EventKind::Recaptured {
            switch,
            policy,
            time_to_go,
        } => format!("switch={} policy={policy} time_to_go={time_to_go:.2}s", switch.0),
        EventKind::Balancing { state, why: None } => format!("state={state:?}"),
        EventKind::Balancing {
            state,
            why: Some(why),
        } => format!("state={state:?} why={why:?}"),
        EventKind::Rerouted {
            switch,
            policy,
            time_to_go,
            obstacles,
        } => format!(
            "switch={} policy={policy} time_to_go={time_to_go:.2}s obstacles={}",
            switch.0,
            obstacles.join(",")
        ),
        EventKind::Blocked { obstacles } => format!("obstacles={}", obstacles.join(",")),
        EventKind::Paused { reason } => format!("reason={reason:?}"),
        EventKind::Failed { code, message } => format!("{code}: {message}"),
        EventKind::Started | EventKind::Resumed | EventKind::Done | EventKind::Cancelled => String::new(),
    };
    format!("{} {} {} {details}", e.robot, e.task, kind_text(&e.kind))
        .trim_end()
        .to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gracenav_proto::{ErrorCode, Progress, ProtoError, RobotId, TaskId, TaskTimes};

    fn status(task: &str, state: TaskState, error: Option<ProtoError>) -> TaskStatus {
        let started = (state != TaskState::Scheduled).then_some(1_797_271_100.0);
        TaskStatus {
            task: TaskId::new(task).unwrap(),
            robot: RobotId::new("bb1").unwrap(),
            state,
            progress: Progress {
                policies_to_go: Some(3),
                time_to_go: Some(4.25),
                ..Progress::default()
            },
            times: TaskTimes {
                accepted: 1_797_271_000.0,
                start_at: (state == TaskState::Scheduled).then_some(1_797_271_200.0),
                started,
                ended: None,
            },
            error,
        }
    }

    #[test]
    fn the_table_has_a_row_per_task_and_names_failures() {
        let list = TaskList {
            tasks: vec![
                status("t1", TaskState::Running, None),
                status(
                    "t2",
                    TaskState::Failed,
                    Some(ProtoError::new(ErrorCode::RobotOffline, "bb1 silent")),
                ),
                status("t3", TaskState::Scheduled, None),
            ],
        };
        let t = table(&list);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 4, "{t}");
        assert!(lines[0].starts_with("TASK"));
        assert!(lines[1].contains("running") && lines[1].contains("4.2"), "{t}");
        assert!(lines[2].contains("robot_offline: bb1 silent"), "{t}");
        assert!(lines[1].contains("2026-12-14T17:58:20Z"), "when t1 started: {t}");
        assert!(
            lines[3].contains("scheduled") && lines[3].contains("2026-12-14T18:00:00Z ("),
            "when t3 starts: {t}"
        );
        assert_eq!(table(&TaskList::default()), "no tasks\n");
    }

    #[test]
    fn every_state_and_kind_is_spelled_as_on_the_wire() {
        for state in [
            TaskState::Queued,
            TaskState::Scheduled,
            TaskState::Running,
            TaskState::Paused,
            TaskState::Done,
            TaskState::Failed,
            TaskState::Cancelled,
        ] {
            assert_eq!(serde_json::to_value(state).unwrap(), state_text(state));
        }
        let kind = EventKind::LoopDone { loop_index: 2 };
        assert_eq!(serde_json::to_value(&kind).unwrap()["kind"], kind_text(&kind));
    }

    #[test]
    fn waiting_tasks_say_when_they_start() {
        let scheduled = status("t3", TaskState::Scheduled, None);
        let note = start_note(&scheduled, Start::At(1_797_271_200.0)).unwrap();
        assert!(
            note.starts_with("t3 is scheduled: it starts at 2026-12-14T18:00:00Z"),
            "{note}"
        );
        let queued = status("t4", TaskState::Queued, None);
        assert!(start_note(&queued, Start::AfterCurrent)
            .unwrap()
            .contains("bb1's current"));
        let running = status("t5", TaskState::Running, None);
        assert_eq!(start_note(&running, Start::AfterCurrent), None);
    }

    #[test]
    fn an_event_is_one_line() {
        let e = Event {
            robot: RobotId::new("bb1").unwrap(),
            task: TaskId::new("t7").unwrap(),
            time: 12.0,
            kind: EventKind::GoalReached {
                goal_index: 1,
                loop_index: 0,
            },
        };
        assert_eq!(event_line(&e), "12.000 bb1 t7 goal_reached goal=1 loop=0");
    }
}
