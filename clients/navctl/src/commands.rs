//! One function per subcommand, and how their results are printed: text for
//! people by default, navd's JSON with `--json`.

use std::fmt;

use anyhow::Context;
use gracenav_proto::{
    decode, encode_pretty, ErrorCode, Event, EventKind, Goal, Loops, Message, ProtoError, Reply, Start,
    TaskCancel, TaskList, TaskStatus, TaskStatusRequest, TaskSubmit,
};

use crate::args::{Cli, Command};
use crate::session::Client;

/// Exit status when navd refused the request.
pub const EXIT_REFUSED: u8 = 1;
/// Exit status when navd could not be reached (or navctl failed otherwise).
pub const EXIT_UNREACHABLE: u8 = 3;

/// navd answered with an error: its code and message, and what to do.
#[derive(Debug)]
pub struct Refused(pub ProtoError);

impl fmt::Display for Refused {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "navd refused: {}: {}", self.0.code, self.0.message)?;
        if let Some(hint) = hint(&self.0) {
            write!(f, "\n  what to do: {hint}")?;
        }
        Ok(())
    }
}

impl std::error::Error for Refused {}

/// The exit status for an error `run` returned.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if e.downcast_ref::<Refused>().is_some() {
        EXIT_REFUSED
    } else {
        EXIT_UNREACHABLE
    }
}

/// What an operator can do about a refusal, by code.
fn hint(e: &ProtoError) -> Option<&'static str> {
    Some(match e.code {
        ErrorCode::OutsideMap => "the goal lies outside the map's bounds; pick a point inside the map",
        ErrorCode::InObstacle => "the goal is inside an obstacle (grown by the robot's radius); pick a free point",
        ErrorCode::NotCovered => "the goal is not inside any goal domain; pick a point on the map's grid",
        ErrorCode::Unreachable => "no chain of policies leads there from the robot's current policy; pick another goal",
        ErrorCode::RobotOffline => {
            "the robot's executor is not running or sends no poses; start it and check it reaches navd under this --prefix"
        }
        ErrorCode::UnknownRobot => {
            "navd has never seen this robot; check --robot and that its executor publishes poses under this --prefix"
        }
        ErrorCode::UnknownTask => "no such task; list the known ones with `navctl status`",
        ErrorCode::TooManyGoals => "give fewer goals, or raise navd's limit",
        ErrorCode::BadRequest if e.message.contains("patrols are not served yet") => {
            "this navd does not serve patrols yet; send point goals with `navctl goal X Y`"
        }
        ErrorCode::BadRequest => "a value is out of range; check the arguments",
        ErrorCode::Busy => "navd is busy with conflicting work; retry later",
        ErrorCode::SchemaVersion => "navctl and navd speak different protocol versions; use matching releases",
        ErrorCode::BadJson | ErrorCode::NotFinite => {
            "navd could not read navctl's request: a navctl bug or a protocol mismatch"
        }
        ErrorCode::Internal => "a fault inside navd; see navd's log",
    })
}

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
        } => {
            let submit = TaskSubmit {
                robot: robot.clone(),
                goal: Goal::Point { x: *x, y: *y },
                optimality: (*criterion).into(),
                start: Start::Now,
            };
            submit_task(cli, client, &submit).await
        }
        Command::Patrol {
            robot,
            goals,
            loops,
            forever,
            criterion,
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
                start: Start::Now,
            };
            submit_task(cli, client, &submit).await
        }
        Command::Cancel { task } => {
            let reply: Reply<TaskStatus> = client
                .query(&client.keys.task_cancel(), &TaskCancel { task: task.clone() })
                .await?;
            let status = answer(cli, reply)?;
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
            let reply: Reply<TaskList> = client.query(&client.keys.task_status(), &request).await?;
            let list = answer(cli, reply)?;
            if !cli.json {
                print!("{}", table(&list));
            }
            Ok(())
        }
        Command::Watch { robot, count } => watch(cli, client, robot.as_ref(), *count).await,
    }
}

/// Submit a task; print its id (or navd's JSON).
async fn submit_task(cli: &Cli, client: &Client, submit: &TaskSubmit) -> anyhow::Result<()> {
    let reply: Reply<TaskStatus> = client.query(&client.keys.task_submit(), submit).await?;
    let status = answer(cli, reply)?;
    if !cli.json {
        println!("{}", status.task);
    }
    Ok(())
}

