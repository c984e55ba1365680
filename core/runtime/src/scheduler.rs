//! The scheduler: steps every stage once per tick, in wiring order, at the configured rate.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use pliant_sdk::abi::{InputSlot, NEVER_WRITTEN, OutputSlot, TickInfo};

use crate::config::{Clock, OverrunPolicy, WaitStrategy};
use crate::frame::{FRAME_MAGIC, FrameHeader, FrameLayout};
use crate::graph::Plan;
use crate::plugin::{CallError, StageInstance};
use crate::transport::{FramePublisher, Ipc};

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
}

/// The most events a run keeps (the rest are counted in the printed log only).
pub(crate) const MAX_EVENTS: usize = 1000;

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
        }
    }
}

impl Default for RunOptions {
    fn default() -> Self {
        Self::new()
    }
}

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
}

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
        for l in &self.links {
            writeln!(
                f,
                "link {} → {}: {} deadline misses",
                l.from, l.to, l.deadline_misses
            )?;
        }
        for w in &self.swaps {
            writeln!(f, "swap at {w}")?;
        }
        for s in &self.stages {
            let note = s
                .panicked_at
                .map(|t| format!("  panicked at tick {t}"))
                .unwrap_or_default();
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
        Ok(())
    }
}

struct Running {
    instance: StageInstance,
    name: String,
    inputs: Vec<InputSlot>,
    outputs: Vec<OutputSlot>,
    /// Where each input is read from.
    input_sources: Vec<InputSource>,
    /// (offset, size) per output.
    output_slots: Vec<(usize, usize)>,
    histogram: Histogram<u64>,
    steps: u64,
    errors: u64,
    panicked_at: Option<u64>,
}

/// Where an input's message lives this tick.
#[derive(Clone, Copy, Debug)]
pub(crate) enum InputSource {
    /// This group's frame of this tick, at an offset.
    Frame(usize),
    /// This group's frame of the previous tick (a feedback edge), at an offset.
    Previous(usize),
    /// The latest frame received from upstream link `link`, at an offset; `feedback` when
    /// the edge reads the previous tick.
    Upstream {
        link: usize,
        offset: usize,
        feedback: bool,
    },
}

