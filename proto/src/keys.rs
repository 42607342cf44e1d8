//! Zenoh key expressions, all under one configurable prefix.
//!
//! ```text
//! {p}/navd/alive                  liveliness token of navd
//! {p}/robot/{id}/alive            liveliness token of the robot's executor
//! {p}/robot/{id}/pose             executor → navd    PoseUpdate, 100 Hz
//! {p}/robot/{id}/switch           navd → executor    PolicySwitch
//! {p}/robot/{id}/reference        navd → executor    ReferenceSample stream
//! {p}/robot/{id}/events           navd → clients     Event
//! {p}/obstacles/{source}          source → navd      ObstacleUpdate (put)
//! {p}/obstacles/{source}          liveliness token of the source (optional)
//! {p}/task/{submit,cancel,status} queryables of navd
//! {p}/map/{get,put}               queryables of navd
//! ```
//!
//! An obstacle source puts its whole current list on its key; navd
//! subscribes to `{p}/obstacles/*`. A source may also declare a liveliness
//! token on the same key: when the token goes, navd forgets the source's
//! obstacles at once instead of waiting for their `ttl`.
//!
//! One prefix lets several navd instances (sites, test runs) share a Zenoh
//! network without seeing each other, and lets access control rules grant a
//! whole deployment with one `{p}/**`.

use std::fmt;

use crate::echo::Echo;
use crate::ids::{RobotId, SourceId};

/// The prefix used when none is configured.
pub const DEFAULT_PREFIX: &str = "gracenav";

/// A prefix that cannot start a gracenav key expression. Its message quotes
/// the prefix as [`Echo`] does: cut to a readable length.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// The prefix is empty.
    #[error("the key prefix is empty")]
    Empty,
    /// The prefix starts or ends with `/`, which Zenoh forbids in a key expression.
    #[error("the key prefix {} starts or ends with '/'", Echo(.0))]
    Slash(String),
    /// The prefix has an empty chunk (`a//b`), which Zenoh forbids.
    #[error("the key prefix {} has an empty chunk ('//')", Echo(.0))]
    EmptyChunk(String),
    /// The prefix contains a character Zenoh reserves for wildcards or selectors.
    #[error("the key prefix {prefix} contains {c:?}, which Zenoh reserves for wildcards and selectors", prefix = Echo(.0), c = .1)]
    Reserved(String, char),
}

/// The per-robot keys, `{p}/robot/{id}/{topic}`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RobotTopic {
    /// `alive`: the executor's liveliness token (no payload).
    Alive,
    /// `pose`: [`PoseUpdate`](crate::PoseUpdate)s from the executor.
    Pose,
    /// `switch`: [`PolicySwitch`](crate::PolicySwitch)es from navd.
    Switch,
    /// `reference`: [`ReferenceSample`](crate::ReferenceSample)s from navd.
    Reference,
    /// `events`: [`Event`](crate::Event)s from navd.
    Events,
}

impl RobotTopic {
    /// Every per-robot topic.
    pub const ALL: [RobotTopic; 5] = [
        RobotTopic::Alive,
        RobotTopic::Pose,
        RobotTopic::Switch,
        RobotTopic::Reference,
        RobotTopic::Events,
    ];

    /// The last chunk of the key.
    pub fn as_str(self) -> &'static str {
        match self {
            RobotTopic::Alive => "alive",
            RobotTopic::Pose => "pose",
            RobotTopic::Switch => "switch",
            RobotTopic::Reference => "reference",
            RobotTopic::Events => "events",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        RobotTopic::ALL.into_iter().find(|t| t.as_str() == s)
    }
}

