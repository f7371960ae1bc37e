//! Writing the bus to MCAP: one channel per key, JSON Schemas for the
//! payloads we know, chunked and zstd-compressed, flushed often so that a
//! recorder that dies loses at most the last chunk.

use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};

use crate::{Error, Result};

/// The schema encoding of our payloads' schemas.
pub const SCHEMA_ENCODING: &str = "jsonschema";

/// The message encoding of JSON payloads.
pub const JSON: &str = "json";

/// One sample from the bus, as the recorder got it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Incoming {
    /// The key it was published on (the MCAP topic).
    pub key: String,
    /// The payload bytes.
    pub payload: Vec<u8>,
    /// When it was received, ns since the Unix epoch (MCAP log time).
    pub log_time_ns: u64,
    /// When it was published (the sample's timestamp), ns since the Unix
    /// epoch; the receive time when it carries none.
    pub publish_time_ns: u64,
}

/// Options of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordOptions {
    /// Chunk size before compression, bytes. Default 256 KiB.
    pub chunk_size: u64,
    /// zstd level. Default 3.
    pub compression_level: u32,
    /// Most keys (MCAP channels) in one file; samples on further keys are
    /// refused with [`Error::TooManyKeys`]. Default 4096 (MCAP allows at
    /// most 65 535).
    pub max_channels: usize,
}

/// The default of [`RecordOptions::max_channels`].
pub const MAX_CHANNELS: usize = 4096;

impl Default for RecordOptions {
    fn default() -> Self {
        Self {
            chunk_size: 256 * 1024,
            compression_level: 3,
            max_channels: MAX_CHANNELS,
        }
    }
}

struct ChannelState {
    id: u16,
    sequence: u32,
    count: u64,
}

/// An MCAP file being written.
pub struct Recorder {
    writer: Writer<BufWriter<File>>,
    channels: HashMap<String, ChannelState>,
    schemas: HashMap<&'static str, u16>,
    messages: u64,
    max_channels: usize,
}

/// How many numbered names [`Recorder::create_unique`] tries.
const UNIQUE_TRIES: u32 = 1000;

impl Recorder {
    /// Creates the file at `path`, or replaces the file there (tests,
    /// scratch files). Recordings of the bus use [`Recorder::create_new`].
    pub fn create(path: &Path, options: &RecordOptions) -> Result<Self> {
        let file = File::create(path).map_err(|e| Error::Io(path.display().to_string(), e))?;
        Self::on(file, options)
    }

    /// Creates the file at `path`; a file already there is never touched
    /// ([`Error::Exists`]).
    pub fn create_new(path: &Path, options: &RecordOptions) -> Result<Self> {
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|e| match e.kind() {
                std::io::ErrorKind::AlreadyExists => Error::Exists(path.display().to_string()),
                _ => Error::Io(path.display().to_string(), e),
            })?;
        Self::on(file, options)
    }

    /// Creates `<dir>/<stem>.mcap`, or `<stem>-2.mcap`, `<stem>-3.mcap`, ...
    /// when taken (two recordings in one second, two dashboards in one
    /// directory); returns the path it created.
    pub fn create_unique(
        dir: &Path,
        stem: &str,
        options: &RecordOptions,
    ) -> Result<(PathBuf, Self)> {
        for n in 1..=UNIQUE_TRIES {
            let name = if n == 1 {
                format!("{stem}.mcap")
            } else {
                format!("{stem}-{n}.mcap")
            };
            let path = dir.join(name);
            match Self::create_new(&path, options) {
                Ok(r) => return Ok((path, r)),
                Err(Error::Exists(_)) => {}
                Err(e) => return Err(e),
            }
        }
        Err(Error::Exists(
            dir.join(format!("{stem}-{UNIQUE_TRIES}.mcap"))
                .display()
                .to_string(),
        ))
    }

    fn on(file: File, options: &RecordOptions) -> Result<Self> {
        let writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .compression_level(options.compression_level)
            .chunk_size(Some(options.chunk_size))
            .profile("")
            .library(format!("laser-twin {}", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))?;
        Ok(Self {
            writer,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            messages: 0,
            max_channels: options.max_channels.min(usize::from(u16::MAX)),
        })
    }

    fn channel_for(&mut self, key: &str, payload: &[u8]) -> Result<&mut ChannelState> {
        if !self.channels.contains_key(key) {
            if self.channels.len() >= self.max_channels {
                return Err(Error::TooManyKeys(self.max_channels));
            }
            let (schema_id, encoding) = match laser_bus::schema::for_key(key) {
                Some(s) => {
                    let id = match self.schemas.get(s.name) {
                        Some(&id) => id,
                        None => {
                            let id = self.writer.add_schema(
                                s.name,
                                SCHEMA_ENCODING,
                                s.json.as_bytes(),
                            )?;
                            self.schemas.insert(s.name, id);
                            id
                        }
                    };
                    (id, JSON)
                }
                // Not one of ours: recorded without a schema, as JSON when
                // it is JSON.
                None if serde_json::from_slice::<serde::de::IgnoredAny>(payload).is_ok() => {
                    (0, JSON)
                }
                None => (0, "application/octet-stream"),
            };
            let id = self
                .writer
                .add_channel(schema_id, key, encoding, &BTreeMap::new())?;
            self.channels.insert(
                key.to_owned(),
                ChannelState {
                    id,
                    sequence: 0,
                    count: 0,
                },
            );
        }
        self.channels
            .get_mut(key)
            .ok_or_else(|| Error::Internal("channel vanished".into()))
    }

    /// Writes one sample; a sample on a key past
    /// [`RecordOptions::max_channels`] is refused ([`Error::TooManyKeys`])
    /// and the file stays good.
    pub fn write(&mut self, m: &Incoming) -> Result<()> {
        let ch = self.channel_for(&m.key, &m.payload)?;
        let header = MessageHeader {
            channel_id: ch.id,
            sequence: ch.sequence,
            log_time: m.log_time_ns,
            publish_time: m.publish_time_ns,
        };
        ch.sequence = ch.sequence.wrapping_add(1);
        ch.count += 1;
        self.writer.write_to_known_channel(&header, &m.payload)?;
        self.messages += 1;
        Ok(())
    }

    /// Writes a metadata record (parameters, gains, ...).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        self.writer.write_metadata(&Metadata {
            name: name.to_owned(),
            metadata: entries,
        })?;
        Ok(())
    }

    /// Closes the current chunk and writes it out, so that what is written
    /// so far survives the recorder dying.
    pub fn flush(&mut self) -> Result<()> {
        self.writer.flush()?;
        Ok(())
    }

    /// Messages written so far.
    #[must_use]
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Messages written per key.
    #[must_use]
    pub fn counts(&self) -> BTreeMap<String, u64> {
        self.channels
            .iter()
            .map(|(k, c)| (k.clone(), c.count))
            .collect()
    }

    /// Writes the summary and footer: the file is complete.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}
