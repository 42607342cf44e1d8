//! [`Recording`]: one MCAP file being written, a channel per key and per
//! view topic.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use gracenav_proto::schema::MessageSpec;
use gracenav_proto::{Keys, ProtoError};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use crate::view::{Frame, Message as ViewMessage};

use super::channel::{message_of, schema, MESSAGE_ENCODING, PREFIX_METADATA};

/// Longest a chunk stays open, in log time (1 s): a recorder killed
/// mid-run loses at most this much of what it had received.
pub const CHUNK_SPAN_NS: u64 = 1_000_000_000;

/// Largest uncompressed chunk (bytes): a burst of switches closes a chunk
/// before its second is up, which bounds the memory a chunk holds.
const CHUNK_BYTES: u64 = 1 << 20;

/// A recording could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be created.
    #[error("cannot create {path}: {source}")]
    Create {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The MCAP writer failed (the disk is full, the file was removed…);
    /// what was flushed before stays readable.
    #[error("writing the recording: {0}")]
    Write(#[from] mcap::McapError),
    /// More distinct keys than an MCAP file has channel ids.
    #[error("more than {} channels", u16::MAX)]
    TooManyChannels,
}

/// What became of one sample handed to [`Recording::write`].
#[derive(Debug, Clone, PartialEq)]
pub enum Written {
    /// Written on its key's channel.
    Message,
    /// Not a key a recording keeps (see [`message_of`]): dropped.
    Foreign,
    /// Its payload is not the message its key carries: dropped, since a
    /// channel holds only what its schema describes.
    Invalid(ProtoError),
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Stats {
    /// Messages written.
    pub messages: u64,
    /// Messages written per channel (topic).
    pub per_channel: BTreeMap<String, u64>,
    /// Samples dropped because their key is not recorded.
    pub foreign: u64,
    /// Samples dropped because their payload did not decode, per key.
    pub invalid: BTreeMap<String, u64>,
}

/// One channel of the file.
struct Channel {
    id: u16,
    /// The log time of its last message: the next is never earlier.
    last: u64,
    sequence: u32,
}

/// An MCAP file being written: chunked, zstd-compressed, a chunk closed at
/// least every [`CHUNK_SPAN_NS`] of log time, the summary written by
/// [`finish`](Self::finish).
pub struct Recording<W: Write + Seek> {
    keys: Keys,
    writer: Writer<W>,
    /// Schema id per schema name.
    schemas: HashMap<String, u16>,
    channels: HashMap<String, Channel>,
    /// The log time of the open chunk's first message.
    chunk_opened: Option<u64>,
    stats: Stats,
}

impl Recording<BufWriter<File>> {
    /// Create (or truncate) the file at `path` and start a recording of the
    /// keys under `keys`' prefix.
    pub fn create(path: &Path, keys: Keys) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.display().to_string(),
            source,
        })?;
        Recording::new(BufWriter::new(file), keys)
    }
}

