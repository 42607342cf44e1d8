use gracenav_proto::{
    encode, Executing, Feedback, Funnel, MapFile, MapName, Obstacle, ObstacleId, Radii, Reference,
    ReferencePoint, SwitchStart, TaskId,
};

use super::*;

const MS: u64 = 1_000_000;

fn view() -> View {
    View::new(Keys::new("site/gn").unwrap(), 0.25, 25_000_000)
}

/// 2 s along +x from (1, 1), sampled every second; D' narrows from 0.3 m
/// to 0.1 m.
fn switch(id: u64) -> PolicySwitch {
    let sample = |t: f64| ReferencePoint {
        t,
        x: gracenav_proto::AxisReference {
            pos: 0.5 * t,
            vel: 0.5,
            ..Default::default()
        },
        y: gracenav_proto::AxisReference::default(),
    };
    PolicySwitch {
        robot: RobotId::new("bb1").unwrap(),
        switch: SwitchId(id),
        task: TaskId::new("t1").unwrap(),
        policy: "cruise_e".into(),
        start: SwitchStart::Now,
        origin: [1.0, 1.0],
        duration: 2.0,
        reference: Reference {
            period: 1.0,
            samples: [0.0, 1.0, 2.0].map(sample).to_vec(),
        },
        feedback: Feedback {
            gains: [-1.0, -2.0, -3.0, -4.0],
            period: 0.002,
        },
        funnel: Funnel {
            start: Radii { pos: 0.1, vel: 0.1 },
            goal_ratio: 0.5,
            outer: [(0.0, 0.3), (2.0, 0.1)]
                .map(|(t, pos)| TubeSample { t, pos, vel: 0.2 })
                .to_vec(),
        },
    }
}

fn pose(x: f64, executing: Option<(u64, f64)>) -> Vec<u8> {
    encode(&PoseUpdate {
        time: 0.0,
        state: [x, 1.0, 0.5, 0.0],
        lean: [0.0, 0.0],
        executing: executing.map(|(switch, elapsed)| Executing {
            switch: SwitchId(switch),
            elapsed,
        }),
    })
    .unwrap()
}

fn scene(frame: &Frame) -> &SceneUpdate {
    match &frame.message {
        Message::Scene(s) => s,
        other => panic!("{}: not a scene update: {other:?}", frame.topic),
    }
}

fn centre_of(line: &LinePrimitive) -> [f64; 2] {
    let n = line.points.len() as f64;
    let sum = line
        .points
        .iter()
        .fold([0.0, 0.0], |s, p| [s[0] + p.x, s[1] + p.y]);
    [sum[0] / n, sum[1] / n]
}

fn radius_of(line: &LinePrimitive) -> f64 {
    let c = centre_of(line);
    let p = &line.points[0];
    (p.x - c[0]).hypot(p.y - c[1])
}

