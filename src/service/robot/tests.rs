use super::*;
use crate::executor::{SimExecutor, SwitchPlan};
use crate::palette::tests::palette;
use crate::service::state::tests::planner_on;
use crate::sim::Ballbot;
use proto::{Loops, MovingGoal, Optimality};

use crate::cli::surveillance_patrol;
use crate::obstacle::{Obstacle, ObstacleShape, Obstacles, Overlay};

/// Hand what the robot decided to `sim` as navd would send it: its
/// switches, through their wire form, to the executor now; its events
/// returned.
fn deliver(
    out: &mut Vec<Outgoing>,
    sim: &mut SimExecutor<SwitchPlan>,
    planner: &Planner,
) -> impl Iterator<Item = Event> {
    let mut events = Vec::new();
    for o in out.drain(..) {
        match o {
            Outgoing::Switch(order) => {
                let payload = order.payload(planner).expect("the lab library is finite");
                let switch = proto::decode(&payload.to_vec()).expect("navd's switches decode");
                sim.executor.accept_switch(&switch, sim.time())
            }
            Outgoing::Event(e) => events.push(e),
        }
    }
    events.into_iter()
}

/// Run `robot` on the nonlinear model from `start` at rest, poses at
/// 100 Hz, until its task ends or `limit` seconds pass; every event and
/// the position state when it was published.
fn closed_loop(
    planner: &Planner,
    goal: &proto::Goal,
    start: [f64; 2],
    limit: f64,
) -> (Vec<(EventKind, [f64; 4])>, Vec<Leg>) {
    let route = Arc::new(planner.route(goal, Optimality::Fastest).unwrap());
    let model = palette().params.model;
    let mut sim: SimExecutor<SwitchPlan> = SimExecutor::new(
        palette().closed_loop(),
        Ballbot::upright(&model, &[start[0], start[1], 0.0, 0.0]),
    );
    let mut robot = Robot::new(RobotId::new("bb1").unwrap());
    let pose = sim.executor.pose(0.0, sim.state(), [0.0; 2]);
    robot.on_pose(pose, planner, 0.0);
    let task = TaskId::new("t1").unwrap();
    let (mut out, _) = robot.start(task, route, Leg::default(), planner, 0.0);
    let mut events = Vec::new();
    let mut moves = Vec::new();
    while sim.time() < limit {
        let state = sim.state();
        events.extend(deliver(&mut out, &mut sim, planner).map(|e| (e.kind, state)));
        if events.iter().any(|(k, _)| matches!(k, EventKind::Done)) {
            break;
        }
        sim.advance(0.01);
        let t = sim.time();
        let pose = sim.executor.pose(t, sim.state(), sim.robot.lean());
        out = robot.on_pose(pose, planner, t).0;
        moves.extend(robot.moved_on());
    }
    (events, moves)
}

/// A person on the lab's way from `start` to (2.5, 2.75), as a swept
/// obstacle: what the route is repaired for.
fn person_overlay(planner: &Planner, center: [f64; 2], generation: u64) -> Arc<Overlay> {
    let swept = Obstacles::new(
        &[Obstacle {
            label: "test/person".into(),
            shape: ObstacleShape::Circle { center, radius: 0.1 },
            velocity: [0.0; 2],
        }],
        2.0,
        generation,
    );
    Arc::new(Overlay::new(swept, &planner.library))
}

/// What a run among obstacles gave: its events, nominal junctions and
/// the footprint's least clearance to the person while present.
struct Run {
    events: Vec<EventKind>,
    junctions: Vec<crate::executor::Junction>,
    least_gap: f64,
}

