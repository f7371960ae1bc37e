//! Reading recordings from start to end, without needing their summary: a
//! file cut short by a crash reads up to the break, and says where it
//! broke.

use std::collections::BTreeMap;
use std::path::Path;

use mcap::McapResult;
use mcap::read::parse_record;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

use crate::{Error, Result};

/// The bytes every MCAP file starts with.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// A schema of the recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaInfo {
    /// Its name (`laser.TwinState`).
    pub name: String,
    /// Its encoding (`jsonschema`).
    pub encoding: String,
    /// The schema itself.
    pub data: Vec<u8>,
}

/// A channel (one key of the bus) and what was seen on it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelInfo {
    /// The topic: the key expression.
    pub topic: String,
    /// Message encoding (`json`).
    pub message_encoding: String,
    /// Its schema id (0: none).
    pub schema_id: u16,
    /// Messages read.
    pub count: u64,
    /// Log time of the first and last message, ns since the epoch.
    pub span_ns: Option<(u64, u64)>,
    /// Longest time between two messages, ns.
    pub max_gap_ns: u64,
    /// For `twin/state`: messages missing by their `seq` numbers.
    pub missing_seq: u64,
    last_seq: Option<u64>,
}

impl ChannelInfo {
    /// Messages per second over the channel's span.
    #[must_use]
    pub fn rate_hz(&self) -> Option<f64> {
        let (a, b) = self.span_ns?;
        (b > a && self.count > 1).then(|| (self.count - 1) as f64 / ((b - a) as f64 * 1e-9))
    }
}

/// One message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Message {
    /// Its channel id.
    pub channel: u16,
    /// Receive time, ns since the epoch.
    pub log_time_ns: u64,
    /// Publish time, ns since the epoch.
    pub publish_time_ns: u64,
    /// The payload.
    pub data: Vec<u8>,
}

/// How the file ends.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum End {
    /// With its summary and footer.
    Complete,
    /// Cut short, or damaged: everything before the break was read.
    Broken {
        /// What was wrong.
        reason: String,
    },
}

/// A recording as read.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// File size, bytes.
    pub bytes: u64,
    /// Schemas by id.
    pub schemas: BTreeMap<u16, SchemaInfo>,
    /// Channels by id.
    pub channels: BTreeMap<u16, ChannelInfo>,
    /// Metadata records, in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// The messages, in file order (when asked for).
    pub messages: Vec<Message>,
    /// Messages read (kept or not).
    pub message_count: u64,
    /// First and last log time, ns.
    pub span_ns: Option<(u64, u64)>,
    /// How the file ends.
    pub end: End,
}

/// The records of a file, chunks opened, each chunk's CRC checked before
/// its records are trusted, and no record longer than the limit (so a
/// damaged length cannot make the reader allocate without bound).
struct Records<'a> {
    buf: &'a [u8],
    reader: LinearReader,
}

impl<'a> Records<'a> {
    fn new(buf: &'a [u8]) -> Self {
        // A record inside a chunk can be larger than the file (compression);
        // allow a generous factor, within reason.
        let limit = buf.len().saturating_mul(64).clamp(1 << 20, 1 << 30);
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit);
        Self {
            buf,
            reader: LinearReader::new_with_options(options),
        }
    }
}

impl Iterator for Records<'_> {
    type Item = McapResult<Record<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.buf.len());
                    self.reader.insert(n).copy_from_slice(&self.buf[..n]);
                    self.reader.notify_read(n);
                    self.buf = &self.buf[n..];
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(parse_record(opcode, data).map(Record::into_owned));
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}

#[derive(serde::Deserialize)]
struct Seq {
    seq: u64,
}

impl Recording {
    /// Reads a file; `keep_messages` keeps the payloads (for replay).
    pub fn open(path: &Path, keep_messages: bool) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::Io(path.display().to_string(), e))?;
        scan(&bytes, keep_messages).map_err(|e| match e {
            Error::NotMcap(_) => Error::NotMcap(path.display().to_string()),
            e => e,
        })
    }

    /// The channel id of `topic`.
    #[must_use]
    pub fn channel_id(&self, topic: &str) -> Option<u16> {
        self.channels
            .iter()
            .find(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
    }

    /// Duration from the first to the last message, s.
    #[must_use]
    pub fn duration_s(&self) -> f64 {
        self.span_ns.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9)
    }
}

/// Reads a recording from memory, record by record, to its end or its
/// first damaged record.
pub fn scan(bytes: &[u8], keep_messages: bool) -> Result<Recording> {
    if !bytes.starts_with(MAGIC) {
        return Err(Error::NotMcap("input".into()));
    }
    let mut rec = Recording {
        bytes: bytes.len() as u64,
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        metadata: Vec::new(),
        messages: Vec::new(),
        message_count: 0,
        span_ns: None,
        end: End::Broken {
            reason: "no summary or footer: the recording was not finished".into(),
        },
    };
    let mut complete = false;
    for record in Records::new(bytes) {
        let record = match record {
            Ok(r) => r,
            Err(e) => {
                rec.end = End::Broken {
                    reason: e.to_string(),
                };
                return Ok(rec);
            }
        };
        match record {
            Record::Schema { header, data } => {
                rec.schemas.insert(
                    header.id,
                    SchemaInfo {
                        name: header.name,
                        encoding: header.encoding,
                        data: data.into_owned(),
                    },
                );
            }
            Record::Channel(c) => {
                rec.channels.entry(c.id).or_insert(ChannelInfo {
                    topic: c.topic,
                    message_encoding: c.message_encoding,
                    schema_id: c.schema_id,
                    count: 0,
                    span_ns: None,
                    max_gap_ns: 0,
                    missing_seq: 0,
                    last_seq: None,
                });
            }
            Record::Message { header, data } => {
                rec.message_count += 1;
                let t = header.log_time;
                rec.span_ns = Some(rec.span_ns.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                if let Some(c) = rec.channels.get_mut(&header.channel_id) {
                    c.count += 1;
                    if let Some((_, last)) = c.span_ns {
                        c.max_gap_ns = c.max_gap_ns.max(t.saturating_sub(last));
                    }
                    c.span_ns = Some(c.span_ns.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
                    if c.topic.ends_with("/twin/state")
                        && let Ok(Seq { seq }) = serde_json::from_slice(&data)
                    {
                        if let Some(prev) = c.last_seq
                            && seq > prev + 1
                        {
                            c.missing_seq += seq - prev - 1;
                        }
                        c.last_seq = Some(seq);
                    }
                }
                if keep_messages {
                    rec.messages.push(Message {
                        channel: header.channel_id,
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: data.into_owned(),
                    });
                }
            }
            Record::Metadata(m) => rec.metadata.push((m.name, m.metadata)),
            Record::DataEnd(_) | Record::Footer(_) => complete = true,
            _ => {}
        }
    }
    if complete {
        rec.end = End::Complete;
    }
    Ok(rec)
}

/// Counts the messages of a recording in memory without keeping them: the
/// fast path (`laser bench`).
pub fn count_messages(bytes: &[u8]) -> Result<u64> {
    if !bytes.starts_with(MAGIC) {
        return Err(Error::NotMcap("input".into()));
    }
    let mut n = 0;
    for r in Records::new(bytes) {
        if let Record::Message { .. } = r? {
            n += 1;
        }
    }
    Ok(n)
}
