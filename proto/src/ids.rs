//! Identifiers: robots, tasks, maps, obstacle sources and obstacles, and
//! policy switches.
//!
//! Robot, task, map, source and obstacle ids end up inside Zenoh key
//! expressions, file names or event text (`"{source}/{id}"`),
//! so they are restricted to `[A-Za-z0-9_-]{1,64}`: no `/`, no wildcards, no
//! surprises in a shell. The check runs when an id is built and when one is
//! deserialized, so an id in hand is always valid.

use std::borrow::Cow;
use std::fmt;

use schemars::{json_schema, JsonSchema, Schema, SchemaGenerator};
use serde::{Deserialize, Serialize};

/// The longest id accepted (characters).
pub const ID_MAX_LEN: usize = 64;

/// The JSON Schema pattern every id matches.
pub const ID_PATTERN: &str = "^[A-Za-z0-9_-]{1,64}$";

/// An id that breaks the `[A-Za-z0-9_-]{1,64}` rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid {kind} {value}: use 1 to 64 characters from A-Z, a-z, 0-9, '_' and '-'")]
pub struct IdError {
    /// What the id was for ("robot id", "task id", "map name", "source id",
    /// "obstacle id").
    pub kind: &'static str,
    /// The rejected text as [`Echo`](crate::Echo) quotes it: in quotes,
    /// cut to a readable length.
    pub value: String,
}

fn check_id(kind: &'static str, s: &str) -> Result<(), IdError> {
    let ok = !s.is_empty()
        && s.len() <= ID_MAX_LEN
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        // An attacker's megabyte-long id should not become a megabyte-long log line.
        Err(IdError {
            kind,
            value: crate::echo(s),
        })
    }
}

macro_rules! string_id {
    ($(#[$doc:meta])* $name:ident, $article:literal $kind:literal) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(try_from = "String")]
        pub struct $name(String);

        impl $name {
            /// The id, if `s` follows the `[A-Za-z0-9_-]{1,64}` rule.
            pub fn new(s: impl Into<String>) -> Result<Self, IdError> {
                let s = s.into();
                check_id($kind, &s)?;
                Ok($name(s))
            }

            /// The id as text.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl TryFrom<String> for $name {
            type Error = IdError;
            fn try_from(s: String) -> Result<Self, IdError> {
                $name::new(s)
            }
        }

        impl std::str::FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                $name::new(s)
            }
        }

        impl AsRef<str> for $name {
            fn as_ref(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl JsonSchema for $name {
            fn schema_name() -> Cow<'static, str> {
                stringify!($name).into()
            }

            fn json_schema(_: &mut SchemaGenerator) -> Schema {
                json_schema!({
                    "type": "string",
                    "pattern": ID_PATTERN,
                    "description": concat!($article, " ", $kind, ": 1 to 64 characters from A-Z, a-z, 0-9, '_' and '-'."),
                })
            }
        }
    };
}

string_id!(
    /// A robot's id: the `{id}` in `{prefix}/robot/{id}/…` keys.
    RobotId,
    "A" "robot id"
);

string_id!(
    /// A task's id, assigned by navd when it accepts the task.
    TaskId,
    "A" "task id"
);

string_id!(
    /// A map's name.
    MapName,
    "A" "map name"
);

string_id!(
    /// An obstacle source's id: the `{source}` in `{prefix}/obstacles/{source}`
    /// (a camera, a tracker, a script). Chosen by the source; two sources
    /// must not share one, since each update replaces the source's list.
    SourceId,
    "A" "source id"
);

string_id!(
    /// An obstacle's id within its source's updates, chosen by the source:
    /// the same id in the next update is the same obstacle (moved, resized).
    /// Unique within one update, not across sources: navd names an obstacle
    /// `"{source}/{id}"`.
    ObstacleId,
    "An" "obstacle id"
);

/// A policy switch's id: counts up per robot from 1, so "after switch N" and
/// "executing switch N" are unambiguous for the life of a navd.
/// A JSON integer; an integral float such as `42.0` is read as one (JSON
/// Schema's integers include it), `42.5` is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, JsonSchema)]
#[serde(transparent)]
pub struct SwitchId(pub u64);

impl<'de> Deserialize<'de> for SwitchId {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::{Error, Unexpected, Visitor};

        struct SwitchIdVisitor;

        impl Visitor<'_> for SwitchIdVisitor {
            type Value = SwitchId;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a switch id (a whole number ≥ 0)")
            }

            fn visit_u64<E: Error>(self, n: u64) -> Result<SwitchId, E> {
                Ok(SwitchId(n))
            }

            fn visit_i64<E: Error>(self, n: i64) -> Result<SwitchId, E> {
                u64::try_from(n)
                    .map(SwitchId)
                    .map_err(|_| E::invalid_value(Unexpected::Signed(n), &self))
            }

            fn visit_f64<E: Error>(self, v: f64) -> Result<SwitchId, E> {
                crate::messages::whole_number(v, u64::MAX)
                    .map(SwitchId)
                    .ok_or_else(|| E::invalid_value(Unexpected::Float(v), &self))
            }
        }

        d.deserialize_u64(SwitchIdVisitor)
    }
}

impl fmt::Display for SwitchId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_ids_follow_the_key_safe_rule() {
        for good in ["bb1", "A-z_09", &"x".repeat(ID_MAX_LEN)] {
            assert!(RobotId::new(good).is_ok(), "{good}");
        }
        for bad in ["", "a/b", "a*", "$x", "bb 1", "é", &"x".repeat(ID_MAX_LEN + 1)] {
            assert!(RobotId::new(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn source_and_obstacle_ids_follow_the_same_rule() {
        for good in ["cam-1", "lidar_tracker", &"x".repeat(ID_MAX_LEN)] {
            assert!(SourceId::new(good).is_ok(), "{good}");
            assert!(ObstacleId::new(good).is_ok(), "{good}");
        }
        for bad in ["", "cam/1", "a*", "person 1", &"x".repeat(ID_MAX_LEN + 1)] {
            assert!(SourceId::new(bad).is_err(), "{bad:?}");
            assert!(ObstacleId::new(bad).is_err(), "{bad:?}");
        }
        let err = serde_json::from_str::<ObstacleId>("\"a/b\"").unwrap_err();
        assert!(err.to_string().contains("invalid obstacle id \"a/b\""), "{err}");
        let err = SourceId::new("").unwrap_err();
        assert!(err.to_string().starts_with("invalid source id \"\""), "{err}");
    }

    #[test]
    fn deserializing_an_invalid_id_fails() {
        assert!(serde_json::from_str::<TaskId>("\"ok-1\"").is_ok());
        let err = serde_json::from_str::<TaskId>("\"no/slash\"").unwrap_err();
        assert!(err.to_string().contains("invalid task id"), "{err}");
    }

    #[test]
    fn switch_ids_are_whole_numbers() {
        assert_eq!(serde_json::from_str::<SwitchId>("42").unwrap(), SwitchId(42));
        assert_eq!(serde_json::from_str::<SwitchId>("42.0").unwrap(), SwitchId(42));
        for bad in ["42.5", "-1", "-1.0", "\"42\"", "1e300"] {
            assert!(serde_json::from_str::<SwitchId>(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_huge_invalid_id_is_cut_in_the_error() {
        let err = MapName::new("/".repeat(10_000)).unwrap_err();
        assert!(err.to_string().len() < 300);
    }
}