/// Drive `robot` on the nonlinear model from rest at `start` to (2.5,
/// 2.75) on the lab, poses at 100 Hz, for at most 40 s; at each pose
/// `obstacles(t, robot, route)` may return a person's centre, or `None`
/// for gone, and the route is repaired when it changes, as navd does.
fn run_among(
    planner: &Planner,
    start: [f64; 2],
    mut person_at: impl FnMut(f64, &Robot, &Route) -> Option<[f64; 2]>,
) -> Run {
    let radius = planner.library.params.robot_radius;
    let model = palette().params.model;
    let goal = proto::Goal::Point { x: 2.5, y: 2.75 };
    let route = Arc::new(planner.route(&goal, Optimality::Fastest).unwrap());
    let mut sim: SimExecutor<SwitchPlan> = SimExecutor::new(
        palette().closed_loop(),
        Ballbot::upright(&model, &[start[0], start[1], 0.0, 0.0]),
    );
    let mut robot = Robot::new(RobotId::new("bb1").unwrap());
    robot.on_pose(sim.executor.pose(0.0, sim.state(), [0.0; 2]), planner, 0.0);
    let (mut out, _) = robot.start(
        TaskId::new("t1").unwrap(),
        route.clone(),
        Leg::default(),
        planner,
        0.0,
    );
    let mut run = Run {
        events: Vec::new(),
        junctions: Vec::new(),
        least_gap: f64::INFINITY,
    };
    let (mut person, mut generation): (Option<[f64; 2]>, u64) = (None, 0);
    while sim.time() < 40.0 {
        run.events
            .extend(deliver(&mut out, &mut sim, planner).map(|e| e.kind));
        if run.events.iter().any(|k| matches!(k, EventKind::Done)) {
            break;
        }
        sim.advance(0.01);
        let t = sim.time();
        run.junctions.extend(sim.executor.take_junctions());
        let pose = sim.executor.pose(t, sim.state(), sim.robot.lean());
        out = robot.on_pose(pose, planner, t).0;
        if let Some(c) = person {
            let s = sim.state();
            run.least_gap = run.least_gap.min((s[0] - c[0]).hypot(s[1] - c[1]) - 0.1 - radius);
        }
        let now = person_at(t, &robot, &route);
        if now != person {
            generation += 1;
            let overlay = match now {
                Some(c) => person_overlay(planner, c, generation),
                None => Arc::new(Overlay::new(
                    Obstacles::new(&[], 2.0, generation),
                    &planner.library,
                )),
            };
            let current = robot
                .running
                .as_ref()
                .map(|r| r.runner.route().clone())
                .unwrap_or(route.clone());
            let repaired = Arc::new(planner.repaired(&current, overlay));
            out.extend(robot.reroute(repaired, planner, t).0);
            person = now;
        }
    }
    run
}

fn assert_graceful(run: &Run, what: &str) {
    assert_eq!(
        run.events.last(),
        Some(&EventKind::Done),
        "{what}: {:?}",
        run.events
    );
    for j in run.junctions.iter().filter(|j| j.after) {
        assert!(j.acc_jump < 1e-6, "{what}: a nominal junction jumps {j:?}");
    }
    assert!(
        run.least_gap >= 0.0,
        "{what}: the footprint met the person: {:.3} m",
        run.least_gap
    );
    for k in &run.events {
        assert!(
            !matches!(k, EventKind::DomainExit { .. }),
            "{what}: {k:?} in {:?}",
            run.events
        );
    }
}

/// A person steps onto the way a robot is on, 1 s into its run, on a
/// seeded node of that way: the route is repaired, and the robot goes
/// around without cutting a policy short or touching the person.
#[test]
fn a_robot_goes_around_an_obstacle_that_steps_onto_its_way() {
    use rand::{Rng, SeedableRng};
    let planner = planner_on("lab.yaml");
    let mut rerouted = 0;
    for seed in 0..3u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let start = [0.5 + 0.25 * rng.random_range(0..3) as f64, 0.5];
        let (mut placed, mut tried) = (None, false);
        let run = run_among(&planner, start, |t, robot, route| {
            if !tried && t >= 1.0 {
                // On the way, past the running node and short of the
                // goal (a person within 0.57 m of it blocks the task:
                // it waits), a tenth, two tenths … nine tenths along
                // one of the nodes left.
                let r = robot.running.as_ref().unwrap();
                let step = r.runner.supervisor().current_step().unwrap();
                let s = robot.last_pose.as_ref().unwrap().state;
                let along = |n: u32, f: f64| {
                    let r = planner
                        .library
                        .reference(n, f * planner.library.policy(n).primitive.duration);
                    [r[0].pos, r[1].pos]
                };
                let far = |p: [f64; 2], q: [f64; 2], d: f64| (p[0] - q[0]).hypot(p[1] - q[1]) >= d;
                // Clear of the running step's end too, or its own D'
                // meets the person and it is cut short. A connector
                // (how a robot at rest starts) leads to a node not yet
                // started: the way left begins there.
                let tree = route.tree(r.runner.leg());
                let (end, left) = match step {
                    Step::Node(n) => (planner.library.end_state(*n), tree.path_from(*n)[1..].to_vec()),
                    Step::Connector(c) => (
                        c.end_state(),
                        c.successor.map_or_else(Vec::new, |n| tree.path_from(n)),
                    ),
                };
                let open: Vec<(u32, [f64; 2])> = left
                    .iter()
                    .flat_map(|&n| (1..10).map(move |k| (n, f64::from(k) / 10.0)))
                    .map(|(n, f)| (n, along(n, f)))
                    .filter(|&(_, p)| {
                        far(p, [2.5, 2.75], 0.75)
                            && far(p, [s[0], s[1]], 0.6)
                            && far(p, [end[0], end[1]], 0.6)
                    })
                    .collect();
                tried = true;
                if open.is_empty() {
                    // A short way (a bend start, then the stop into the
                    // goal) leaves no such point: nobody steps on it.
                    eprintln!("seed {seed}: start {start:?}, no room on the way for a person");
                } else {
                    let (node, at) = open[rng.random_range(0..open.len())];
                    placed = Some(at);
                    eprintln!("seed {seed}: start {start:?}, person at {at:?} (node {node})");
                }
            }
            placed
        });
        assert_graceful(&run, &format!("seed {seed}"));
        rerouted += usize::from(run.events.iter().any(|k| {
                matches!(k, EventKind::Rerouted { obstacles, .. } if obstacles == &["test/person".to_owned()])
            }));
        for k in &run.events {
            assert!(
                !matches!(k, EventKind::Balancing { .. } | EventKind::Blocked { .. }),
                "seed {seed}: {k:?} in {:?}",
                run.events
            );
        }
    }
    assert!(
        rerouted >= 2,
        "most seeds put the person on the way: {rerouted} of 3 re-routed"
    );
}