/// With `--json`, print the reply as navd sent it; then the result, or
/// [`Refused`] for an error reply.
fn answer<T>(cli: &Cli, reply: Reply<T>) -> anyhow::Result<T>
where
    Reply<T>: Message,
{
    if cli.json {
        println!("{}", encode_pretty(&reply).context("printing the reply")?);
    }
    reply.into_result().map_err(|e| Refused(e).into())
}

/// A task's state as text, with the failure's code when it failed.
fn state_name(s: &TaskStatus) -> String {
    let state = serde_json::to_value(s.state)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_else(|| format!("{:?}", s.state));
    match &s.error {
        Some(e) => format!("{state} ({})", e.code),
        None => state,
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
        "GOAL",
        "LOOP",
        "POLICIES",
        "TIME_TO_GO",
        "ERROR",
    ];
    let rows: Vec<[String; 8]> = list
        .tasks
        .iter()
        .map(|t| {
            let p = &t.progress;
            [
                t.task.to_string(),
                t.robot.to_string(),
                state_name(t).split(' ').next().unwrap_or_default().to_owned(),
                p.goal_index.to_string(),
                p.loop_index.to_string(),
                p.policies_to_go.map_or("-".to_owned(), |n| n.to_string()),
                p.time_to_go.map_or("-".to_owned(), |s| format!("{s:.1}s")),
                t.error
                    .as_ref()
                    .map_or("-".to_owned(), |e| format!("{}: {}", e.code, e.message)),
            ]
        })
        .collect();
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

/// Print events until Ctrl-C or `count` of them.
async fn watch(
    cli: &Cli,
    client: &Client,
    robot: Option<&gracenav_proto::RobotId>,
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
    if !cli.json {
        eprintln!("watching {key} (Ctrl-C to stop)");
    }
    let mut seen = 0u64;
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    while count.is_none_or(|n| seen < n) {
        let sample = tokio::select! {
            s = events.recv_async() => s.map_err(|e| anyhow::anyhow!("the event subscription ended: {e}"))?,
            _ = &mut ctrl_c => break,
        };
        let bytes = sample.payload().to_bytes();
        match decode::<Event>(&bytes) {
            // The raw payload, but only once it is known to be an event.
            Ok(_) if cli.json => println!("{}", String::from_utf8_lossy(&bytes)),
            Ok(event) => println!("{}", event_line(&event)),
            Err(e) => {
                eprintln!(
                    "navctl: skipping an unreadable event on {}: {e}",
                    sample.key_expr()
                );
                continue;
            }
        }
        seen += 1;
    }
    Ok(())
}

/// One event as a line: time, robot, task, kind and the kind's fields.
fn event_line(e: &Event) -> String {
    let details = match &e.kind {
        EventKind::Accepted { state } => format!("state={}", serde_json::to_value(state).unwrap_or_default()),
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
        EventKind::Balancing { state } => format!("state={state:?}"),
        EventKind::Paused { reason } => format!("reason={reason:?}"),
        EventKind::Failed { code, message } => format!("{code}: {message}"),
        EventKind::Started | EventKind::Resumed | EventKind::Done | EventKind::Cancelled => String::new(),
    };
    let kind = serde_json::to_value(&e.kind)
        .ok()
        .and_then(|v| v.get("kind").and_then(|k| k.as_str()).map(str::to_owned))
        .unwrap_or_default();
    format!("{:.3} {} {} {kind} {details}", e.time, e.robot, e.task)
        .trim_end()
        .to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gracenav_proto::{Progress, RobotId, TaskId, TaskState};

    fn status(task: &str, state: TaskState, error: Option<ProtoError>) -> TaskStatus {
        TaskStatus {
            task: TaskId::new(task).unwrap(),
            robot: RobotId::new("bb1").unwrap(),
            state,
            progress: Progress {
                policies_to_go: Some(3),
                time_to_go: Some(4.25),
                ..Progress::default()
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
            ],
        };
        let t = table(&list);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3, "{t}");
        assert!(lines[0].starts_with("TASK"));
        assert!(lines[1].contains("running") && lines[1].contains("4.2"), "{t}");
        assert!(lines[2].contains("robot_offline: bb1 silent"), "{t}");
        assert_eq!(table(&TaskList::default()), "no tasks\n");
    }

    #[test]
    fn refusals_say_what_to_do() {
        let r = Refused(ProtoError::new(ErrorCode::NotCovered, "goal (1, 1)"));
        assert!(r.to_string().contains("pick a point on the map's grid"));
        let r = Refused(ProtoError::new(
            ErrorCode::BadRequest,
            "patrols are not served yet",
        ));
        assert!(r.to_string().contains("navctl goal X Y"), "{r}");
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
