//! The per-tick frame: one block of shared memory holding every output of a process group.
//!
//! Each tick the scheduler loans one frame sample from iceoryx2, stages read their inputs
//! through pointers into it and write their outputs straight into it, and the frame is sent
//! as a whole: one loan and one send per tick however many ports there are, while any port can
//! still be watched from another process. The [`FrameLayout`] says where each port lives; it
//! is published on its own service and its hash is stamped in every frame's header.

use serde::{Deserialize, Serialize};

use crate::plugin::PortInfo;

/// `b"PLFRAME1"`: first word of every frame.
pub const FRAME_MAGIC: u64 = u64::from_be_bytes(*b"PLFRAME1");

/// The first 48 bytes of a frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameHeader {
    /// [`FRAME_MAGIC`].
    pub magic: u64,
    /// [`FrameLayout::hash`] of the layout the frame follows.
    pub layout_hash: u64,
    /// The tick this frame belongs to.
    pub seq: u64,
    /// The tick's time of validity [ns].
    pub stamp_ns: u64,
    /// [`FrameHeader::LAST`] when the producing group stops after this tick.
    pub flags: u64,
    /// When the clock group began this tick [ns, absolute CLOCK_MONOTONIC, comparable across
    /// processes]: the origin of end-to-end latency.
    pub origin_ns: u64,
}

impl FrameHeader {
    /// Flag: the pipeline stops after this tick; consumers stop after it too.
    pub const LAST: u64 = 1;

    /// Reads the header at the start of a frame's words (at least 6 of them).
    pub fn of_words(frame: &[u64]) -> FrameHeader {
        FrameHeader {
            magic: frame[0],
            layout_hash: frame[1],
            seq: frame[2],
            stamp_ns: frame[3],
            flags: frame[4],
            origin_ns: frame[5],
        }
    }

    /// Reads the header at the start of a frame's bytes; `None` if they are fewer than a
    /// header's [`FRAME_HEADER_BYTES`] (a damaged recording or a foreign message).
    pub fn read(frame: &[u8]) -> Option<FrameHeader> {
        let word = |k: usize| {
            frame
                .get(k * 8..k * 8 + 8)
                .map(|b| u64::from_ne_bytes(b.try_into().expect("8 bytes")))
        };
        Some(FrameHeader {
            magic: word(0)?,
            layout_hash: word(1)?,
            seq: word(2)?,
            stamp_ns: word(3)?,
            flags: word(4)?,
            origin_ns: word(5)?,
        })
    }
}

/// Bytes taken by the [`FrameHeader`].
pub const FRAME_HEADER_BYTES: usize = core::mem::size_of::<FrameHeader>();

/// Where one output port lives in the frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PortSlot {
    /// Producing stage.
    pub stage: String,
    /// Output port.
    pub port: String,
    /// Message type id.
    pub type_id: u64,
    /// Message type name.
    pub type_name: String,
    /// Byte offset from the start of the frame (a multiple of 8).
    pub offset: usize,
    /// Size in bytes.
    pub size: usize,
    /// Other processes may write it (`pliant send`): the stage lists it in `injectable`.
    #[serde(default)]
    pub injectable: bool,
    /// For a stage's named values ([`STAGE_VALUES_TYPE`], port [`VALUES_PORT`]): their
    /// names, in order; the slot holds a message header and one f64 per name.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub value_names: Vec<String>,
}

/// The port name of a stage's named values (`admittance.values`).
pub const VALUES_PORT: &str = "values";
/// The type name of a named-values slot.
pub const STAGE_VALUES_TYPE: &str = "pliant.StageValues/1";
/// Its type id.
pub const STAGE_VALUES_TYPE_ID: u64 = pliant_sdk::type_id_of(STAGE_VALUES_TYPE);

impl PortSlot {
    /// The slot of stage `stage`'s named values `names` (offset assigned by
    /// [`FrameLayout::new`]).
    pub fn values(stage: &str, names: &[String]) -> PortSlot {
        PortSlot {
            stage: stage.to_string(),
            port: VALUES_PORT.to_string(),
            type_id: STAGE_VALUES_TYPE_ID,
            type_name: STAGE_VALUES_TYPE.to_string(),
            offset: 0,
            size: core::mem::size_of::<pliant_sdk::Header>() + 8 * names.len(),
            injectable: false,
            value_names: names.to_vec(),
        }
    }

