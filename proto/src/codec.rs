//! Bytes ⇄ messages: JSON with a `"schema"` version field, checked on the
//! way in and the way out.
//!
//! The version lives in the envelope, not in every Rust struct: the types stay
//! plain, and a payload from a newer or older peer is reported as
//! `schema_version` before its shape is even looked at, instead of as a
//! confusing `bad_json`.

use std::fmt;

use schemars::JsonSchema;
use serde::de::{self, DeserializeOwned, Deserializer, MapAccess, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};
use serde_json::error::Category;
use serde_json::Value;

use crate::echo::{clip_message, echo};
use crate::error::{ErrorCode, ProtoError};
use crate::finite::first_non_finite;
use crate::validate::{Limits, Validate};

/// The version of the messages and keys of this crate, carried as
/// `"schema": 2` in every payload. See the README's versioning policy.
pub const SCHEMA_VERSION: u64 = 2;

/// The Zenoh encoding of every payload (`Encoding::APPLICATION_JSON`).
pub const ENCODING: &str = "application/json";

/// The name of the version field in every payload.
pub const SCHEMA_FIELD: &str = "schema";

/// A type that travels on its own as a payload (not merely inside another
/// message). Only these can be [`encode`]d and [`decode`]d.
pub trait Message: Serialize + DeserializeOwned + JsonSchema + Validate {}

/// What the first pass of [`decode_with`] reads: the `schema` field, after
/// reading every other value through [`Scan`].
struct Envelope {
    schema: Option<Value>,
}

impl<'de> Deserialize<'de> for Envelope {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct EnvelopeVisitor;

        impl<'de> Visitor<'de> for EnvelopeVisitor {
            type Value = Envelope;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a JSON object")
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Envelope, A::Error> {
                let mut schema = None;
                while let Some(key) = map.next_key::<Key>()? {
                    match key {
                        Key::Schema if schema.is_some() => {
                            return Err(de::Error::duplicate_field(SCHEMA_FIELD))
                        }
                        Key::Schema => schema = Some(map.next_value::<Value>()?),
                        Key::Other => {
                            map.next_value::<Scan>()?;
                        }
                    }
                }
                Ok(Envelope { schema })
            }
        }

        d.deserialize_map(EnvelopeVisitor)
    }
}

/// A top-level field name of a payload, without allocating it.
enum Key {
    Schema,
    Other,
}

impl<'de> Deserialize<'de> for Key {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct KeyVisitor;

        impl Visitor<'_> for KeyVisitor {
            type Value = Key;

            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a field name")
            }

            fn visit_str<E: de::Error>(self, s: &str) -> Result<Key, E> {
                Ok(if s == SCHEMA_FIELD {
                    Key::Schema
                } else {
                    Key::Other
                })
            }
        }

        d.deserialize_identifier(KeyVisitor)
    }
}

/// Any JSON value, read and dropped, with every number parsed: serde's
/// `IgnoredAny` would skip numbers unread, so that `1e999` in a field the
/// message does not know would pass where the README promises `not_finite`.
struct Scan;

impl<'de> Deserialize<'de> for Scan {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(ScanVisitor)
    }
}

struct ScanVisitor;

impl<'de> Visitor<'de> for ScanVisitor {
    type Value = Scan;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E: de::Error>(self, _: bool) -> Result<Scan, E> {
        Ok(Scan)
    }

    fn visit_i64<E: de::Error>(self, _: i64) -> Result<Scan, E> {
        Ok(Scan)
    }

    fn visit_u64<E: de::Error>(self, _: u64) -> Result<Scan, E> {
        Ok(Scan)
    }

    fn visit_f64<E: de::Error>(self, _: f64) -> Result<Scan, E> {
        // serde_json refuses a literal that overflows before it gets here.
        Ok(Scan)
    }

    fn visit_str<E: de::Error>(self, _: &str) -> Result<Scan, E> {
        Ok(Scan)
    }

    fn visit_unit<E: de::Error>(self) -> Result<Scan, E> {
        Ok(Scan)
    }

    fn visit_none<E: de::Error>(self) -> Result<Scan, E> {
        Ok(Scan)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Scan, A::Error> {
        while seq.next_element::<Scan>()?.is_some() {}
        Ok(Scan)
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Scan, A::Error> {
        while map.next_entry::<Scan, Scan>()?.is_some() {}
        Ok(Scan)
    }
}

#[derive(Serialize)]
struct Versioned<'a, T> {
    schema: u64,
    #[serde(flatten)]
    body: &'a T,
}

/// The payload bytes of `msg`, with its `schema` field.
///
/// Fails with `not_finite` if a float is NaN or infinite: JSON cannot carry
/// one, and serde_json would silently write `null` in its place.
pub fn encode<T: Message>(msg: &T) -> Result<Vec<u8>, ProtoError> {
    serde_json::to_vec(&versioned(msg)?).map_err(cannot_encode)
}

/// Like [`encode`], indented for people: logs, docs, a CLI's output.
pub fn encode_pretty<T: Message>(msg: &T) -> Result<String, ProtoError> {
    serde_json::to_string_pretty(&versioned(msg)?).map_err(cannot_encode)
}

fn versioned<T: Message>(msg: &T) -> Result<Versioned<'_, T>, ProtoError> {
    check_finite(msg)?;
    Ok(Versioned {
        schema: SCHEMA_VERSION,
        body: msg,
    })
}

pub(crate) fn cannot_encode(e: serde_json::Error) -> ProtoError {
    ProtoError::new(ErrorCode::Internal, format!("cannot encode: {e}"))
}

