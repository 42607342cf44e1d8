//! MCAP recordings of a gracenav run: the pure core behind `navd record`,
//! `navd replay` and the demo's `demo.mcap`. No Zenoh and no async here:
//! the caller hands over (key, receive time, payload) and this module owns
//! how they land in the file.
//!
//! One MCAP channel per gracenav key, its topic the key itself
//! (`gracenav/robot/bb1/pose`), message encoding `json` (the payload exactly
//! as it travelled) and the message's JSON Schema from `proto/schema/`
//! (schema encoding `jsonschema`), so Foxglove, the `mcap` CLI or any MCAP
//! library decodes every channel without gracenav. Log times are receive
//! times in nanoseconds since the UNIX epoch, never decreasing on a
//! channel; publish times are the sender's Zenoh timestamp where it set one.
//!
//! The file is chunked (zstd) with a summary on [`Recording::finish`]. A
//! chunk is closed and handed to the operating system at least every
//! [`CHUNK_SPAN_NS`] of log time, and written whole, so a recorder that is
//! killed leaves a file that every MCAP reader reads up to its last chunk.
//!
//! # Layout
//!
//! - [`channel`]: which keys are recorded, and with which message's schema.
//! - [`writer`]: [`Recording`], the file being written.
//! - [`reader`]: [`Playback`], the messages of a file in the order written.

pub mod channel;
pub mod reader;
pub mod writer;

pub use channel::{message_of, MESSAGE_ENCODING, PREFIX_METADATA, SCHEMA_ENCODING};
pub use reader::{Playback, ReadError, Recorded};
pub use writer::{RecordError, Recording, Stats, Written, CHUNK_SPAN_NS};

#[cfg(test)]
mod tests;