impl fmt::Display for RobotTopic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The queryables navd serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Query {
    /// `task/submit`: [`TaskSubmit`](crate::TaskSubmit) → [`TaskStatus`](crate::TaskStatus).
    TaskSubmit,
    /// `task/cancel`: [`TaskCancel`](crate::TaskCancel) → [`TaskStatus`](crate::TaskStatus).
    TaskCancel,
    /// `task/status`: [`TaskStatusRequest`](crate::TaskStatusRequest) → [`TaskList`](crate::TaskList).
    TaskStatus,
    /// `map/get`: [`MapGet`](crate::MapGet) → [`MapData`](crate::MapData).
    MapGet,
    /// `map/put`: [`MapFile`](crate::MapFile) → [`MapVersion`](crate::MapVersion).
    MapPut,
}

impl Query {
    /// Every queryable.
    pub const ALL: [Query; 5] = [
        Query::TaskSubmit,
        Query::TaskCancel,
        Query::TaskStatus,
        Query::MapGet,
        Query::MapPut,
    ];

    /// The key below the prefix.
    pub fn as_str(self) -> &'static str {
        match self {
            Query::TaskSubmit => "task/submit",
            Query::TaskCancel => "task/cancel",
            Query::TaskStatus => "task/status",
            Query::MapGet => "map/get",
            Query::MapPut => "map/put",
        }
    }
}

/// A concrete per-robot key, taken apart.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RobotKey {
    /// The robot the key belongs to.
    pub robot: RobotId,
    /// Which of the robot's keys it is.
    pub topic: RobotTopic,
}

/// Every key expression of one gracenav deployment.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Keys {
    prefix: String,
}

impl Default for Keys {
    fn default() -> Self {
        Keys {
            prefix: DEFAULT_PREFIX.to_owned(),
        }
    }
}

impl Keys {
    /// The keys under `prefix`, which may have several chunks (`site/a/gracenav`)
    /// but no wildcards, selectors or empty chunks.
    pub fn new(prefix: &str) -> Result<Self, KeyError> {
        if prefix.is_empty() {
            return Err(KeyError::Empty);
        }
        if prefix.starts_with('/') || prefix.ends_with('/') {
            return Err(KeyError::Slash(prefix.to_owned()));
        }
        if prefix.contains("//") {
            return Err(KeyError::EmptyChunk(prefix.to_owned()));
        }
        if let Some(c) = prefix.chars().find(|c| matches!(c, '*' | '$' | '?' | '#')) {
            return Err(KeyError::Reserved(prefix.to_owned(), c));
        }
        Ok(Keys {
            prefix: prefix.to_owned(),
        })
    }

    /// The prefix every key starts with.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// `{p}/navd/alive`: navd's liveliness token; executors and clients watch it
    /// to know whether anyone is planning.
    pub fn navd_alive(&self) -> String {
        format!("{}/navd/alive", self.prefix)
    }

    /// `{p}/robot/{id}/{topic}`.
    pub fn robot(&self, robot: &RobotId, topic: RobotTopic) -> String {
        format!("{}/robot/{}/{}", self.prefix, robot, topic)
    }

    /// `{p}/robot/*/{topic}`: that topic of every robot.
    pub fn all_robots(&self, topic: RobotTopic) -> String {
        format!("{}/robot/*/{}", self.prefix, topic)
    }

    /// `{p}/robot/{id}/alive`: the executor's liveliness token.
    pub fn robot_alive(&self, robot: &RobotId) -> String {
        self.robot(robot, RobotTopic::Alive)
    }

    /// `{p}/robot/{id}/pose`: the executor's pose updates.
    pub fn pose(&self, robot: &RobotId) -> String {
        self.robot(robot, RobotTopic::Pose)
    }

    /// `{p}/robot/{id}/switch`: policy switches for the executor.
    pub fn switch(&self, robot: &RobotId) -> String {
        self.robot(robot, RobotTopic::Switch)
    }

    /// `{p}/robot/{id}/reference`: the reference stream for the executor.
    pub fn reference(&self, robot: &RobotId) -> String {
        self.robot(robot, RobotTopic::Reference)
    }