#[test]
fn a_robot_is_drawn_where_its_pose_says_with_its_funnel_now_at_the_policys_time() {
    let mut v = view();
    let frames = v.observe("site/gn/robot/bb1/pose", 1000 * MS, &pose(1.0, None));
    let topics: Vec<&str> = frames.iter().map(|f| f.topic.as_str()).collect();
    assert_eq!(topics, ["site/gn/view/robots", "site/gn/view/robot/bb1/pose"]);
    let robots = scene(&frames[0]);
    let footprint = &robots.entities[0];
    assert_eq!(
        (footprint.id.as_str(), footprint.frame_id.as_str()),
        ("bb1", FRAME)
    );
    let disc = footprint.cylinders[0];
    assert_eq!(disc.size.unwrap().x, 0.5, "the footprint's diameter");
    assert_eq!(disc.pose.unwrap().position.unwrap().x, 1.0);
    assert_eq!(robots.deletions[0].id, "bb1/funnel", "no policy runs: no funnel");
    let Message::Pose(p) = &frames[1].message else {
        panic!("{frames:?}")
    };
    assert_eq!(p.pose.unwrap().position.unwrap().y, 1.0);

    let policies = v.observe(
        "site/gn/robot/bb1/switch",
        1010 * MS,
        &encode(&switch(7)).unwrap(),
    );
    assert_eq!(policies.len(), 1);
    let policy = &scene(&policies[0]).entities[0];
    assert_eq!(policy.id, "bb1/policy");
    let path = &policy.lines[0];
    let (first, last) = (path.points[0], path.points[path.points.len() - 1]);
    assert_eq!(
        [first.x, first.y, last.x, last.y],
        [1.0, 1.0, 2.0, 1.0],
        "σ from the origin"
    );
    assert_eq!(policy.lines.len(), 10, "the path and D' every 0.25 s of 2 s");
    assert!((radius_of(&policy.lines[1]) - 0.3).abs() < 1e-9, "D'(0)");
    assert!(
        (radius_of(&policy.lines[5]) - 0.2).abs() < 1e-9,
        "D'(1), between the tube's samples"
    );
    assert!((radius_of(&policy.lines[9]) - 0.1).abs() < 1e-9, "D'(t_f)");

    // Half way through the switch: σ(1) = (1.5, 1), D'(1) of radius 0.2.
    let frames = v.observe("site/gn/robot/bb1/pose", 1100 * MS, &pose(1.5, Some((7, 1.0))));
    let funnel = &scene(&frames[0]).entities[1];
    assert_eq!(funnel.id, "bb1/funnel");
    let disc = funnel.cylinders[0];
    let c = disc.pose.unwrap().position.unwrap();
    assert!((c.x - 1.5).abs() < 1e-9 && (c.y - 1.0).abs() < 1e-9, "{c:?}");
    assert!(
        (disc.size.unwrap().x - 0.4).abs() < 1e-9,
        "D'(1) is 0.2 m across each way"
    );

    // A pose for a switch the view has not seen draws no funnel.
    let frames = v.observe("site/gn/robot/bb1/pose", 1200 * MS, &pose(1.6, Some((8, 0.1))));
    assert_eq!(scene(&frames[0]).deletions[0].id, "bb1/funnel");
}

#[test]
fn a_robots_frames_come_at_most_at_the_view_rate_and_bad_payloads_make_none() {
    let mut v = view();
    let mut drawn = 0;
    // One second of poses at 100 Hz.
    for k in 0..100u64 {
        drawn += usize::from(
            !v.observe("site/gn/robot/bb1/pose", k * 10 * MS, &pose(1.0, None))
                .is_empty(),
        );
    }
    assert_eq!(drawn as u64, ROBOT_RATE_HZ);
    for (key, payload) in [
        ("site/gn/robot/bb1/pose", &b"{"[..]),
        ("site/gn/robot/bb1/switch", b"{\"schema\": 2}"),
        ("site/gn/map/get", b"[]"),
        ("site/gn/obstacles/lidar", b"null"),
        ("site/gn/task/submit", b"{}"),
        ("other/robot/bb1/pose", &pose(1.0, None)),
    ] {
        assert!(v.observe(key, 5_000 * MS, payload).is_empty(), "{key}");
    }
}

#[test]
fn the_map_is_a_grid_of_free_and_non_free_cells_and_a_site_is_shown_coarser() {
    let text = std::fs::read_to_string("maps/lab.yaml").unwrap();
    let reply = Reply::Ok(MapData {
        version: "v".into(),
        map: MapFile::shapes(MapName::new("lab").unwrap(), text),
    });
    let mut v = view();
    let frames = v.observe("site/gn/map/get", 1, &encode(&reply).unwrap());
    let Message::Grid(grid) = &frames[0].message else {
        panic!("{frames:?}")
    };
    assert_eq!(frames[0].topic, "site/gn/view/map");
    assert_eq!(
        v.map_frame(),
        Some(&frames[0]),
        "kept for a viewer that joins late"
    );
    let cell = grid.cell_size.unwrap();
    let value = |x: f64, y: f64| {
        let (i, j) = ((x / cell.x) as usize, (y / cell.y) as usize);
        grid.data[j * grid.row_stride as usize + i]
    };
    assert_eq!(value(0.5, 0.5), 0, "free floor");
    assert_eq!(value(1.25, 2.25), 100, "the box");
    assert_eq!(value(2.75, 1.25), 100, "the disc");
    let rows = grid.data.len() / grid.row_stride as usize;
    assert_eq!(grid.data.len(), rows * grid.column_count as usize);
    assert!(
        f64::from(grid.column_count) * cell.x >= 3.5 && rows as f64 * cell.y >= 3.5,
        "covers the bounds"
    );

    let site = Map::synthetic(100.0, 40, 1);
    let grid = grid_of(&site, Timestamp::new(0, 0));
    assert!(grid.data.len() <= MAX_GRID_CELLS, "{} cells", grid.data.len());
    assert!(
        grid.data.len() > MAX_GRID_CELLS / 4,
        "not coarser than it needs: {}",
        grid.data.len()
    );
    assert!(grid.data.contains(&100) && grid.data.contains(&0));
}

