//! Reading recordings from start to end, without needing their summary: a
//! file cut short by a crash reads up to the break, and says where it
//! broke.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use mcap::read::parse_record;
use mcap::records::{Record, op};
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::{McapError, McapResult};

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

/// The records of a file or of memory, chunks opened, each chunk's CRC
/// checked before its records are trusted, and no record longer than the
/// limit (so a damaged length cannot make the reader allocate without
/// bound). It reads as the parser asks, one record (or chunk) at a time.
struct Records<R> {
    src: R,
    reader: LinearReader,
    /// A read failed: the error, once.
    failed: Option<std::io::Error>,
}

impl<R: Read> Records<R> {
    /// Records of `src`, a source of `size` bytes (0: unknown).
    fn new(src: R, size: u64) -> Self {
        // A record inside a chunk can be larger than the file (compression);
        // allow a generous factor, within reason.
        let size = usize::try_from(size).unwrap_or(usize::MAX);
        let limit = size.saturating_mul(64).clamp(1 << 20, 1 << 30);
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(limit);
        Self {
            src,
            reader: LinearReader::new_with_options(options),
            failed: None,
        }
    }
}

impl<R: Read> Iterator for Records<R> {
    type Item = McapResult<Record<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        if let Some(e) = self.failed.take() {
            return Some(Err(e.into()));
        }
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    // At most 1 MiB at a time: the reader asks for a whole
                    // chunk, and the file may be shorter than it says.
                    let buf = self.reader.insert(need.min(1 << 20));
                    let n = loop {
                        match self.src.read(buf) {
                            Ok(n) => break n,
                            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                            Err(e) => {
                                self.reader.notify_read(0);
                                return Some(Err(e.into()));
                            }
                        }
                    };
                    self.reader.notify_read(n);
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(
                        check_strings(opcode, data)
                            .and_then(|()| parse_record(opcode, data))
                            .map(Record::into_owned),
                    );
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}

/// One part of a record's body, up to its last string.
enum Part {
    /// So many bytes of fixed-size fields.
    Fixed(usize),
    /// A block with its length in bytes (a `u32`) in front.
    Block,
    /// A string: its length (a `u32`), then its bytes.
    Str,
    /// A map of strings to strings, its length in bytes (a `u32`) in front.
    StrMap,
}

/// Checks that every string of a record fits in the record. The MCAP
/// crate reserves a string's declared length before it reads the string,
/// so a damaged length (up to 4 GiB) would be allocated whole; such a
/// record is refused before it is parsed. A body too short for its fixed
/// fields is left to the parser to refuse.
fn check_strings(opcode: u8, body: &[u8]) -> McapResult<()> {
    use Part::{Block, Fixed, Str, StrMap};
    let parts: &[Part] = match opcode {
        op::HEADER => &[Str, Str],
        op::SCHEMA => &[Fixed(2), Str, Str],
        op::CHANNEL => &[Fixed(4), Str, Str, StrMap],
        op::CHUNK_INDEX => &[Fixed(32), Block, Fixed(8), Str],
        op::ATTACHMENT => &[Fixed(16), Str, Str],
        op::ATTACHMENT_INDEX => &[Fixed(40), Str, Str],
        op::METADATA => &[Str, StrMap],
        op::METADATA_INDEX => &[Fixed(16), Str],
        _ => return Ok(()),
    };
    let len_at = |at: usize| {
        body.get(at..at + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
    };
    // The end of the string at `at`; `None` when the body ends first.
    let string = |at: usize| -> McapResult<Option<usize>> {
        let Some(len) = len_at(at) else {
            return Ok(None);
        };
        if len > body.len() - (at + 4) {
            return Err(McapError::RecordTooLarge {
                opcode,
                len: len as u64,
            });
        }
        Ok(Some(at + 4 + len))
    };
    let mut at = 0;
    for part in parts {
        let end = match part {
            Fixed(n) => Some(at + n),
            Block => len_at(at).map(|len| at + 4 + len),
            Str => string(at)?,
            StrMap => {
                let end = len_at(at).map(|len| at + 4 + len);
                let mut p = at + 4;
                while end.is_some_and(|end| p < end) {
                    match string(p)? {
                        Some(q) => match string(q)? {
                            Some(r) => p = r,
                            None => break,
                        },
                        None => break,
                    }
                }
                end
            }
        };
        match end {
            Some(end) if end <= body.len() => at = end,
            _ => return Ok(()),
        }
    }
    Ok(())
}

#[derive(serde::Deserialize)]
struct Seq {
    seq: u64,
}

/// A recording read as a stream, record by record, from a file or from
/// memory: messages come out one at a time, and what was read so far
/// (schemas, channels, metadata, counts, how the file ends) is at hand in
/// [`Stream::recording`]. Memory stays at about one chunk, whatever the
/// length of the file.
pub struct Stream<'a> {
    records: Records<Box<dyn Read + Send + 'a>>,
    rec: Recording,
    complete: bool,
    done: bool,
}

