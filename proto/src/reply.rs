//! The reply envelope of every query: `{"schema":2,"ok":…}` or
//! `{"schema":2,"error":{"code":…,"message":…}}`.

use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize};

use crate::codec::Message;
use crate::error::ProtoError;
use crate::validate::{Limits, Validate};

/// A query's answer: its result, or why there is none.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Reply<T> {
    /// The query succeeded.
    Ok(T),
    /// The query failed.
    Error(ProtoError),
}

/// The envelope as read: serde's own enum decoding would refuse any field
/// beside `ok` or `error`, where every other message ignores unknown fields.
#[derive(Deserialize)]
struct Envelope<T> {
    ok: Option<T>,
    error: Option<ProtoError>,
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Reply<T> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match Envelope::deserialize(d)? {
            Envelope {
                ok: Some(t),
                error: None,
            } => Ok(Reply::Ok(t)),
            Envelope {
                ok: None,
                error: Some(e),
            } => Ok(Reply::Error(e)),
            _ => Err(serde::de::Error::custom(
                "a reply has exactly one of \"ok\" and \"error\"",
            )),
        }
    }
}

impl<T> Reply<T> {
    /// The reply as a `Result`, for `?`.
    pub fn into_result(self) -> Result<T, ProtoError> {
        match self {
            Reply::Ok(t) => Ok(t),
            Reply::Error(e) => Err(e),
        }
    }
}

impl<T> From<Result<T, ProtoError>> for Reply<T> {
    fn from(r: Result<T, ProtoError>) -> Self {
        match r {
            Ok(t) => Reply::Ok(t),
            Err(e) => Reply::Error(e),
        }
    }
}

impl<T: Validate> Validate for Reply<T> {
    fn validate(&self, limits: &Limits) -> Result<(), ProtoError> {
        match self {
            Reply::Ok(t) => t.validate(limits),
            Reply::Error(_) => Ok(()),
        }
    }
}

impl<T> Message for Reply<T> where T: Serialize + serde::de::DeserializeOwned + JsonSchema + Validate {}
