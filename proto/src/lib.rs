//! The gracenav wire protocol: what travels between `navd`, the executors
//! (robots, `simbot`) and clients (`navctl`, Python scripts), and on which
//! Zenoh keys.
//!
//! This crate owns the messages, their JSON encoding with its `"schema": 2`
//! version field, the checks every received payload goes through, the key
//! expressions, and the JSON Schemas published in `proto/schema/`. It owns no
//! behaviour: planning and supervision are the core's (`gracenav`), transport
//! is the service's. It depends on neither, nor on zenoh, so any client can
//! use it. `proto/README.md` documents each key for non-Rust clients.
//!
//! # Layout
//!
//! - [`keys`]: the key expressions under one configurable prefix, and
//!   parsers for per-robot and obstacle keys.
//! - [`messages`]: every message, one module per concern (pose, switch,
//!   event, obstacle, task, map).
//! - [`reply`]: the `ok`/`error` envelope of query replies.
//! - [`echo`]: bounded quotes of a peer's values in errors and logs.
//! - [`error`]: the stable [`ErrorCode`]s and [`ProtoError`].
//! - [`codec`]: [`encode`] and [`decode`] with the version check.
//! - [`validate`]: [`Limits`] and the [`Validate`] checks beyond shape.
//! - [`ids`]: robot, task, map, source and obstacle ids, switch ids.
//! - [`schema`]: the JSON Schema of every message.
//!
//! # Example
//!
//! ```
//! use gracenav_proto::{decode, encode, Keys, PoseUpdate, RobotId};
//!
//! let keys = Keys::new("gracenav")?;
//! let robot = RobotId::new("bb1")?;
//! assert_eq!(keys.pose(&robot), "gracenav/robot/bb1/pose");
//!
//! let pose = PoseUpdate { time: 12.5, state: [1.0, 2.0, 0.1, 0.0], lean: [0.01, 0.0], executing: None };
//! let bytes = encode(&pose)?;
//! assert!(bytes.starts_with(br#"{"schema":2,"#));
//! assert_eq!(decode::<PoseUpdate>(&bytes)?, pose);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod codec;
pub mod echo;
pub mod error;
mod finite;
pub mod ids;
pub mod keys;
pub mod messages;
pub mod reply;
pub mod schema;
pub mod validate;

pub use codec::{decode, decode_with, encode, encode_pretty, Message, ENCODING, SCHEMA_VERSION};
pub use echo::{clip_message, echo, Echo};
pub use error::{ErrorCode, ProtoError};
pub use ids::{IdError, MapName, ObstacleId, RobotId, SourceId, SwitchId, TaskId};
pub use keys::{KeyError, Keys, Query, RobotKey, RobotTopic};
pub use messages::event::{Event, EventKind, MAX_LISTED_OBSTACLES};
pub use messages::map::{Base64Bytes, MapData, MapFile, MapFormat, MapGet, MapVersion};
pub use messages::obstacle::{
    obstacle_name, Obstacle, ObstacleShape, ObstacleUpdate, MAX_OBSTACLES, MAX_OBSTACLE_COORDINATE,
    MAX_OBSTACLE_EXTENT, MAX_OBSTACLE_SPEED, MAX_OBSTACLE_TTL, MAX_OBSTACLE_UPDATE_BYTES,
};
pub use messages::pose::{Executing, PoseUpdate};
pub use messages::switch::{
    encode_switch, AxisReference, EncodedBody, Feedback, Funnel, PolicySwitch, Radii, Reference,
    ReferencePoint, ReferenceSample, SwitchHeader, SwitchPayload, SwitchStart, TubeSample,
};
pub use messages::task::{
    Goal, Loops, MovingGoal, Optimality, Progress, Start, TaskCancel, TaskList, TaskState, TaskStatus,
    TaskStatusRequest, TaskSubmit, TaskTimes,
};
pub use reply::Reply;
pub use validate::{Limits, Validate};