#[test]
fn a_map_reply_over_the_cell_bound_is_not_drawn_and_nothing_is_built() {
    // Three lines for a 400 m square: at 2 cm, 400 M cells, which a field
    // would take gigabytes to hold. Any peer may answer a map get.
    let text = "name: huge\nbounds: {min: [0, 0], max: [400, 400]}\nfield_resolution: 0.02\n";
    let reply = Reply::Ok(MapData {
        version: "v".into(),
        map: MapFile::shapes(MapName::new("huge").unwrap(), text.to_owned()),
    });
    let mut v = view();
    assert!(v
        .observe("site/gn/map/get", 1, &encode(&reply).unwrap())
        .is_empty());
    assert!(v.map_frame().is_none());
    // The same map within a bound that allows it is drawn (had the field
    // been built above, this test would have run out of memory).
    let mut roomy = View::new(Keys::new("site/gn").unwrap(), 0.25, 400_000_000);
    let small = text.replace("0.02", "2.0");
    let reply = Reply::Ok(MapData {
        version: "v".into(),
        map: MapFile::shapes(MapName::new("huge").unwrap(), small),
    });
    assert_eq!(
        roomy
            .observe("site/gn/map/get", 1, &encode(&reply).unwrap())
            .len(),
        1
    );
}

#[test]
fn a_sources_next_update_deletes_the_obstacles_it_leaves_out() {
    let obstacle = |id: &str, x: f64| Obstacle {
        id: ObstacleId::new(id).unwrap(),
        shape: ObstacleShape::Circle {
            center: [x, 1.0],
            radius: 0.3,
        },
        velocity: [0.0, 0.0],
        ttl: Some(1.5),
    };
    let update = |obstacles| encode(&ObstacleUpdate { obstacles }).unwrap();
    let mut v = view();
    let first = v.observe(
        "site/gn/obstacles/lidar",
        1,
        &update(vec![obstacle("p1", 1.0), obstacle("p2", 2.0)]),
    );
    let s = scene(&first[0]);
    let ids: Vec<&str> = s.entities.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["lidar/p1", "lidar/p2"]);
    assert_eq!(s.entities[0].lifetime, Some(Duration::new(1, 500_000_000)));
    assert!(s.deletions.is_empty());
    let next = v.observe("site/gn/obstacles/lidar", 2, &update(vec![obstacle("p2", 2.1)]));
    let s = scene(&next[0]);
    assert_eq!(s.entities[0].id, "lidar/p2");
    let deleted: Vec<&str> = s.deletions.iter().map(|d| d.id.as_str()).collect();
    assert_eq!(deleted, ["lidar/p1"]);
}

#[test]
fn a_flood_of_made_up_robots_and_sources_is_drawn_only_up_to_the_bounds() {
    let mut v = view();
    let drawn = (0..MAX_ROBOTS + 100)
        .filter(|i| {
            !v.observe(&format!("site/gn/robot/r{i}/pose"), 1, &pose(1.0, None))
                .is_empty()
        })
        .count();
    assert_eq!(drawn, MAX_ROBOTS);
    let switch = encode(&switch(1)).unwrap();
    assert!(
        v.observe("site/gn/robot/bb1/switch", 2, &switch).is_empty(),
        "bb1 is one too many"
    );
    assert!(
        !v.observe("site/gn/robot/r0/switch", 2, &switch).is_empty(),
        "a known robot's"
    );
    let update = encode(&ObstacleUpdate {
        obstacles: Vec::new(),
    })
    .unwrap();
    let drawn = (0..MAX_SOURCES + 10)
        .filter(|i| {
            !v.observe(&format!("site/gn/obstacles/s{i}"), 1, &update)
                .is_empty()
        })
        .count();
    assert_eq!(drawn, MAX_SOURCES);
}

