//! What a running group says about itself for `pliant top`: a snapshot of its statistics,
//! published four times a second of pipeline time (every `rate / 4` ticks, so no clock is
//! read for it), after the tick's frame is out. Never per tick.

use serde::{Deserialize, Serialize};

/// One group's snapshot.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct GroupStatus {
    /// Pipeline name.
    pub pipeline: String,
    /// Group name.
    pub group: String,
    /// Its process.
    pub pid: u32,
    /// When it was sent [ms since the Unix epoch]: how fresh it is.
    pub sent_at_ms: u64,
    /// The last tick.
    pub tick: u64,
    /// Pipeline time at that tick [s].
    pub pipeline_s: f64,
    /// Wall time since the group started [s].
    pub wall_s: f64,
    /// Ticks that overran their period.
    pub overruns: u64,
    /// Per stage, in execution order.
    pub stages: Vec<StageStatus>,
    /// Per link from another group: ticks run without its frame.
    pub links: Vec<(String, u64)>,
    /// Events so far, and the last one.
    pub events: u64,
    /// The last event (`tick N: …`).
    pub last_event: Option<String>,
}

/// One stage in a [`GroupStatus`].
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StageStatus {
    /// Instance name.
    pub name: String,
    /// Plugin name.
    pub plugin: String,
    /// Steps so far.
    pub steps: u64,
    /// Steps that failed.
    pub errors: u64,
    /// Tick at which it panicked.
    pub panicked_at: Option<u64>,
    /// Step time [µs]: mean, p99, max, over the run so far.
    pub mean_us: f64,
    /// 99th percentile step time [µs].
    pub p99_us: f64,
    /// Longest step [µs].
    pub max_us: f64,
}

impl GroupStatus {
    /// The snapshot as sent (RON).
    pub fn encode(&self) -> String {
        ron::ser::to_string(self).expect("a status serializes")
    }
    /// A snapshot as received.
    pub fn decode(text: &str) -> Option<GroupStatus> {
        ron::from_str(text).ok()
    }
}

/// Ticks between two snapshots at `rate_hz`: four a second of pipeline time.
pub(crate) fn every_ticks(rate_hz: f64) -> u64 {
    ((rate_hz / 4.0).round() as u64).max(1)
}

/// Now [ms since the Unix epoch].
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}
