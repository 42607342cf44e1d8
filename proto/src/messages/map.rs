//! The map navd plans on: `{p}/map/get` and `{p}/map/put`.
//!
//! Maps travel as their files, not as parsed geometry, so that the wire format
//! is the file format users already edit and the parser lives in one place
//! (the core). Two formats: gracenav's own `shapes` YAML, and a ROS
//! map_server map (its YAML plus the PGM image, base64 in JSON).

use base64::engine::general_purpose::STANDARD;
use base64::Engine as _;
use std::borrow::Cow;

use schemars::{json_schema, JsonSchema, Schema, SchemaGenerator};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::codec::{bad_request_de, Message};
use crate::error::ProtoError;
use crate::ids::MapName;
use crate::validate::{at_most, ensure, Limits, Validate};

/// Client → navd on `{p}/map/get`: no fields. The reply is the [`MapData`]
/// of the map navd plans on.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct MapGet {}

/// A map file as it travels; on its own, the payload of `{p}/map/put`,
/// which replaces navd's map. The reply is the new [`MapVersion`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct MapFile {
    /// The map's name.
    pub name: MapName,
    /// How `text` (and `image`) are to be read.
    pub format: MapFormat,
    /// The map file's text: the shapes YAML, or the ROS map YAML.
    pub text: String,
    /// The ROS map's image (the PGM file's bytes), base64 in JSON; present
    /// exactly when `format` is `ros`. The YAML's `image:` entry is ignored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<Base64Bytes>,
}

impl MapFile {
    /// A shapes map named `name` of YAML `text`.
    pub fn shapes(name: MapName, text: impl Into<String>) -> MapFile {
        MapFile {
            name,
            format: MapFormat::Shapes,
            text: text.into(),
            image: None,
        }
    }

    /// A ROS map named `name`: its YAML `text` and its PGM image's bytes.
    pub fn ros(name: MapName, text: impl Into<String>, image: Vec<u8>) -> MapFile {
        MapFile {
            name,
            format: MapFormat::Ros,
            text: text.into(),
            image: Some(Base64Bytes(image)),
        }
    }

    /// The map file `name` travels as, from its YAML `text` and, for a ROS
    /// map, its image's bytes: a ROS map if there is an image, else a
    /// shapes map. For a file read from disk (navd's startup map, navctl's
    /// map put), where the image is what tells the formats apart.
    pub fn new(name: MapName, text: impl Into<String>, image: Option<Vec<u8>>) -> MapFile {
        match image {
            Some(image) => MapFile::ros(name, text, image),
            None => MapFile::shapes(name, text),
        }
    }
}

/// The formats a map can travel in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum MapFormat {
    /// gracenav's YAML of bounds and obstacle shapes, documented in
    /// `maps/README.md` (no robot radius: navd adds its own).
    Shapes,
    /// A ROS map_server map: the YAML (resolution, origin, thresholds, negate)
    /// and a PGM occupancy image.
    Ros,
}

/// navd → client: the map navd plans on, with its version.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct MapData {
    /// A hex SHA-256 (64 digits) of the map's bytes: of a shapes map's YAML
    /// text; of a ROS map's YAML length (8 bytes, little-endian), YAML text
    /// and image. Any change to those bytes (a comment, a space) gives a new
    /// version, and the same bytes always the same one. Trees are cached
    /// per version.
    pub version: String,
    /// The map file.
    #[serde(flatten)]
    pub map: MapFile,
}

/// navd → client: the name and version of the map navd now plans on.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct MapVersion {
    /// The map's name.
    pub name: MapName,
    /// Its version, as a map get reply gives it: a hex SHA-256 (64 digits)
    /// of the map's bytes.
    pub version: String,
}

/// Bytes that travel as a base64 string (RFC 4648, standard alphabet, padded).
#[derive(Clone, PartialEq, Eq, Default)]
pub struct Base64Bytes(pub Vec<u8>);

impl std::fmt::Debug for Base64Bytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // An image's bytes are noise in a log; its size is what helps.
        write!(f, "Base64Bytes({} bytes)", self.0.len())
    }
}

impl Serialize for Base64Bytes {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&STANDARD.encode(&self.0))
    }
}

impl<'de> Deserialize<'de> for Base64Bytes {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = Cow::<str>::deserialize(d)?;
        STANDARD.decode(text.as_bytes()).map(Base64Bytes).map_err(|e| {
            bad_request_de(format_args!(
                "the image is not base64 ({e}): encode the file's bytes with RFC 4648's standard alphabet, padded, on one line (e.g. Python's base64.b64encode)"
            ))
        })
    }
}

impl JsonSchema for Base64Bytes {
    fn schema_name() -> Cow<'static, str> {
        "Base64Bytes".into()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        json_schema!({
            "type": "string",
            "contentEncoding": "base64",
            "description": "Bytes as base64 (RFC 4648, standard alphabet, padded).",
        })
    }
}

impl Validate for MapGet {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        Ok(())
    }
}

impl Validate for MapFile {
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        ensure(!self.text.is_empty(), || "the map text is empty".into())?;
        let image_len = self.image.as_ref().map_or(0, |i| i.0.len());
        at_most("map bytes", self.text.len() + image_len, limits.max_map_bytes)?;
        let needs_image = self.format == MapFormat::Ros;
        ensure(self.image.is_some() == needs_image, || {
            if needs_image {
                "a ros map needs its PGM image in \"image\"".into()
            } else {
                "a shapes map has no image".into()
            }
        })
    }
}

impl Validate for MapData {
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        ensure(!self.version.is_empty(), || "the map version is empty".into())?;
        self.map.validate(limits)
    }
}

impl Validate for MapVersion {
    fn validate(&self, _: &Limits) -> Result<(), ProtoError> {
        ensure(!self.version.is_empty(), || "the map version is empty".into())
    }
}

impl Message for MapGet {}
impl Message for MapFile {}
