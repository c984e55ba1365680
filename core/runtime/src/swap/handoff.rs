//! The hand-off between the swap server and the tick thread: a one-slot channel each way
//! (the prepared stage in, the retired one back), the tick counter, and how the new stage's
//! first step went.

use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::sync::mpsc::{Receiver, SyncSender};

use crate::graph::groups::StageBinding;
use crate::plugin::StageInstance;

/// A created and started stage, ready to take the place of stage `index` of the group.
///
/// It carries no slot tables: the new plugin has the stage's ports (the admission checked
/// them), so the tick thread keeps the stage's own tables, pointed into its frames at every
/// step. Nothing in it points into a frame, on the way in or back: it is `Send` as its parts
/// are (the instance, since `Stage: Send`).
pub(crate) struct Prepared {
    pub index: usize,
    pub instance: StageInstance,
    pub binding: StageBinding,
    /// Step statistics: empty for the new plugin; the old plugin's on the way back.
    pub histogram: hdrhistogram::Histogram<u64>,
    pub steps: u64,
    pub errors: u64,
    pub panicked_at: Option<u64>,
}

/// The stage that was swapped out, handed back to the server to be stopped and destroyed.
pub(crate) struct Retired {
    pub tick: u64,
    pub stage: Prepared,
}

/// The tick thread's end of the server: a one-slot channel each way and the tick counter.
pub(crate) struct TickSide {
    pub incoming: Receiver<Prepared>,
    pub retired: SyncSender<Retired>,
    pub seq: Arc<AtomicU64>,
    /// How the first step of the stage swapped in last went: [`FirstStep::encode`].
    pub first_step: Arc<AtomicU64>,
}

/// How a swapped-in stage's first step went, as the tick thread reports it to the server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum FirstStep {
    /// It stepped.
    Stepped,
    /// It panicked: it is not stepped again.
    Panicked,
    /// It returned an error (it is stepped again next tick).
    Failed,
}

impl FirstStep {
    /// One word: the tick and the outcome (0: nothing reported yet).
    pub fn encode(self, seq: u64) -> u64 {
        (seq + 1) << 2
            | match self {
                FirstStep::Stepped => 1,
                FirstStep::Panicked => 2,
                FirstStep::Failed => 3,
            }
    }

    pub(crate) fn decode(word: u64) -> Option<(u64, FirstStep)> {
        let outcome = match word & 3 {
            1 => FirstStep::Stepped,
            2 => FirstStep::Panicked,
            3 => FirstStep::Failed,
            _ => return None,
        };
        Some(((word >> 2) - 1, outcome))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_first_step_is_one_word_that_decodes_to_its_tick_and_outcome() {
        assert_eq!(FirstStep::decode(0), None, "nothing reported yet");
        for outcome in [FirstStep::Stepped, FirstStep::Panicked, FirstStep::Failed] {
            for seq in [0, 1, 41, u64::MAX >> 3] {
                assert_eq!(FirstStep::decode(outcome.encode(seq)), Some((seq, outcome)));
            }
        }
    }
}
