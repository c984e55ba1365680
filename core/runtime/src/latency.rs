//! The end-to-end latency harness behind `pliant bench`: runs a pipeline in real time at a
//! given rate and records, per tick, the time from the start of the first measured stage's
//! step (the sensor sample) to the end of the last measured stage's step (the drive write).

use std::time::Instant;

use hdrhistogram::Histogram;

use crate::config::WaitStrategy;
use crate::graph::Plan;
use crate::plugin::PluginSearch;
use crate::scheduler::{RunOptions, Runner, StageStats, StageTiming};

/// What to measure.
#[derive(Debug, Clone)]
pub struct LatencyOptions {
    /// Tick rate [Hz].
    pub rate_hz: f64,
    /// How long [s].
    pub duration_s: f64,
    /// Stage where latency starts (default: the first in execution order).
    pub from: Option<String>,
    /// Stage where latency ends (default: the last in execution order).
    pub to: Option<String>,
    /// Wait strategy (default: the file's).
    pub wait: Option<WaitStrategy>,
    /// CPU to pin to (default: the file's).
    pub cpu: Option<usize>,
    /// Time every stage (per-stage step times, at the cost of two clock reads per stage in
    /// the loop); otherwise only the start of `from` and the end of `to`.
    pub stage_timing: bool,
    /// iceoryx2 prefix.
    pub prefix: String,
    /// Pipeline variables.
    pub vars: Vec<(String, String)>,
    /// A recorder attaches (`pliant bench --recorder`): the first tick waits until it listens.
    pub recorder: bool,
}

impl LatencyOptions {
    /// Ticks in one measurement: `duration_s` at `rate_hz`, at least one.
    pub fn ticks(&self) -> u64 {
        (self.duration_s * self.rate_hz).round().max(1.0) as u64
    }

    /// The period at `rate_hz`.
    pub fn period(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(1.0 / self.rate_hz)
    }
}

/// What was measured.
#[derive(Debug, Clone)]
pub struct LatencyResult {
    /// Pipeline name.
    pub pipeline: String,
    /// Tick rate [Hz].
    pub rate_hz: f64,
    /// Wait strategy used.
    pub wait: WaitStrategy,
    /// Where it ran: the CPU the scheduler was pinned to, or each group's.
    pub placement: String,
    /// First and last measured stage.
    pub from: String,
    /// Last measured stage.
    pub to: String,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that overran their period.
    pub overruns: u64,
    /// End-to-end latency [ns].
    pub e2e_ns: Histogram<u64>,
    /// Whole tick (loan, injections, every stage, publish) [ns].
    pub tick_ns: Histogram<u64>,
    /// How late ticks started against their schedule [ns].
    pub wake_late_ns: Histogram<u64>,
    /// CPU time used by the process (user + system) [s].
    pub cpu_s: f64,
    /// Wall time [s].
    pub wall_s: f64,
    /// Per-stage step times (empty times unless `stage_timing`).
    pub stages: Vec<StageStats>,
    /// Whether every stage was timed.
    pub stage_timing: bool,
    /// Processes the pipeline ran in (1 = one process).
    pub processes: usize,
    /// Deadline misses summed over all cross-process links.
    pub deadline_misses: u64,
    /// Resident memory of each of its processes at the end of the run [KiB].
    pub resident_kib: Vec<u64>,
}

impl LatencyResult {
    /// Value at quantile `q` of the end-to-end latency [µs].
    pub fn e2e_us(&self, q: f64) -> f64 {
        self.e2e_ns.value_at_quantile(q) as f64 / 1e3
    }
}

