//! Replay: stages whose outputs come from a recording instead of their plugin (`pliant
//! replay`). A replayed stage is created (its config is checked) but never started or stepped;
//! each tick its output ports get the bytes the recording holds for that tick and port, where
//! the recorded stage produced them, and keep their last value where it did not — so the rest
//! of the pipeline sees exactly what it saw when the recording was made.

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::frame::{FrameHeader, FrameLayout};

/// The recording a run replays from.
#[derive(Clone, Debug)]
pub struct Replay {
    /// The stages whose outputs are replayed (by name).
    pub stages: Vec<String>,
    /// The recorded frames: per recorded group, its layout and its frames by tick.
    pub frames: Arc<BTreeMap<String, (FrameLayout, BTreeMap<u64, Vec<u8>>)>>,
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
            let found = self.frames.iter().find_map(|(group, (layout, _))| {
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

    /// The last tick the recording holds, over all groups.
    pub fn last_tick(&self) -> u64 {
        self.frames
            .values()
            .filter_map(|(_, f)| f.keys().next_back().copied())
            .max()
            .unwrap_or(0)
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
        for p in ports {
            let Some(frame) = self.frames.get(&p.group).and_then(|(_, f)| f.get(&seq)) else {
                held = false;
                continue;
            };
            let Some(bytes) = frame.get(p.from..p.from + p.size) else {
                continue;
            };
            let written = u64::from_ne_bytes(bytes[..8].try_into().expect("8 bytes"));
            if written != seq || FrameHeader::read(frame).seq != seq {
                continue; // not produced in that tick: it keeps its value, and grows stale
            }
            // SAFETY: per the contract.
            unsafe { core::ptr::copy_nonoverlapping(bytes.as_ptr(), base.add(p.to), p.size) };
        }
        held
    }
}