    /// `{p}/robot/{id}/events`: the robot's task events.
    pub fn events(&self, robot: &RobotId) -> String {
        self.robot(robot, RobotTopic::Events)
    }

    /// `{p}/robot/*/alive`: every executor's liveliness token.
    pub fn all_robots_alive(&self) -> String {
        self.all_robots(RobotTopic::Alive)
    }

    /// `{p}/robot/*/pose`: every robot's pose updates (navd subscribes here).
    pub fn all_poses(&self) -> String {
        self.all_robots(RobotTopic::Pose)
    }

    /// `{p}/robot/*/events`: every robot's events.
    pub fn all_events(&self) -> String {
        self.all_robots(RobotTopic::Events)
    }

    /// `{p}/obstacles/{source}`: the source's
    /// [`ObstacleUpdate`](crate::ObstacleUpdate)s, and the key of its
    /// optional liveliness token (navd forgets the source's obstacles when
    /// the token goes).
    pub fn obstacles(&self, source: &SourceId) -> String {
        format!("{}/obstacles/{}", self.prefix, source)
    }

    /// `{p}/obstacles/*`: every source's obstacle updates and liveliness
    /// tokens (navd subscribes here, and watches the tokens here).
    pub fn all_obstacles(&self) -> String {
        format!("{}/obstacles/*", self.prefix)
    }

    /// `{p}/{query}`: a queryable of navd.
    pub fn query(&self, query: Query) -> String {
        format!("{}/{}", self.prefix, query.as_str())
    }

    /// `{p}/task/submit`.
    pub fn task_submit(&self) -> String {
        self.query(Query::TaskSubmit)
    }

    /// `{p}/task/cancel`.
    pub fn task_cancel(&self) -> String {
        self.query(Query::TaskCancel)
    }

    /// `{p}/task/status`.
    pub fn task_status(&self) -> String {
        self.query(Query::TaskStatus)
    }

    /// `{p}/map/get`.
    pub fn map_get(&self) -> String {
        self.query(Query::MapGet)
    }

    /// `{p}/map/put`.
    pub fn map_put(&self) -> String {
        self.query(Query::MapPut)
    }

