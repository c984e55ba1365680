//! How a run is started beyond what the pipeline file says, and who watches its ticks.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use crate::frame::FrameLayout;

/// Something that looks at every finished tick (a logger, a recorder, a test).
pub trait TickObserver {
    /// Called after each tick with the frame as published (header, then every port).
    fn observe(&mut self, layout: &FrameLayout, frame: &[u8]);
}

/// How a run is started, beyond what the pipeline file says.
pub struct RunOptions {
    /// iceoryx2 file prefix (see [`crate::transport::prefix_from_env`]).
    pub prefix: String,
    /// Set to stop the run after the current tick (SIGINT/SIGTERM set it too when
    /// `handle_signals` is true).
    pub stop: Arc<AtomicBool>,
    /// Install SIGINT/SIGTERM handlers that set `stop`.
    pub handle_signals: bool,
    /// Stop after this many ticks (overrides `duration_s`).
    pub max_ticks: Option<u64>,
    /// Print stage failures as they happen.
    pub report_events: bool,
    /// Observers called after every tick.
    pub observers: Vec<Box<dyn TickObserver>>,
    /// Record end-to-end latency (tick origin → end of this stage's step), if the stage is
    /// in the group being run; the summary carries the histogram.
    pub latency_to: Option<String>,
    /// Serve live swaps (`pliant swap`) from a thread beside the tick thread (default on;
    /// the benchmarks turn it off to measure the loop alone).
    pub live_swap: bool,
    /// `Some(vars)`: follow edits of the pipeline file (`pliant run --watch`), re-applying
    /// these `--var` overrides; a changed `plugin:` or `config:` of a swappable stage is
    /// swapped in live.
    pub watch: Option<Vec<(String, String)>>,
    /// A recorder (`pliant record`, started by `pliant run --record`) is attaching: the first
    /// tick waits until it listens; on the simulated clock every tick keeps within
    /// [`super::recorder::WINDOW`] ticks of what it has written (real time never waits).
    pub recorder: bool,
    /// Stages whose outputs come from a recording (`pliant replay`); they are never started
    /// or stepped.
    pub replay: Option<super::replay::Replay>,
    /// Loan the next tick's frame right after sending this one, off the path from wake-up to
    /// the first stage (default on; a benchmark knob).
    pub preloan: bool,
    /// Ask the injection service for values only while a sender exists (default on; a
    /// benchmark knob).
    pub gate_injections: bool,
    /// In a pipeline of one group, tick in a frame of the process's own memory and copy it
    /// into shared memory only while a subscriber (`pliant echo`, the recorder, a bridge) is
    /// connected (default on; a benchmark knob). Groups of several processes always publish:
    /// their links are handed the last frame sent when they connect.
    pub publish_only_subscribed: bool,
}

impl RunOptions {
    /// Defaults: prefix from the environment, signals handled, events printed.
    pub fn new() -> RunOptions {
        RunOptions {
            prefix: crate::transport::prefix_from_env(),
            stop: Arc::new(AtomicBool::new(false)),
            handle_signals: true,
            max_ticks: None,
            report_events: true,
            observers: Vec::new(),
            latency_to: None,
            live_swap: true,
            watch: None,
            recorder: false,
            replay: None,
            preloan: true,
            gate_injections: true,
            publish_only_subscribed: true,
        }
    }
}

impl Default for RunOptions {
    fn default() -> Self {
        Self::new()
    }
}

/// Which stage steps the runner times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageTiming {
    /// Every stage: the summary's per-stage step times. One reading of
    /// [`crate::os::StepClock`] between two stages (a step's time includes the runtime's
    /// binding and committing of its ports).
    Every,
    /// Only the start of stage `from` and the end of stage `to` (execution order): the
    /// end-to-end latency, with the least measurement in the loop.
    Span {
        /// First measured stage.
        from: usize,
        /// Last measured stage.
        to: usize,
    },
}