/// A person stands on the goal: the robot is stopped (`blocked`) and
/// waits; when the person leaves it goes on by itself (`rerouted`) and
/// arrives.
#[test]
fn a_robot_waits_for_a_person_on_its_goal_and_goes_on_when_they_leave() {
    let planner = planner_on("lab.yaml");
    let run = run_among(&planner, [0.75, 0.5], |t, _, _| {
        (1.0..8.0).contains(&t).then_some([2.5, 2.75])
    });
    assert_graceful(&run, "goal blocked from 1 s to 8 s");
    let kinds: Vec<&EventKind> = run
        .events
        .iter()
        .filter(|k| matches!(k, EventKind::Blocked { .. } | EventKind::Rerouted { .. }))
        .collect();
    assert!(
        matches!(kinds[..], [EventKind::Blocked { obstacles }, EventKind::Rerouted { .. }] if obstacles == &["test/person".to_owned()]),
        "{:?}",
        run.events
    );
}

#[test]
fn a_patrol_passes_its_goals_in_order_at_speed_loop_after_loop_then_rests() {
    let planner = planner_on("lab_patrol.yaml");
    let patrol = surveillance_patrol(Loops::Count(2));
    let proto::Goal::Patrol { goals, .. } = &patrol else {
        unreachable!("the surveillance goal is a patrol")
    };
    let (events, moves) = closed_loop(&planner, &patrol, [0.75, 0.75], 60.0);
    let reached: Vec<(u32, u32)> = events
        .iter()
        .filter_map(|(k, _)| match k {
            EventKind::GoalReached {
                goal_index,
                loop_index,
            } => Some((*goal_index, *loop_index)),
            _ => None,
        })
        .collect();
    let want: Vec<(u32, u32)> = (0..2).flat_map(|l| (0..4).map(move |g| (g, l))).collect();
    assert_eq!(reached, want, "events: {events:?}");
    // The registry records progress from the legs the robot moved on to:
    // after each goal reached, the next, then the rest after the last.
    let moved: Vec<(u32, u32)> = moves
        .iter()
        .filter(|l| !l.resting)
        .map(|l| (l.goal_index, l.loop_index))
        .collect();
    assert_eq!(moved, want[1..], "moved on to {moves:?}");
    assert!(moves.last().is_some_and(|l| l.resting), "{moves:?}");
    for (kind, s) in &events {
        if let EventKind::GoalReached { goal_index, .. } = kind {
            let g = &goals[*goal_index as usize];
            let (dp, dv) = ((s[0] - g.x).hypot(s[1] - g.y), (s[2] - g.vx).hypot(s[3] - g.vy));
            assert!(
                dp < 0.1 && dv < 0.1,
                "goal {goal_index} passed {dp:.3} m, {dv:.3} m/s off"
            );
        }
        assert!(
            !matches!(kind, EventKind::DomainExit { .. } | EventKind::Balancing { .. }),
            "{kind:?} at {s:?}"
        );
    }
    let loops_done = events
        .iter()
        .filter(|(k, _)| matches!(k, EventKind::LoopDone { .. }))
        .count();
    assert_eq!(loops_done, 2);
    let (last, s) = events.last().unwrap();
    assert_eq!(*last, EventKind::Done);
    assert!(s[2].hypot(s[3]) < 0.05, "not at rest when done: {s:?}");
}

