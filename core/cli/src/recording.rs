//! Reading what `pliant record` wrote (commands/record.rs), as a stream: the metadata, each group's
//! layout and exact frames, and every port's messages as JSON, one record at a time, so
//! `pliant diff` and `pliant replay` hold a constant amount of the file however long it is.
//!
//! A recording is trusted no further than it checks: every chunk's CRC is verified before its
//! messages are used, no record or chunk may be larger than [`RECORD_LIMIT`] (so a damaged
//! length never becomes an allocation), a frame shorter than its header or a port message that
//! is not JSON is damage, and damage ends the reading with [`RecordingError::Damaged`] naming
//! the file, where and what. A file that merely ends early (a recorder killed outright) is read
//! up to its last whole chunk. lz4, zstd and uncompressed chunks are read.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use pliant_runtime::frame::{FrameHeader, FrameLayout};

/// The metadata record's name.
pub const METADATA: &str = "pliant";
/// Message encoding of the raw frame channels.
pub const FRAME_ENCODING: &str = "pliant.frame";
/// Schema name of the raw frame channels (its data: the layout in RON).
pub const LAYOUT_SCHEMA: &str = "pliant.FrameLayout";

/// The largest record or chunk (compressed or not) read [bytes]: pliant's recorder closes
/// chunks far below it.
pub const RECORD_LIMIT: usize = 64 << 20;

/// Why a recording could not be read.
#[derive(Debug)]
pub enum RecordingError {
    /// It cannot be opened, or is not a file.
    Unreadable(String),
    /// It is damaged: nothing at or past `offset` is used.
    Damaged {
        /// The file.
        path: String,
        /// Bytes of the file read when the damage was found (it lies at or before this byte).
        offset: u64,
        /// What is damaged.
        what: String,
    },
    /// It is an MCAP file with no pliant frames in it.
    NotPliant(String),
}

impl std::fmt::Display for RecordingError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RecordingError::Unreadable(why) | RecordingError::NotPliant(why) => f.write_str(why),
            RecordingError::Damaged { path, offset, what } => write!(
                f,
                "{path} is damaged at or before byte {offset}: {what}; nothing from there on is used (record it again, or cut it with `mcap recover`)"
            ),
        }
    }
}

/// One thing a recording holds, in file order.
pub enum Item {
    /// The `pliant` metadata record (pipeline text, layouts, plugins, rate).
    Metadata(BTreeMap<String, String>),
    /// A group's layout (before its first frame).
    Layout {
        /// The group.
        group: Arc<str>,
        /// Its frame layout.
        layout: FrameLayout,
    },
    /// A group's frame at a tick, its exact bytes.
    Frame {
        /// The group.
        group: Arc<str>,
        /// The tick.
        seq: u64,
        /// The bytes.
        data: Vec<u8>,
    },
    /// A port's message at a tick.
    Port {
        /// `/stage/port`.
        topic: Arc<str>,
        /// The tick.
        seq: u64,
        /// The message as JSON.
        value: serde_json::Value,
    },
}

enum ChannelKind {
    Frame { group: Arc<str> },
    Json,
    Other,
}

struct Channel {
    topic: Arc<str>,
    kind: ChannelKind,
}

/// A recording, read one item at a time.
pub struct Reader {
    path: String,
    file: std::fs::File,
    /// Bytes of the file handed to the MCAP reader so far.
    read: u64,
    len: u64,
    mcap: LinearReader,
    decoded: Decoded,
    /// The file ended before its end (a recorder killed outright): said once.
    pub cut_short: bool,
    finished: bool,
}