impl Stream<'static> {
    /// Opens a file to stream it.
    pub fn open(path: &Path) -> Result<Self> {
        let name = || path.display().to_string();
        let file = File::open(path).map_err(|e| Error::Io(name(), e))?;
        let meta = file.metadata().map_err(|e| Error::Io(name(), e))?;
        if meta.is_dir() {
            return Err(Error::Io(
                name(),
                std::io::Error::other("a directory, not a file"),
            ));
        }
        // A regular file is read to its length at the start (not what is
        // appended meanwhile); other files (a pipe, a device) only if they
        // start as MCAP does, which /dev/zero never does.
        let size = meta.is_file().then_some(meta.len());
        let src = BufReader::with_capacity(1 << 16, file);
        Self::new(src, size).map_err(|e| match e {
            Error::NotMcap(_) => Error::NotMcap(name()),
            Error::Io(_, e) => Error::Io(name(), e),
            e => e,
        })
    }
}

impl<'a> Stream<'a> {
    /// Streams a recording in memory.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self> {
        Stream::new(bytes, Some(bytes.len() as u64))
    }

    /// Streams `src`, `size` bytes long if known; refuses what does not
    /// start as MCAP does.
    pub fn new(mut src: impl Read + Send + 'a, size: Option<u64>) -> Result<Self> {
        let mut magic = [0u8; MAGIC.len()];
        let mut got = 0;
        while got < magic.len() {
            match src.read(&mut magic[got..]) {
                Ok(0) => break,
                Ok(n) => got += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(Error::Io("input".into(), e)),
            }
        }
        if magic[..got] != *MAGIC {
            return Err(Error::NotMcap("input".into()));
        }
        let limit = size.map_or(u64::MAX, |s| s.saturating_sub(MAGIC.len() as u64));
        let chained = std::io::Cursor::new(magic).chain(src.take(limit));
        let rec = Recording {
            bytes: size.unwrap_or(0),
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
        let src: Box<dyn Read + Send + 'a> = Box::new(chained);
        Ok(Stream {
            records: Records::new(src, size.unwrap_or(0)),
            rec,
            complete: false,
            done: false,
        })
    }

    /// What was read so far; [`Recording::end`] is final once
    /// [`Stream::next_message`] has returned `None`.
    #[must_use]
    pub fn recording(&self) -> &Recording {
        &self.rec
    }

    /// The topic and message encoding of channel `id`, as read so far.
    #[must_use]
    pub fn channel(&self, id: u16) -> Option<&ChannelInfo> {
        self.rec.channels.get(&id)
    }

    /// The next message, or `None` at the end of the file or at its first
    /// damaged record (then [`Recording::end`] says which).
    pub fn next_message(&mut self) -> Option<Message> {
        while !self.done {
            let Some(record) = self.records.next() else {
                self.done = true;
                if self.complete {
                    self.rec.end = End::Complete;
                }
                break;
            };
            let record = match record {
                Ok(r) => r,
                Err(e) => {
                    self.done = true;
                    self.rec.end = End::Broken {
                        reason: e.to_string(),
                    };
                    break;
                }
            };
            if let Some(m) = self.take(record) {
                return Some(m);
            }
        }
        None
    }

    /// Reads to the end; the summary of the whole file, with its messages
    /// when `keep_messages`.
    pub fn finish(mut self, keep_messages: bool) -> Recording {
        while let Some(m) = self.next_message() {
            if keep_messages {
                self.rec.messages.push(m);
            }
        }
        self.rec
    }

    fn take(&mut self, record: Record<'static>) -> Option<Message> {
        let rec = &mut self.rec;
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
                        // Crafted seqs near u64::MAX must not wrap.
                        if let Some(prev) = c.last_seq
                            && seq > prev.saturating_add(1)
                        {
                            c.missing_seq = c.missing_seq.saturating_add(seq - prev - 1);
                        }
                        c.last_seq = Some(seq);
                    }
                }
                return Some(Message {
                    channel: header.channel_id,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: data.into_owned(),
                });
            }
            Record::Metadata(m) => rec.metadata.push((m.name, m.metadata)),
            Record::DataEnd(_) | Record::Footer(_) => self.complete = true,
            _ => {}
        }
        None
    }
}

