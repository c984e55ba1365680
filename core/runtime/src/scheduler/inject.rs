//! Values other processes write into ports of a running pipeline (`pliant send`).

use crate::frame::FrameLayout;

/// Largest message an injection carries [8-byte words] (512 bytes; the catalog's largest
/// message is 96): the value lives inline, so taking an injection allocates nothing.
pub(crate) const INJECT_WORDS: usize = 64;
/// Injections held at once (one per port; more in one tick are refused).
pub(crate) const MAX_PENDING_INJECTIONS: usize = 16;

/// A value sent into a port by another process (`pliant send`), waiting for its producer.
pub(crate) struct Injection {
    owner: usize,
    pub(crate) offset: usize,
    len: usize,
    words: [u64; INJECT_WORDS],
}

/// Why a value sent from another process was refused (data: made on the tick thread, said
/// by the event reporter with the port's name).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Refusal {
    /// Shorter than its header.
    TooShort,
    /// Meant for another layout of this pipeline.
    OtherLayout,
    /// It names no port.
    NoPort,
    /// Its type or size does not match the port at this frame offset.
    Mismatch { offset: usize },
    /// The port at this offset is not injectable.
    NotInjectable { offset: usize },
    /// The port at this offset is larger than an injection can carry.
    TooLarge { offset: usize, size: usize },
    /// [`MAX_PENDING_INJECTIONS`] values are already waiting.
    QueueFull,
}

impl Refusal {
    /// In words; `port` names the port at a frame offset.
    pub(crate) fn say(&self, port: impl Fn(usize) -> String) -> String {
        match *self {
            Refusal::TooShort => "too short".into(),
            Refusal::OtherLayout => "it was meant for another layout of this pipeline".into(),
            Refusal::NoPort => "it names no port".into(),
            Refusal::Mismatch { offset } => {
                format!("its type or size does not match port {}", port(offset))
            }
            Refusal::NotInjectable { offset } => format!(
                "port {} is not injectable (its stage does not list it in `injectable`)",
                port(offset)
            ),
            Refusal::TooLarge { offset, size } => format!(
                "port {} carries {size} bytes; at most {} can be sent into a port",
                port(offset),
                INJECT_WORDS * 8
            ),
            Refusal::QueueFull => {
                format!("{MAX_PENDING_INJECTIONS} are already waiting")
            }
        }
    }
}

impl Injection {
    /// Checks an injection sample against the layout (no allocation).
    pub(crate) fn accept(
        payload: &[u64],
        layout: &FrameLayout,
        slot_owner: &[usize],
    ) -> Result<Injection, Refusal> {
        if payload.len() < 4 {
            return Err(Refusal::TooShort);
        }
        let h = crate::transport::InjectHeader {
            layout_hash: payload[0],
            type_id: payload[1],
            offset: payload[2],
            size: payload[3],
        };
        if h.layout_hash != layout.hash {
            return Err(Refusal::OtherLayout);
        }
        let (k, slot) = layout
            .slots
            .iter()
            .enumerate()
            .find(|(_, s)| s.offset as u64 == h.offset)
            .ok_or(Refusal::NoPort)?;
        let offset = slot.offset;
        if slot.type_id != h.type_id
            || slot.size as u64 != h.size
            || payload.len() - 4 != slot.size / 8
        {
            return Err(Refusal::Mismatch { offset });
        }
        if !slot.injectable {
            return Err(Refusal::NotInjectable { offset });
        }
        let len = slot.size / 8;
        if len > INJECT_WORDS {
            return Err(Refusal::TooLarge {
                offset,
                size: slot.size,
            });
        }
        let mut words = [0u64; INJECT_WORDS];
        words[..len].copy_from_slice(&payload[4..4 + len]);
        Ok(Injection {
            owner: slot_owner[k],
            offset: slot.offset,
            len,
            words,
        })
    }
}

/// The ports written from outside in the current tick (cleared at its start): one value per
/// port and tick.
#[derive(Default)]
pub(crate) struct WrittenThisTick {
    offsets: [usize; MAX_PENDING_INJECTIONS],
    n: usize,
}

impl WrittenThisTick {
    /// A new tick: nothing written yet.
    pub(crate) fn clear(&mut self) {
        self.n = 0;
    }

    /// Marks the port at `offset` written; false if it was already this tick (or the table is
    /// full), so the value waits for the next tick.
    fn take(&mut self, offset: usize) -> bool {
        if self.offsets[..self.n].contains(&offset) || self.n == self.offsets.len() {
            return false;
        }
        self.offsets[self.n] = offset;
        self.n += 1;
        true
    }
}

/// Writes the pending injections whose producer has stepped (owner < `stepped`) into the frame,
/// stamped as written this tick — at most one per port and tick, in arrival order, so two
/// senders' values into one port are both seen (one tick apart), never one overwriting the
/// other unseen.
///
/// # Safety
/// `base` must be the current frame; every injection fits its slot (checked by `accept`).
pub(crate) unsafe fn apply_injections(
    pending: &mut Vec<Injection>,
    written: &mut WrittenThisTick,
    stepped: usize,
    base: *mut u8,
    seq: u64,
    stamp_ns: u64,
) {
    pending.retain(|inj| {
        let due = inj.owner < stepped || stepped == usize::MAX;
        if due && written.take(inj.offset) {
            // SAFETY: per the contract.
            unsafe {
                core::ptr::copy_nonoverlapping(
                    inj.words.as_ptr() as *const u8,
                    base.add(inj.offset),
                    inj.len * 8,
                );
                let h = base.add(inj.offset) as *mut pliant_sdk::Header;
                (*h).seq = seq;
                (*h).stamp_ns = stamp_ns;
            }
            false
        } else {
            true
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(offset: usize, v: u64) -> Injection {
        let mut words = [0u64; INJECT_WORDS];
        words[2] = v; // after the 16-byte header
        Injection {
            owner: 0,
            offset,
            len: 3,
            words,
        }
    }

    #[test]
    fn two_values_for_one_port_enter_one_tick_apart_in_arrival_order() {
        let mut frame = [0u64; 8];
        let mut pending = vec![value(8, 1), value(8, 2), value(32, 7)];
        let mut written = WrittenThisTick::default();
        let base = frame.as_mut_ptr().cast::<u8>();
        for (seq, expect) in [(1, [1, 7]), (2, [2, 7])] {
            written.clear();
            // SAFETY: every injection fits the 64-byte frame.
            unsafe { apply_injections(&mut pending, &mut written, usize::MAX, base, seq, 0) };
            assert_eq!([frame[3], frame[6]], expect, "tick {seq}");
        }
        assert!(pending.is_empty());
    }
}