impl Reader {
    /// Opens `path` (a regular file).
    pub fn open(path: &str) -> Result<Reader, RecordingError> {
        let unreadable = |e: String| RecordingError::Unreadable(format!("cannot read {path}: {e}"));
        let meta = std::fs::metadata(path).map_err(|e| unreadable(e.to_string()))?;
        if !meta.is_file() {
            return Err(unreadable(
                "it is not a regular file: name a recording (.mcap)".into(),
            ));
        }
        let file = std::fs::File::open(path).map_err(|e| unreadable(e.to_string()))?;
        // Its built-in decompressors: lz4, which pliant writes, and zstd, the mcap CLI's default.
        let mcap = LinearReader::new_with_options(
            LinearReaderOptions::default()
                .with_skip_end_magic(true)
                .with_prevalidate_chunk_crcs(true)
                .with_validate_data_section_crc(true)
                .with_record_length_limit(RECORD_LIMIT),
        );
        Ok(Reader {
            path: path.to_string(),
            file,
            read: 0,
            len: meta.len(),
            mcap,
            decoded: Decoded::default(),
            cut_short: false,
            finished: false,
        })
    }

    /// The file.
    pub fn path(&self) -> &str {
        &self.path
    }

    fn damaged(&self, what: impl Into<String>) -> RecordingError {
        RecordingError::Damaged {
            path: self.path.clone(),
            offset: self.read,
            what: what.into(),
        }
    }

    /// The next item, `None` at the end of the file (or of a file cut short).
    pub fn next_item(&mut self) -> Result<Option<Item>, RecordingError> {
        loop {
            if let Some(item) = self.decoded.queued.pop_front() {
                return Ok(Some(item));
            }
            if self.finished {
                return Ok(None);
            }
            let event = match self.mcap.next_event() {
                None => {
                    self.finished = true;
                    continue;
                }
                Some(Ok(e)) => e,
                Some(Err(mcap::McapError::UnexpectedEof)) if self.read >= self.len => {
                    // Ends inside a record: a recorder killed outright; its whole chunks count.
                    self.cut_short = true;
                    self.finished = true;
                    continue;
                }
                Some(Err(e)) => {
                    self.finished = true;
                    let what = match e {
                        mcap::McapError::BadMagic if self.read <= 8 => {
                            return Err(RecordingError::Unreadable(format!(
                                "{} is not an MCAP file (it does not start with MCAP's magic bytes): name a recording of `pliant record`",
                                self.path
                            )));
                        }
                        mcap::McapError::ChunkTooLarge(n) | mcap::McapError::RecordTooLarge { len: n, .. } => {
                            format!("a record claims {n} bytes, more than the {} MiB any recording's record may hold", RECORD_LIMIT >> 20)
                        }
                        mcap::McapError::Io(_) | mcap::McapError::DecompressionError(_) => {
                            "a chunk does not decompress (its compressed bytes are damaged)".into()
                        }
                        mcap::McapError::BadChunkCrc { .. } => {
                            "a chunk's bytes do not match its CRC".into()
                        }
                        mcap::McapError::BadDataCrc { .. } => {
                            "the data section's bytes do not match its CRC (a record outside the chunks is damaged)".into()
                        }
                        other => other.to_string(),
                    };
                    return Err(self.damaged(what));
                }
            };
            match event {
                LinearReadEvent::ReadRequest(need) => {
                    let want = need.clamp(4096, 1 << 20);
                    let buf = self.mcap.insert(want);
                    let n = match self.file.read(buf) {
                        Ok(n) => n,
                        Err(e) => {
                            self.mcap.notify_read(0);
                            self.finished = true;
                            return Err(self.damaged(format!("reading failed: {e}")));
                        }
                    };
                    self.read += n as u64;
                    self.mcap.notify_read(n);
                }
                LinearReadEvent::Record { opcode, data } => {
                    // Only what the reader uses is parsed, and only once every length inside
                    // the record fits in it (the parser allocates what a length says).
                    if !matches!(opcode, OP_SCHEMA | OP_CHANNEL | OP_MESSAGE | OP_METADATA) {
                        continue;
                    }
                    if let Err(what) = lengths_fit(opcode, data) {
                        self.finished = true;
                        return Err(self.damaged(what));
                    }
                    let record = match mcap::parse_record(opcode, data) {
                        Ok(r) => r,
                        Err(e) => {
                            let e = e.to_string();
                            self.finished = true;
                            return Err(self.damaged(format!("a record does not parse: {e}")));
                        }
                    };
                    if let Err(what) = self.decoded.take(record) {
                        self.finished = true;
                        return Err(self.damaged(what));
                    }
                }
            }
        }
    }
}

