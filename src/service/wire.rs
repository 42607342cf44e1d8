//! What navd takes from the wire before decoding it: a query that would act
//! only on navd's exact key, and payloads only in an encoding navd reads.
//!
//! A Zenoh query on a key expression with wildcards (`gracenav/**`) reaches
//! every queryable it intersects. Answering a status or map get that way is
//! harmless, but a submit, cancel or map put must not happen because a peer
//! listed every key under the prefix: those are refused unless the query
//! names their key exactly.

use gracenav_proto::{Echo, ErrorCode, ProtoError};
use zenoh::bytes::Encoding;

/// Encodings navd reads as JSON: none declared (Zenoh's default,
/// `zenoh/bytes`, or `zenoh/string`), or JSON itself; a schema suffix
/// (`application/json;event`) is allowed.
const JSON_ENCODINGS: [&str; 4] = ["zenoh/bytes", "zenoh/string", "application/json", "text/json"];

/// `Ok` when a payload declared as `encoding` is read as JSON; else the
/// `bad_request` that names it and says what to send.
pub fn readable(encoding: &Encoding) -> Result<(), ProtoError> {
    let declared = encoding.to_string();
    let base = declared.split(';').next().unwrap_or_default();
    if JSON_ENCODINGS.contains(&base) {
        return Ok(());
    }
    Err(ProtoError::new(
        ErrorCode::BadRequest,
        format!(
            "encoding {} is not read by navd: send JSON, as application/json (or with no encoding)",
            Echo(&declared)
        ),
    ))
}

/// `Ok` when a query on `received` may act on navd's queryable at `key`:
/// only when it names `key` itself.
pub fn exact(received: &str, key: &str) -> Result<(), ProtoError> {
    if received == key {
        return Ok(());
    }
    Err(ProtoError::new(
        ErrorCode::BadRequest,
        format!(
            "{} is not {key}: a query that changes something must name navd's key exactly, without wildcards",
            Echo(received)
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_or_no_declared_encoding_is_read_and_anything_else_is_refused_by_name() {
        for ok in [
            Encoding::default(),
            Encoding::ZENOH_STRING,
            Encoding::APPLICATION_JSON,
            Encoding::TEXT_JSON,
            Encoding::APPLICATION_JSON.with_schema("task_submit"),
        ] {
            assert!(readable(&ok).is_ok(), "{ok}");
        }
        for bad in [
            Encoding::TEXT_PLAIN,
            Encoding::APPLICATION_CBOR,
            Encoding::APPLICATION_PROTOBUF,
            Encoding::from("application/x-made-up"),
        ] {
            let e = readable(&bad).unwrap_err();
            assert_eq!(e.code, ErrorCode::BadRequest);
            assert!(e.message.contains(&bad.to_string()), "{e}");
        }
    }

    #[test]
    fn only_the_exact_key_may_act() {
        let key = "gracenav/task/submit";
        assert!(exact(key, key).is_ok());
        for wild in ["gracenav/**", "gracenav/task/*", "**", "gracenav/task/sub*"] {
            let e = exact(wild, key).unwrap_err();
            assert_eq!(e.code, ErrorCode::BadRequest);
            assert!(e.message.contains(wild), "{e}");
        }
    }
}
