//! What a run measures of a stage: its figures over the run, and the histogram its step times
//! go into. A leaf: the scheduler and the swap server both make them.

use hdrhistogram::Histogram;

/// Timing and health of one stage over a run.
#[derive(Debug, Clone)]
pub struct StageStats {
    /// Instance name.
    pub name: String,
    /// Plugin name.
    pub plugin: String,
    /// Successful steps.
    pub steps: u64,
    /// Steps that returned an error.
    pub errors: u64,
    /// Tick at which it panicked (it was not stepped again).
    pub panicked_at: Option<u64>,
    /// Step time [ns]: mean, p99, max.
    pub mean_ns: f64,
    /// 99th percentile step time [ns].
    pub p99_ns: u64,
    /// Longest step [ns].
    pub max_ns: u64,
    /// For a plugin swapped out of its stage: the tick it left at (`None`: it runs to the end).
    pub until_tick: Option<u64>,
    /// The plugins that ran in this stage before this one, each with its own figures.
    pub earlier: Vec<StageStats>,
}

/// The histogram of a stage's step times [ns].
pub(crate) fn step_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds")
}