/// A link from another process group whose frames this group reads.
struct Upstream {
    /// The producer group (index into the plan's groups).
    group: usize,
    /// This group waits for its frame of the same tick (a this-tick edge, or the clock).
    this_tick: bool,
    subscriber: Option<crate::transport::FrameSubscriber>,
    /// The last few frames received, oldest first (a tick reads the one of its own number).
    frames: std::collections::VecDeque<crate::transport::FrameSample>,
    /// Tick of the newest frame (0: none yet).
    latest_seq: u64,
    last_open_attempt: Option<Instant>,
    /// Ticks run without its frame of that tick (deadline misses).
    misses: u64,
    /// Currently missing its deadlines (to report the start and the end of an outage once).
    missing: bool,
    /// Its tick numbers went backwards (the producer restarted and counts anew).
    restarted: bool,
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

/// Largest message an injection carries [8-byte words] (512 bytes; the catalog's largest
/// message is 96): the value lives inline, so taking an injection allocates nothing.
const INJECT_WORDS: usize = 64;
/// Injections held at once (one per port; more in one tick are refused).
const MAX_PENDING_INJECTIONS: usize = 16;

/// A value sent into a port by another process (`pliant send`), waiting for its producer.
struct Injection {
    owner: usize,
    offset: usize,
    len: usize,
    words: [u64; INJECT_WORDS],
}

impl Injection {
    /// Checks an injection sample against the layout.
    fn accept(
        payload: &[u64],
        layout: &FrameLayout,
        slot_owner: &[usize],
    ) -> Result<Injection, String> {
        if payload.len() < 4 {
            return Err("too short".into());
        }
        let h = crate::transport::InjectHeader {
            layout_hash: payload[0],
            type_id: payload[1],
            offset: payload[2],
            size: payload[3],
        };
        if h.layout_hash != layout.hash {
            return Err("it was meant for another layout of this pipeline".into());
        }
        let (k, slot) = layout
            .slots
            .iter()
            .enumerate()
            .find(|(_, s)| s.offset as u64 == h.offset)
            .ok_or("it names no port")?;
        if slot.type_id != h.type_id
            || slot.size as u64 != h.size
            || payload.len() - 4 != slot.size / 8
        {
            return Err(format!(
                "its type or size does not match port `{}`",
                slot.qualified()
            ));
        }
        let len = slot.size / 8;
        if len > INJECT_WORDS {
            return Err(format!(
                "port `{}` carries {} bytes; at most {} can be sent into a port",
                slot.qualified(),
                slot.size,
                INJECT_WORDS * 8
            ));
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

/// Writes the pending injections whose producer has stepped (owner < `stepped`) into the frame,
/// stamped as written this tick.
///
/// # Safety
/// `base` must be the current frame; every injection fits its slot (checked by `accept`).
unsafe fn apply_injections(
    pending: &mut Vec<Injection>,
    stepped: usize,
    base: *mut u8,
    seq: u64,
    stamp_ns: u64,
) {
    pending.retain(|inj| {
        if inj.owner < stepped || stepped == usize::MAX {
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

/// Monotonic clock in nanoseconds (CLOCK_MONOTONIC, comparable across processes).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Pins the calling thread to `cpu` (processes it starts afterwards inherit that).
pub fn pin_current_thread(cpu: usize) -> std::io::Result<()> {
    // SAFETY: plain libc calls on a zeroed cpu_set_t.
    let r = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Applies the optional CPU pinning and SCHED_FIFO settings; returns warnings.
fn apply_thread_settings(cpu: Option<usize>, fifo: Option<i32>) -> Vec<String> {
    let mut warnings = Vec::new();
    if let Some(cpu) = cpu
        && let Err(e) = pin_current_thread(cpu)
    {
        warnings.push(format!(
            "warning: cannot pin the scheduler to CPU {cpu}: {e} (running unpinned)"
        ));
    }
    if let Some(prio) = fifo {
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: plain libc call.
        let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if r != 0 {
            warnings.push(format!(
                "warning: cannot switch to SCHED_FIFO priority {prio}: {} (running with the normal scheduler; grant CAP_SYS_NICE or an rtprio limit to allow it)",
                std::io::Error::last_os_error()
            ));
        }
    }
    warnings
}

/// A pipeline (or one process group of it) in motion: its stages, its frame in shared memory,
/// its clock or its upstream links. [`run`] drives it until it stops; benchmarks and tests can
/// call [`Runner::tick`] and [`Runner::pace`] themselves.
pub struct Runner<'p> {
    plan: &'p Plan,
    group: usize,
    stages: Vec<Running>,
    injections: crate::transport::FrameSubscriber,
    upstream: Vec<Upstream>,
    wake: Option<crate::transport::WakeListener>,
    consumers: Vec<crate::transport::WakeNotifier>,
    publisher: FramePublisher,
    // Declared after the ports: the node outlives every port made from it.
    node: Ipc,
    /// Stage (index in `stages`) producing each slot: injected values land right after it.
    slot_owner: Vec<usize>,
    pending: Vec<Injection>,
    /// The previous tick's frame: feedback inputs read it, failed stages are restored from it.
    shadow: Vec<u64>,
    /// Read by inputs whose upstream frame has not arrived yet: all zeros, "never written".
    zeros: Vec<u64>,
    /// Start and end of each stage's last step.
    spans: Vec<(Instant, Instant)>,
    timing: StageTiming,
    /// The real-time schedule: next start, overruns, wake-up lateness.
    pacer: Pacer,
    observers: Vec<Box<dyn TickObserver>>,
    report_events: bool,
    events: Vec<String>,
    seq: u64,
    last_stamp: u64,
    period_ns: u64,
    simulated: bool,
    start_ns: u64,
    start_wall: Instant,
    last_tick: Instant,
    /// Stop after this tick (the run's length).
    stop_after: Option<u64>,
    /// Set by SIGINT/SIGTERM: waits for other groups give up at once.
    stop: Arc<AtomicBool>,
    /// Origin of the current tick (see [`FrameHeader::origin_ns`]).
    origin_ns: u64,
    /// How this group waits: for the next period (clock group) or for its inputs (others).
    wait: WaitStrategy,
    /// Per upstream link, this tick's and the previous tick's frame (refilled every tick).
    upstream_frames: Vec<(*const u8, *const u8)>,
    /// End-to-end latency probe: tick origin → end of this stage's step (index in the group).
    probe: Option<(usize, Histogram<u64>)>,
    /// The live-swap server's thread and the tick thread's end of it.
    swap_server: Option<crate::swap::SwapServer>,
    swap_side: Option<crate::swap::TickSide>,
}

/// Which stage steps the runner times (two clock reads each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageTiming {
    /// Every stage: the summary's per-stage step times.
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

/// What one tick did.
#[derive(Debug, Clone, Copy)]
pub struct TickReport {
    /// Its sequence number.
    pub seq: u64,
    /// A stage asked the pipeline to stop.
    pub stop_requested: bool,
}

/// How long a simulated-clock group waits for a frame before it gives up on the run.
const LOCKSTEP_TIMEOUT: Duration = Duration::from_secs(10);

impl<'p> Runner<'p> {
    /// Creates the shared-memory services and binds the stages of the whole pipeline (one
    /// process) from [`Plan::instantiate`]. Applies the file's CPU pinning and SCHED_FIFO
    /// settings to the calling thread.
    pub fn new(
        plan: &'p Plan,
        instances: Vec<StageInstance>,
        options: RunOptions,
    ) -> Result<Runner<'p>, String> {
        assert!(
            !plan.is_multi_process(),
            "a pipeline with process groups runs one Runner per group: use Runner::for_group"
        );
        Self::for_group(plan, 0, instances, options)
    }

    /// The runner of process group `group` with its created stages (from
    /// [`Plan::instantiate_group`]).
    pub fn for_group(
        plan: &'p Plan,
        group: usize,
        instances: Vec<StageInstance>,
        options: RunOptions,
    ) -> Result<Runner<'p>, String> {
        let cfg = &plan.file.config;
        let gp = &plan.groups[group];
        let layout = &gp.layout;
        let stop = options.stop.clone();
        let ipc = Ipc::new(&options.prefix, &format!("pliant-{}-{}", cfg.name, gp.name))?;
        ipc.clean_up_dead_nodes();
        let publisher = ipc.frame_publisher(layout)?;
        let injections = ipc.inject_subscriber(layout)?;
        let mut upstream: Vec<Upstream> = Vec::new();
        let link_of = |upstream: &mut Vec<Upstream>, g: usize, this_tick: bool| -> usize {
            if let Some(k) = upstream.iter().position(|u| u.group == g) {
                upstream[k].this_tick |= this_tick;
                return k;
            }
            upstream.push(Upstream {
                group: g,
                this_tick,
                subscriber: None,
                frames: std::collections::VecDeque::new(),
                latest_seq: 0,
                last_open_attempt: None,
                misses: 0,
                missing: false,
                restarted: false,
            });
            upstream.len() - 1
        };
        for &u in &gp.upstream {
            link_of(&mut upstream, u, true);
        }
        // Lockstep under the simulated clock: a group also waits until each of its consumers
        // has finished the previous tick, so no process runs ahead of the others.
        let simulated = cfg.clock == Clock::Simulated;
        if simulated {
            for &c in &gp.consumers {
                link_of(&mut upstream, c, false);
            }
        }
        let stage_ids = &gp.stages;
        let mut slot_owner = vec![usize::MAX; layout.slots.len()];
        let mut stages: Vec<Running> = Vec::new();
        for (k, (&si, instance)) in stage_ids.iter().zip(instances).enumerate() {
            let s = &plan.stages[si];
            for &slot in &s.outputs {
                slot_owner[slot] = k;
            }
            let input_sources = s
                .inputs
                .iter()
                .map(|w| {
                    let offset = plan.groups[w.group].layout.slots[w.slot].offset;
                    if w.group == group {
                        if w.feedback {
                            InputSource::Previous(offset)
                        } else {
                            InputSource::Frame(offset)
                        }
                    } else {
                        let link = link_of(&mut upstream, w.group, !w.feedback);
                        InputSource::Upstream {
                            link,
                            offset,
                            feedback: w.feedback,
                        }
                    }
                })
                .collect();
            stages.push(Running {
                name: s.name.clone(),
                inputs: vec![
                    InputSlot {
                        data: core::ptr::null(),
                        staleness: NEVER_WRITTEN,
                        _pad: 0
                    };
                    s.inputs.len()
                ],
                outputs: vec![
                    OutputSlot {
                        data: core::ptr::null_mut(),
                        produced: 0,
                        _pad: 0
                    };
                    s.outputs.len()
                ],
                input_sources,
                output_slots: s
                    .outputs
                    .iter()
                    .map(|&k| (layout.slots[k].offset, layout.slots[k].size))
                    .collect(),
                histogram: Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid bounds"),
                instance,
                steps: 0,
                errors: 0,
                panicked_at: None,
            });
        }
        let wake = if upstream.is_empty() {
            None
        } else {
            Some(ipc.wake_listener(&cfg.name, &gp.name)?)
        };
        // Wake every group that waits for this one's frames: its consumers, and under the
        // simulated clock also its producers (they wait for this group to finish a tick).
        let mut wakes: Vec<usize> = gp.consumers.clone();
        if simulated {
            for u in &upstream {
                if !wakes.contains(&u.group) {
                    wakes.push(u.group);
                }
            }
        }
        // A group that busy-polls (`wait: Spin`) needs no wake-up: skip the system call.
        let polls = |g: usize| {
            g > 0 && cfg.groups[g - 1].wait.unwrap_or(cfg.wait) == WaitStrategy::Spin
                || g == 0 && cfg.wait == WaitStrategy::Spin
        };
        let consumers = wakes
            .iter()
            .filter(|&&c| !polls(c))
            .map(|&c| ipc.wake_notifier(&cfg.name, &plan.groups[c].name))
            .collect::<Result<Vec<_>, _>>()?;
        let subscribers_expected = wakes.len();
        let wait = if group == 0 {
            cfg.wait
        } else {
            cfg.groups[group - 1].wait.unwrap_or(cfg.wait)
        };
        // The swap server starts before this thread is pinned and raised to SCHED_FIFO, so it
        // never competes with the tick for its CPU.
        let serve = options.live_swap
            && (group == 0
                || options.watch.is_some()
                || stage_ids
                    .iter()
                    .any(|&k| cfg.stages[plan.stages[k].file_index].swappable));
        let (swap_server, swap_side) = if serve {
            let (server, side) = crate::swap::SwapServer::spawn(crate::swap::ServerSetup {
                plan: plan.clone(),
                group,
                prefix: options.prefix.clone(),
                period_ns: (1e9 / cfg.rate_hz).round() as u64,
                simulated,
                report_events: options.report_events,
                watch: options.watch.clone(),
                bindings: stages
                    .iter()
                    .map(|s| (s.input_sources.clone(), s.output_slots.clone()))
                    .collect(),
            });
            (Some(server), Some(side))
        } else {
            (None, None)
        };
        let cpu = plan.group_cpu(group, wait);
        for w in apply_thread_settings(cpu, cfg.fifo_priority) {
            eprintln!("{w}");
        }
        let mut shadow: Vec<u64> = vec![0; layout.words];
        let header = FrameHeader {
            magic: FRAME_MAGIC,
            layout_hash: layout.hash,
            seq: 0,
            stamp_ns: 0,
            flags: 0,
            origin_ns: 0,
        };
        // SAFETY: the frame starts with room for a header, and u64 words are 8-aligned.
        unsafe { (shadow.as_mut_ptr() as *mut FrameHeader).write(header) };
        let zeros = vec![
            0u64;
            upstream
                .iter()
                .map(|u| plan.groups[u.group].layout.words)
                .max()
                .unwrap_or(0)
        ];
        let now = Instant::now();
        let mut runner = Runner {
            plan,
            group,
            spans: vec![(now, now); stages.len()],
            timing: StageTiming::Every,
            pacer: Pacer::new(
                Duration::from_nanos((1e9 / cfg.rate_hz).round() as u64),
                now,
            ),
            stages,
            injections,
            upstream,
            wake,
            consumers,
            publisher,
            node: ipc,
            slot_owner,
            pending: Vec::with_capacity(MAX_PENDING_INJECTIONS),
            shadow,
            zeros,
            observers: options.observers,
            report_events: options.report_events,
            events: Vec::new(),
            seq: 0,
            last_stamp: 0,
            period_ns: (1e9 / cfg.rate_hz).round() as u64,
            simulated,
            start_ns: monotonic_ns(),
            start_wall: now,
            last_tick: now,
            stop_after: None,
            stop,
            origin_ns: 0,
            probe: None,
            wait,
            upstream_frames: Vec::new(),
            swap_server,
            swap_side,
        };
        runner.connect(subscribers_expected)?;
        runner.start_stages()?;
        Ok(runner)
    }

    /// The tick record handed to `start` (the first tick to come) and `stop` (the last).
    fn lifecycle_tick(&self) -> TickInfo {
        TickInfo {
            seq: self.seq,
            stamp_ns: self.last_stamp,
            period_ns: self.period_ns,
            stop_request: 0,
            simulated: self.simulated as u32,
        }
    }

    /// Starts every stage in wiring order. When one fails, the stages already started are
    /// stopped (in reverse order) and the error names the stage and says why.
    fn start_stages(&mut self) -> Result<(), String> {
        let tick = self.lifecycle_tick();
        for k in 0..self.stages.len() {
            let st = &mut self.stages[k];
            if let Err(e) = st.instance.start(&tick) {
                let what = match &e {
                    CallError::Panicked(m) => format!("{m} in start"),
                    CallError::Failed { message, .. } => format!("failed to start: {message}"),
                };
                let error = format!(
                    "stage `{}` (plugin {}) {what}",
                    st.name, st.instance.plugin.name
                );
                let stopped = self.stop_stages();
                return Err(if stopped.is_empty() {
                    error
                } else {
                    format!("{error}; stopped again: {}", stopped.join(", "))
                });
            }
        }
        Ok(())
    }

    /// Stops every started stage in reverse wiring order (each at most once; a failure or a
    /// panic is an event and does not keep the others from stopping). Returns the names of
    /// the stages stopped.
    fn stop_stages(&mut self) -> Vec<String> {
        let tick = self.lifecycle_tick();
        let mut stopped = Vec::new();
        for k in (0..self.stages.len()).rev() {
            let st = &mut self.stages[k];
            if !st.instance.is_started() {
                continue;
            }
            stopped.push(st.name.clone());
            if let Err(e) = st.instance.stop(&tick) {
                let what = match &e {
                    CallError::Panicked(m) => format!("{m} in stop"),
                    CallError::Failed { message, .. } => format!("failed to stop: {message}"),
                };
                let event = format!(
                    "tick {}: stage `{}` (plugin {}) {what}",
                    tick.seq, st.name, st.instance.plugin.name
                );
                self.event(event);
            }
        }
        stopped
    }

    /// Startup handshake of a multi-process pipeline: opens the upstream frame services and
    /// waits until every consumer group has subscribed to this group's frames, so no frame is
    /// lost at the start. A restarted group continues the tick numbering it finds upstream.
    fn connect(&mut self, subscribers_expected: usize) -> Result<(), String> {
        if self.upstream.is_empty() && subscribers_expected == 0 {
            return Ok(());
        }
        let limit = if self.simulated {
            LOCKSTEP_TIMEOUT
        } else {
            Duration::from_secs(3)
        };
        let t0 = Instant::now();
        loop {
            self.drain_upstream(true);
            let connected = self.upstream.iter().all(|u| u.subscriber.is_some());
            if connected && self.publisher.subscribers() >= subscribers_expected {
                break;
            }
            if t0.elapsed() > limit {
                if self.simulated {
                    return Err(format!(
                        "group `{}`: the other groups did not connect within {} s",
                        self.plan.groups[self.group].name,
                        limit.as_secs()
                    ));
                }
                self.event(format!(
                    "group `{}`: starting before every linked group is up",
                    self.plan.groups[self.group].name
                ));
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        // Continue the numbering of a running pipeline (after a restart).
        if !self.simulated {
            std::thread::sleep(Duration::from_millis(20));
            self.drain_upstream(false);
            self.seq = self
                .upstream
                .iter()
                .map(|u| u.latest_seq)
                .max()
                .unwrap_or(0);
        }
        Ok(())
    }

    /// The frame of link `k` for tick `want`: the newest received with a tick ≤ `want` (so a
    /// tick never reads a later tick's data), else the oldest held.
    fn frame_for(&self, k: usize, want: u64) -> Option<&crate::transport::FrameSample> {
        let frames = &self.upstream[k].frames;
        frames
            .iter()
            .rev()
            .find(|f| FrameHeader::of_words(f.payload()).seq <= want)
            .or_else(|| frames.front())
    }

    /// Whether the latest frame of link `k` is its group's last (it stopped after it).
    fn link_ended(&self, k: usize) -> bool {
        self.upstream[k]
            .frames
            .back()
            .is_some_and(|s| FrameHeader::of_words(s.payload()).flags & FrameHeader::LAST != 0)
    }

    /// Takes the newest frame of every upstream link (opening links not yet open).
    fn drain_upstream(&mut self, eager_open: bool) {
        for u in self.upstream.iter_mut() {
            if u.subscriber.is_none() {
                let due = eager_open
                    || u.last_open_attempt
                        .is_none_or(|t| t.elapsed() > Duration::from_millis(100));
                if due {
                    u.last_open_attempt = Some(Instant::now());
                    u.subscriber = self
                        .node
                        .frame_subscriber(&self.plan.groups[u.group].layout)
                        .ok();
                }
            }
            let Some(sub) = &u.subscriber else { continue };
            while let Ok(Some(sample)) = sub.receive() {
                let seq = FrameHeader::of_words(sample.payload()).seq;
                if seq < u.latest_seq {
                    u.restarted = true;
                }
                if seq < u.latest_seq {
                    u.frames.clear();
                }
                u.latest_seq = seq;
                if u.frames.len() >= 3 {
                    u.frames.pop_front();
                }
                u.frames.push_back(sample);
            }
        }
    }

    fn event(&mut self, event: String) {
        if self.report_events {
            eprintln!("{event}");
        }
        if self.events.len() < MAX_EVENTS {
            self.events.push(event);
        }
    }

    /// Waits until every this-tick upstream link has delivered frame `seq` (and, under the
    /// simulated clock, every feedback link frame `seq − 1`), or the link deadline passes.
    /// Returns the tick number to run: `seq`, or the upstream's if it jumped (a restart).
    fn await_inputs(&mut self, seq: u64) -> Result<u64, String> {
        let cfg = &self.plan.file.config;
        let deadline = if self.simulated {
            Instant::now() + LOCKSTEP_TIMEOUT
        } else if self.seq == 0 {
            Instant::now() + Duration::from_secs(1) // the first frame: the others are starting
        } else {
            self.last_tick
                + Duration::from_nanos(self.period_ns * cfg.deadline_periods.max(1) as u64)
        };
        let clock_driven = !self.upstream.iter().any(|u| u.this_tick);
        // No separate drain of the wake-up listener before checking: `timed_wait` drains it
        // after waking, so a notification left over from a tick that needed no wait costs
        // one spurious wake-up, never a lost one; a drain per check costs 3-4 syscalls.
        loop {
            self.drain_upstream(false);
            if self.stop.load(Ordering::Relaxed) {
                break; // SIGINT/SIGTERM: `tick` ends the run
            }
            // A link whose group has ended sends nothing more: it is as ready as it will be.
            let ready = (0..self.upstream.len()).all(|k| {
                let u = &self.upstream[k];
                if self.link_ended(k) {
                    true
                } else if u.this_tick {
                    u.latest_seq >= seq || u.restarted
                } else if self.simulated {
                    u.latest_seq + 1 >= seq
                } else {
                    true
                }
            });
            if ready {
                break;
            }
            let now = Instant::now();
            if now >= deadline {
                if self.simulated {
                    let late: Vec<&str> = self
                        .upstream
                        .iter()
                        .filter(|u| u.latest_seq + 1 < seq)
                        .map(|u| self.plan.groups[u.group].name.as_str())
                        .collect();
                    return Err(format!(
                        "simulated clock: group `{}` waited {} s for tick {seq} from {}; is that group still running?",
                        self.plan.groups[self.group].name,
                        LOCKSTEP_TIMEOUT.as_secs(),
                        late.join(", ")
                    ));
                }
                break;
            }
            // The group's wait strategy for cross-process hops: block on the wake-up event,
            // poll for a while first, or poll only (burns a core, saves the wake-up).
            // SleepThenSpin: block until `us` before the frame is due (one period after the
            // last tick), then poll.
            let spin = match self.wait {
                WaitStrategy::Spin => true,
                WaitStrategy::SleepThenSpin(us) => {
                    now + Duration::from_micros(us)
                        >= self.last_tick + Duration::from_nanos(self.period_ns)
                }
                WaitStrategy::Sleep => false,
            };
            match (&self.wake, spin) {
                (_, true) => core::hint::spin_loop(),
                (Some(w), false) => {
                    let mut until = deadline.min(now + Duration::from_millis(50));
                    if let WaitStrategy::SleepThenSpin(us) = self.wait {
                        let due = (self.last_tick + Duration::from_nanos(self.period_ns))
                            .checked_sub(Duration::from_micros(us));
                        until = until.min(due.unwrap_or(now).max(now + Duration::from_micros(1)));
                    }
                    let _ = w.timed_wait(|_| {}, until - now);
                }
                (None, false) => std::thread::sleep(Duration::from_micros(50)),
            }
        }
        // The tick to run: `seq`, or later if every this-tick producer is ahead (this group
        // fell behind), or a restarted producer's new numbering.
        let mut run_seq = seq;
        let this_tick: Vec<usize> = (0..self.upstream.len())
            .filter(|&k| self.upstream[k].this_tick)
            .collect();
        if !clock_driven {
            if let Some(k) = this_tick
                .iter()
                .copied()
                .find(|&k| self.upstream[k].restarted)
            {
                run_seq = self.upstream[k].latest_seq.max(1);
            } else if let Some(min) = this_tick
                .iter()
                .map(|&k| self.upstream[k].latest_seq)
                .filter(|&l| l >= seq)
                .min()
                && min > seq
            {
                // Follow the producers that are alive (a dead one's last frame is old).
                run_seq = min;
            }
        }
        // Deadline bookkeeping per this-tick link.
        let me = self.plan.groups[self.group].name.clone();
        for k in this_tick {
            if clock_driven {
                break;
            }
            let g = self.upstream[k].group;
            let from = self.plan.groups[g].name.clone();
            let arrived = self.upstream[k].latest_seq >= run_seq || self.upstream[k].restarted;
            self.upstream[k].restarted = false;
            if arrived {
                if self.upstream[k].missing {
                    self.upstream[k].missing = false;
                    let misses = self.upstream[k].misses;
                    self.event(format!("tick {run_seq}: group `{me}` receives group `{from}` again ({misses} deadline misses so far)"));
                }
            } else {
                self.upstream[k].misses += 1;
                if !self.upstream[k].missing {
                    self.upstream[k].missing = true;
                    let stages = self.plan.groups[g]
                        .stages
                        .iter()
                        .map(|&i| self.plan.stages[i].name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ");
                    self.event(format!(
                        "tick {run_seq}: group `{me}`: no frame from group `{from}` ({stages}) within {} periods (deadline missed): it is dead or stalled; ticking on with its outputs stale",
                        cfg.deadline_periods
                    ));
                }
            }
        }
        Ok(run_seq)
    }

    /// At a tick boundary: puts in a stage the swap server has created and started, and hands
    /// the old one back to it (no allocation, no system call: two channel slots).
    fn take_swap(&mut self, seq: u64) {
        let Some(side) = &self.swap_side else { return };
        side.seq.store(seq, Ordering::Relaxed);
        let Ok(mut new) = side.incoming.try_recv() else {
            return;
        };
        let st = &mut self.stages[new.index];
        core::mem::swap(&mut st.instance, &mut new.instance);
        core::mem::swap(&mut st.inputs, &mut new.inputs);
        core::mem::swap(&mut st.outputs, &mut new.outputs);
        core::mem::swap(&mut st.input_sources, &mut new.input_sources);
        core::mem::swap(&mut st.output_slots, &mut new.output_slots);
        st.panicked_at = None;
        // The server waits for exactly this one: the slot is free.
        let _ = side.retired.try_send(crate::swap::Retired {
            tick: seq,
            stage: new,
        });
    }

    /// The frame the last tick published (header, then every port of this group).
    pub fn last_frame(&self) -> &[u8] {
        crate::frame::words_as_bytes(&self.shadow)
    }

    /// Start and end of stage `k`'s (execution order) step in the last tick (only for stages
    /// that [`StageTiming`] times).
    pub fn stage_span(&self, k: usize) -> (Instant, Instant) {
        self.spans[k]
    }

    /// Which stages are timed (default: every stage, for the summary's step times).
    pub fn set_timing(&mut self, timing: StageTiming) {
        self.timing = timing;
    }

    /// How late ticks started against their schedule [ns]: a late wake-up (sleep overshoot,
    /// or the thread descheduled) rather than slow stages.
    pub fn wake_lateness(&self) -> &Histogram<u64> {
        &self.pacer.wake_late_ns
    }

    /// Ticks that overran their period so far.
    pub fn overruns(&self) -> u64 {
        self.pacer.overruns
    }

    /// Runs one tick: wait for upstream frames (other groups), loan the frame, take injected
    /// values, step every stage in order, publish, wake the consumer groups.
    pub fn tick(&mut self) -> Result<TickReport, String> {
        let mut seq = self.seq + 1;
        if !self.upstream.is_empty() {
            seq = self.await_inputs(seq)?;
            // A linked group ended before this tick (its last frame is older): end here too.
            let ended_before = (0..self.upstream.len())
                .any(|k| self.link_ended(k) && self.upstream[k].latest_seq < seq);
            if ended_before || self.stop.load(Ordering::Relaxed) {
                return Ok(TickReport {
                    seq: self.seq,
                    stop_requested: true,
                });
            }
        }
        self.seq = seq;
        self.last_tick = Instant::now();
        self.take_swap(seq);
        let clock_driven = !self.upstream.iter().any(|u| u.this_tick);
        // The tick's header as the clock group wrote it (time of validity, latency origin).
        let clock_header = if clock_driven || self.simulated {
            None
        } else {
            (0..self.upstream.len())
                .filter(|&k| self.upstream[k].this_tick)
                .find_map(|k| {
                    self.frame_for(k, seq)
                        .map(|f| FrameHeader::of_words(f.payload()))
                        .filter(|h| h.seq == seq)
                })
        };
        let stamp_ns = match clock_header {
            _ if self.simulated => seq * self.period_ns,
            Some(h) => h.stamp_ns,
            None => monotonic_ns() - self.start_ns,
        };
        self.last_stamp = stamp_ns;
        // The origin of end-to-end latency: when the clock group began this tick (a simulated
        // run's frames must not depend on the wall clock).
        let origin_ns = match clock_header {
            _ if self.simulated => stamp_ns,
            Some(h) => h.origin_ns,
            None => monotonic_ns(),
        };
        self.origin_ns = origin_ns;
        let layout = &self.plan.groups[self.group].layout;
        let mut tick = TickInfo {
            seq,
            stamp_ns,
            period_ns: self.period_ns,
            stop_request: 0,
            simulated: self.simulated as u32,
        };

        let mut sample = self.publisher.loan(&self.shadow)?;
        let frame: &mut [u64] = sample.payload_mut();
        let base = frame.as_mut_ptr() as *mut u8;
        let prev = self.shadow.as_ptr() as *const u8;
        // SAFETY: header fits in the frame.
        unsafe {
            let h = base as *mut FrameHeader;
            (*h).seq = seq;
            (*h).stamp_ns = stamp_ns;
            (*h).origin_ns = origin_ns;
        }
        while let Ok(Some(sample)) = self.injections.receive() {
            match Injection::accept(sample.payload(), layout, &self.slot_owner) {
                Ok(inj) => {
                    self.pending.retain(|p| p.offset != inj.offset);
                    if self.pending.len() < MAX_PENDING_INJECTIONS {
                        self.pending.push(inj);
                    } else if self.report_events {
                        eprintln!(
                            "tick {seq}: ignored an injected value: {MAX_PENDING_INJECTIONS} are already waiting"
                        );
                    }
                }
                Err(e) => {
                    if self.report_events {
                        eprintln!("tick {seq}: ignored an injected value: {e}");
                    }
                }
            }
        }
        // Per link: the frame of this tick, and the frame of the previous tick (feedback edges).
        let zeros = self.zeros.as_ptr() as *const u8;
        // Reuses its buffer: no allocation on the tick path.
        let mut upstream_frames = core::mem::take(&mut self.upstream_frames);
        upstream_frames.clear();
        for k in 0..self.upstream.len() {
            let at = |want: u64| {
                self.frame_for(k, want)
                    .map_or(zeros, |f| f.payload().as_ptr() as *const u8)
            };
            upstream_frames.push((at(seq), at(seq - 1)));
        }
        // The clock group's last tick ends every group downstream of it.
        let mut stop_requested = self.stop_after.is_some_and(|n| seq >= n)
            || (0..self.upstream.len()).any(|k| self.link_ended(k));
        for (k, st) in self.stages.iter_mut().enumerate() {
            if !self.pending.is_empty() {
                // SAFETY: injections were checked against the layout; they fill whole slots.
                unsafe { apply_injections(&mut self.pending, k, base, seq, stamp_ns) };
            }
            if st.panicked_at.is_some() {
                continue;
            }
            for (slot, source) in st.inputs.iter_mut().zip(&st.input_sources) {
                let (src, now) = match *source {
                    InputSource::Frame(offset) => (unsafe { (base as *const u8).add(offset) }, seq),
                    InputSource::Previous(offset) => (unsafe { prev.add(offset) }, seq - 1),
                    InputSource::Upstream {
                        link,
                        offset,
                        feedback,
                    } => {
                        let (this, previous) = upstream_frames[link];
                        if feedback {
                            (unsafe { previous.add(offset) }, seq - 1)
                        } else {
                            (unsafe { this.add(offset) }, seq)
                        }
                    }
                };
                // SAFETY: offsets come from the layouts and lie inside the frames.
                let written = unsafe { core::ptr::read(src as *const u64) };
                slot.data = src;
                slot.staleness = if written == 0 || written > now {
                    NEVER_WRITTEN
                } else {
                    (now - written).min(NEVER_WRITTEN as u64 - 1) as u32
                };
            }
            for (slot, &(offset, _)) in st.outputs.iter_mut().zip(&st.output_slots) {
                // SAFETY: offset inside the frame.
                slot.data = unsafe { base.add(offset) };
                slot.produced = 0;
            }
            let timed = match self.timing {
                StageTiming::Every => true,
                StageTiming::Span { from, to } => k == from || k == to,
            };
            let t0 = if timed { Some(Instant::now()) } else { None };
            // SAFETY: slots match the plugin's ports (checked by Plan::build) and point into live frames.
            let result = unsafe { st.instance.step(&mut tick, &st.inputs, &mut st.outputs) };
            if let Some((probe, h)) = &mut self.probe
                && *probe == k
            {
                let _ = h.record((monotonic_ns().saturating_sub(origin_ns)).max(1));
            }
            if let Some(t0) = t0 {
                let t1 = Instant::now();
                self.spans[k] = (t0, t1);
                if self.timing == StageTiming::Every {
                    let _ = st.histogram.record(((t1 - t0).as_nanos() as u64).max(1));
                }
            }
            match result {
                Ok(()) => {
                    st.steps += 1;
                    for (slot, &(offset, _)) in st.outputs.iter().zip(&st.output_slots) {
                        if slot.produced != 0 {
                            // SAFETY: every message starts with a Header {seq, stamp_ns}.
                            unsafe {
                                let h = base.add(offset) as *mut pliant_sdk::Header;
                                (*h).seq = seq;
                                (*h).stamp_ns = stamp_ns;
                            }
                        }
                    }
                }
                Err(e) => {
                    // Whatever the stage wrote is withdrawn: its outputs keep last tick's values, stale.
                    for &(offset, size) in &st.output_slots {
                        // SAFETY: same offset and size in both frames.
                        unsafe {
                            core::ptr::copy_nonoverlapping(prev.add(offset), base.add(offset), size)
                        };
                    }
                    let plugin = &st.instance.plugin.name;
                    let event = match &e {
                        CallError::Panicked(m) => {
                            st.panicked_at = Some(seq);
                            format!(
                                "tick {seq}: stage `{}` (plugin {plugin}) {m}; it is not stepped again and its outputs stay stale",
                                st.name
                            )
                        }
                        CallError::Failed { message, .. } => {
                            st.errors += 1;
                            format!(
                                "tick {seq}: stage `{}` (plugin {plugin}) failed: {message}; its outputs are stale this tick",
                                st.name
                            )
                        }
                    };
                    let loud =
                        st.errors <= 5 || st.errors.is_power_of_two() || st.panicked_at.is_some();
                    if self.report_events && loud {
                        eprintln!("{event}");
                    }
                    if self.events.len() < MAX_EVENTS {
                        self.events.push(event);
                    }
                }
            }
            if tick.stop_request != 0 {
                stop_requested = true;
                tick.stop_request = 0;
            }
        }
        self.upstream_frames = upstream_frames;
        if !self.pending.is_empty() {
            // SAFETY: as above.
            unsafe { apply_injections(&mut self.pending, usize::MAX, base, seq, stamp_ns) };
        }
        if stop_requested {
            // SAFETY: header fits in the frame.
            unsafe { (*(base as *mut FrameHeader)).flags |= FrameHeader::LAST };
        }
        // Keep this tick's frame for the next one, then publish it and wake the consumers.
        self.shadow.copy_from_slice(sample.payload());
        let _ = sample.send();
        for c in &self.consumers {
            // A late consumer makes notify report a missed deadline after delivering: ignore.
            let _ = c.notify();
        }
        self.publisher.announce_layout();
        let frame_bytes = crate::frame::words_as_bytes(&self.shadow);
        for o in self.observers.iter_mut() {
            o.observe(layout, frame_bytes);
        }
        Ok(TickReport {
            seq,
            stop_requested,
        })
    }

    /// Waits for the next period (real-time clock only), counting and handling overruns.
    /// Groups driven by other groups' frames do not pace themselves: they wait in `tick`.
    /// Returns a stop reason when the overrun policy says to stop.
    pub fn pace(&mut self) -> Option<String> {
        if self.simulated || self.upstream.iter().any(|u| u.this_tick) {
            return None;
        }
        let cfg = &self.plan.file.config;
        if !self.pacer.pace(cfg.overrun, self.wait) {
            return Some(format!(
                "tick {} overran its period (overrun policy Stop)",
                self.seq
            ));
        }
        None
    }

    /// Records, every tick, the time from the tick's origin in the clock group (the sensor
    /// sample, in whatever process) to the end of stage `name`'s step in this group.
    /// Returns false if `name` is not in this group.
    pub fn probe_latency_to(&mut self, name: &str) -> bool {
        match self.stages.iter().position(|s| s.name == name) {
            Some(k) => {
                self.probe = Some((
                    k,
                    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("bounds"),
                ));
                true
            }
            None => false,
        }
    }

    /// The latency probe's histogram [ns], if one is set.
    pub fn probe_histogram(&self) -> Option<&Histogram<u64>> {
        self.probe.as_ref().map(|(_, h)| h)
    }

    /// Ends the run after tick `n` (its frame is marked last, so other groups stop too).
    pub fn stop_after(&mut self, n: u64) {
        self.stop_after = Some(n);
    }

    /// Deadline misses per upstream link so far.
    pub fn links(&self) -> Vec<LinkStats> {
        let me = &self.plan.groups[self.group].name;
        self.upstream
            .iter()
            .filter(|u| u.this_tick)
            .map(|u| LinkStats {
                from: self.plan.groups[u.group].name.clone(),
                to: me.clone(),
                deadline_misses: u.misses,
            })
            .collect()
    }

    /// Ends the run: stops every stage (reverse wiring order) and tells what happened.
    pub fn finish(mut self, stop_reason: String) -> Summary {
        let swap_log = self
            .swap_server
            .take()
            .map(crate::swap::SwapServer::finish)
            .unwrap_or_default();
        self.stop_stages();
        self.events.extend(swap_log.events);
        // In tick order (the server's events interleave with the loop's); stable.
        self.events.sort_by_key(|e| event_tick(e));
        let links = self.links();
        let latency_ns = self.probe.as_ref().map(|(_, h)| h.clone());
        let wake_late_ns = self.pacer.wake_late_ns.clone();
        let stats = self
            .stages
            .iter()
            .map(|s| StageStats {
                name: s.name.clone(),
                plugin: s.instance.plugin.name.clone(),
                steps: s.steps,
                errors: s.errors,
                panicked_at: s.panicked_at,
                mean_ns: s.histogram.mean(),
                p99_ns: s.histogram.value_at_quantile(0.99),
                max_ns: s.histogram.max(),
            })
            .collect();
        let group = &self.plan.groups[self.group].name;
        Summary {
            pipeline: if self.plan.is_multi_process() {
                format!("{}/{group}", self.plan.file.config.name)
            } else {
                self.plan.file.config.name.clone()
            },
            ticks: self.seq,
            overruns: self.pacer.overruns,
            wall_s: self.start_wall.elapsed().as_secs_f64(),
            pipeline_s: self.last_stamp as f64 * 1e-9,
            stages: stats,
            links,
            events: core::mem::take(&mut self.events),
            swaps: swap_log.records,
            latency_ns,
            wake_late_ns,
            stop_reason,
        }
        // Stages are destroyed, then ports, then the node, as the fields drop in order.
    }
}

/// The tick an event names (`tick N: …`), 0 for other events.
fn event_tick(event: &str) -> u64 {
    event
        .strip_prefix("tick ")
        .and_then(|r| r.split(':').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0)
}

impl Drop for Runner<'_> {
    /// A runner that ends without [`Runner::finish`] (an error in a tick, a panic in the
    /// host) still stops its started stages, in reverse order.
    fn drop(&mut self) {
        self.stop_stages();
    }
}

/// A real-time schedule of fixed periods: waits for each start with a wait strategy, counts
/// overruns and records how late each start really was. The runner paces its ticks with it;
/// [`bare_loop`] paces nothing else, to show what the machine alone does.
#[derive(Debug, Clone)]
pub struct Pacer {
    period: Duration,
    next_start: Instant,
    /// Periods that ended after their end.
    pub overruns: u64,
    /// How late each start was against the schedule [ns].
    pub wake_late_ns: Histogram<u64>,
}

impl Pacer {
    /// A schedule of `period` starting at `start`.
    pub fn new(period: Duration, start: Instant) -> Pacer {
        Pacer {
            period,
            next_start: start,
            overruns: 0,
            wake_late_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds"),
        }
    }

    /// Ends the current period: counts an overrun if it is already over (and with `Skip`
    /// moves the schedule past the missed periods), waits for the next start and records its
    /// lateness. Returns false when the policy is `Stop` and the period overran.
    pub fn pace(&mut self, policy: OverrunPolicy, wait: WaitStrategy) -> bool {
        self.next_start += self.period;
        let now = Instant::now();
        if now > self.next_start {
            self.overruns += 1;
            match policy {
                OverrunPolicy::Skip => {
                    while self.next_start < now {
                        self.next_start += self.period;
                    }
                }
                OverrunPolicy::CatchUp => {}
                OverrunPolicy::Stop => return false,
            }
        }
        wait_until(self.next_start, wait);
        let late = Instant::now().saturating_duration_since(self.next_start);
        let _ = self.wake_late_ns.record((late.as_nanos() as u64).max(1));
        true
    }
}

/// A loop that does nothing but keep the schedule: `ticks` periods of `period`, with `wait`,
/// on `cpu` if given (warnings are returned). What this machine does to a real-time loop
/// before any stage runs: compare a pipeline's overruns and wake-up lateness with it.
pub fn bare_loop(
    period: Duration,
    ticks: u64,
    wait: WaitStrategy,
    cpu: Option<usize>,
) -> (Pacer, Vec<String>) {
    let warnings = apply_thread_settings(cpu, None);
    let mut pacer = Pacer::new(period, Instant::now());
    for _ in 0..ticks {
        pacer.pace(OverrunPolicy::Skip, wait);
    }
    (pacer, warnings)
}

/// Blocks until `deadline` with the configured wait strategy.
pub fn wait_until(deadline: Instant, wait: WaitStrategy) {
    let spin_from = match wait {
        WaitStrategy::Sleep => deadline,
        WaitStrategy::Spin => Instant::now(),
        WaitStrategy::SleepThenSpin(us) => deadline
            .checked_sub(Duration::from_micros(us))
            .unwrap_or(deadline),
    };
    let now = Instant::now();
    if spin_from > now {
        std::thread::sleep(spin_from - now);
    }
    while Instant::now() < deadline {
        core::hint::spin_loop();
    }
}

/// Runs `plan` with its created `instances` (from [`Plan::instantiate`]) until the duration,
/// a stop request of a stage, `max_ticks`, or SIGINT/SIGTERM.
pub fn run(
    plan: &Plan,
    instances: Vec<StageInstance>,
    options: RunOptions,
) -> Result<Summary, String> {
    run_group(plan, 0, instances, options)
}

/// Runs process group `group` of `plan` (all of it when there is one group) with its created
/// stages (from [`Plan::instantiate_group`]) until the duration, a stop request of a stage or
/// of the clock group, `max_ticks`, or SIGINT/SIGTERM.
pub fn run_group(
    plan: &Plan,
    group: usize,
    instances: Vec<StageInstance>,
    options: RunOptions,
) -> Result<Summary, String> {
    let cfg = &plan.file.config;
    if options.handle_signals {
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register(sig, options.stop.clone())
                .map_err(|e| format!("cannot install a signal handler: {e}"))?;
        }
    }
    let simulated = cfg.clock == Clock::Simulated;
    let max_ticks = options.max_ticks.or_else(|| {
        let d = cfg
            .duration_s
            .or(if simulated { Some(60.0) } else { None })?;
        Some((d * cfg.rate_hz).round().max(1.0) as u64)
    });
    let stop = options.stop.clone();
    let latency_to = options.latency_to.clone();
    let prefix = options.prefix.clone();
    let mut runner = Runner::for_group(plan, group, instances, options)?;
    if let Some(to) = &latency_to {
        runner.probe_latency_to(to);
    }
    if let Some(n) = max_ticks {
        runner.stop_after(n);
    }
    let stop_reason = loop {
        if stop.load(Ordering::Relaxed) {
            break "stop requested (signal)".to_string();
        }
        let report = runner.tick()?;
        if report.stop_requested {
            break if max_ticks.is_some_and(|m| report.seq >= m) {
                format!("ran {} ticks", report.seq)
            } else {
                format!("a stage asked to stop at tick {}", report.seq)
            };
        }
        if let Some(reason) = runner.pace() {
            break reason;
        }
    };
    let summary = runner.finish(stop_reason);
    crate::transport::remove_if_unused(&prefix);
    Ok(summary)
}
