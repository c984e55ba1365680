//! Replay: stages whose outputs come from a recording instead of their plugin (`pliant
//! replay`). A replayed stage is created (its config is checked) but never started or stepped;
//! each tick its output ports get the bytes the recording holds for that tick and port, where
//! the recorded stage produced them, and keep their last value where it did not — so the rest
//! of the pipeline sees exactly what it saw when the recording was made.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use crate::frame::{FrameHeader, FrameLayout};

/// Where a replay's recorded frames come from: a recording read as the run goes (`pliant
/// replay` streams its file), or frames held in memory (a `BTreeMap` group → tick → bytes).
pub trait RecordedFrames: Send {
    /// The recorded frame of `group` at tick `seq`, if the recording holds it. Ticks are
    /// asked in increasing order; several ports may ask for the same tick.
    fn frame(&mut self, group: &str, seq: u64) -> Option<&[u8]>;
}

impl RecordedFrames for BTreeMap<String, BTreeMap<u64, Vec<u8>>> {
    fn frame(&mut self, group: &str, seq: u64) -> Option<&[u8]> {
        self.get(group)?.get(&seq).map(Vec::as_slice)
    }
}

/// The recording a run replays from.
#[derive(Clone)]
pub struct Replay {
    /// The stages whose outputs are replayed (by name).
    pub stages: Vec<String>,
    /// The layout of each recorded group.
    pub layouts: BTreeMap<String, FrameLayout>,
    /// The last tick the recording holds, over all groups.
    pub last_tick: u64,
    /// The recorded frames.
    pub frames: Arc<Mutex<Box<dyn RecordedFrames>>>,
}

impl std::fmt::Debug for Replay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Replay")
            .field("stages", &self.stages)
            .field("groups", &self.layouts.keys().collect::<Vec<_>>())
            .field("last_tick", &self.last_tick)
            .finish()
    }
}

/// Where one replayed output comes from.
#[derive(Clone, Debug)]
pub(crate) struct ReplayedPort {
    /// The recorded group.
    group: String,
    /// Offset in the recorded frame.
    from: usize,
    /// Offset in this run's frame.
    to: usize,
    size: usize,
}

impl Replay {
    /// Where each output of stage `stage` (ports `outputs`: qualified name, offset, size,
    /// type id in this run's frame) is in the recording; `None` if the stage is not
    /// replayed; an error naming the port when the recording lacks it or holds another type.
    /// Whether the recording has port `name` (`stage.port`).
    pub(crate) fn has_port(&self, name: &str) -> bool {
        self.layouts.values().any(|l| l.find(name).is_some())
    }

    pub(crate) fn ports_of(
        &self,
        stage: &str,
        outputs: &[(String, usize, usize, u64)],
    ) -> Result<Option<Vec<ReplayedPort>>, String> {
        if !self.stages.iter().any(|s| s == stage) {
            return Ok(None);
        }
        let mut ports = Vec::new();
        for (name, to, size, type_id) in outputs {
            let found = self.layouts.iter().find_map(|(group, layout)| {
                layout.find(name).map(|slot| (group.clone(), slot.clone()))
            });
            let Some((group, slot)) = found else {
                return Err(format!(
                    "the recording has no port `{name}` to replay stage `{stage}` from"
                ));
            };
            if slot.type_id != *type_id || slot.size != *size {
                return Err(format!(
                    "port `{name}` carries {} in the recording and {} in this pipeline",
                    slot.type_name,
                    pliant_sdk::type_label(*type_id)
                ));
            }
            ports.push(ReplayedPort {
                group,
                from: slot.offset,
                to: *to,
                size: *size,
            });
        }
        Ok(Some(ports))
    }

    /// Writes the recorded outputs of tick `seq` into `frame` (this run's frame bytes, from
    /// `base`); a port the recorded stage did not produce that tick keeps its value. Returns
    /// whether the recording holds the tick.
    ///
    /// # Safety
    /// `base` is the current frame and every `to + size` lies inside it (the offsets come
    /// from its layout).
    pub(crate) unsafe fn write(&self, ports: &[ReplayedPort], seq: u64, base: *mut u8) -> bool {
        let mut held = true;
        let mut frames = self.frames.lock().unwrap_or_else(|p| p.into_inner());
        for p in ports {
            let Some(frame) = frames.frame(&p.group, seq) else {
                held = false;
                continue;
            };
            let Some(bytes) = frame.get(p.from..p.from + p.size) else {
                continue;
            };
            let written = u64::from_ne_bytes(bytes[..8].try_into().expect("8 bytes"));
            if written != seq || FrameHeader::read(frame).is_none_or(|h| h.seq != seq) {
                continue; // not produced in that tick: it keeps its value, and grows stale
            }
            // SAFETY: per the contract.
            unsafe { core::ptr::copy_nonoverlapping(bytes.as_ptr(), base.add(p.to), p.size) };
        }
        held
    }
}