/// CPU time this process has used (user + system) [s].
pub fn cpu_time_s() -> f64 {
    // SAFETY: plain libc call with a zeroed out struct.
    let mut u: libc::rusage = unsafe { core::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// Runs the pipeline at `path` in real time as `options` say and measures it.
pub fn measure(path: &str, options: &LatencyOptions) -> Result<LatencyResult, String> {
    let (mut plan, instances) = crate::check_with(path, &PluginSearch::from_env(), &options.vars)
        .map_err(|d| d.to_string())?;
    plan.file
        .config
        .for_benchmark(options.rate_hz, options.wait, options.cpu);
    let plan: Plan = plan;
    if plan.is_multi_process() {
        return Err(format!(
            "{path} runs in several processes; measure it with `pliant bench` (which starts its groups), not latency::measure"
        ));
    }
    let index = |name: &Option<String>, default: usize| -> Result<usize, String> {
        match name {
            None => Ok(default),
            Some(n) => plan
                .stages
                .iter()
                .position(|s| &s.name == n)
                .ok_or_else(|| {
                    format!(
                        "no stage `{n}` in {path}; the stages are: {}",
                        plan.stages
                            .iter()
                            .map(|s| s.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    )
                }),
        }
    };
    let from = index(&options.from, 0)?;
    let to = index(&options.to, plan.stages.len() - 1)?;
    if from > to {
        return Err(format!(
            "`{}` runs after `{}`; --from must name an earlier stage than --to",
            plan.stages[from].name, plan.stages[to].name
        ));
    }
    let mut run_options = RunOptions::new();
    run_options.prefix = options.prefix.clone();
    run_options.handle_signals = false;
    run_options.report_events = false;
    run_options.live_swap = false; // the loop alone: no server thread beside it
    run_options.recorder = options.recorder;
    let mut runner = Runner::new(&plan, instances, run_options).map_err(|e| e.to_string())?;
    if !options.stage_timing {
        runner.set_timing(StageTiming::Span { from, to });
    }
    let mut e2e = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
    let mut tick_h = e2e.clone();
    let ticks = options.ticks();
    // The last tick says so in its frame: a recorder or observer stops with it.
    runner.stop_after(ticks);
    let (cpu0, wall0) = (cpu_time_s(), Instant::now());
    for _ in 0..ticks {
        let t0 = Instant::now();
        runner.tick().map_err(|e| e.to_string())?;
        let t1 = Instant::now();
        let _ = tick_h.record(((t1 - t0).as_nanos() as u64).max(1));
        let _ = e2e.record(runner.span_ns(from, to).max(1));
        if runner.pace().is_some() {
            break;
        }
    }
    let (cpu_s, wall_s) = (cpu_time_s() - cpu0, wall0.elapsed().as_secs_f64());
    let overruns = runner.overruns();
    let wake_late_ns = runner.wake_lateness().clone();
    let cfg = plan.file.config.clone();
    let summary = runner.finish("benchmark done".into());
    Ok(LatencyResult {
        pipeline: cfg.name,
        rate_hz: cfg.rate_hz,
        wait: cfg.wait,
        placement: match cfg.cpu {
            Some(c) => format!("scheduler pinned to CPU {c}"),
            None => "unpinned".into(),
        },
        from: plan.stages[from].name.clone(),
        to: plan.stages[to].name.clone(),
        ticks: summary.ticks,
        overruns,
        e2e_ns: e2e,
        tick_ns: tick_h,
        wake_late_ns,
        cpu_s,
        wall_s,
        stages: summary.stages,
        stage_timing: options.stage_timing,
        processes: 1,
        deadline_misses: 0,
        resident_kib: vec![crate::os::resident_kib()],
    })
}

/// Runs every rate in `rates` for `seconds`; returns the highest with zero overruns (if any)
/// and every trial (look at their wake-up lateness to tell slow work from a stalled thread).
pub fn search_rate(
    path: &str,
    base: &LatencyOptions,
    rates: &[f64],
    seconds: f64,
) -> Result<(Option<f64>, Vec<LatencyResult>), String> {
    let mut best = None;
    let mut trials = Vec::new();
    for &rate in rates {
        let r = measure(
            path,
            &LatencyOptions {
                rate_hz: rate,
                duration_s: seconds,
                ..base.clone()
            },
        )?;
        if r.overruns == 0 {
            best = Some(rate);
        }
        trials.push(r);
    }
    Ok((best, trials))
}

/// The machine a report was measured on: CPU model and logical CPU count (for reports).
pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    format!("{cpu}, {cores} logical CPUs")
}

/// The git commit of the working directory (short hash), or "unknown" (for reports).
pub fn commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}