/// The schemas and channels seen so far, and the items decoded and not yet handed out.
#[derive(Default)]
struct Decoded {
    schemas: HashMap<u16, (String, Vec<u8>)>,
    channels: HashMap<u16, Channel>,
    /// Items found in the last record (a frame channel gives its layout and then its frame).
    queued: std::collections::VecDeque<Item>,
}

impl Decoded {
    /// Queues what `record` holds.
    fn take(&mut self, record: Record<'_>) -> Result<(), String> {
        match record {
            Record::Metadata(m) if m.name == METADATA => {
                self.queued.push_back(Item::Metadata(m.metadata));
            }
            Record::Schema { header, data } => {
                self.schemas
                    .insert(header.id, (header.name, data.into_owned()));
            }
            Record::Channel(ch) => {
                let topic: Arc<str> = ch.topic.as_str().into();
                let kind = if ch.message_encoding == FRAME_ENCODING {
                    let group: Arc<str> = ch
                        .metadata
                        .get("group")
                        .map(String::as_str)
                        .unwrap_or_default()
                        .into();
                    let (_, data) = self.schemas.get(&ch.schema_id).ok_or_else(|| {
                        format!(
                            "frame channel {} has no layout (schema {})",
                            ch.topic, ch.schema_id
                        )
                    })?;
                    let text = std::str::from_utf8(data)
                        .map_err(|_| format!("the layout of {} is not text", ch.topic))?;
                    let layout: FrameLayout = ron::from_str(text)
                        .map_err(|e| format!("the layout of {}: {e}", ch.topic))?;
                    self.queued.push_back(Item::Layout {
                        group: group.clone(),
                        layout,
                    });
                    ChannelKind::Frame { group }
                } else if ch.message_encoding == "json" && ch.metadata.contains_key("type") {
                    // A port (its catalog type named); the 3-D scene's channels (`/tf`, …)
                    // are made from the ports and compared through them.
                    ChannelKind::Json
                } else {
                    ChannelKind::Other
                };
                self.channels.insert(ch.id, Channel { topic, kind });
            }
            Record::Message { header, data } => {
                let ch = self.channels.get(&header.channel_id).ok_or_else(|| {
                    format!(
                        "a message on channel {}, which no channel record introduced",
                        header.channel_id
                    )
                })?;
                match &ch.kind {
                    ChannelKind::Frame { group } => {
                        let h = FrameHeader::read(&data).ok_or_else(|| {
                            format!(
                                "a frame of group `{group}` holds {} bytes, fewer than its header",
                                data.len()
                            )
                        })?;
                        self.queued.push_back(Item::Frame {
                            group: group.clone(),
                            seq: h.seq,
                            data: data.into_owned(),
                        });
                    }
                    ChannelKind::Json => {
                        let value: serde_json::Value = serde_json::from_slice(&data)
                            .map_err(|e| format!("a message on {} is not JSON ({e})", ch.topic))?;
                        let seq = value["header"]["seq"]
                            .as_u64()
                            .unwrap_or(u64::from(header.sequence));
                        self.queued.push_back(Item::Port {
                            topic: ch.topic.clone(),
                            seq,
                            value,
                        });
                    }
                    ChannelKind::Other => {}
                }
            }
            _ => {}
        }
        Ok(())
    }
}

const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_METADATA: u8 = 0x0C;