#[test]
fn a_patrol_that_cannot_lead_on_is_refused_before_it_starts() {
    let planner = planner_on("lab_patrol.yaml");
    // The second goal is on the d grid, the first between its points:
    // every policy keeps to its lattice coset, so none leads from one to
    // the other, although each can be reached on its own.
    let goal = proto::Goal::Patrol {
        goals: vec![
            MovingGoal {
                x: 2.25,
                y: 0.75,
                vx: 0.5,
                vy: 0.0,
            },
            MovingGoal {
                x: 1.0,
                y: 2.5,
                vx: -0.5,
                vy: 0.0,
            },
        ],
        loops: Loops::Count(1),
    };
    let err = planner.route(&goal, Optimality::Fastest).unwrap_err();
    assert_eq!(err.code, proto::ErrorCode::Unreachable, "{err:?}");
    assert!(
        err.message.contains("goal 1 cannot be reached from goal 0"),
        "{}",
        err.message
    );
}

/// A robot given a new goal while it moves, from a seeded pair on the
/// lab: driven toward `a`, then at `at` s a task to `b` replaces the
/// first as the hub would start it (checked, then started). The check,
/// and the second task's events and junctions until it ends.
fn preempted(
    planner: &Planner,
    start: [f64; 2],
    [a, b]: [[f64; 2]; 2],
    at: f64,
) -> (Result<(), proto::ProtoError>, Run) {
    let route = |g: [f64; 2]| {
        let goal = proto::Goal::Point { x: g[0], y: g[1] };
        Arc::new(planner.route(&goal, Optimality::Fastest).unwrap())
    };
    let model = palette().params.model;
    let mut sim: SimExecutor<SwitchPlan> = SimExecutor::new(
        palette().closed_loop(),
        Ballbot::upright(&model, &[start[0], start[1], 0.0, 0.0]),
    );
    let mut robot = Robot::new(RobotId::new("bb1").unwrap());
    robot.on_pose(sim.executor.pose(0.0, sim.state(), [0.0; 2]), planner, 0.0);
    let first = TaskId::new("t1").unwrap();
    let (mut out, _) = robot.start(first, route(a), Leg::default(), planner, 0.0);
    let second = TaskId::new("t2").unwrap();
    let mut run = Run {
        events: Vec::new(),
        junctions: Vec::new(),
        least_gap: f64::INFINITY,
    };
    let mut check = None;
    while sim.time() < 40.0 {
        let events = deliver(&mut out, &mut sim, planner);
        run.events
            .extend(events.filter(|e| e.task == second).map(|e| e.kind));
        if run.events.iter().any(|k| matches!(k, EventKind::Done)) {
            break;
        }
        sim.advance(0.01);
        let t = sim.time();
        let junctions = sim.executor.take_junctions();
        if check.is_some() {
            run.junctions.extend(junctions);
        }
        let pose = sim.executor.pose(t, sim.state(), sim.robot.lean());
        out = robot.on_pose(pose, planner, t).0;
        if check.is_none() && t >= at {
            let b = route(b);
            let checked = robot.check_start(&b, Leg::default(), planner, None);
            if checked.is_err() {
                return (checked, run);
            }
            check = Some(checked);
            out.extend(robot.start(second.clone(), b, Leg::default(), planner, t).0);
        }
    }
    (check.unwrap_or(Ok(())), run)
}

/// Seeded (start, goal) pairs on the lab, and a second seeded goal sent
/// while the robot moves, 1–3.5 s in: every new goal is taken (before,
/// about one in seven was refused as `not_covered`, the moving state in
/// no start domain and no connector fitting), and the robot gets there
/// without a domain exit, its hand-over into the new tree at t_f where
/// the references meet.
#[test]
fn a_new_goal_sent_while_the_robot_moves_is_taken_and_reached_gracefully() {
    use crate::map::standable::{self, Standable};
    let planner = planner_on("lab.yaml");
    let radius = planner.library.params.robot_radius;
    let standable = Standable::new(&planner.map, radius, standable::MARGIN);
    let seed = 7;
    let pairs = standable.sample_pairs(&planner.map, 12, seed);
    let mut took_over = 0;
    for (k, &(start, a)) in pairs.iter().enumerate() {
        let b = pairs[(k + 1) % pairs.len()].1;
        let at = 1.0 + 0.5 * (k % 6) as f64;
        let what = format!("seed {seed} pair {k}: {start:?} -> {a:?}, then {b:?} at {at} s");
        let (check, run) = preempted(&planner, start, [a, b], at);
        if let Err(e) = check {
            panic!("{what}: refused: {} {}", e.code, e.message);
        }
        assert_graceful(&run, &what);
        let starts = run
            .events
            .iter()
            .filter(|k| matches!(k, EventKind::Started))
            .count();
        assert_eq!(starts, 1, "{what}: {:?}", run.events);
        // The first junction is the hand-over from the step taken over.
        if run.junctions.first().is_some_and(|j| j.after) {
            took_over += 1;
        }
    }
    eprintln!("{took_over} of {} new goals taken over at t_f", pairs.len());
    assert!(took_over > 0, "no new goal handed over at t_f");
}
