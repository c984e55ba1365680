//! The loop's side of a recorder (`pliant record`): wait until it listens before the first
//! tick, and on the simulated clock keep within [`WINDOW`] ticks of what it has written, so a
//! run as fast as possible is recorded whole. Real time never waits for it: a recorder that
//! falls behind loses frames (it counts them), never the loop's deadline.

use std::time::{Duration, Instant};

use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::RunError;
use super::events::{EventSink, RunEvent};
use crate::transport::{FramePublisher, RECORDER_BUFFER_FRAMES, ServiceNode};

/// Ticks a simulated run may be ahead of the recorder (half its buffer).
pub const WINDOW: u64 = RECORDER_BUFFER_FRAMES as u64 / 2;
/// How long the first tick waits for the recorder.
const ATTACH_TIMEOUT: Duration = Duration::from_secs(10);
/// A simulated run waiting this long for a recorder that does not move goes on without it.
const STALL_TIMEOUT: Duration = Duration::from_secs(2);

/// The recorder as the runner sees it.
pub(crate) struct RecorderLink<S: Service> {
    acks: Subscriber<S, u64, ()>,
    /// The last tick it said it wrote.
    acked: u64,
    simulated: bool,
    gone: bool,
}

impl<S: Service> RecorderLink<S> {
    /// Waits until the recorder of `pipeline` listens to group `group`.
    /// The layout is announced meanwhile: iceoryx2 hands a new subscriber the announcement
    /// only when the publisher sends again.
    pub(crate) fn attach(
        ipc: &ServiceNode<S>,
        publisher: &mut FramePublisher<S>,
        pipeline: &str,
        group: &str,
        simulated: bool,
    ) -> Result<RecorderLink<S>, RunError> {
        let acks = ipc.recorded_subscriber(pipeline, group)?;
        let t0 = Instant::now();
        loop {
            if let Ok(Some(s)) = acks.receive() {
                let acked = *s.payload();
                return Ok(RecorderLink {
                    acks,
                    acked,
                    simulated,
                    gone: false,
                });
            }
            if t0.elapsed() > ATTACH_TIMEOUT {
                return Err(RunError::RecorderDidNotAttach {
                    group: group.to_string(),
                    waited_s: ATTACH_TIMEOUT.as_secs(),
                });
            }
            publisher.announce_layout();
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn take_acks(&mut self) {
        while let Ok(Some(s)) = self.acks.receive() {
            self.acked = self.acked.max(*s.payload());
        }
    }

    /// Before tick `seq`: on the simulated clock, waits while the recorder is more than
    /// [`WINDOW`] ticks behind; one that does not move for two seconds is left behind (said
    /// once). Real time returns at once.
    pub(crate) fn keep_pace(&mut self, seq: u64, events: &mut EventSink) {
        if !self.simulated || self.gone || seq <= self.acked + WINDOW {
            return;
        }
        let mut last = (self.acked, Instant::now());
        loop {
            self.take_acks();
            if seq <= self.acked + WINDOW {
                return;
            }
            if self.acked != last.0 {
                last = (self.acked, Instant::now());
            } else if last.1.elapsed() > STALL_TIMEOUT {
                self.gone = true;
                events.push(RunEvent::RecorderStalled {
                    tick: seq,
                    acked: self.acked,
                    stalled_s: STALL_TIMEOUT.as_secs(),
                });
                return;
            }
            std::thread::sleep(Duration::from_micros(20));
        }
    }
}