/// Whether every length-prefixed field of a record (MCAP's strings, byte arrays and maps)
/// lies inside the record: a damaged length is said, never allocated.
fn lengths_fit(opcode: u8, data: &[u8]) -> Result<(), String> {
    struct Fields<'d> {
        data: &'d [u8],
        at: usize,
    }
    impl Fields<'_> {
        fn skip(&mut self, n: usize) -> Option<()> {
            (self.at + n <= self.data.len()).then(|| self.at += n)
        }
        fn u32(&mut self) -> Option<usize> {
            let b = self.data.get(self.at..self.at + 4)?;
            self.at += 4;
            Some(u32::from_le_bytes(b.try_into().ok()?) as usize)
        }
        /// A string or byte array: u32 length, then the bytes.
        fn sized(&mut self) -> Option<()> {
            let n = self.u32()?;
            self.skip(n)
        }
        /// A map of strings: u32 length in bytes, then key, value, key, value…
        fn map(&mut self) -> Option<()> {
            let n = self.u32()?;
            let end = self.at.checked_add(n).filter(|e| *e <= self.data.len())?;
            while self.at < end {
                self.sized()?;
                self.sized()?;
            }
            (self.at == end).then_some(())
        }
    }
    let mut f = Fields { data, at: 0 };
    let ok = match opcode {
        OP_SCHEMA => f
            .skip(2)
            .and_then(|_| f.sized())
            .and_then(|_| f.sized())
            .and_then(|_| f.sized()),
        OP_CHANNEL => f
            .skip(4)
            .and_then(|_| f.sized())
            .and_then(|_| f.sized())
            .and_then(|_| f.map()),
        OP_MESSAGE => f.skip(22),
        OP_METADATA => f.sized().and_then(|_| f.map()),
        _ => Some(()),
    };
    ok.ok_or_else(|| {
        format!("a record (opcode {opcode:#04x}) holds a length that runs past its end")
    })
}

/// What a first pass over a recording found: its metadata, layouts and ticks, with the whole
/// file checked (a damaged file is refused before anything runs on it).
pub struct Overview {
    /// The `pliant` metadata record.
    pub metadata: BTreeMap<String, String>,
    /// Per group: its layout, frames and last tick.
    pub groups: BTreeMap<String, GroupOverview>,
    /// The file ended early (read up to its last whole chunk).
    pub cut_short: bool,
}

/// One group of a recording.
pub struct GroupOverview {
    /// Its frame layout.
    pub layout: FrameLayout,
    /// Frames it holds.
    pub frames: u64,
    /// Its last tick.
    pub last_tick: u64,
}

impl Overview {
    /// Reads `path` through once, keeping nothing but counts.
    pub fn of(path: &str) -> Result<Overview, RecordingError> {
        let mut r = Reader::open(path)?;
        let mut metadata = BTreeMap::new();
        let mut groups: BTreeMap<String, GroupOverview> = BTreeMap::new();
        while let Some(item) = r.next_item()? {
            match item {
                Item::Metadata(m) => metadata = m,
                Item::Layout { group, layout } => {
                    groups.entry(group.to_string()).or_insert(GroupOverview {
                        layout,
                        frames: 0,
                        last_tick: 0,
                    });
                }
                Item::Frame { group, seq, .. } => {
                    let g = groups
                        .get_mut(&*group)
                        .expect("a frame channel gives its layout first");
                    g.frames += 1;
                    g.last_tick = g.last_tick.max(seq);
                }
                Item::Port { .. } => {}
            }
        }
        if groups.values().all(|g| g.frames == 0) {
            return Err(RecordingError::NotPliant(format!(
                "{path} holds no pliant frames: record it with `pliant record` or `pliant run --record`"
            )));
        }
        // A tick far beyond what the frames can number is a forged or damaged header.
        for (name, g) in &groups {
            if g.last_tick > 2 * g.frames + 1000 {
                return Err(RecordingError::Damaged {
                    path: path.to_string(),
                    offset: r.read,
                    what: format!(
                        "a frame of group `{name}` claims tick {}, but the recording holds {} frames of it",
                        g.last_tick, g.frames
                    ),
                });
            }
        }
        Ok(Overview {
            metadata,
            groups,
            cut_short: r.cut_short,
        })
    }
}