impl<W: Write + Seek> Recording<W> {
    /// Start a recording of the keys under `keys`' prefix into `out`.
    pub fn new(out: W, keys: Keys) -> Result<Self, RecordError> {
        let options = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            // The recorder shares the machine with navd: one thread.
            .compression_threads(0)
            .chunk_size(Some(CHUNK_BYTES))
            // Chunks are built in memory and written whole: a killed
            // recorder leaves complete chunks, never a chunk whose length
            // was still to be patched in by a seek.
            .disable_seeking(true)
            .library(format!("gracenav {}", env!("CARGO_PKG_VERSION")));
        let mut writer = options.create(out)?;
        writer.write_metadata(&Metadata {
            name: "gracenav".to_owned(),
            metadata: BTreeMap::from([
                (PREFIX_METADATA.to_owned(), keys.prefix().to_owned()),
                ("version".to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
            ]),
        })?;
        Ok(Recording {
            keys,
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            chunk_opened: None,
            stats: Stats::default(),
        })
    }

    /// Record `payload`, received on `key` at `log_time` (ns since the UNIX
    /// epoch; raised to the channel's last log time if earlier) and sent at
    /// `publish_time` if the sender stamped it.
    pub fn write(
        &mut self,
        key: &str,
        log_time: u64,
        publish_time: Option<u64>,
        payload: &[u8],
    ) -> Result<Written, RecordError> {
        let Some(spec) = message_of(&self.keys, key) else {
            self.stats.foreign += 1;
            return Ok(Written::Foreign);
        };
        if let Err(e) = (spec.check)(payload) {
            *self.stats.invalid.entry(key.to_owned()).or_default() += 1;
            return Ok(Written::Invalid(e));
        }
        self.channel(key, spec)?;
        self.put(key, log_time, publish_time, payload)?;
        Ok(Written::Message)
    }

    /// Record a view frame ([`crate::view`]) on its topic, in Foxglove's
    /// schema of its message (protobuf).
    pub fn write_frame(&mut self, frame: &Frame) -> Result<(), RecordError> {
        self.view_channel(&frame.topic, &frame.message)?;
        self.put(&frame.topic, frame.log_time, None, &frame.message.encode())
    }

    /// `payload` on `topic`'s channel, added before.
    fn put(
        &mut self,
        topic: &str,
        log_time: u64,
        publish_time: Option<u64>,
        payload: &[u8],
    ) -> Result<(), RecordError> {
        self.tick(log_time)?;
        let channel = self.channels.get_mut(topic).expect("its channel was added");
        let log_time = log_time.max(channel.last);
        channel.last = log_time;
        channel.sequence = channel.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id: channel.id,
            sequence: channel.sequence,
            log_time,
            publish_time: publish_time.unwrap_or(log_time),
        };
        self.writer.write_to_known_channel(&header, payload)?;
        self.chunk_opened.get_or_insert(log_time);
        self.stats.messages += 1;
        *self.stats.per_channel.entry(topic.to_owned()).or_default() += 1;
        Ok(())
    }

    /// Close the open chunk and hand it to the operating system if it was
    /// opened [`CHUNK_SPAN_NS`] or more before `now` (ns since the UNIX
    /// epoch). [`write`](Self::write) calls it; call it too while nothing
    /// arrives, so a quiet run's last messages reach the disk.
    pub fn tick(&mut self, now: u64) -> Result<(), RecordError> {
        match self.chunk_opened {
            Some(opened) if now.saturating_sub(opened) >= CHUNK_SPAN_NS => self.flush(),
            _ => Ok(()),
        }
    }

    /// Close the open chunk, if any, and hand the file's bytes to the
    /// operating system.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush()?;
        self.chunk_opened = None;
        Ok(())
    }

    /// Close the last chunk, write the summary (schemas, channels,
    /// statistics, chunk indexes) and the footer; the output, flushed, and
    /// what was recorded.
    pub fn finish(mut self) -> Result<(W, Stats), RecordError> {
        self.writer.finish()?;
        let mut out = self.writer.into_inner();
        out.flush().map_err(mcap::McapError::from)?;
        Ok((out, self.stats))
    }

    /// The channel of `key`, added (with its message's JSON Schema) on its
    /// first message.
    fn channel(&mut self, key: &str, spec: &'static MessageSpec) -> Result<(), RecordError> {
        self.channel_with(key, MESSAGE_ENCODING, || schema(spec))
    }

    /// The channel of a view topic, added (with Foxglove's schema of its
    /// message) on its first frame.
    fn view_channel(&mut self, topic: &str, message: &ViewMessage) -> Result<(), RecordError> {
        self.channel_with(topic, ViewMessage::ENCODING, || message.schema())
    }

    /// Add `topic`'s channel unless it is there, with the schema `schema`
    /// gives (name, encoding, data), itself added once per name.
    fn channel_with(
        &mut self,
        topic: &str,
        message_encoding: &str,
        schema: impl FnOnce() -> foxglove::Schema,
    ) -> Result<(), RecordError> {
        if self.channels.contains_key(topic) {
            return Ok(());
        }
        let foxglove::Schema { name, encoding, data } = schema();
        let schema = match self.schemas.get(&name) {
            Some(&id) => id,
            None => {
                let id = self.writer.add_schema(&name, &encoding, &data)?;
                self.schemas.insert(name, id);
                id
            }
        };
        let metadata = BTreeMap::from([(PREFIX_METADATA.to_owned(), self.keys.prefix().to_owned())]);
        let id = match self
            .writer
            .add_channel(schema, topic, message_encoding, &metadata)
        {
            Err(mcap::McapError::TooManyChannels) => return Err(RecordError::TooManyChannels),
            other => other?,
        };
        self.channels.insert(
            topic.to_owned(),
            Channel {
                id,
                last: 0,
                sequence: 0,
            },
        );
        Ok(())
    }
}
