//! What a Foxglove user sees of a run: the map, the robots, the running
//! policy's reference and outer funnel, and the obstacles, as Foxglove's own
//! schemas (`foxglove.Grid`, `foxglove.SceneUpdate`, `foxglove.PoseInFrame`),
//! made from the protocol's messages alone. The pure core behind the view
//! channels of a recording ([`crate::record`]) and of `navd serve
//! --foxglove`; no I/O, no clock.
//!
//! A [`View`] is fed what a recorder sees, (key, receive time, payload), and
//! answers with [`Frame`]s on its own topics, all under `{prefix}/view/`
//! (never a Zenoh key, so a replay leaves them out) and in the frame `map`:
//!
//! | topic | schema | what |
//! | --- | --- | --- |
//! | `{p}/view/map` | `foxglove.Grid` | the map's free (0) and non-free (100) cells, per map version |
//! | `{p}/view/robots` | `foxglove.SceneUpdate` | each robot's footprint (entity `{robot}`) and its funnel now, D'(t) at the policy's own time (entity `{robot}/funnel`) |
//! | `{p}/view/policies` | `foxglove.SceneUpdate` | each robot's running policy (entity `{robot}/policy`): the reference path σ and D' every 0.25 s of the policy's time |
//! | `{p}/view/obstacles` | `foxglove.SceneUpdate` | every source's obstacles (entity `{source}/{id}`), for their ttl |
//! | `{p}/view/tree` | `foxglove.SceneUpdate` | each robot's single-goal tree toward its goal, as Fig. 4 draws it (entity `{robot}/tree`), drawn by navd itself ([`View::tree`]) |
//! | `{p}/view/robot/{robot}/pose` | `foxglove.PoseInFrame` | the ball's position |
//!
//! A robot's frames follow its poses at most [`ROBOT_RATE_HZ`] times a
//! second: the raw pose channel keeps every pose (and the lean, for the
//! Plot panel), the view only what a viewer's eye can use.

use std::collections::{BTreeSet, HashMap};
use std::sync::{Arc, Weak};

use foxglove::messages::{
    line_primitive, scene_entity_deletion, Color, CubePrimitive, CylinderPrimitive, Duration, Grid,
    KeyValuePair, LinePrimitive, PackedElementField, Point3, Pose, PoseInFrame, Quaternion, SceneEntity,
    SceneEntityDeletion, SceneUpdate, Timestamp, Vector2, Vector3,
};
use gracenav_proto::{
    decode, Keys, MapData, MapFormat, ObstacleShape, ObstacleUpdate, PolicySwitch, PoseUpdate, Reply,
    RobotId, RobotTopic, SwitchId, TubeSample,
};

use foxglove::Encode;

use crate::executor::{Plan, SwitchPlan};
use crate::library::Library;
use crate::map::Map;
use crate::tree::Tree;

#[cfg(test)]
mod tests;

/// The frame every view message is in: the map frame of the protocol.
pub const FRAME: &str = "map";

/// Most frames per robot per second (footprint, funnel now, pose).
pub const ROBOT_RATE_HZ: u64 = 20;

/// Most cells of the map's grid: a site's map is shown coarser, so that a
/// map frame stays about a megabyte.
pub const MAX_GRID_CELLS: usize = 1 << 20;

/// Time between the drawn points of a reference path (s).
const PATH_STEP: f64 = 0.05;

/// Most robots and obstacle sources a view keeps (navd's own defaults,
/// `[limits] max_robots` and the obstacle sources it keeps): ids past them,
/// as a flood of made-up ones would bring, are not drawn, so a view's
/// memory stays bounded whatever arrives.
pub const MAX_ROBOTS: usize = 4096;
/// See [`MAX_ROBOTS`].
pub const MAX_SOURCES: usize = 256;

/// Time between the drawn D' of a policy (s).
const TUBE_STEP: f64 = 0.25;

/// Ways drawn of a tree ([`Tree::spread_branches`]): a dozen spread over
/// the map show its shape and stay a few hundred kB.
pub const TREE_BRANCHES: usize = 12;

/// Segments of a drawn circle.
const CIRCLE_SEGMENTS: usize = 24;

/// The view topic `rest` under `keys`' prefix: `{prefix}/view/{rest}`.
pub fn topic(keys: &Keys, rest: &str) -> String {
    format!("{}/view/{rest}", keys.prefix())
}

