//! What `navctl watch` knows of the task it follows, and the progress line
//! that shows it: seeded from the task's status, then moved on by its
//! events. Pure: the caller passes the clock.

use std::time::Instant;

use gracenav_proto::{Event, EventKind, ProtoError, RobotId, TaskId, TaskState, TaskStatus};

use crate::commands::state_text;

/// Width of the bar between its brackets, in characters.
const BAR: usize = 16;

/// The followed task as far as its status and events tell.
#[derive(Debug, Clone)]
pub struct Tracker {
    /// The task.
    pub task: TaskId,
    robot: RobotId,
    state: TaskState,
    goal_index: u32,
    loop_index: u32,
    policies_to_go: Option<u32>,
    /// The latest time to go (s) and when it was learnt: the line counts it
    /// down in between.
    time_to_go: Option<(f64, Instant)>,
    /// The longest time to go seen on this leg (s): the bar's empty end.
    leg_time: f64,
    /// What the robot does besides following the tree (balancing, paused …).
    note: Option<String>,
    /// `goal_index` was just reached: the next leg's first switch heads for
    /// the one after it.
    reached: bool,
    error: Option<ProtoError>,
}

impl Tracker {
    /// Start from a status navd sent at `now`.
    pub fn new(status: &TaskStatus, now: Instant) -> Tracker {
        let p = &status.progress;
        Tracker {
            task: status.task.clone(),
            robot: status.robot.clone(),
            state: status.state,
            goal_index: p.goal_index,
            loop_index: p.loop_index,
            policies_to_go: p.policies_to_go,
            time_to_go: p.time_to_go.map(|t| (t, now)),
            leg_time: p.time_to_go.unwrap_or(0.0),
            note: None,
            reached: false,
            error: status.error.clone(),
        }
    }

    /// The task's state.
    pub fn state(&self) -> TaskState {
        self.state
    }

    /// Why the task failed, if it did.
    pub fn error(&self) -> Option<&ProtoError> {
        self.error.as_ref()
    }

    /// Take in one of the task's events, received at `now`.
    pub fn apply(&mut self, event: &Event, now: Instant) {
        match &event.kind {
            EventKind::Accepted { state } => self.state = *state,
            EventKind::Started | EventKind::Resumed => {
                self.state = TaskState::Running;
                self.note = None;
            }
            EventKind::Switch {
                policies_to_go,
                time_to_go,
                ..
            } => {
                self.next_goal();
                self.policies_to_go = Some(*policies_to_go);
                self.set_time_to_go(*time_to_go, now);
                self.note = None;
            }
            EventKind::Recaptured { time_to_go, .. } => {
                self.next_goal();
                self.set_time_to_go(*time_to_go, now);
                self.note = Some("re-captured".to_owned());
            }
            EventKind::Rerouted { time_to_go, .. } => {
                self.next_goal();
                self.set_time_to_go(*time_to_go, now);
                self.note = Some("re-routed around obstacles".to_owned());
            }
            EventKind::Blocked { .. } => self.note = Some("blocked by obstacles, waiting".to_owned()),
            EventKind::DomainExit { .. } => self.note = Some("left its funnel".to_owned()),
            EventKind::Balancing { .. } => self.note = Some("balancing".to_owned()),
            EventKind::GoalReached {
                goal_index,
                loop_index,
            } => {
                self.end_leg(format!("goal {goal_index} reached"));
                self.goal_index = *goal_index;
                self.loop_index = *loop_index;
                self.reached = true;
            }
            EventKind::LoopDone { loop_index } => {
                self.end_leg(format!("loop {loop_index} done"));
                self.goal_index = 0;
                self.loop_index = loop_index + 1;
                self.reached = false;
            }
            EventKind::Paused { reason } => {
                self.state = TaskState::Paused;
                self.note = Some(reason.clone());
            }
            EventKind::Done => self.end(TaskState::Done),
            EventKind::Cancelled => self.end(TaskState::Cancelled),
            EventKind::Failed { code, message } => {
                self.end(TaskState::Failed);
                self.error = Some(ProtoError::new(*code, message.clone()));
            }
        }
    }

    fn set_time_to_go(&mut self, t: f64, now: Instant) {
        self.time_to_go = Some((t, now));
        self.leg_time = self.leg_time.max(t);
    }

    /// A goal was passed (`note` says which): the next leg's times come
    /// with its first switch.
    fn end_leg(&mut self, note: String) {
        self.policies_to_go = None;
        self.time_to_go = None;
        self.leg_time = 0.0;
        self.note = Some(note);
    }

    /// A policy went out: if a goal was just reached, it heads for the next.
    fn next_goal(&mut self) {
        if std::mem::take(&mut self.reached) {
            self.goal_index += 1;
        }
    }

    fn end(&mut self, state: TaskState) {
        self.state = state;
        self.policies_to_go = None;
        self.time_to_go = None;
        self.note = None;
    }

    /// Time to go at `now` (s): the latest value counted down while the
    /// robot runs.
    fn time_to_go_at(&self, now: Instant) -> Option<f64> {
        let (t, learnt) = self.time_to_go?;
        let running = self.state == TaskState::Running && self.note.is_none();
        let elapsed = if running {
            now.saturating_duration_since(learnt).as_secs_f64()
        } else {
            0.0
        };
        Some((t - elapsed).max(0.0))
    }

