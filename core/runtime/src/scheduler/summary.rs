//! What a run reports: per stage, per link, per swap, and its events.

use hdrhistogram::Histogram;

pub use crate::stats::StageStats;

/// The swaps a summary lists (the last ones; the count says how many there were).
pub const MAX_SWAPS_SHOWN: usize = 10;

/// What happened during a run.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Pipeline name.
    pub pipeline: String,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that overran their period.
    pub overruns: u64,
    /// Wall time [s].
    pub wall_s: f64,
    /// Pipeline time at the last tick [s].
    pub pipeline_s: f64,
    /// Per stage, in execution order.
    pub stages: Vec<StageStats>,
    /// Deadline misses per cross-process link (empty for one process).
    pub links: Vec<LinkStats>,
    /// Stage failures and other events, in order (`tick N: …`).
    pub events: Vec<String>,
    /// Stages swapped while the pipeline ran (`pliant swap`, `--watch`).
    pub swaps: Vec<crate::swap::SwapRecord>,
    /// End-to-end latency [ns], when a probe was set ([`RunOptions::latency_to`]).
    pub latency_ns: Option<Histogram<u64>>,
    /// How late ticks started against their schedule [ns] (clock-driven real-time groups).
    pub wake_late_ns: Histogram<u64>,
    /// Why the run stopped.
    pub stop_reason: String,
}

impl core::fmt::Display for Summary {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        writeln!(
            f,
            "pipeline `{}`: {} ticks, {:.3} s pipeline time in {:.3} s wall time, {} overruns; stopped: {}",
            self.pipeline,
            self.ticks,
            self.pipeline_s,
            self.wall_s,
            self.overruns,
            self.stop_reason
        )?;
        writeln!(
            f,
            "{:<20} {:<18} {:>9} {:>7} {:>10} {:>10} {:>10}",
            "stage", "plugin", "steps", "errors", "mean µs", "p99 µs", "max µs"
        )?;
        for s in self.stages.iter().flat_map(|s| s.earlier.iter().chain([s])) {
            let mut note = s
                .panicked_at
                .map(|t| format!("  panicked at tick {t}"))
                .unwrap_or_default();
            if let Some(t) = s.until_tick {
                note.push_str(&format!("  until tick {t} (swapped out)"));
            }
            writeln!(
                f,
                "{:<20} {:<18} {:>9} {:>7} {:>10.3} {:>10.3} {:>10.3}{note}",
                s.name,
                s.plugin,
                s.steps,
                s.errors,
                s.mean_ns / 1e3,
                s.p99_ns as f64 / 1e3,
                s.max_ns as f64 / 1e3
            )?;
        }
        // After the table, never between its header and its rows; the last few swaps only.
        for l in &self.links {
            writeln!(
                f,
                "link {} → {}: {} deadline misses",
                l.from, l.to, l.deadline_misses
            )?;
        }
        let earlier = self.swaps.len().saturating_sub(MAX_SWAPS_SHOWN);
        if earlier > 0 {
            writeln!(
                f,
                "{} swaps; the first {earlier} are not shown, the last {MAX_SWAPS_SHOWN}:",
                self.swaps.len()
            )?;
        }
        for w in &self.swaps[earlier..] {
            writeln!(f, "swap at {w}")?;
        }
        Ok(())
    }
}

/// Deadline misses of one cross-process link over a run.
#[derive(Debug, Clone)]
pub struct LinkStats {
    /// Producer group.
    pub from: String,
    /// Consumer group (this one).
    pub to: String,
    /// Ticks run without the producer's frame of that tick.
    pub deadline_misses: u64,
}

/// What one tick did.
#[derive(Debug, Clone, Copy)]
pub struct TickReport {
    /// Its sequence number.
    pub seq: u64,
    /// A stage asked the pipeline to stop.
    pub stop_requested: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stage_table_follows_its_header_and_many_swaps_are_counted_not_listed() {
        let swap = |tick| crate::swap::SwapRecord {
            tick,
            stage: "scale".into(),
            old_plugin: "a".into(),
            new_plugin: "b".into(),
            by: "pliant swap".into(),
            library: String::new(),
            hash: String::new(),
            same_bytes: false,
        };
        let summary = Summary {
            pipeline: "p".into(),
            ticks: 10,
            overruns: 0,
            wall_s: 1.0,
            pipeline_s: 1.0,
            stages: vec![StageStats {
                name: "scale".into(),
                plugin: "b".into(),
                steps: 10,
                errors: 0,
                panicked_at: None,
                mean_ns: 1.0,
                p99_ns: 1,
                max_ns: 1,
                until_tick: None,
                earlier: Vec::new(),
            }],
            links: Vec::new(),
            events: Vec::new(),
            swaps: (0..200).map(swap).collect(),
            latency_ns: None,
            wake_late_ns: Histogram::new(3).unwrap(),
            stop_reason: "done".into(),
        };
        let text = summary.to_string();
        let lines: Vec<&str> = text.lines().collect();
        assert!(
            lines[1].starts_with("stage") && lines[2].starts_with("scale"),
            "{text}"
        );
        assert_eq!(
            lines.iter().filter(|l| l.starts_with("swap at")).count(),
            MAX_SWAPS_SHOWN
        );
        assert!(
            text.contains("200 swaps; the first 190 are not shown"),
            "{text}"
        );
    }
}