    /// The robot and topic of a concrete per-robot key such as the key of a
    /// sample received on [`all_poses`](Self::all_poses); `None` for any key
    /// that is not one of this prefix's per-robot keys.
    pub fn parse_robot_key(&self, key: &str) -> Option<RobotKey> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/robot/")?;
        let (id, topic) = rest.split_once('/')?;
        Some(RobotKey {
            robot: RobotId::new(id).ok()?,
            topic: RobotTopic::parse(topic)?,
        })
    }

    /// The source of a concrete obstacle key such as the key of a sample
    /// (or a liveliness token) received on
    /// [`all_obstacles`](Self::all_obstacles); `None` for any key that is
    /// not one of this prefix's obstacle keys.
    pub fn parse_obstacle_key(&self, key: &str) -> Option<SourceId> {
        let source = key.strip_prefix(&self.prefix)?.strip_prefix("/obstacles/")?;
        SourceId::new(source).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bb1() -> RobotId {
        RobotId::new("bb1").unwrap()
    }

    #[test]
    fn default_keys_use_the_gracenav_prefix() {
        let k = Keys::default();
        assert_eq!(k.navd_alive(), "gracenav/navd/alive");
        assert_eq!(k.pose(&bb1()), "gracenav/robot/bb1/pose");
        assert_eq!(k.switch(&bb1()), "gracenav/robot/bb1/switch");
        assert_eq!(k.reference(&bb1()), "gracenav/robot/bb1/reference");
        assert_eq!(k.events(&bb1()), "gracenav/robot/bb1/events");
        assert_eq!(k.robot_alive(&bb1()), "gracenav/robot/bb1/alive");
        assert_eq!(k.all_events(), "gracenav/robot/*/events");
        assert_eq!(k.all_poses(), "gracenav/robot/*/pose");
        assert_eq!(k.all_robots_alive(), "gracenav/robot/*/alive");
        assert_eq!(k.task_submit(), "gracenav/task/submit");
        assert_eq!(k.task_cancel(), "gracenav/task/cancel");
        assert_eq!(k.task_status(), "gracenav/task/status");
        assert_eq!(k.map_get(), "gracenav/map/get");
        assert_eq!(k.map_put(), "gracenav/map/put");
        let cam = SourceId::new("cam-1").unwrap();
        assert_eq!(k.obstacles(&cam), "gracenav/obstacles/cam-1");
        assert_eq!(k.all_obstacles(), "gracenav/obstacles/*");
    }

    #[test]
    fn a_multi_chunk_prefix_is_accepted() {
        let k = Keys::new("site-a/fleet_2").unwrap();
        assert_eq!(k.map_get(), "site-a/fleet_2/map/get");
    }

    #[test]
    fn invalid_prefixes_are_rejected() {
        assert_eq!(Keys::new(""), Err(KeyError::Empty));
        for p in ["/gracenav", "gracenav/", "/"] {
            assert!(matches!(Keys::new(p), Err(KeyError::Slash(_))), "{p}");
        }
        assert!(matches!(Keys::new("a//b"), Err(KeyError::EmptyChunk(_))));
        for (p, c) in [
            ("a/*", '*'),
            ("a/**/b", '*'),
            ("$*", '$'),
            ("a?b", '?'),
            ("a#b", '#'),
        ] {
            assert_eq!(Keys::new(p), Err(KeyError::Reserved(p.to_owned(), c)));
        }
    }

    #[test]
    fn a_huge_prefix_is_cut_in_the_error() {
        let huge = format!("{}/", "x".repeat(1 << 20));
        let message = Keys::new(&huge).unwrap_err().to_string();
        assert!(message.len() < 200, "{message:.300}");
        assert!(message.contains("(1048577 bytes)"), "{message:.300}");
    }

    #[test]
    fn robot_keys_parse_back_to_robot_and_topic() {
        let k = Keys::new("site/gn").unwrap();
        for topic in RobotTopic::ALL {
            let key = k.robot(&bb1(), topic);
            assert_eq!(
                k.parse_robot_key(&key),
                Some(RobotKey { robot: bb1(), topic }),
                "{key}"
            );
        }
    }

    #[test]
    fn obstacle_keys_parse_back_to_their_source() {
        let k = Keys::new("site/gn").unwrap();
        let cam = SourceId::new("cam-1").unwrap();
        assert_eq!(k.parse_obstacle_key(&k.obstacles(&cam)), Some(cam));
        for key in [
            "site/gn/obstacles",
            "site/gn/obstacles/",
            "site/gn/obstacles/*",
            "site/gn/obstacles/cam-1/extra",
            "site/gn/obstacles/c*m",
            "site/gnx/obstacles/cam-1",
            "other/obstacles/cam-1",
            "site/gn/robot/bb1/pose",
        ] {
            assert_eq!(k.parse_obstacle_key(key), None, "{key}");
        }
        assert_eq!(
            k.parse_robot_key(&k.obstacles(&SourceId::new("bb1").unwrap())),
            None
        );
    }

    #[test]
    fn foreign_and_malformed_keys_do_not_parse() {
        let k = Keys::default();
        for key in [
            "other/robot/bb1/pose",
            "gracenavx/robot/bb1/pose",
            "gracenav/robot/bb1",
            "gracenav/robot/bb1/pose/extra",
            "gracenav/robot/b*b/pose",
            "gracenav/robot//pose",
            "gracenav/robot/bb1/unknown",
            "gracenav/task/submit",
            "gracenav/robot/*/pose",
        ] {
            assert_eq!(k.parse_robot_key(key), None, "{key}");
        }
    }
}