/// One message for a view topic.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Its topic (see the [module doc](self)).
    pub topic: String,
    /// Receive time of what it was made from (ns since the UNIX epoch).
    pub log_time: u64,
    /// The message.
    pub message: Message,
}

/// A view message, in one of Foxglove's schemas.
#[derive(Debug, Clone, PartialEq)]
pub enum Message {
    /// The map.
    Grid(Grid),
    /// Entities to add, replace or delete.
    Scene(SceneUpdate),
    /// A robot's position.
    Pose(PoseInFrame),
}

/// A robot's running policy as the view draws it.
#[derive(Debug, Clone)]
struct Running {
    switch: SwitchId,
    /// The reference, read as the executor reads it.
    plan: SwitchPlan,
    /// The outer funnel's tube, times increasing.
    tube: Vec<TubeSample>,
}

impl Running {
    fn new(switch: &PolicySwitch) -> Running {
        Running {
            switch: switch.switch,
            plan: SwitchPlan::from_switch(switch),
            tube: switch.funnel.outer.clone(),
        }
    }

    /// The centre σ(t) and radius of the outer funnel D'(t) at the
    /// policy's own time `t`: the reference position (as the executor
    /// follows it) and the tube's position radius, linear between tube
    /// samples and held past either end.
    fn funnel_at(&self, t: f64) -> ([f64; 2], f64) {
        let r = self.plan.reference(t);
        let tube = &self.tube;
        let j = tube.partition_point(|s| s.t <= t);
        let radius = match (j.checked_sub(1).map(|k| &tube[k]), tube.get(j)) {
            (Some(a), Some(b)) => a.pos + (t - a.t) / (b.t - a.t) * (b.pos - a.pos),
            (Some(a), None) => a.pos,
            (None, Some(b)) => b.pos,
            (None, None) => 0.0,
        };
        ([r[0].pos, r[1].pos], radius)
    }
}

impl Message {
    /// The message encoding of every view message.
    pub const ENCODING: &'static str = "protobuf";

    /// Foxglove's schema of the message: its name (`foxglove.Grid`, …),
    /// encoding `protobuf` and file descriptor set.
    pub fn schema(&self) -> foxglove::Schema {
        match self {
            Message::Grid(_) => Grid::get_schema(),
            Message::Scene(_) => SceneUpdate::get_schema(),
            Message::Pose(_) => PoseInFrame::get_schema(),
        }
        .expect("Foxglove's messages have schemas")
    }

    /// The message's protobuf bytes.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::new();
        let encoded = match self {
            Message::Grid(m) => m.encode(&mut out),
            Message::Scene(m) => m.encode(&mut out),
            Message::Pose(m) => m.encode(&mut out),
        };
        encoded.expect("a Vec grows to any message");
        out
    }
}

/// What the view keeps of one robot.
#[derive(Debug, Clone, Default)]
struct RobotView {
    /// What it was last sent.
    running: Option<Running>,
    /// Log time of its last frames, for [`ROBOT_RATE_HZ`].
    last_frame: Option<u64>,
    /// The tree last drawn for it.
    tree: Option<Weak<Tree>>,
}

/// The view of one deployment's keys: what it has seen, and how it is drawn.
#[derive(Debug)]
pub struct View {
    keys: Keys,
    robot_radius: f64,
    max_map_cells: usize,
    robots: HashMap<RobotId, RobotView>,
    /// The map's last frame, for a viewer that joins late.
    map: Option<Frame>,
    /// Entity ids shown per obstacle source, to delete those a source's
    /// next update leaves out.
    obstacles: HashMap<String, BTreeSet<String>>,
}

impl View {
    /// A view of the keys under `keys`' prefix, robots drawn with a
    /// footprint of `robot_radius` (m); maps of more than `max_map_cells`
    /// grid cells ([`Map::from_parts`]) are not drawn (navd's own bound).
    pub fn new(keys: Keys, robot_radius: f64, max_map_cells: usize) -> View {
        View {
            keys,
            robot_radius,
            max_map_cells,
            robots: HashMap::new(),
            map: None,
            obstacles: HashMap::new(),
        }
    }

    /// The topic `rest` under this view's `{prefix}/view/`.
    pub fn topic(&self, rest: &str) -> String {
        topic(&self.keys, rest)
    }

    /// The last map frame, to send again to a viewer that subscribes after
    /// it was made (a live view keeps no history).
    pub fn map_frame(&self) -> Option<&Frame> {
        self.map.as_ref()
    }