    /// The progress line at `now`, e.g.
    /// `t3 bb1 running  [#######.........]  42%  goal 0 loop 0  5 policies  3.1 s to go`.
    pub fn line(&self, now: Instant) -> String {
        let mut parts = vec![format!("{} {} {}", self.task, self.robot, state_text(self.state))];
        let to_go = self.time_to_go_at(now);
        if let Some(t) = to_go.filter(|_| self.leg_time > 0.0) {
            let done = (1.0 - t / self.leg_time).clamp(0.0, 1.0);
            parts.push(format!("{} {:>3.0}%", bar(done), done * 100.0));
        }
        if !self.state.is_final() {
            parts.push(format!("goal {} loop {}", self.goal_index, self.loop_index));
        }
        if let Some(n) = self.policies_to_go {
            parts.push(format!("{n} policies"));
        }
        if let Some(t) = to_go {
            parts.push(format!("{t:.1} s to go"));
        }
        if let Some(note) = &self.note {
            parts.push(format!("({note})"));
        }
        parts.join("  ")
    }
}

/// `[####....]` filled to `done` (0 to 1).
fn bar(done: f64) -> String {
    let filled = ((done * BAR as f64).round() as usize).min(BAR);
    format!("[{}{}]", "#".repeat(filled), ".".repeat(BAR - filled))
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use gracenav_proto::{ErrorCode, Progress, SwitchId, TaskTimes};

    fn status(state: TaskState) -> TaskStatus {
        TaskStatus {
            task: TaskId::new("t3").unwrap(),
            robot: RobotId::new("bb1").unwrap(),
            state,
            progress: Progress::default(),
            times: TaskTimes::default(),
            error: None,
        }
    }

    fn event(kind: EventKind) -> Event {
        Event {
            robot: RobotId::new("bb1").unwrap(),
            task: TaskId::new("t3").unwrap(),
            time: 0.0,
            kind,
        }
    }

    fn switch(policies_to_go: u32, time_to_go: f64) -> Event {
        event(EventKind::Switch {
            switch: SwitchId(1),
            policy: "cruise_1".into(),
            policies_to_go,
            time_to_go,
        })
    }

    #[test]
    fn switches_fill_the_bar_and_the_clock_counts_down() {
        let t0 = Instant::now();
        let mut tr = Tracker::new(&status(TaskState::Scheduled), t0);
        assert_eq!(tr.line(t0), "t3 bb1 scheduled  goal 0 loop 0");
        tr.apply(&event(EventKind::Started), t0);
        tr.apply(&switch(8, 8.0), t0);
        assert!(tr.line(t0).contains("[................]   0%"), "{}", tr.line(t0));
        let later = t0 + Duration::from_secs(2);
        tr.apply(&switch(4, 4.0), later);
        assert_eq!(
            tr.line(later),
            "t3 bb1 running  [########........]  50%  goal 0 loop 0  4 policies  4.0 s to go"
        );
        let line = tr.line(later + Duration::from_secs(1));
        assert!(line.contains("3.0 s to go"), "{line}");
    }

    #[test]
    fn goals_and_loops_move_on_and_notes_show() {
        let t0 = Instant::now();
        let mut tr = Tracker::new(&status(TaskState::Running), t0);
        tr.apply(&switch(3, 2.0), t0);
        tr.apply(
            &event(EventKind::Balancing {
                state: [0.0; 4],
                why: None,
            }),
            t0,
        );
        assert!(tr.line(t0).ends_with("(balancing)"), "{}", tr.line(t0));
        tr.apply(
            &event(EventKind::GoalReached {
                goal_index: 1,
                loop_index: 0,
            }),
            t0,
        );
        assert_eq!(tr.line(t0), "t3 bb1 running  goal 1 loop 0  (goal 1 reached)");
        tr.apply(&switch(5, 6.0), t0);
        assert!(
            tr.line(t0).contains("goal 2 loop 0  5 policies"),
            "{}",
            tr.line(t0)
        );
        tr.apply(
            &event(EventKind::GoalReached {
                goal_index: 2,
                loop_index: 0,
            }),
            t0,
        );
        tr.apply(&event(EventKind::LoopDone { loop_index: 0 }), t0);
        assert_eq!(tr.line(t0), "t3 bb1 running  goal 0 loop 1  (loop 0 done)");
        tr.apply(&switch(5, 6.0), t0);
        assert!(
            tr.line(t0).contains("goal 0 loop 1  5 policies"),
            "{}",
            tr.line(t0)
        );
        tr.apply(
            &event(EventKind::Paused {
                reason: "executor offline".into(),
            }),
            t0,
        );
        assert!(tr.line(t0).contains("paused") && tr.line(t0).ends_with("(executor offline)"));
        tr.apply(
            &event(EventKind::Failed {
                code: ErrorCode::RobotOffline,
                message: "bb1 silent".into(),
            }),
            t0,
        );
        assert_eq!(tr.state(), TaskState::Failed);
        assert_eq!(tr.error().map(|e| e.code), Some(ErrorCode::RobotOffline));
        assert_eq!(tr.line(t0), "t3 bb1 failed");
    }
}
