use std::sync::OnceLock;

use gracenav_proto::{decode, Executing, Optimality, PoseUpdate, SwitchId};

use super::*;
use crate::service::state::tests::planner_on;

fn planner() -> &'static Planner {
    static PLANNER: OnceLock<Planner> = OnceLock::new();
    PLANNER.get_or_init(|| planner_on("lab.yaml"))
}

fn robot() -> RobotId {
    RobotId::new("bb1").unwrap()
}

/// `t` on both clocks, as when the wall clock runs true.
fn at(t: f64) -> Now {
    Now { posix: t, mono: t }
}

/// The robot standing still where every test's goal is reachable from.
fn pose() -> PoseUpdate {
    PoseUpdate {
        time: 0.0,
        state: [0.5, 1.0, 0.0, 0.0],
        lean: [0.0, 0.0],
        executing: None,
    }
}

fn submit(start: &str) -> TaskSubmit {
    let json =
        format!(r#"{{"schema":2,"robot":"bb1","goal":{{"kind":"point","x":2.0,"y":2.0}},"start":{start}}}"#);
    decode(json.as_bytes()).unwrap()
}

fn route(submit: &TaskSubmit) -> Arc<Route> {
    Arc::new(planner().route(&submit.goal, Optimality::Fastest).unwrap())
}

/// A configuration whose pose timeout outlasts every test's clock, for
/// the tests that do not send a pose each time they move it.
fn patient() -> ServiceConfig {
    let mut config = ServiceConfig::default();
    config.limits.pose_timeout = 60.0;
    config
}

fn open(store: Store, config: &ServiceConfig) -> (Hub, Vec<Outgoing>) {
    Hub::open(store, config, at(100.0)).unwrap()
}

/// A hub on `store` that has seen the robot.
fn hub_with_robot(store: Store, config: &ServiceConfig) -> Hub {
    let (mut hub, _) = open(store, config);
    take(&mut hub, robot(), pose(), at(100.0));
    hub
}

/// A hub reopened on the store at `path` after one that ran a task and
/// queued another behind it.
fn restarted(path: &std::path::Path, config: &ServiceConfig) -> (Hub, Vec<Outgoing>) {
    {
        let mut hub = hub_with_robot(Store::open(path).unwrap(), config);
        accept(&mut hub, r#""now""#, 100.0);
        accept(&mut hub, r#""after_current""#, 100.0);
    }
    open(Store::open(path).unwrap(), config)
}

/// `pose` from `robot`, taken as navd takes it: a step that needs a
/// connector is run (here, at once) and checked back in ([`settle`]).
fn take(hub: &mut Hub, robot: RobotId, pose: PoseUpdate, now: Now) -> Vec<Outgoing> {
    let (out, slow) = hub.on_pose(robot, pose, planner(), now);
    settle(hub, out, slow, now)
}

/// `job` run here and handed back, as navd does on its pool.
fn run_job(hub: &mut Hub, job: Job, now: Now) -> (Vec<Outgoing>, Option<SlowPose>) {
    match job {
        Job::Start(job) => hub.launched(job.run(planner()), true, planner(), now),
        Job::Stop(job) => hub.stopped(job.run(planner()), true, planner(), now),
    }
}

/// The one job checked out, a start.
fn start_job(jobs: Vec<Job>) -> StartJob {
    match <[Job; 1]>::try_from(jobs) {
        Ok([Job::Start(job)]) => job,
        other => panic!("not one start: {other:?}"),
    }
}

/// `out`, with what the work a decision left off the lock decides, run
/// here at once as navd runs it on its pool: a pose's step that needs a
/// connector (`slow`), the starts checked out ([`Hub::take_jobs`]), and
/// whatever those leave off the lock in turn.
fn settle(hub: &mut Hub, mut out: Vec<Outgoing>, slow: Option<SlowPose>, now: Now) -> Vec<Outgoing> {
    let mut slow: Vec<SlowPose> = slow.into_iter().collect();
    loop {
        if let Some(s) = slow.pop() {
            let (more, again) = hub.checked_in(s.run(planner()), true, planner(), now);
            out.extend(more);
            slow.extend(again);
            continue;
        }
        let jobs = hub.take_jobs();
        if jobs.is_empty() {
            return out;
        }
        for job in jobs {
            let (more, again) = run_job(hub, job, now);
            out.extend(more);
            slow.extend(again);
        }
    }
}

fn accept(hub: &mut Hub, start: &str, now: f64) -> (TaskStatus, Vec<Outgoing>) {
    let s = submit(start);
    hub.submit(&s, route(&s), planner(), at(now)).unwrap()
}

fn states(hub: &Hub) -> Vec<(String, TaskState)> {
    let list = hub.status(&TaskStatusRequest::default(), planner()).unwrap();
    list.tasks
        .into_iter()
        .map(|t| (t.task.to_string(), t.state))
        .collect()
}

fn kinds(out: &[Outgoing]) -> Vec<(String, EventKind)> {
    out.iter()
        .filter_map(|m| match m {
            Outgoing::Event(e) => Some((e.task.to_string(), e.kind.clone())),
            _ => None,
        })
        .collect()
}

fn s(task: &str, state: TaskState) -> (String, TaskState) {
    (task.to_owned(), state)
}

#[test]
fn a_start_time_in_the_past_starts_now_and_says_so() {
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    for at in ["-5.0", "50.0", "100.0"] {
        let (status, _) = accept(&mut hub, &format!(r#"{{"at":{at}}}"#), 100.0);
        assert_eq!(status.state, TaskState::Running, "at {at}");
        assert_eq!(status.times.start_at, Some(100.0), "at {at}");
    }
    let (status, _) = accept(&mut hub, r#"{"at":150.0}"#, 100.0);
    assert_eq!(
        (status.state, status.times.start_at),
        (TaskState::Scheduled, Some(150.0))
    );
}

#[test]
fn queued_tasks_wait_their_turn_and_a_scheduled_one_takes_over_at_its_time() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    let (first, _) = accept(&mut hub, r#""now""#, 100.0);
    let (second, out) = accept(&mut hub, r#""after_current""#, 100.0);
    assert_eq!(
        kinds(&out),
        [("t2".into(), EventKind::Accepted { state: Queued })]
    );
    accept(&mut hub, r#"{"at":110.0}"#, 100.0);
    accept(&mut hub, r#""after_current""#, 100.0);
    assert_eq!(
        states(&hub),
        [
            s("t1", Running),
            s("t2", Queued),
            s("t3", Scheduled),
            s("t4", Queued)
        ]
    );
    assert_eq!(hub.next_start(at(100.0)), Some(110.0));

    let (status, out) = hub
        .cancel(&TaskCancel { task: first.task }, planner(), at(101.0))
        .unwrap();
    let out = settle(&mut hub, out, None, at(101.0));
    assert_eq!(status.state, Cancelled);
    let events = kinds(&out);
    assert!(
        events.contains(&("t1".into(), EventKind::Cancelled)),
        "{events:?}"
    );
    assert!(events.contains(&("t2".into(), EventKind::Started)), "{events:?}");
    assert!(
        !events
            .iter()
            .any(|(_, k)| matches!(k, EventKind::Accepted { .. })),
        "{events:?}"
    );
    assert_eq!(
        states(&hub),
        [
            s("t1", Cancelled),
            s("t2", Running),
            s("t3", Scheduled),
            s("t4", Queued)
        ]
    );

    assert!(hub.start_due(planner(), at(109.9)).is_empty(), "not yet");
    let out = hub.start_due(planner(), at(110.0));
    settle(&mut hub, out, None, at(110.0));
    assert_eq!(
        states(&hub),
        [
            s("t1", Cancelled),
            s("t2", Cancelled),
            s("t3", Running),
            s("t4", Queued)
        ]
    );
    assert_eq!(hub.next_start(at(110.0)), None);
    hub.cancel(&TaskCancel { task: second.task }, planner(), at(111.0))
        .unwrap();
    assert_eq!(
        states(&hub)[1],
        s("t2", Cancelled),
        "an ended task keeps its final state"
    );
}

#[test]
fn a_restart_pauses_running_tasks_until_route_and_poses_are_back() {
    use TaskState::*;
    let dir = tempfile::tempdir().unwrap();
    let (path, config) = (dir.path().join("navd.sqlite"), patient());
    let (mut hub, out) = restarted(&path, &config);
    assert!(
        matches!(kinds(&out)[..], [(ref t, EventKind::Paused { .. })] if t == "t1"),
        "{out:?}"
    );
    assert_eq!(states(&hub), [s("t1", Paused), s("t2", Queued)]);
    let unplanned = hub.unplanned();
    assert_eq!(unplanned.len(), 2);

    // The route alone is not enough: the robot has not been heard from.
    let (task, submit) = unplanned[0].clone();
    assert!(hub
        .rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(101.0))
        .is_empty());
    assert_eq!(states(&hub)[0], s("t1", Paused));
    let out = take(&mut hub, robot(), pose(), at(102.0));
    let events = kinds(&out);
    assert_eq!(events[0], ("t1".into(), EventKind::Resumed), "{events:?}");
    assert_eq!(states(&hub), [s("t1", Running), s("t2", Queued)]);

    let (next, _) = accept(&mut hub, r#""now""#, 103.0);
    assert_eq!(next.task.as_str(), "t3", "ids go on from the stored ones");
}

#[test]
fn a_task_started_now_replaces_a_paused_one_and_a_failed_rebuild_fails_the_task() {
    use TaskState::*;
    let dir = tempfile::tempdir().unwrap();
    let (path, config) = (dir.path().join("navd.sqlite"), patient());
    let (mut hub, _) = restarted(&path, &config);
    // Poses are back before the paused task's route.
    take(&mut hub, robot(), pose(), at(101.0));
    let (_, out) = accept(&mut hub, r#""now""#, 102.0);
    assert!(
        kinds(&out).contains(&("t1".into(), EventKind::Cancelled)),
        "{out:?}"
    );
    assert_eq!(
        states(&hub),
        [s("t1", Cancelled), s("t2", Queued), s("t3", Running)]
    );

    let lost = ProtoError::new(ErrorCode::InObstacle, "the map changed");
    let out = hub.rebuilt(&TaskId::new("t2").unwrap(), Err(lost), planner(), at(103.0));
    assert!(
        matches!(&kinds(&out)[..], [(t, EventKind::Failed { code: ErrorCode::InObstacle, .. })] if t == "t2"),
        "{out:?}"
    );
    let t2 = hub.status(
        &TaskStatusRequest {
            task: Some(TaskId::new("t2").unwrap()),
            robot: None,
        },
        planner(),
    );
    assert_eq!(
        t2.unwrap().tasks[0].error.as_ref().unwrap().code,
        ErrorCode::InObstacle
    );

    // And all of it is in the store.
    drop(hub);
    let (hub, _) = open(Store::open(&path).unwrap(), &config);
    assert_eq!(
        states(&hub),
        [s("t1", Cancelled), s("t2", Failed), s("t3", Paused)]
    );
}

#[test]
fn a_task_paused_by_a_map_put_resumes_from_its_moving_robot_through_a_connector() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    accept(&mut hub, r#""now""#, 100.0);
    hub.map_changed(at(100.1));
    assert_eq!(states(&hub), [s("t1", Paused)]);
    // Between funnels on the switches it had: in no start domain.
    let moving = PoseUpdate {
        state: [0.5, 1.0, 0.0, -0.37],
        executing: Some(Executing {
            switch: SwitchId(2),
            elapsed: 0.4,
        }),
        ..pose()
    };
    assert!(planner()
        .library
        .start_domains_containing(&moving.state)
        .is_empty());
    take(&mut hub, robot(), moving.clone(), at(100.2));
    let (task, submit) = hub.unplanned().remove(0);
    let out = hub.rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(100.3));
    let out = settle(&mut hub, out, None, at(100.3));
    assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
    let switch = out
        .iter()
        .find_map(|o| match o {
            Outgoing::Switch(order) => Some(order),
            _ => None,
        })
        .expect("a switch");
    assert!(
        matches!(switch.step, crate::supervisor::Step::Connector(_)),
        "{switch:?}"
    );
    assert_eq!(switch.when, crate::supervisor::StartWhen::Now);
    assert_eq!(states(&hub), [s("t1", Running)]);
}

#[test]
fn a_paused_task_waits_while_its_robot_ends_its_switches_where_no_connector_serves_it() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    accept(&mut hub, r#""now""#, 100.0);
    hub.map_changed(at(100.1));
    // Heading for the wall at 1.5 m/s, 1 m from it: nothing stops it in time.
    let fast = PoseUpdate {
        state: [0.5, 1.0, 0.0, -1.5],
        executing: Some(Executing {
            switch: SwitchId(2),
            elapsed: 0.4,
        }),
        ..pose()
    };
    take(&mut hub, robot(), fast.clone(), at(100.2));
    let (task, submit) = hub.unplanned().remove(0);
    let out = hub.rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(100.3));
    let out = settle(&mut hub, out, None, at(100.3));
    assert!(kinds(&out).is_empty(), "{out:?}");
    assert_eq!(states(&hub), [s("t1", Paused)]);
    let out = take(&mut hub, robot(), pose(), at(100.5));
    assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
    assert_eq!(states(&hub), [s("t1", Running)]);
}

#[test]
fn a_paused_task_fails_once_its_robot_holds_no_switch_where_nothing_leads_to_the_goal() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    accept(&mut hub, r#""now""#, 100.0);
    hub.map_changed(at(100.1));
    // Its switches over, heading for the wall faster than anything stops it.
    let stranded = PoseUpdate {
        state: [0.5, 1.0, 0.0, -1.5],
        ..pose()
    };
    take(&mut hub, robot(), stranded, at(100.2));
    let (task, submit) = hub.unplanned().remove(0);
    let out = hub.rebuilt(&task, Ok((*route(&submit)).clone()), planner(), at(100.3));
    let out = settle(&mut hub, out, None, at(100.3));
    assert!(
        matches!(
            &kinds(&out)[..],
            [(
                _,
                EventKind::Failed {
                    code: ErrorCode::NotCovered,
                    ..
                }
            )]
        ),
        "{out:?}"
    );
    assert_eq!(states(&hub), [s("t1", Failed)]);
}

#[test]
fn robots_beyond_max_robots_are_refused_until_idle_ones_are_forgotten_and_a_busy_one_never_is() {
    let mut config = patient();
    config.limits.max_robots = 2;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &config);
    accept(&mut hub, r#"{"at":10000.0}"#, 100.0); // bb1 holds a scheduled task
    let (bb2, bb3) = (RobotId::new("bb2").unwrap(), RobotId::new("bb3").unwrap());
    assert!(hub.admits(&bb2));
    take(&mut hub, bb2.clone(), pose(), at(100.0));
    // Full, and nobody idle long enough: the new robot is refused, the
    // known ones are still taken.
    hub.forget_idle(at(100.0 + FORGET_AFTER));
    assert!(!hub.admits(&bb3));
    assert!(hub.admits(&robot()) && hub.admits(&bb2));
    // bb2 has been silent past FORGET_AFTER with no task: the pose
    // check forgets it, bb1 (with its task) stays, and bb3 is taken.
    let later = 101.0 + FORGET_AFTER;
    hub.forget_idle(at(later));
    assert!(hub.admits(&bb3));
    take(&mut hub, bb3.clone(), pose(), at(later));
    let by = |r: &RobotId| TaskStatusRequest {
        task: None,
        robot: Some(r.clone()),
    };
    assert_eq!(
        hub.status(&by(&bb2), planner()).unwrap_err().code,
        ErrorCode::UnknownRobot
    );
    assert_eq!(hub.status(&by(&robot()), planner()).unwrap().tasks.len(), 1);
    hub.forget_idle(at(later + 10.0 * FORGET_AFTER));
    assert_eq!(hub.status(&by(&robot()), planner()).unwrap().tasks.len(), 1);
    assert!(hub.robots.contains_key(&robot()) && !hub.robots.contains_key(&bb3));
}

#[test]
fn waiting_tasks_are_bounded_and_status_knows_a_restored_robot() {
    let mut config = patient();
    config.limits.max_waiting_tasks = 1;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("navd.sqlite");
    {
        let mut hub = hub_with_robot(Store::open(&path).unwrap(), &config);
        accept(&mut hub, r#"{"at":200.0}"#, 100.0);
        let s = submit(r#"{"at":300.0}"#);
        let e = hub.submit(&s, route(&s), planner(), at(100.0)).unwrap_err();
        assert_eq!(e.code, ErrorCode::Busy, "{e}");
        accept(&mut hub, r#""now""#, 100.0);
    }
    let (hub, _) = open(Store::open(&path).unwrap(), &config);
    let by_robot = TaskStatusRequest {
        task: None,
        robot: Some(robot()),
    };
    assert_eq!(hub.status(&by_robot, planner()).unwrap().tasks.len(), 2);
    let e = hub.precheck(&submit(r#""now""#), at(100.0)).unwrap_err();
    assert_eq!(
        e.code,
        ErrorCode::UnknownRobot,
        "a submit still needs the robot's pose"
    );
}

#[test]
fn an_executor_gone_offline_pauses_its_task_until_its_token_and_a_pose_are_back() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &ServiceConfig::default());
    accept(&mut hub, r#""now""#, 100.0);
    let out = hub.executor_gone(&robot(), at(100.1));
    assert_eq!(
        kinds(&out),
        [(
            "t1".into(),
            EventKind::Paused {
                reason: "executor offline".into()
            }
        )]
    );
    assert_eq!(states(&hub), [s("t1", Paused)]);

    // Poses without the token resume nothing.
    assert!(kinds(&take(&mut hub, robot(), pose(), at(100.2))).is_empty());
    assert_eq!(states(&hub), [s("t1", Paused)]);
    let e = hub.precheck(&submit(r#""now""#), at(100.2)).unwrap_err();
    assert_eq!(e.code, ErrorCode::RobotOffline, "{e}");

    // The token back, with a pose since it went: at once.
    let out = hub.executor_back(&robot(), planner(), at(100.3));
    let out = settle(&mut hub, out, None, at(100.3));
    assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
    assert!(out.iter().any(|m| matches!(m, Outgoing::Switch(_))), "{out:?}");
    assert_eq!(states(&hub), [s("t1", Running)]);
    assert!(
        hub.executor_back(&robot(), planner(), at(100.35)).is_empty(),
        "once"
    );

    // The token back with only the old executor's poses: on the next.
    hub.executor_gone(&robot(), at(100.4));
    assert!(hub.executor_back(&robot(), planner(), at(100.45)).is_empty());
    assert_eq!(states(&hub), [s("t1", Paused)]);
    let out = take(&mut hub, robot(), pose(), at(100.5));
    assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
}

#[test]
fn a_silent_robot_is_told_to_balance_its_task_pauses_and_its_next_pose_resumes_it() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &ServiceConfig::default());
    accept(&mut hub, r#""now""#, 100.0);
    assert!(hub.pause_silent(at(100.5)).is_empty(), "0.5 s is still in time");
    let out = hub.pause_silent(at(100.6));
    assert_eq!(
        kinds(&out),
        [
            (
                "t1".into(),
                EventKind::Balancing {
                    state: pose().state,
                    why: None
                }
            ),
            (
                "t1".into(),
                EventKind::Paused {
                    reason: "no pose for 0.50 s".into()
                }
            ),
        ]
    );
    assert!(hub.pause_silent(at(100.7)).is_empty(), "paused once");
    let e = hub.precheck(&submit(r#""now""#), at(100.7)).unwrap_err();
    assert_eq!(e.code, ErrorCode::RobotOffline, "{e}");
    // A queued task waits for the robot rather than being refused.
    let (queued, _) = accept(&mut hub, r#""after_current""#, 100.7);
    assert_eq!(queued.state, Queued);

    let out = take(&mut hub, robot(), pose(), at(100.8));
    assert_eq!(kinds(&out)[0], ("t1".into(), EventKind::Resumed), "{out:?}");
    assert_eq!(states(&hub), [s("t1", Running), s("t2", Queued)]);
}

/// The wall clock steps (NTP) while a robot sends its poses: liveness
/// is measured on the monotonic clock, so neither a step forward
/// pauses its task nor a step back keeps a silent robot live.
/// The robot pushed off every start domain while it runs its task's
/// first switch.
fn pushed() -> PoseUpdate {
    PoseUpdate {
        time: 0.4,
        state: [0.5, 1.0, 0.0, -0.37],
        executing: Some(Executing {
            switch: SwitchId(1),
            elapsed: 0.4,
        }),
        ..pose()
    }
}

#[test]
fn a_pose_that_needs_a_connector_leaves_the_lock_and_comes_back_as_if_taken_at_once() {
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    accept(&mut hub, r#""now""#, 100.0);
    assert!(planner()
        .library
        .start_domains_containing(&pushed().state)
        .is_empty());
    // What the robot's step decides when it is run where it arrives.
    // Two candidates serve this push equally well: the same one must
    // win each time (connector ranking once followed a hash map's
    // order, and this failed).
    let mut at_once = hub.robots[&robot()].clone();
    let (expected, _) = at_once.on_pose(pushed(), planner(), 100.4);
    assert!(
        expected.iter().any(|o| matches!(o, Outgoing::Switch(order) if matches!(order.step, crate::supervisor::Step::Connector(_)))),
        "{expected:?}"
    );

    let (out, slow) = hub.on_pose(robot(), pushed(), planner(), at(100.4));
    assert!(out.is_empty(), "{out:?}");
    let slow = slow.expect("the re-capture needs a connector: checked out");
    // A pose meanwhile waits for the step; it still makes the robot live.
    let later = PoseUpdate {
        time: 0.41,
        ..pushed()
    };
    let (out, again) = hub.on_pose(robot(), later.clone(), planner(), at(100.41));
    assert!(out.is_empty() && again.is_none(), "{out:?}");
    assert!(hub.check_live(&robot(), at(100.41)).is_ok());

    let (out, again) = hub.checked_in(slow.run(planner()), true, planner(), at(100.42));
    assert_eq!(
        out[..expected.len()],
        expected[..],
        "the step's decisions, in order"
    );
    assert!(
        again.is_none(),
        "the connector holds the pose that waited: {out:?}"
    );
    // Then the pose that waited was taken, on the connector.
    assert_eq!(hub.robots[&robot()].last_pose.as_ref(), Some(&later));
    assert!(hub.checked_out.is_empty());
}

#[test]
fn a_step_run_off_the_lock_is_void_if_the_robot_changed_meanwhile_and_runs_again_on_it() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    accept(&mut hub, r#""now""#, 100.0);
    let (_, slow) = hub.on_pose(robot(), pushed(), planner(), at(100.4));
    let slow = slow.expect("checked out");
    // Cancelled while the connector is computed: the robot ends its task.
    let cancel = TaskCancel {
        task: TaskId::new("t1").unwrap(),
    };
    let (status, _) = hub.cancel(&cancel, planner(), at(100.41)).unwrap();
    assert_eq!(status.state, Cancelled);

    let (out, again) = hub.checked_in(slow.run(planner()), true, planner(), at(100.42));
    // The connector for the cancelled task is not sent: the pose ran
    // again on the robot as the cancel left it, which runs nothing.
    assert!(out.is_empty() && again.is_none(), "{out:?}");
    assert_eq!(states(&hub), [s("t1", Cancelled)]);
    assert!(hub.robots[&robot()].running_task().is_none());
    assert_eq!(hub.robots[&robot()].last_pose.as_ref(), Some(&pushed()));
}

/// `submit` prepared, started off the lock while `meanwhile` runs on the
/// hub, and accepted, as navd's loop does it.
fn submit_off_the_lock(
    hub: &mut Hub,
    submit: &TaskSubmit,
    now: f64,
    meanwhile: impl FnOnce(&mut Hub),
) -> (Result<TaskStatus, ProtoError>, Vec<Outgoing>) {
    let job = hub
        .prepare_start(submit, &route(submit), at(now))
        .unwrap()
        .expect("starts at once on a robot with a pose");
    let started = job.run(planner());
    meanwhile(hub);
    let (result, out, slow) = hub.submit_started(submit, started, false, planner(), at(now));
    assert!(slow.is_none());
    (result, out)
}

#[test]
fn a_task_started_off_the_lock_is_accepted_as_if_started_under_it_and_its_robots_poses_wait() {
    let s = submit(r#""now""#);
    let mut under = hub_with_robot(Store::in_memory().unwrap(), &patient());
    let (expected, expected_out) = under.submit(&s, route(&s), planner(), at(100.0)).unwrap();
    assert!(
        expected_out.iter().any(|o| matches!(o, Outgoing::Switch(_))),
        "{expected_out:?}"
    );

    let mut off = hub_with_robot(Store::in_memory().unwrap(), &patient());
    let later = PoseUpdate { time: 0.01, ..pose() };
    let (status, out) = submit_off_the_lock(&mut off, &s, 100.0, |hub| {
        let (out, slow) = hub.on_pose(robot(), later.clone(), planner(), at(100.0));
        assert!(
            out.is_empty() && slow.is_none(),
            "a pose waits while the start is computed"
        );
    });
    assert_eq!(status.unwrap(), expected);
    assert_eq!(out[..expected_out.len()], expected_out[..]);
    assert_eq!(
        off.robots[&robot()].last_pose.as_ref(),
        Some(&later),
        "then it is taken"
    );
    assert!(off.checked_out.is_empty());
    assert_eq!(states(&off), states(&under));
}

#[test]
fn a_start_off_the_lock_refuses_what_the_lock_would_and_a_change_meanwhile_makes_it_start_again() {
    use TaskState::*;
    // Heading for the wall faster than anything stops it: not covered.
    let stranded = PoseUpdate {
        state: [0.5, 1.0, 0.0, -1.5],
        ..pose()
    };
    let now = submit(r#""now""#);
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    take(&mut hub, robot(), stranded.clone(), at(100.0));
    let refused = hub.submit(&now, route(&now), planner(), at(100.0)).unwrap_err();
    assert_eq!(refused.code, ErrorCode::NotCovered);
    let (result, out) = submit_off_the_lock(&mut hub, &now, 100.0, |_| {});
    assert_eq!(result.unwrap_err(), refused);
    assert!(out.is_empty() && hub.checked_out.is_empty() && states(&hub).is_empty());

    // A task started under the lock while another's start is computed
    // voids that start: it is computed again, on the robot that runs
    // the other task, and replaces it.
    take(&mut hub, robot(), pose(), at(100.1));
    let (result, _) = submit_off_the_lock(&mut hub, &now, 100.2, |hub| {
        assert!(hub
            .prepare_start(&now, &route(&now), at(100.2))
            .unwrap()
            .is_none());
        hub.submit(&now, route(&now), planner(), at(100.2)).unwrap();
    });
    let status = result.unwrap();
    assert_eq!(status.state, Running);
    assert_eq!(hub.robots[&robot()].running_task(), Some(&status.task));
    assert_eq!(states(&hub), [s("t3", Cancelled), s("t2", Running)]);
}

#[test]
fn a_cancelled_task_whose_stop_needs_a_connector_ends_at_once_and_its_stop_follows_off_the_lock() {
    use TaskState::*;
    let switch_ids = |out: &[Outgoing]| -> Vec<u64> {
        out.iter()
            .filter_map(|o| match o {
                Outgoing::Switch(order) => Some(order.id.0),
                _ => None,
            })
            .collect()
    };
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    let (first, out) = accept(&mut hub, r#""now""#, 100.0);
    let first_switch = switch_ids(&out)[0];
    let running = PoseUpdate {
        time: 0.1,
        executing: Some(Executing {
            switch: SwitchId(first_switch),
            elapsed: 0.1,
        }),
        ..pose()
    };
    take(&mut hub, robot(), running.clone(), at(100.1));
    let (status, out) = hub
        .cancel(&TaskCancel { task: first.task }, planner(), at(100.2))
        .unwrap();
    assert_eq!(status.state, Cancelled);
    assert_eq!(kinds(&out), [("t1".into(), EventKind::Cancelled)]);
    assert!(
        switch_ids(&out).is_empty(),
        "a stop computed under the lock: {out:?}"
    );
    let mut jobs = hub.take_jobs();
    assert!(matches!(jobs[..], [Job::Stop(_)]), "{jobs:?}");
    let later = PoseUpdate {
        time: 0.11,
        ..running
    };
    let (out, slow) = hub.on_pose(robot(), later.clone(), planner(), at(100.25));
    assert!(
        out.is_empty() && slow.is_none(),
        "a pose waits while the stop is computed"
    );

    let (out, slow) = run_job(&mut hub, jobs.remove(0), at(100.3));
    assert!(slow.is_none());
    let stop = match &out[..] {
        [Outgoing::Switch(stop)] => stop,
        _ => panic!("one stop and nothing else: {out:?}"),
    };
    assert!(stop.id.0 > first_switch, "{stop:?}");
    assert_eq!(stop.when, crate::supervisor::StartWhen::Now);
    assert!(
        matches!(stop.step, crate::supervisor::Step::Connector(_)),
        "{stop:?}"
    );
    assert_eq!(
        hub.robots[&robot()].last_pose.as_ref(),
        Some(&later),
        "then it is taken"
    );
    assert!(hub.checked_out.is_empty() && hub.take_jobs().is_empty());
    // The next task's switches are numbered after the stop.
    let (_, out) = accept(&mut hub, r#""now""#, 100.4);
    let ids = switch_ids(&out);
    assert!(!ids.is_empty() && ids[0] > stop.id.0, "{ids:?} after {stop:?}");

    // With a task queued behind, the stop and the start are computed
    // under the lock: the cancel's reply finds the next task running.
    accept(&mut hub, r#""after_current""#, 100.5);
    let (_, out) = hub
        .cancel(
            &TaskCancel {
                task: TaskId::new("t2").unwrap(),
            },
            planner(),
            at(100.6),
        )
        .unwrap();
    assert!(hub.take_jobs().is_empty(), "{out:?}");
    assert_eq!(states(&hub)[2], s("t3", Running));
}

#[test]
fn a_waiting_task_whose_start_needs_a_connector_starts_off_the_lock_and_a_cancel_meanwhile_voids_it() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &patient());
    accept(&mut hub, r#""now""#, 100.0);
    accept(&mut hub, r#"{"at":101.0}"#, 100.0);
    // Its time come, it takes over from the robot at rest: its way into
    // the tree is a connector.
    let out = hub.start_due(planner(), at(101.0));
    assert!(out.is_empty(), "{out:?}");
    assert_eq!(states(&hub), [s("t1", Running), s("t2", Scheduled)]);
    let job = start_job(hub.take_jobs());
    assert_eq!(job.task().as_str(), "t2");
    let later = PoseUpdate { time: 0.01, ..pose() };
    let (out, slow) = hub.on_pose(robot(), later.clone(), planner(), at(101.1));
    assert!(
        out.is_empty() && slow.is_none(),
        "a pose waits while the start is computed"
    );

    let (out, slow) = hub.launched(job.run(planner()), true, planner(), at(101.2));
    assert!(slow.is_none());
    let events = kinds(&out);
    assert!(events.contains(&("t2".into(), EventKind::Started)), "{events:?}");
    assert!(
        events.contains(&("t1".into(), EventKind::Cancelled)),
        "{events:?}"
    );
    assert!(
        out.iter()
            .any(|o| matches!(o, Outgoing::Switch(order) if matches!(order.step, crate::supervisor::Step::Connector(_)))),
        "{out:?}"
    );
    assert_eq!(states(&hub), [s("t1", Cancelled), s("t2", Running)]);
    assert_eq!(
        hub.robots[&robot()].last_pose.as_ref(),
        Some(&later),
        "then it is taken"
    );
    assert!(hub.checked_out.is_empty() && hub.take_jobs().is_empty());

    // The next one's start is computed while it is cancelled: void.
    accept(&mut hub, r#"{"at":102.0}"#, 101.5);
    take(&mut hub, robot(), pose(), at(101.9));
    assert!(hub.start_due(planner(), at(102.0)).is_empty());
    let job = start_job(hub.take_jobs());
    hub.cancel(
        &TaskCancel {
            task: TaskId::new("t3").unwrap(),
        },
        planner(),
        at(102.1),
    )
    .unwrap();
    let (out, slow) = hub.launched(job.run(planner()), true, planner(), at(102.2));
    assert!(out.is_empty() && slow.is_none(), "{out:?}");
    assert_eq!(
        states(&hub),
        [s("t1", Cancelled), s("t2", Running), s("t3", Cancelled)]
    );
    assert_eq!(
        hub.robots[&robot()].running_task().map(TaskId::as_str),
        Some("t2")
    );
    assert!(hub.checked_out.is_empty() && hub.take_jobs().is_empty());
}

#[test]
fn a_step_of_the_wall_clock_neither_pauses_a_live_robot_nor_keeps_a_silent_one_live() {
    use TaskState::*;
    let mut hub = hub_with_robot(Store::in_memory().unwrap(), &ServiceConfig::default());
    accept(&mut hub, r#""now""#, 100.0);
    let stepped = |posix: f64, mono: f64| Now { posix, mono };
    // 0.2 s later the wall clock is 30 s ahead: the robot spoke 0.2 s ago.
    assert!(hub.pause_silent(stepped(130.2, 100.2)).is_empty());
    assert!(hub.precheck(&submit(r#""now""#), stepped(130.2, 100.2)).is_ok());
    take(&mut hub, robot(), pose(), stepped(130.3, 100.3));
    // Then 30 s back: 1 s of silence on the monotonic clock, though the
    // wall clock says the last pose is from the future.
    let out = hub.pause_silent(stepped(101.3, 101.3));
    assert_eq!(kinds(&out).len(), 2, "{out:?}");
    assert_eq!(states(&hub), [s("t1", Paused)]);
    let e = hub
        .precheck(&submit(r#""now""#), stepped(101.3, 101.3))
        .unwrap_err();
    assert_eq!(e.code, ErrorCode::RobotOffline, "{e}");
    assert!(e.message.contains("for 1.00 s"), "{e}");
}

#[test]
fn a_stalled_disk_holds_no_decision_and_the_change_is_stored_once_it_clears() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tasks.db");
    {
        let mut hub = hub_with_robot(Store::open(&path).unwrap(), &patient());
        let (task, _) = accept(&mut hub, r#""now""#, 100.0);
        let stall = hub.journal().stall();
        // The cancel is decided and answered while the disk holds still;
        // what announces it is stamped past what is written.
        let (status, out) = hub
            .cancel(&TaskCancel { task: task.task }, planner(), at(101.0))
            .unwrap();
        assert_eq!(status.state, TaskState::Cancelled);
        assert!(kinds(&out).iter().any(|(_, k)| *k == EventKind::Cancelled));
        // Its robot's messages wait for the cancel's write; another's do not.
        let stamp = hub.write_stamp(&robot());
        assert_eq!(stamp, hub.journal().issued());
        assert!(*hub.journal().written().borrow() < stamp);
        assert_eq!(hub.write_stamp(&RobotId::new("bb2").unwrap()), 0);
        drop(stall);
    }
    let (hub, _) = open(Store::open(&path).unwrap(), &patient());
    assert_eq!(states(&hub), vec![s("t1", TaskState::Cancelled)]);
}