    /// The frames that `payload`, received on `key` at `log_time` (ns since
    /// the UNIX epoch), makes: none for a key the view does not draw or a
    /// payload that is not its key's message.
    pub fn observe(&mut self, key: &str, log_time: u64, payload: &[u8]) -> Vec<Frame> {
        if let Some(k) = self.keys.parse_robot_key(key) {
            return match k.topic {
                // Checked before decoding: most poses are not drawn.
                RobotTopic::Pose if !self.due(&k.robot, log_time) => Vec::new(),
                RobotTopic::Pose => match decode::<PoseUpdate>(payload) {
                    Ok(pose) => self.pose(k.robot, log_time, &pose),
                    Err(_) => Vec::new(),
                },
                RobotTopic::Switch if !self.room_for(&k.robot) => Vec::new(),
                RobotTopic::Switch => match decode::<PolicySwitch>(payload) {
                    Ok(switch) => self.switch(k.robot, log_time, &switch),
                    Err(_) => Vec::new(),
                },
                _ => Vec::new(),
            };
        }
        if key == self.keys.map_get() {
            return match decode::<Reply<MapData>>(payload) {
                Ok(Reply::Ok(map)) => self.map(log_time, &map).into_iter().collect(),
                _ => Vec::new(),
            };
        }
        let Some(source) = self.keys.parse_obstacle_key(key) else {
            return Vec::new();
        };
        if !self.obstacles.contains_key(source.as_str()) && self.obstacles.len() >= MAX_SOURCES {
            return Vec::new();
        }
        match decode::<ObstacleUpdate>(payload) {
            Ok(update) => vec![self.obstacles(source.as_str(), log_time, &update)],
            Err(_) => Vec::new(),
        }
    }

    fn frame(&self, topic: &str, log_time: u64, message: Message) -> Frame {
        Frame {
            topic: self.topic(topic),
            log_time,
            message,
        }
    }

    /// Whether `robot`'s frames are due at `log_time`: none for the
    /// last 1 / [`ROBOT_RATE_HZ`] s.
    fn due(&self, robot: &RobotId, log_time: u64) -> bool {
        match self.robots.get(robot) {
            Some(r) => r
                .last_frame
                .is_none_or(|last| log_time.saturating_sub(last) >= 1_000_000_000 / ROBOT_RATE_HZ),
            None => self.room_for(robot),
        }
    }

    /// Whether `robot` is drawn: known, or one more within [`MAX_ROBOTS`].
    fn room_for(&self, robot: &RobotId) -> bool {
        self.robots.contains_key(robot) || self.robots.len() < MAX_ROBOTS
    }

    /// The footprint, D'(t) now and the pose.
    fn pose(&mut self, robot: RobotId, log_time: u64, pose: &PoseUpdate) -> Vec<Frame> {
        let view = self.robots.entry(robot.clone()).or_default();
        view.last_frame = Some(log_time);
        let stamp = stamp(log_time);
        let p = [pose.state[0], pose.state[1]];
        let mut entities = vec![SceneEntity {
            cylinders: vec![disc(p, self.robot_radius, 0.1, ROBOT)],
            ..entity(robot.as_str(), stamp)
        }];
        let funnel_id = format!("{robot}/funnel");
        let now = pose.executing.and_then(|e| {
            let running = view.running.as_ref().filter(|r| r.switch == e.switch)?;
            Some(running.funnel_at(e.elapsed))
        });
        let mut deletions = Vec::new();
        match now {
            // A disc, not a drawn circle: this goes out with every
            // frame, and a cylinder is a tenth of a 32-gon's bytes.
            Some((centre, radius)) => entities.push(SceneEntity {
                cylinders: vec![disc(centre, radius, 0.02, FUNNEL_NOW)],
                ..entity(&funnel_id, stamp)
            }),
            None => deletions.push(delete(&funnel_id, stamp)),
        }
        let robot_topic = format!("robot/{robot}/pose");
        vec![
            self.frame(
                "robots",
                log_time,
                Message::Scene(SceneUpdate { deletions, entities }),
            ),
            self.frame(
                &robot_topic,
                log_time,
                Message::Pose(PoseInFrame {
                    timestamp: Some(stamp),
                    frame_id: FRAME.to_owned(),
                    pose: Some(at(p, 0.0)),
                }),
            ),
        ]
    }