#[test]
fn a_robots_tree_is_drawn_when_it_is_news_along_ways_that_end_at_its_goal() {
    use crate::graph::Graph;
    use crate::library::tests::{lab_library, lab_map};
    use crate::primitive::HOLD;
    use crate::tree::{Criterion, Goal};

    let lib = lab_library();
    let graph = Graph::build(lib);
    let tree = |goal| {
        Arc::new(Tree::for_goal(lib, &graph, lab_map(), &Goal::Point(goal), Criterion::Fastest).unwrap())
    };
    let (to_a, to_b) = (tree([2.0, 2.0]), tree([1.0, 3.0]));
    let bb1 = RobotId::new("bb1").unwrap();
    let mut v = view();

    let frame = v
        .tree(&bb1, 5, Some((lib, &to_a)), false)
        .expect("a first tree is news");
    assert_eq!(frame.topic, "site/gn/view/tree");
    let s = scene(&frame);
    assert!(s.deletions.is_empty());
    let e = &s.entities[0];
    assert_eq!(e.id, "bb1/tree");
    let ways = to_a.spread_branches(lib, TREE_BRANCHES, PATH_STEP);
    assert!(ways.len() >= 4, "{} ways drawn", ways.len());
    assert_eq!(e.lines.len(), ways.len());
    let goal = lib.start_state(to_a.goal);
    let near = |p: &Point3, q: [f64; 2]| (p.x - q[0]).hypot(p.y - q[1]) < 1e-9;
    for (line, way) in e.lines.iter().zip(&ways) {
        // From a hold, along the tree, to the goal policy's start and on
        // through it.
        assert_eq!(lib.policy(way[0]).name(), HOLD);
        assert!(way.windows(2).all(|w| to_a.next(w[0]) == Some(w[1])));
        let start = lib.start_state(way[0]);
        assert!(near(&line.points[0], [start[0], start[1]]));
        let goal_path = lib.world_path(to_a.goal, PATH_STEP);
        assert!(near(line.points.last().unwrap(), *goal_path.last().unwrap()));
    }
    let disc = e.cylinders[0]
        .pose
        .as_ref()
        .and_then(|p| p.position.as_ref())
        .unwrap();
    assert!(
        (disc.x - goal[0]).hypot(disc.y - goal[1]) < 1e-9,
        "a disc at the goal"
    );

    // The same tree is not drawn again, unless a viewer asks; another is.
    assert!(v.tree(&bb1, 6, Some((lib, &to_a)), false).is_none());
    assert!(v.tree(&bb1, 6, Some((lib, &to_a)), true).is_some());
    let other = v
        .tree(&bb1, 7, Some((lib, &to_b)), false)
        .expect("another goal's tree");
    assert_eq!(scene(&other).entities[0].id, "bb1/tree");
    // A task's end takes it away, once.
    let gone = v.tree(&bb1, 8, None, false).expect("the tree is gone");
    let s = scene(&gone);
    assert!(s.entities.is_empty());
    assert_eq!(s.deletions[0].id, "bb1/tree");
    assert!(v.tree(&bb1, 9, None, false).is_none());

    // tree_after asks only after a switch or an event on a robot's key
    // (here it has no tree: no news).
    let asked = std::cell::Cell::new(0);
    let trees = |_: &RobotId| {
        asked.set(asked.get() + 1);
        None
    };
    assert!(v.tree_after("site/gn/robot/bb1/pose", 10, trees).is_none());
    assert!(v.tree_after("site/gn/map/get", 10, trees).is_none());
    assert_eq!(asked.get(), 0);
    assert!(v.tree_after("site/gn/robot/bb1/switch", 10, trees).is_none());
    assert!(v.tree_after("site/gn/robot/bb1/events", 11, trees).is_none());
    assert_eq!(asked.get(), 2);
}
