//! Which gracenav keys become MCAP channels, and with which schema.
//!
//! Only keys whose payload is one protocol message are recorded: a robot's
//! poses, switches, references and events, each obstacle source's updates,
//! and navd's map as a `map/get` reply. Liveliness tokens carry no payload and queries are not samples,
//! so neither has a channel.

use gracenav_proto::schema::{self, MessageSpec};
use gracenav_proto::{Keys, RobotTopic};

/// The MCAP message encoding of every channel: the JSON payload as sent.
pub const MESSAGE_ENCODING: &str = "json";
/// The MCAP schema encoding of every schema: JSON Schema (draft 2020-12).
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The channel metadata key that holds the recording's key prefix, so a
/// replay can move a recorded run under another prefix.
pub const PREFIX_METADATA: &str = "prefix";

/// The message that travels on `key` under `keys`' prefix, if the key is
/// one a recording keeps.
pub fn message_of(keys: &Keys, key: &str) -> Option<&'static MessageSpec> {
    let name = match keys.parse_robot_key(key) {
        Some(k) => match k.topic {
            RobotTopic::Pose => "pose_update",
            RobotTopic::Switch => "policy_switch",
            RobotTopic::Reference => "reference_sample",
            RobotTopic::Events => "event",
            RobotTopic::Alive => return None,
        },
        None if key == keys.map_get() => "map_get_reply",
        None if keys.parse_obstacle_key(key).is_some() => "obstacle_update",
        None => return None,
    };
    Some(schema::find(name).expect("every recorded message is in the protocol's list"))
}

/// The MCAP schema name of `spec`: the protocol's name for it, namespaced
/// as Foxglove's own schemas are (`foxglove.Grid`).
pub fn schema_name(spec: &MessageSpec) -> String {
    format!("gracenav.{}", spec.name)
}

/// The schema of `spec`'s channel, as a recording and the live view both
/// declare it: [`schema_name`], [`SCHEMA_ENCODING`], the message's JSON
/// Schema.
pub fn schema(spec: &MessageSpec) -> foxglove::Schema {
    let text = serde_json::to_vec(&(spec.schema)()).expect("a JSON value serialises");
    foxglove::Schema::new(schema_name(spec), SCHEMA_ENCODING, text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_recorded_key_has_its_message_and_others_have_none() {
        let keys = Keys::new("site/gn").unwrap();
        let cases = [
            ("site/gn/robot/bb1/pose", Some("pose_update")),
            ("site/gn/robot/bb1/switch", Some("policy_switch")),
            ("site/gn/robot/bb1/reference", Some("reference_sample")),
            ("site/gn/robot/bb1/events", Some("event")),
            ("site/gn/map/get", Some("map_get_reply")),
            ("site/gn/obstacles/lidar-1", Some("obstacle_update")),
            ("site/gn/obstacles/*", None),
            ("site/gn/robot/bb1/alive", None),
            ("site/gn/navd/alive", None),
            ("site/gn/task/submit", None),
            ("site/gn/robot/bb1/other", None),
            ("gracenav/robot/bb1/pose", None),
        ];
        for (key, want) in cases {
            assert_eq!(message_of(&keys, key).map(|s| s.name), want, "{key}");
        }
    }
}