    /// The reference path σ and D' every [`TUBE_STEP`] of a new switch,
    /// sent on `robot`'s key.
    fn switch(&mut self, robot: RobotId, log_time: u64, switch: &PolicySwitch) -> Vec<Frame> {
        let stamp = stamp(log_time);
        let running = Running::new(switch);
        let duration = running.plan.duration();
        let steps = (duration / PATH_STEP).ceil().max(1.0) as usize;
        let path = (0..=steps)
            .map(|k| {
                let r = running.plan.reference(duration * k as f64 / steps as f64);
                point([r[0].pos, r[1].pos], 0.02)
            })
            .collect();
        let mut lines = vec![LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            thickness: 0.02,
            points: path,
            color: Some(REFERENCE),
            ..LinePrimitive::default()
        }];
        // D' at most every TUBE_STEP of the policy's time (and at its end):
        // a tube sampled finely drawn whole was 47 kB a switch.
        let circles = (duration / TUBE_STEP).ceil().max(1.0) as usize;
        lines.extend((0..=circles).map(|k| {
            let (centre, radius) = running.funnel_at(duration * k as f64 / circles as f64);
            circle(centre, radius, FUNNEL)
        }));
        let policy = SceneEntity {
            lines,
            metadata: vec![
                KeyValuePair {
                    key: "policy".to_owned(),
                    value: switch.policy.clone(),
                },
                KeyValuePair {
                    key: "switch".to_owned(),
                    value: switch.switch.to_string(),
                },
                KeyValuePair {
                    key: "task".to_owned(),
                    value: switch.task.to_string(),
                },
            ],
            ..entity(&format!("{robot}/policy"), stamp)
        };
        self.robots.entry(robot).or_default().running = Some(running);
        vec![self.frame(
            "policies",
            log_time,
            Message::Scene(SceneUpdate {
                deletions: Vec::new(),
                entities: vec![policy],
            }),
        )]
    }

    /// After a sample on `key`, `robot`'s tree frame if it is news
    /// ([`View::tree`]): a switch or an event on a robot's key may follow a
    /// new goal, a new leg, a repaired tree or a task's end. `trees` says
    /// which tree a robot is on now.
    pub fn tree_after(
        &mut self,
        key: &str,
        log_time: u64,
        trees: impl Fn(&RobotId) -> Option<(Arc<Library>, Arc<Tree>)>,
    ) -> Option<Frame> {
        let k = self.keys.parse_robot_key(key)?;
        if !matches!(k.topic, RobotTopic::Switch | RobotTopic::Events) {
            return None;
        }
        let now = trees(&k.robot);
        self.tree(&k.robot, log_time, now.as_ref().map(|(l, t)| (&**l, t)), false)
    }

    /// Every robot drawn.
    pub fn robots(&self) -> impl Iterator<Item = &RobotId> {
        self.robots.keys()
    }

    /// `robot`'s single-goal tree toward its goal, `tree` over `library`
    /// (`None`: it has none now), as the paper's Fig. 4 draws it: the ways
    /// of [`TREE_BRANCHES`] holds spread over the map, each a line along
    /// its policies' references, and a disc at the goal. A frame only when
    /// that is news: a tree other than the one last drawn for the robot
    /// (an `Arc` compared by address, kept weakly), one gone, or every
    /// drawn one `again` (a viewer that just subscribed).
    ///
    /// The tree is navd's, not on any key, so only navd itself can draw it
    /// (`navd serve --record`, `--foxglove`).
    pub fn tree(
        &mut self,
        robot: &RobotId,
        log_time: u64,
        tree: Option<(&Library, &Arc<Tree>)>,
        again: bool,
    ) -> Option<Frame> {
        if !self.room_for(robot) {
            return None;
        }
        let view = self.robots.entry(robot.clone()).or_default();
        let drawn = view.tree.as_ref().and_then(Weak::upgrade);
        let news = match (tree, &drawn) {
            (Some((_, t)), Some(d)) => again || !Arc::ptr_eq(t, d),
            (Some(_), None) => true,
            (None, _) => view.tree.is_some(),
        };
        if !news {
            return None;
        }
        view.tree = tree.map(|(_, t)| Arc::downgrade(t));
        let stamp = stamp(log_time);
        let id = format!("{robot}/tree");
        let update = match tree {
            None => SceneUpdate {
                deletions: vec![delete(&id, stamp)],
                entities: Vec::new(),
            },
            Some((library, tree)) => SceneUpdate {
                deletions: Vec::new(),
                entities: vec![tree_entity(&id, stamp, library, tree)],
            },
        };
        Some(self.frame("tree", log_time, Message::Scene(update)))
    }

    /// The map's grid, if it decodes as navd would read it and is within
    /// the view's bound on its cells.
    fn map(&mut self, log_time: u64, data: &MapData) -> Option<Frame> {
        let file = &data.map;
        let image = match (file.format, &file.image) {
            (MapFormat::Ros, Some(image)) => Some(&image.0[..]),
            (MapFormat::Shapes, None) => None,
            _ => return None,
        };
        // Within the view's bound: a map reply is what anyone may answer.
        let map = Map::from_parts(file.name.as_str(), &file.text, image, self.max_map_cells).ok()?;
        let frame = self.frame("map", log_time, Message::Grid(grid_of(&map, stamp(log_time))));
        self.map = Some(frame.clone());
        Some(frame)
    }

    /// A source's obstacles, replacing what it sent before.
    fn obstacles(&mut self, source: &str, log_time: u64, update: &ObstacleUpdate) -> Frame {
        let stamp = stamp(log_time);
        let entities: Vec<SceneEntity> = update
            .obstacles
            .iter()
            .map(|o| {
                let id = format!("{source}/{}", o.id);
                let lifetime = o.ttl.map(Duration::saturating_from_secs_f64);
                match o.shape {
                    ObstacleShape::Circle { center, radius } => SceneEntity {
                        lifetime,
                        cylinders: vec![disc(center, radius, 0.5, OBSTACLE)],
                        ..entity(&id, stamp)
                    },
                    ObstacleShape::Box {
                        center,
                        half_extents: h,
                    } => SceneEntity {
                        lifetime,
                        cubes: vec![CubePrimitive {
                            pose: Some(at(center, 0.25)),
                            size: Some(Vector3 {
                                x: 2.0 * h[0],
                                y: 2.0 * h[1],
                                z: 0.5,
                            }),
                            color: Some(OBSTACLE),
                        }],
                        ..entity(&id, stamp)
                    },
                }
            })
            .collect();
        let now: BTreeSet<String> = entities.iter().map(|e| e.id.clone()).collect();
        let before = self
            .obstacles
            .insert(source.to_owned(), now.clone())
            .unwrap_or_default();
        let deletions = before.difference(&now).map(|id| delete(id, stamp)).collect();
        self.frame(
            "obstacles",
            log_time,
            Message::Scene(SceneUpdate { deletions, entities }),
        )
    }
}