impl Recording {
    /// Reads a file; `keep_messages` keeps the payloads (for replay). The
    /// file is streamed: without `keep_messages` memory stays small.
    pub fn open(path: &Path, keep_messages: bool) -> Result<Self> {
        Ok(Stream::open(path)?.finish(keep_messages))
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
    Ok(Stream::from_bytes(bytes)?.finish(keep_messages))
}

/// Counts the messages of a recording in memory without keeping them: the
/// fast path (`laser bench`).
pub fn count_messages(bytes: &[u8]) -> Result<u64> {
    if !bytes.starts_with(MAGIC) {
        return Err(Error::NotMcap("input".into()));
    }
    let mut n = 0;
    for r in Records::new(bytes, bytes.len() as u64) {
        if let Record::Message { .. } = r? {
            n += 1;
        }
    }
    Ok(n)
}

#[cfg(test)]
mod strings {
    use super::*;

    fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
        let mut r = vec![opcode];
        r.extend_from_slice(&(body.len() as u64).to_le_bytes());
        r.extend_from_slice(body);
        r
    }

    fn string(s: &[u8]) -> Vec<u8> {
        let mut b = (s.len() as u32).to_le_bytes().to_vec();
        b.extend_from_slice(s);
        b
    }

    /// A recording with a header and one metadata record of this name and
    /// no entries.
    fn with_metadata(name: &[u8]) -> Vec<u8> {
        let mut file = MAGIC.to_vec();
        file.extend(record(op::HEADER, &[string(b""), string(b"")].concat()));
        let body = [name.to_vec(), 0u32.to_le_bytes().to_vec()].concat();
        file.extend(record(op::METADATA, &body));
        file
    }

    #[test]
    fn a_string_longer_than_its_record_is_refused_with_its_length() {
        let good = scan(&with_metadata(&string(b"laser.session")), false).expect("mcap");
        assert_eq!(
            good.metadata,
            vec![("laser.session".into(), BTreeMap::new())]
        );
        // A name that says it is 4 GiB long, in a record of 9 bytes: the
        // MCAP crate would reserve the 4 GiB before finding it short.
        let mut name = (u32::MAX - 15).to_le_bytes().to_vec();
        name.push(b'x');
        let bad = scan(&with_metadata(&name), false).expect("mcap");
        assert!(bad.metadata.is_empty());
        match bad.end {
            End::Broken { reason } => assert!(reason.contains("4294967280"), "{reason}"),
            End::Complete => panic!("a damaged record read as complete"),
        }
    }
}