    /// The named values this slot holds in `frame` (with the tick that wrote them), if it is
    /// a values slot that lies within the frame.
    pub fn read_values(&self, frame: &[u8]) -> Option<(u64, Vec<(String, f64)>)> {
        if self.type_id != STAGE_VALUES_TYPE_ID {
            return None;
        }
        let at = frame.get(self.offset..self.offset + self.size)?;
        let seq = u64::from_ne_bytes(at[..8].try_into().ok()?);
        let values = self
            .value_names
            .iter()
            .enumerate()
            .map(|(k, n)| {
                let o = 16 + 8 * k;
                (
                    n.clone(),
                    f64::from_ne_bytes(at[o..o + 8].try_into().expect("8 bytes")),
                )
            })
            .collect();
        Some((seq, values))
    }
}

impl PortSlot {
    /// The message this slot holds in `frame` (a whole frame's bytes), if the slot carries
    /// a `T` and lies within the frame.
    pub fn read<T: pliant_sdk::Message>(&self, frame: &[u8]) -> Option<T> {
        if self.type_id != T::TYPE_ID {
            return None;
        }
        pliant_sdk::from_bytes(frame.get(self.offset..)?)
    }

    /// A slot (offset assigned by [`FrameLayout::new`]).
    pub fn new(stage: &str, port: &PortInfo) -> PortSlot {
        PortSlot {
            stage: stage.to_string(),
            port: port.name.clone(),
            type_id: port.type_id,
            type_name: port.type_name.clone(),
            offset: 0,
            size: port.size,
            injectable: false,
            value_names: Vec::new(),
        }
    }
    /// `stage.port`.
    pub fn qualified(&self) -> String {
        format!("{}.{}", self.stage, self.port)
    }
}

/// The layout of one process group's frame.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameLayout {
    /// Pipeline name.
    pub pipeline: String,
    /// Process group name (`main` when everything shares one process).
    pub group: String,
    /// Hash of the slots: frames of another layout are refused.
    pub hash: u64,
    /// Frame length in 8-byte words.
    pub words: usize,
    /// The ports, in file order.
    pub slots: Vec<PortSlot>,
    /// Every group of the pipeline that runs (empty in layouts of older builds).
    #[serde(default)]
    pub pipeline_groups: Vec<String>,
}

impl FrameLayout {
    /// Places `slots` one after another, each 8-byte aligned, after the header.
    pub fn new(pipeline: &str, group: &str, mut slots: Vec<PortSlot>) -> FrameLayout {
        let mut offset = FRAME_HEADER_BYTES;
        let mut text = format!("{pipeline}/{group};");
        for s in &mut slots {
            s.offset = offset;
            offset += s.size.div_ceil(8) * 8;
            text.push_str(&format!(
                "{}:{:x}:{}:{};",
                s.qualified(),
                s.type_id,
                s.offset,
                s.size
            ));
        }
        FrameLayout {
            pipeline: pipeline.to_string(),
            group: group.to_string(),
            hash: pliant_sdk::type_id_of(&text),
            words: offset / 8,
            slots,
            pipeline_groups: Vec::new(),
        }
    }
    /// Frame length in bytes.
    pub fn bytes(&self) -> usize {
        self.words * 8
    }
    /// The slot of `stage.port`.
    pub fn find(&self, qualified: &str) -> Option<&PortSlot> {
        self.slots.iter().find(|s| s.qualified() == qualified)
    }
}

/// Reads the header of a message at `offset` of a frame: the `seq` of the tick that wrote it.
#[inline]
pub fn message_seq(frame: &[u8], offset: usize) -> u64 {
    u64::from_ne_bytes(frame[offset..offset + 8].try_into().expect("8 bytes"))
}

/// A frame's words as bytes (frames travel as `[u64]` so every port is 8-aligned).
pub fn words_as_bytes(words: &[u64]) -> &[u8] {
    // SAFETY: u8 has no alignment or validity requirements; the length covers the same memory.
    unsafe { core::slice::from_raw_parts(words.as_ptr() as *const u8, words.len() * 8) }
}

/// How old a message is at tick `now`, from the tick that wrote it (`written`, its header's
/// `seq`): `Some(0)` fresh, `Some(n)` n ticks old, `None` never written (0) or written by a
/// later tick (another run's numbering). The one staleness rule of the runtime and the tools.
#[inline]
pub fn staleness(written: u64, now: u64) -> Option<u32> {
    (written != 0 && written <= now).then(|| (now - written).min(u32::MAX as u64 - 1) as u32)
}
