//! [`Playback`]: the messages of a recording, in the order they were
//! written, for `navd replay` and the tests.

use std::path::Path;

use mcap::read::Options;
use mcap::{McapError, MessageStream};

/// One recorded message: its channel (topic, schema, metadata), log and
/// publish times and payload.
pub type Recorded = mcap::Message<'static>;

/// A recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Open {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The bytes do not start as an MCAP file does.
    #[error("not an MCAP file (no MCAP magic at its start)")]
    NotMcap,
    /// The file ends inside a record: its recorder was killed or the disk
    /// filled. Every message before that record was read.
    #[error(
        "the recording ends inside a record (was its recorder killed?); read up to its last whole chunk"
    )]
    Truncated,
    /// The file is damaged otherwise.
    #[error("damaged recording: {0}")]
    Damaged(McapError),
}

/// A recording in memory.
pub struct Playback {
    bytes: Vec<u8>,
}

impl Playback {
    /// Read the recording at `path`.
    pub fn open(path: &Path) -> Result<Playback, ReadError> {
        let bytes = std::fs::read(path).map_err(|source| ReadError::Open {
            path: path.display().to_string(),
            source,
        })?;
        Playback::from_bytes(bytes)
    }

    /// A recording held in `bytes`.
    pub fn from_bytes(bytes: Vec<u8>) -> Result<Playback, ReadError> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(ReadError::NotMcap);
        }
        Ok(Playback { bytes })
    }

    /// Whether the file was finished: it ends with a footer, so its summary
    /// (schemas, channels, statistics, indexes) is there.
    pub fn finished(&self) -> bool {
        mcap::read::footer(&self.bytes).is_ok()
    }

    /// The file's size (bytes).
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// Whether the file holds no bytes past the magic.
    pub fn is_empty(&self) -> bool {
        self.bytes.len() <= mcap::MAGIC.len()
    }

    /// Every message in the order written; a file cut short ends with
    /// [`ReadError::Truncated`] after the last message it holds whole.
    pub fn messages(&self) -> impl Iterator<Item = Result<Recorded, ReadError>> + '_ {
        // A killed recorder's file has no end magic; its records are read
        // all the same, up to where the bytes stop.
        let stream = MessageStream::new_with_options(&self.bytes, Options::IgnoreEndMagic.into());
        let (stream, opened) = match stream {
            Ok(s) => (Some(s), None),
            Err(e) => (None, Some(Err(damage(e)))),
        };
        let mut failed = false;
        opened.into_iter().chain(
            stream
                .into_iter()
                .flatten()
                .map(|m| m.map_err(damage))
                // Nothing after an error is trustworthy.
                .take_while(move |m| {
                    let go = !failed;
                    failed |= m.is_err();
                    go
                }),
        )
    }
}

fn damage(e: McapError) -> ReadError {
    match e {
        McapError::UnexpectedEof => ReadError::Truncated,
        other => ReadError::Damaged(other),
    }
}