/// A message from payload bytes, under the default [`Limits`].
pub fn decode<T: Message>(bytes: &[u8]) -> Result<T, ProtoError> {
    decode_with(bytes, &Limits::default())
}

/// A message from payload bytes, checked in the order a client can act on:
///
/// 1. size ≤ `limits.max_payload_bytes`, else `bad_request`;
/// 2. JSON syntax, else `bad_json` (`not_finite` for a number that overflows
///    to infinity, such as `1e999`, and for `NaN` or `Infinity` tokens);
/// 3. `"schema": 2`, else `schema_version`;
/// 4. the message's shape, else `bad_json` (`bad_request` for a value of
///    the right type that cannot be used: an image that is not base64);
/// 5. every float finite, else `not_finite`;
/// 6. the message's own [`Validate`] checks (`bad_request`, `too_many_goals`).
///
/// Unknown fields are ignored (see the README's versioning policy), once
/// step 2 has checked their syntax and numbers. Integer fields (`schema`,
/// loop counts, switch ids) accept integral floats such as `1.0`.
pub fn decode_with<T: Message>(bytes: &[u8], limits: &Limits) -> Result<T, ProtoError> {
    if bytes.len() > limits.max_payload_bytes {
        return Err(ProtoError::new(
            ErrorCode::BadRequest,
            format!(
                "payload of {} bytes exceeds the limit of {}",
                bytes.len(),
                limits.max_payload_bytes
            ),
        ));
    }
    // Two passes over the bytes rather than one through a `Value` tree: the
    // first keeps only `schema` (reading the rest without allocating, which
    // checks the syntax and that every number, in known fields or not, fits
    // a float), the second the message itself; a tenth of the allocations.
    let envelope: Envelope = serde_json::from_slice(bytes).map_err(|e| match e.classify() {
        Category::Data => ProtoError::new(
            ErrorCode::BadJson,
            format!("a message is a JSON object: {}", clip_message(&e.to_string())),
        ),
        _ => syntax_error(e, bytes),
    })?;
    match envelope.schema {
        // `1.0` too: JSON Schema's integers include it.
        Some(v) if is_version(&v) => {}
        Some(v) => {
            return Err(ProtoError::new(
                ErrorCode::SchemaVersion,
                format!(
                    "message has schema {}, this side speaks {SCHEMA_VERSION}",
                    echo(&v.to_string())
                ),
            ))
        }
        None => {
            return Err(ProtoError::new(
                ErrorCode::SchemaVersion,
                format!("message has no \"schema\" field; this side speaks {SCHEMA_VERSION}"),
            ))
        }
    }
    let msg: T = serde_json::from_slice(bytes).map_err(|e| match syntax_error(e, bytes) {
        // The first pass skipped over numbers without reading them.
        err if err.code == ErrorCode::NotFinite => err,
        err => match err.message.strip_prefix(BAD_REQUEST_MARK) {
            Some(message) => ProtoError::new(ErrorCode::BadRequest, message),
            None => ProtoError::new(ErrorCode::BadJson, err.message),
        },
    })?;
    check_finite(&msg)?;
    msg.validate(limits)?;
    Ok(msg)
}

/// Whether `v` is [`SCHEMA_VERSION`], written as an integer or as an
/// integral float.
fn is_version(v: &Value) -> bool {
    v.as_u64() == Some(SCHEMA_VERSION) || v.as_f64() == Some(SCHEMA_VERSION as f64)
}

pub(crate) fn check_finite<T: Serialize>(msg: &T) -> Result<(), ProtoError> {
    match first_non_finite(msg) {
        None => Ok(()),
        Some(path) => Err(ProtoError::new(
            ErrorCode::NotFinite,
            format!("{path} is not a finite number"),
        )),
    }
}

fn syntax_error(e: serde_json::Error, bytes: &[u8]) -> ProtoError {
    // serde_json refuses float literals that overflow f64 rather than making
    // them infinite, and reports no error kind for it, only this message.
    let overflow = e.to_string().starts_with("number out of range");
    let code = if overflow || at_non_finite_token(&e, bytes) {
        ErrorCode::NotFinite
    } else {
        ErrorCode::BadJson
    };
    ProtoError::new(code, clip_message(&e.to_string()))
}

/// Starts the message of a deserialisation error that [`decode_with`]
/// reports as `bad_request` rather than `bad_json`: the JSON has the
/// message's shape, but a value in it is unusable (an image that is not
/// base64). No serde or serde_json message starts with it, and a peer
/// cannot make one start with it: only this crate's own custom errors do.
const BAD_REQUEST_MARK: &str = "\u{1}bad_request\u{1}";

/// A deserialisation error that [`decode_with`] reports as `bad_request`
/// with `message` (see [`BAD_REQUEST_MARK`]).
pub(crate) fn bad_request_de<E: serde::de::Error>(message: impl std::fmt::Display) -> E {
    E::custom(format_args!("{BAD_REQUEST_MARK}{message}"))
}

/// Whether the syntax error sits on `NaN` or `Infinity`: not JSON, but what
/// Python's `json.dumps` writes for a non-finite float, so worth naming.
fn at_non_finite_token(e: &serde_json::Error, bytes: &[u8]) -> bool {
    let line = bytes.split(|&b| b == b'\n').nth(e.line().saturating_sub(1));
    let rest = line.and_then(|l| l.get(e.column().saturating_sub(1)..));
    rest.is_some_and(|r| r.starts_with(b"NaN") || r.starts_with(b"Infinity"))
}