/// The entity of [`View::tree`].
fn tree_entity(id: &str, stamp: Timestamp, library: &Library, tree: &Tree) -> SceneEntity {
    let lines = tree
        .spread_branches(library, TREE_BRANCHES, PATH_STEP)
        .iter()
        .enumerate()
        .map(|(b, way)| LinePrimitive {
            r#type: line_primitive::Type::LineStrip as i32,
            thickness: 0.03,
            points: way
                .iter()
                .flat_map(|&n| library.world_path(n, PATH_STEP))
                .map(|p| point(p, 0.03))
                .collect(),
            color: Some(BRANCHES[b % BRANCHES.len()]),
            ..LinePrimitive::default()
        })
        .collect();
    let goal = library.start_state(tree.goal);
    SceneEntity {
        lines,
        cylinders: vec![disc([goal[0], goal[1]], 0.1, 0.05, GOAL)],
        metadata: vec![
            KeyValuePair {
                key: "goal".to_owned(),
                value: format!("({:.2}, {:.2})", goal[0], goal[1]),
            },
            KeyValuePair {
                key: "goal_policy".to_owned(),
                value: library.policy(tree.goal).label(),
            },
            KeyValuePair {
                key: "reachable".to_owned(),
                value: tree.reachable().to_string(),
            },
        ],
        ..entity(id, stamp)
    }
}

