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

/// A message on a channel of the recorder's own making, beside the bus's
/// keys (the 3D scene), with its own schema.
#[derive(Debug, Clone, Copy)]
pub struct Derived<'a> {
    /// The topic; not a key of the bus (it starts with `/`).
    pub topic: &'a str,
    /// The schema's name (`foxglove.SceneUpdate`).
    pub schema_name: &'a str,
    /// The schema's encoding (`protobuf`).
    pub schema_encoding: &'a str,
    /// The schema itself.
    pub schema: &'a [u8],
    /// The message encoding (`protobuf`).
    pub message_encoding: &'a str,
    /// The message.
    pub payload: &'a [u8],
    /// Log and publish time, ns since the Unix epoch.
    pub time_ns: u64,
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
    schemas: HashMap<String, u16>,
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

    /// The channel of `topic`, made when first seen with its schema
    /// (name, encoding, data) and message encoding.
    fn channel(
        &mut self,
        topic: &str,
        schema: Option<(&str, &str, &[u8])>,
        message_encoding: &str,
    ) -> Result<()> {
        if !self.channels.contains_key(topic) {
            if self.channels.len() >= self.max_channels {
                return Err(Error::TooManyKeys(self.max_channels));
            }
            let schema_id = match schema {
                None => 0,
                Some((name, _, _)) if self.schemas.contains_key(name) => self.schemas[name],
                Some((name, encoding, data)) => {
                    let id = self.writer.add_schema(name, encoding, data)?;
                    self.schemas.insert(name.to_owned(), id);
                    id
                }
            };
            let id =
                self.writer
                    .add_channel(schema_id, topic, message_encoding, &BTreeMap::new())?;
            self.channels.insert(
                topic.to_owned(),
                ChannelState {
                    id,
                    sequence: 0,
                    count: 0,
                },
            );
        }
        Ok(())
    }

    /// The channel of bus key `key`: with its JSON Schema when it is one
    /// of ours.
    fn channel_for(&mut self, key: &str, payload: &[u8]) -> Result<()> {
        if self.channels.contains_key(key) {
            return Ok(());
        }
        match laser_bus::schema::for_key(key) {
            Some(s) => self.channel(
                key,
                Some((s.name, SCHEMA_ENCODING, s.json.as_bytes())),
                JSON,
            ),
            // Not one of ours: recorded without a schema, as JSON when it
            // is JSON.
            None if serde_json::from_slice::<serde::de::IgnoredAny>(payload).is_ok() => {
                self.channel(key, None, JSON)
            }
            None => self.channel(key, None, "application/octet-stream"),
        }
    }

    /// Writes `payload` on the channel of `topic`, made before.
    fn put(&mut self, topic: &str, payload: &[u8], log_time: u64, publish_time: u64) -> Result<()> {
        let ch = self
            .channels
            .get_mut(topic)
            .ok_or_else(|| Error::Internal("channel vanished".into()))?;
        let header = MessageHeader {
            channel_id: ch.id,
            sequence: ch.sequence,
            log_time,
            publish_time,
        };
        ch.sequence = ch.sequence.wrapping_add(1);
        ch.count += 1;
        self.writer.write_to_known_channel(&header, payload)?;
        self.messages += 1;
        Ok(())
    }

    /// Writes one sample; a sample on a key past
    /// [`RecordOptions::max_channels`] is refused ([`Error::TooManyKeys`])
    /// and the file stays good.
    pub fn write(&mut self, m: &Incoming) -> Result<()> {
        self.channel_for(&m.key, &m.payload)?;
        self.put(&m.key, &m.payload, m.log_time_ns, m.publish_time_ns)
    }

    /// Writes one message of a channel of the recorder's own making,
    /// made when first written (counted against
    /// [`RecordOptions::max_channels`] as the keys are).
    pub fn write_derived(&mut self, d: &Derived<'_>) -> Result<()> {
        self.channel(
            d.topic,
            Some((d.schema_name, d.schema_encoding, d.schema)),
            d.message_encoding,
        )?;
        self.put(d.topic, d.payload, d.time_ns, d.time_ns)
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
