//! JSON Schema (draft 2020-12) of every message, generated from the Rust
//! types with schemars, so non-Rust clients validate against exactly what
//! this crate decodes. The committed copies live in `proto/schema/` and a test
//! fails when they drift from the code.

use schemars::SchemaGenerator;
use serde_json::{json, Value};

use crate::codec::{decode, Message, SCHEMA_FIELD, SCHEMA_VERSION};
use crate::error::ProtoError;
use crate::messages::event::Event;
use crate::messages::map::{MapData, MapFile, MapGet, MapVersion};
use crate::messages::obstacle::ObstacleUpdate;
use crate::messages::pose::PoseUpdate;
use crate::messages::switch::{PolicySwitch, ReferenceSample};
use crate::messages::task::{TaskCancel, TaskList, TaskStatus, TaskStatusRequest, TaskSubmit};
use crate::reply::Reply;

/// One payload type as published: its file name and its schema.
#[derive(Debug, Clone, Copy)]
pub struct MessageSpec {
    /// The file stem in `proto/schema/` (`pose_update` → `pose_update.json`).
    pub name: &'static str,
    /// Its JSON Schema, `schema` field included.
    pub schema: fn() -> Value,
    /// Decodes a payload as this message, for tests and tools that hold only the name.
    pub check: fn(&[u8]) -> Result<(), ProtoError>,
}

const fn spec<T: Message>(name: &'static str) -> MessageSpec {
    MessageSpec {
        name,
        schema: schema_of::<T>,
        check: check::<T>,
    }
}

fn check<T: Message>(bytes: &[u8]) -> Result<(), ProtoError> {
    decode::<T>(bytes).map(drop)
}

/// Every payload of the protocol: requests, replies, streams.
pub const MESSAGES: &[MessageSpec] = &[
    spec::<PoseUpdate>("pose_update"),
    spec::<PolicySwitch>("policy_switch"),
    spec::<ReferenceSample>("reference_sample"),
    spec::<Event>("event"),
    spec::<ObstacleUpdate>("obstacle_update"),
    spec::<TaskSubmit>("task_submit"),
    spec::<Reply<TaskStatus>>("task_submit_reply"),
    spec::<TaskCancel>("task_cancel"),
    spec::<Reply<TaskStatus>>("task_cancel_reply"),
    spec::<TaskStatusRequest>("task_status"),
    spec::<Reply<TaskList>>("task_status_reply"),
    spec::<MapGet>("map_get"),
    spec::<Reply<MapData>>("map_get_reply"),
    spec::<MapFile>("map_put"),
    spec::<Reply<MapVersion>>("map_put_reply"),
];

/// The JSON Schema of message `T` as it travels: the type's own schema plus
/// the envelope's required `"schema": 2`.
pub fn schema_of<T: Message>() -> Value {
    let mut root = SchemaGenerator::default().into_root_schema_for::<T>().to_value();
    let obj = root.as_object_mut().expect("a message's schema is a JSON object");
    let version = json!({
        "description": "Protocol version: the receiver rejects any other with `schema_version`.",
        "type": "integer",
        "const": SCHEMA_VERSION,
    });
    let properties = obj.entry("properties").or_insert_with(|| json!({}));
    properties
        .as_object_mut()
        .expect("\"properties\" is an object")
        .insert(SCHEMA_FIELD.to_owned(), version);
    let required = obj.entry("required").or_insert_with(|| json!([]));
    required
        .as_array_mut()
        .expect("\"required\" is an array")
        .insert(0, json!(SCHEMA_FIELD));
    // schemars closes the variants of an enum at the root (the reply
    // envelope); the decoder ignores unknown fields there as everywhere, and
    // a closed variant would even forbid the version field.
    for variant in obj
        .get_mut("oneOf")
        .and_then(Value::as_array_mut)
        .into_iter()
        .flatten()
    {
        if let Some(v) = variant.as_object_mut() {
            v.remove("additionalProperties");
        }
    }
    root
}

/// The spec of the message named `name`.
pub fn find(name: &str) -> Option<&'static MessageSpec> {
    MESSAGES.iter().find(|m| m.name == name)
}