/// The map as a grid of its free (0) and non-free (100) cells, as
/// [`Map::is_free`] says at each cell's centre: the clearance field's cells,
/// coarsened by a whole factor to at most [`MAX_GRID_CELLS`].
pub fn grid_of(map: &Map, stamp: Timestamp) -> Grid {
    let [lo, hi] = map.bounds();
    let [cx, cy] = map.field_cell();
    let cols0 = ((hi[0] - lo[0]) / cx).ceil().max(1.0);
    let rows0 = ((hi[1] - lo[1]) / cy).ceil().max(1.0);
    let factor = (cols0 * rows0 / MAX_GRID_CELLS as f64).sqrt().ceil().max(1.0);
    let (cx, cy) = (cx * factor, cy * factor);
    let cols = ((hi[0] - lo[0]) / cx).ceil().max(1.0) as usize;
    let rows = ((hi[1] - lo[1]) / cy).ceil().max(1.0) as usize;
    let mut data = Vec::with_capacity(cols * rows);
    for j in 0..rows {
        for i in 0..cols {
            let p = [lo[0] + (i as f64 + 0.5) * cx, lo[1] + (j as f64 + 0.5) * cy];
            data.push(if map.is_free(p) { 0 } else { 100 });
        }
    }
    Grid {
        timestamp: Some(stamp),
        frame_id: FRAME.to_owned(),
        pose: Some(at(lo, 0.0)),
        column_count: cols as u32,
        cell_size: Some(Vector2 { x: cx, y: cy }),
        row_stride: cols as u32,
        cell_stride: 1,
        fields: vec![PackedElementField {
            name: "occupancy".to_owned(),
            offset: 0,
            r#type: foxglove::messages::packed_element_field::NumericType::Uint8 as i32,
        }],
        data: data.into(),
    }
}

const ROBOT: Color = rgba(0.15, 0.45, 0.85, 0.9);
const REFERENCE: Color = rgba(0.1, 0.6, 0.2, 1.0);
const FUNNEL: Color = rgba(0.95, 0.6, 0.1, 0.35);
const FUNNEL_NOW: Color = rgba(0.95, 0.35, 0.05, 0.4);
const OBSTACLE: Color = rgba(0.8, 0.1, 0.1, 0.8);
const GOAL: Color = rgba(0.84, 0.15, 0.16, 1.0);
/// A tree's ways, one colour each (cycled).
const BRANCHES: [Color; 6] = [
    rgba(0.12, 0.47, 0.71, 0.9),
    rgba(1.0, 0.5, 0.05, 0.9),
    rgba(0.17, 0.63, 0.17, 0.9),
    rgba(0.58, 0.4, 0.74, 0.9),
    rgba(0.55, 0.34, 0.29, 0.9),
    rgba(0.09, 0.75, 0.81, 0.9),
];

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

fn stamp(log_time: u64) -> Timestamp {
    Timestamp::new(
        (log_time / 1_000_000_000).min(u64::from(u32::MAX)) as u32,
        (log_time % 1_000_000_000) as u32,
    )
}

fn point(p: [f64; 2], z: f64) -> Point3 {
    Point3 { x: p[0], y: p[1], z }
}

fn at(p: [f64; 2], z: f64) -> Pose {
    Pose {
        position: Some(Vector3 { x: p[0], y: p[1], z }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    }
}

fn entity(id: &str, stamp: Timestamp) -> SceneEntity {
    SceneEntity {
        timestamp: Some(stamp),
        frame_id: FRAME.to_owned(),
        id: id.to_owned(),
        ..SceneEntity::default()
    }
}

fn delete(id: &str, stamp: Timestamp) -> SceneEntityDeletion {
    SceneEntityDeletion {
        timestamp: Some(stamp),
        r#type: scene_entity_deletion::Type::MatchingId as i32,
        id: id.to_owned(),
    }
}

/// A disc of `radius` around `centre`, `height` tall, standing on the floor.
fn disc(centre: [f64; 2], radius: f64, height: f64, color: Color) -> CylinderPrimitive {
    CylinderPrimitive {
        pose: Some(at(centre, height / 2.0)),
        size: Some(Vector3 {
            x: 2.0 * radius,
            y: 2.0 * radius,
            z: height,
        }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color: Some(color),
    }
}

/// A circle of `radius` around `centre`, a little above the floor.
fn circle(centre: [f64; 2], radius: f64, color: Color) -> LinePrimitive {
    let points = (0..CIRCLE_SEGMENTS)
        .map(|k| {
            let a = std::f64::consts::TAU * k as f64 / CIRCLE_SEGMENTS as f64;
            point([centre[0] + radius * a.cos(), centre[1] + radius * a.sin()], 0.01)
        })
        .collect();
    LinePrimitive {
        r#type: line_primitive::Type::LineLoop as i32,
        thickness: 0.01,
        points,
        color: Some(color),
        ..LinePrimitive::default()
    }
}
