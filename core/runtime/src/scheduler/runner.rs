//! One process group in motion: its stages, its frame in shared memory, its clock or its
//! links. What the group does is decided by the plan ([`Plan::group_run`]); the runner opens
//! the ports, binds the stages, and runs ticks as named steps.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use pliant_sdk::abi::{InputSlot, NEVER_WRITTEN, OutputSlot, TickInfo};

use crate::config::WaitStrategy;
use crate::frame::{FRAME_MAGIC, FrameHeader};
use crate::graph::Plan;
use crate::graph::groups::{GroupRun, InputSource, StageBinding};
use crate::os::{apply_thread_settings, monotonic_ns};
use crate::plugin::{StageInstance, StepError};
use iceoryx2::prelude::ipc;
use iceoryx2::service::Service;

use crate::transport::{FramePublisher, ServiceNode};

use super::RunError;
use super::events::{EventSink, Names, Reporter, RunEvent, Text};
use super::inject::{Injection, MAX_PENDING_INJECTIONS, WrittenThisTick, apply_injections};
use super::links::{Links, WaitContext};
use super::options::{RunOptions, StageTiming, TickObserver};
use super::pacer::Pacer;
use super::summary::{LinkStats, StageStats, Summary, TickReport};

/// A created stage bound to its ports in this group's frames.
pub(crate) struct BoundStage {
    pub instance: StageInstance,
    pub name: String,
    pub inputs: Vec<InputSlot>,
    pub outputs: Vec<OutputSlot>,
    /// Where each input is read from and each output written.
    pub binding: StageBinding,
    histogram: Histogram<u64>,
    steps: u64,
    errors: u64,
    pub panicked_at: Option<u64>,
    /// The step statistics of the plugins swapped out of this stage, in order.
    earlier: Vec<StageStats>,
    /// Swapped in and not stepped since: its first step is reported to the swap server.
    fresh_from_swap: bool,
    /// Replayed from a recording: where each output comes from (never started or stepped).
    replayed: Option<Vec<super::replay::ReplayedPort>>,
}

/// Empty slot tables of `n` inputs and `m` outputs (pointed into the frames every tick).
pub(crate) fn empty_slots(n: usize, m: usize) -> (Vec<InputSlot>, Vec<OutputSlot>) {
    (
        vec![
            InputSlot {
                data: core::ptr::null(),
                staleness: NEVER_WRITTEN,
                _pad: 0
            };
            n
        ],
        vec![
            OutputSlot {
                data: core::ptr::null_mut(),
                produced: 0,
                _pad: 0
            };
            m
        ],
    )
}

/// The ABI's staleness of a message at tick `now` ([`crate::frame::staleness`]).
#[inline]
fn staleness(written: u64, now: u64) -> u32 {
    crate::frame::staleness(written, now).unwrap_or(NEVER_WRITTEN)
}

/// A pipeline (or one process group of it) in motion. [`super::run`] drives it until it
/// stops; benchmarks and tests can call [`Runner::tick`] and [`Runner::pace`] themselves.
///
/// `S` is iceoryx2's service variant: `ipc` (shared memory between processes) for pipelines;
/// `local::Service` lets the runtime's own tests run groups as threads of one process.
pub struct Runner<'p, S: Service + 'static = ipc::Service> {
    plan: &'p Plan,
    group: usize,
    run: GroupRun,
    stages: Vec<BoundStage>,
    injections: crate::transport::InjectSubscriber<S>,
    /// The next tick's frame, loaned right after this one was sent (off the tick's path).
    next_frame: Option<crate::transport::FrameSampleMut<S>>,
    /// Loan the next frame after sending ([`RunOptions::preloan`]).
    preloan: bool,
    /// Ask for injected values only while a sender exists ([`RunOptions::gate_injections`]).
    gate_injections: bool,
    links: Links<S>,
    publisher: FramePublisher<S>,
    // Declared after the ports: the node outlives every port made from it.
    node: ServiceNode<S>,
    pending: Vec<Injection>,
    /// The ports written from outside this tick (one value per port and tick).
    written_this_tick: WrittenThisTick,
    /// The previous tick's frame: feedback inputs read it, failed stages are restored from it.
    shadow: Vec<u64>,
    /// This tick's frame in the process's own memory, when frames are copied into shared
    /// memory only while someone subscribes ([`RunOptions::publish_only_subscribed`], one
    /// group); `None`: the stages write into the loaned sample itself.
    private: Option<Vec<u64>>,
    /// Start and end of the measured stages' last steps (`StageTiming::Span`).
    spans: Vec<(Instant, Instant)>,
    timing: StageTiming,
    /// Times every stage's step (`StageTiming::Every`): one reading between two stages.
    step_clock: crate::os::StepClock,
    /// Each stage's last step time [ns] (`StageTiming::Every`), for `pliant top`.
    step_ns: Vec<u64>,
    /// With every stage timed: the step clock's reading before the first stage (`[0]`) and
    /// after each stage k (`[k + 1]`), this tick.
    marks: Vec<u64>,
    /// The real-time schedule: next start, overruns, wake-up lateness.
    pacer: Pacer,
    observers: Vec<Box<dyn TickObserver>>,
    /// Where this thread's events go (typed, no allocation), and the thread that says them.
    events: EventSink,
    reporter: Option<Reporter>,
    /// Where the stage being stepped writes the events it says ([`pliant_sdk::Tick::event`]).
    said: [pliant_sdk::abi::EventSlot; pliant_sdk::abi::EVENTS_PER_STEP],
    seq: u64,
    last_stamp: u64,
    start_ns: u64,
    start_wall: Instant,
    last_tick: Instant,
    /// Stop after this tick (the run's length).
    stop_after: Option<u64>,
    /// Set by SIGINT/SIGTERM: waits for other groups give up at once.
    stop: Arc<AtomicBool>,
    /// End-to-end latency probe: tick origin → end of this stage's step (index in the group).
    probe: Option<(usize, Histogram<u64>)>,
    /// The live-swap server's thread and the tick thread's end of it.
    swap_server: Option<crate::swap::SwapServer>,
    swap_side: Option<crate::swap::TickSide>,
    /// The recorder `pliant run --record` started, if any.
    recorder: Option<super::recorder::RecorderLink<S>>,
    /// The recording replayed stages read from.
    replay: Option<super::replay::Replay>,
    /// What `pliant top` is shown (filled while someone watches), and the thread that
    /// publishes it.
    board: Arc<super::status::Board>,
    _status_thread: super::status::StatusThread,
}

/// How a stage's turn in a tick went.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Stepped {
    /// Not stepped (it panicked earlier in the run).
    Not,
    /// Stepped (or, replayed, its recorded outputs written).
    Yes,
    /// Stepped (or replayed), and asked the pipeline to stop.
    AskedToStop,
}

/// The tick being run: its record for the stages and where its frames are.
struct TickFrames {
    info: TickInfo,
    origin_ns: u64,
    base: *mut u8,
    prev: *const u8,
}

impl<'p> Runner<'p, ipc::Service> {
    /// Creates the shared-memory services and binds the stages of the whole pipeline (one
    /// process) from [`Plan::instantiate`]. Applies the file's CPU pinning and SCHED_FIFO
    /// settings to the calling thread.
    pub fn new(
        plan: &'p Plan,
        instances: Vec<StageInstance>,
        options: RunOptions,
    ) -> Result<Runner<'p>, RunError> {
        assert!(
            !plan.is_multi_process(),
            "a pipeline with process groups runs one Runner per group: use Runner::for_group"
        );
        Self::for_group(plan, 0, instances, options)
    }

    /// The runner of process group `group` with its created stages (from
    /// [`Plan::instantiate_group`]), over shared memory: see [`Runner::open`].
    pub fn for_group(
        plan: &'p Plan,
        group: usize,
        instances: Vec<StageInstance>,
        options: RunOptions,
    ) -> Result<Runner<'p>, RunError> {
        Self::open(plan, group, instances, options)
    }
}

impl<'p, S: Service + 'static> Runner<'p, S> {
    /// The runner of process group `group` with its created stages: opens what
    /// [`Plan::group_run`] says on service variant `S`, binds the stages, connects to the other
    /// groups and starts every stage.
    pub fn open(
        plan: &'p Plan,
        group: usize,
        instances: Vec<StageInstance>,
        options: RunOptions,
    ) -> Result<Runner<'p, S>, RunError> {
        let cfg = &plan.file.config;
        let run = plan.group_run(group);
        let layout = &plan.groups[group].layout;
        let ipc = ServiceNode::<S>::new(
            &options.prefix,
            &format!("pliant-{}-{}", cfg.name, plan.groups[group].name),
        )?;
        ipc.clean_up_dead_nodes();
        let publisher = ipc.frame_publisher(layout)?;
        let injections = ipc.inject_subscriber(layout)?;
        let links = Links::open(&ipc, plan, group, &run)?;
        let mut stages = bind_stages(plan, group, instances, &run);
        if let Some(r) = &options.replay {
            replay_outputs(&mut stages, layout, r)?;
        }
        // Until the stages have started, this thread keeps off the loop's CPU: every thread
        // started from here on — the helpers (swaps, events, status) and any a stage starts in
        // `start` (a log writer, a device's reader) — inherits that placement and this thread's
        // scheduling class, so their wake-ups land on the other CPUs at the normal priority,
        // never on the loop's CPU at the loop's. Pinned (and raised to SCHED_FIFO) after `start`.
        let cpu = run.pinning.resolve(crate::os::last_allowed_cpu());
        crate::os::keep_off_loop_cpu(cpu);
        let board = Arc::new(super::status::Board::new(
            &stages
                .iter()
                .map(|s| (s.name.clone(), s.instance.plugin.name.clone()))
                .collect::<Vec<_>>(),
            links
                .stats(plan, group)
                .into_iter()
                .map(|l| l.from)
                .collect(),
        ));
        let (swap_server, swap_side) =
            Self::serve_swaps(plan, group, &run, &stages, &options, &board);
        let (events, reporter) = Reporter::start(
            event_names(plan, group, &stages),
            options.report_events,
            board.clone(),
        );
        let status_thread = super::status::StatusThread::spawn::<S>(
            board.clone(),
            options.prefix.clone(),
            cfg.name.clone(),
            plan.groups[group].name.clone(),
        );
        let shadow = first_frame(layout);
        // Links (other groups) ask for the last frame sent when they connect: a group with
        // links publishes every frame.
        let private =
            (options.publish_only_subscribed && plan.groups.len() == 1).then(|| shadow.clone());
        let now = Instant::now();
        let mut runner = Runner {
            plan,
            group,
            spans: vec![(now, now); stages.len()],
            timing: StageTiming::Every,
            step_clock: crate::os::StepClock::new(),
            step_ns: vec![0; stages.len()],
            marks: vec![0; stages.len() + 1],
            pacer: Pacer::new(Duration::from_nanos(run.period_ns), now),
            stages,
            injections,
            next_frame: None,
            preloan: options.preloan,
            gate_injections: options.gate_injections,
            links,
            publisher,
            node: ipc,
            pending: Vec::with_capacity(MAX_PENDING_INJECTIONS),
            written_this_tick: WrittenThisTick::default(),
            shadow,
            private,
            observers: options.observers,
            events,
            reporter: Some(reporter),
            said: [pliant_sdk::abi::EventSlot::default(); pliant_sdk::abi::EVENTS_PER_STEP],
            seq: 0,
            last_stamp: 0,
            start_ns: monotonic_ns(),
            start_wall: now,
            last_tick: now,
            stop_after: None,
            stop: options.stop,
            probe: None,
            swap_server,
            swap_side,
            recorder: None,
            replay: options.replay,
            board,
            _status_thread: status_thread,
            run,
        };
        runner.connect(options.recorder)?;
        runner.start_stages()?;
        for w in apply_thread_settings(cpu, cfg.fifo_priority) {
            eprintln!("{w}");
        }
        // The schedule starts now: waiting for a recorder or a slow `start` is not an overrun.
        runner.pacer = Pacer::new(Duration::from_nanos(runner.run.period_ns), Instant::now());
        Ok(runner)
    }

    /// Connects to the other groups (and waits for the subscribers the plan expects), then to
    /// the recorder when there is one.
    fn connect(&mut self, recorder: bool) -> Result<(), RunError> {
        let (plan, group) = (self.plan, self.group);
        let ctx = wait_context(plan, group, &self.run, 0, self.start_wall, &self.stop);
        self.seq = self.links.connect(
            &self.node,
            &ctx,
            &self.publisher,
            self.run.subscribers_expected,
            &mut self.events,
        )?;
        if recorder {
            self.recorder = Some(super::recorder::RecorderLink::attach(
                &self.node,
                &mut self.publisher,
                &plan.file.config.name,
                &plan.groups[group].name,
                self.run.simulated,
            )?);
        }
        Ok(())
    }

    /// Starts the live-swap server when this group can be asked for one.
    fn serve_swaps(
        plan: &Plan,
        group: usize,
        run: &GroupRun,
        stages: &[BoundStage],
        options: &RunOptions,
        board: &Arc<super::status::Board>,
    ) -> (
        Option<crate::swap::SwapServer>,
        Option<crate::swap::TickSide>,
    ) {
        if !(options.live_swap && plan.serves_swaps(group, options.watch.is_some())) {
            return (None, None);
        }
        let (server, side) = crate::swap::SwapServer::spawn(crate::swap::ServerSetup {
            plan: plan.clone(),
            group,
            prefix: options.prefix.clone(),
            period_ns: run.period_ns,
            simulated: run.simulated,
            report_events: options.report_events,
            watch: options.watch.clone(),
            bindings: stages.iter().map(|s| s.binding.clone()).collect(),
            board: Some(board.clone() as Arc<dyn crate::swap::SwapWitness>),
        });
        (Some(server), Some(side))
    }

    /// The tick record handed to `start` (the first tick to come) and `stop` (the last).
    fn lifecycle_tick(&self) -> TickInfo {
        TickInfo::new(
            self.seq,
            self.last_stamp,
            self.run.period_ns,
            self.run.simulated,
        )
    }

    /// Starts every stage in wiring order. When one fails, the stages already started are
    /// stopped (in reverse order) and the error names the stage and says why.
    fn start_stages(&mut self) -> Result<(), RunError> {
        let tick = self.lifecycle_tick();
        for k in 0..self.stages.len() {
            let st = &mut self.stages[k];
            if st.replayed.is_some() {
                continue;
            }
            if let Err(e) = st.instance.start(&tick) {
                let (stage, plugin) = (st.name.clone(), st.instance.plugin.name.clone());
                let stopped = self.stop_stages();
                return Err(RunError::StartFailed {
                    stage,
                    plugin,
                    error: e,
                    stopped,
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
                self.events.push(RunEvent::StopFailed {
                    tick: tick.seq,
                    stage: k as u16,
                    plugin: Text::of(&st.instance.plugin.name),
                    message: Text::of(&e.during("stop")),
                });
            }
        }
        stopped
    }

    /// The frame the last tick published (header, then every port of this group).
    pub fn last_frame(&self) -> &[u8] {
        crate::frame::words_as_bytes(&self.shadow)
    }

    /// The clock that times every stage's step (`StageTiming::Every`): the counter where the
    /// kernel trusts it by default; [`crate::os::StepClock::monotonic`] to compare.
    pub fn set_step_clock(&mut self, clock: crate::os::StepClock) {
        self.step_clock = clock;
    }

    /// Start and end of stage `k`'s (execution order) step in the last tick (only for the
    /// stages [`StageTiming::Span`] times).
    pub fn stage_span(&self, k: usize) -> (Instant, Instant) {
        self.spans[k]
    }

    /// Nanoseconds from the start of stage `from`'s step to the end of stage `to`'s in the
    /// last tick (execution order), with either timing: the two stages [`StageTiming::Span`]
    /// times, or every stage's readings (a stage's step then starts where the one before it
    /// ended, the runtime's share between them included).
    pub fn span_ns(&self, from: usize, to: usize) -> u64 {
        match self.timing {
            StageTiming::Span { .. } => self.spans[to]
                .1
                .saturating_duration_since(self.spans[from].0)
                .as_nanos() as u64,
            StageTiming::Every => self
                .step_clock
                .ns_between(self.marks[from], self.marks[to + 1]),
        }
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

    /// Shared-memory samples this runner loaned so far (see [`FramePublisher::loans`]).
    pub fn samples_loaned(&self) -> u64 {
        self.publisher.loans()
    }

    /// Ticks that overran their period so far.
    pub fn overruns(&self) -> u64 {
        self.pacer.overruns
    }

    /// Runs one tick, in named steps: wait for the other groups' frames, begin (loan the
    /// frame, stamp the header), take injected values, take a swapped-in stage, step every
    /// stage (binding its ports, then committing or withdrawing its outputs), publish.
    pub fn tick(&mut self) -> Result<TickReport, RunError> {
        if let Some(r) = &mut self.recorder {
            r.keep_pace(self.seq + 1, &mut self.events);
        }
        let Some(seq) = self.await_links()? else {
            return Ok(TickReport {
                seq: self.seq,
                stop_requested: true,
            });
        };
        self.seq = seq;
        self.last_tick = Instant::now();
        self.take_swap(seq);
        // This tick's frame: the process's own (copied into shared memory when published),
        // or a sample loaned from shared memory (the stages write into it).
        let (sample, base) = match &mut self.private {
            Some(own) => (None, own.as_mut_ptr() as *mut u8),
            None => {
                let mut s = match self.next_frame.take() {
                    Some(s) => s,
                    None => self.publisher.loan(&self.shadow)?,
                };
                let base = s.payload_mut().as_mut_ptr() as *mut u8;
                (Some(s), base)
            }
        };
        let mut t = self.begin(seq, base);
        self.written_this_tick.clear();
        self.take_injections(seq);
        self.links.bind_frames(seq);
        // The clock group's last tick ends every group downstream of it.
        let mut stop_requested =
            self.stop_after.is_some_and(|n| seq >= n) || self.links.any_ended();
        // With every stage timed, one reading between two stages: a stage's step time runs
        // from the end of the one before (its ports bound, its outputs committed: the
        // runtime's share of the stage included).
        let every = self.timing == StageTiming::Every;
        if every {
            self.marks[0] = self.step_clock.read();
        }
        for k in 0..self.stages.len() {
            if !self.pending.is_empty() {
                // SAFETY: injections were checked against the layout; they fill whole slots.
                unsafe {
                    apply_injections(
                        &mut self.pending,
                        &mut self.written_this_tick,
                        k,
                        t.base,
                        seq,
                        t.info.stamp_ns,
                    )
                };
            }
            let stepped = self.step_stage(k, &mut t);
            stop_requested |= stepped == Stepped::AskedToStop;
            if every {
                let now = self.step_clock.read();
                if stepped != Stepped::Not {
                    self.record_step(k, self.step_clock.ns_between(self.marks[k], now));
                }
                self.marks[k + 1] = now;
            }
        }
        if !self.pending.is_empty() {
            // SAFETY: as above.
            unsafe {
                apply_injections(
                    &mut self.pending,
                    &mut self.written_this_tick,
                    usize::MAX,
                    t.base,
                    seq,
                    t.info.stamp_ns,
                )
            };
        }
        if stop_requested {
            // SAFETY: header fits in the frame.
            unsafe { (*(t.base as *mut FrameHeader)).flags |= FrameHeader::LAST };
        }
        self.publish(sample);
        Ok(TickReport {
            seq,
            stop_requested,
        })
    }

    /// Waits for the frames this tick needs from other groups. `None`: the run ends here (a
    /// linked group ended before this tick, or a signal).
    fn await_links(&mut self) -> Result<Option<u64>, RunError> {
        let seq = self.seq + 1;
        if self.links.is_empty() {
            return Ok(Some(seq));
        }
        let ctx = wait_context(
            self.plan,
            self.group,
            &self.run,
            self.seq,
            self.last_tick,
            &self.stop,
        );
        let seq =
            self.links
                .await_inputs(&self.node, &ctx, &self.publisher, seq, &mut self.events)?;
        let ended = self.links.ended_before(seq) || self.stop.load(Ordering::Relaxed);
        Ok((!ended).then_some(seq))
    }

    /// Begins tick `seq` in the loaned frame at `base`: its time of validity and latency
    /// origin (the clock group's, when another group is the clock) stamped in the header.
    fn begin(&mut self, seq: u64, base: *mut u8) -> TickFrames {
        let simulated = self.run.simulated;
        // The tick's header as the clock group wrote it (time of validity, latency origin).
        let clock_header = if self.links.clock_driven() || simulated {
            None
        } else {
            self.links.clock_header(seq)
        };
        // The time of validity and the origin of end-to-end latency: when the clock group
        // began this tick (one clock reading; a simulated run's frames must not depend on the
        // wall clock).
        let (stamp_ns, origin_ns) = match clock_header {
            _ if simulated => (seq * self.run.period_ns, seq * self.run.period_ns),
            Some(h) => (h.stamp_ns, h.origin_ns),
            None => {
                let now = monotonic_ns();
                (now - self.start_ns, now)
            }
        };
        self.last_stamp = stamp_ns;
        // SAFETY: the header fits in the frame.
        unsafe {
            let h = base as *mut FrameHeader;
            (*h).seq = seq;
            (*h).stamp_ns = stamp_ns;
            (*h).origin_ns = origin_ns;
        }
        TickFrames {
            info: TickInfo::new(seq, stamp_ns, self.run.period_ns, simulated),
            origin_ns,
            base,
            prev: self.shadow.as_ptr() as *const u8,
        }
    }

    /// Takes the values other processes sent into ports; each waits for its producer.
    fn take_injections(&mut self, seq: u64) {
        if self.gate_injections && !self.injections.has_senders() {
            return;
        }
        let layout = &self.plan.groups[self.group].layout;
        while let Ok(Some(sample)) = self.injections.subscriber.receive() {
            match Injection::accept(sample.payload(), layout, &self.run.slot_owner) {
                // Kept in arrival order: `apply_injections` writes one per port and tick, so a
                // second sender's value follows the first, never replaces it unseen.
                Ok(inj) if self.pending.len() < MAX_PENDING_INJECTIONS => {
                    self.events.push(RunEvent::Injected {
                        tick: seq,
                        offset: inj.offset as u32,
                    });
                    self.pending.push(inj);
                }
                Ok(_) => self.events.push(RunEvent::InjectionRefused {
                    tick: seq,
                    why: super::inject::Refusal::QueueFull,
                }),
                Err(why) => self
                    .events
                    .push(RunEvent::InjectionRefused { tick: seq, why }),
            }
        }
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
        core::mem::swap(&mut st.binding, &mut new.binding);
        // The old plugin's statistics go back with it (the server made the new, empty ones):
        // each plugin that ran in the stage keeps its own row.
        core::mem::swap(&mut st.histogram, &mut new.histogram);
        new.steps = core::mem::take(&mut st.steps);
        new.errors = core::mem::take(&mut st.errors);
        new.panicked_at = st.panicked_at;
        st.panicked_at = None;
        st.fresh_from_swap = true;
        self.board.set_plugin(new.index, &st.instance.plugin.name);
        // The server waits for exactly this one: the slot is free.
        let _ = side.retired.try_send(crate::swap::Retired {
            tick: seq,
            stage: new,
        });
    }

    /// Binds stage `k`'s ports into this tick's frames, steps it, and commits its outputs
    /// (stamped) or withdraws them (restored from the previous frame). Says whether it
    /// stepped and whether it asked the pipeline to stop.
    fn step_stage(&mut self, k: usize, t: &mut TickFrames) -> Stepped {
        let seq = t.info.seq;
        let st = &mut self.stages[k];
        if st.panicked_at.is_some() {
            return Stepped::Not;
        }
        if let (Some(ports), Some(replay)) = (&st.replayed, &self.replay) {
            st.steps += 1;
            // SAFETY: the offsets come from this group's layout.
            return if unsafe { replay.write(ports, seq, t.base) } {
                Stepped::Yes
            } else {
                Stepped::AskedToStop
            };
        }
        self.bind_ports(k, t);
        let timed = match self.timing {
            StageTiming::Every => false,
            StageTiming::Span { from, to } => k == from || k == to,
        };
        let t0 = timed.then(Instant::now);
        let (result, said) = self.call_step(k, t);
        self.take_said(k, seq, said);
        if let (Ok(()), Some((offset, _))) = (&result, self.stages[k].binding.values) {
            // SAFETY: the values slot lies inside the frame and starts with a Header.
            unsafe { stamp(t.base.add(offset), seq, t.info.stamp_ns) };
        }
        if let Some((probe, h)) = &mut self.probe
            && *probe == k
        {
            let _ = h.record((monotonic_ns().saturating_sub(t.origin_ns)).max(1));
        }
        if let Some(t0) = t0 {
            self.record_span(k, t0);
        }
        self.note_first_step_after_swap(k, seq, &result);
        match result {
            Ok(()) => self.commit_outputs(k, t),
            Err(e) => self.withdraw_outputs(k, t, e),
        }
        let stop = t.info.stop_request != 0;
        t.info.stop_request = 0;
        if stop {
            Stepped::AskedToStop
        } else {
            Stepped::Yes
        }
    }

    /// Points stage `k`'s input slots at this tick's messages (with their staleness) and its
    /// output slots at its ports in this frame.
    fn bind_ports(&mut self, k: usize, t: &mut TickFrames) {
        let seq = t.info.seq;
        let Runner { stages, links, .. } = self;
        let st = &mut stages[k];
        for (slot, source) in st.inputs.iter_mut().zip(&st.binding.inputs) {
            // SAFETY: offsets come from the layouts and lie inside the frames.
            let (src, now) = unsafe {
                match *source {
                    InputSource::Frame(offset) => ((t.base as *const u8).add(offset), seq),
                    InputSource::Previous(offset) => (t.prev.add(offset), seq - 1),
                    InputSource::Link {
                        link,
                        offset,
                        feedback,
                    } => {
                        let (this, previous) = links.frames(link);
                        if feedback {
                            (previous.add(offset), seq - 1)
                        } else {
                            (this.add(offset), seq)
                        }
                    }
                }
            };
            // SAFETY: every message starts with its header's seq.
            let written = unsafe { core::ptr::read(src as *const u64) };
            slot.data = src;
            slot.staleness = staleness(written, now);
        }
        for (slot, &(offset, _)) in st.outputs.iter_mut().zip(&st.binding.outputs) {
            // SAFETY: offset inside the frame.
            slot.data = unsafe { t.base.add(offset) };
            slot.produced = 0;
        }
    }

    /// Steps stage `k` with its named values and event slots lent for this step only.
    /// Returns its result and how many events it said (more than the slots: counted only).
    fn call_step(&mut self, k: usize, t: &mut TickFrames) -> (Result<(), StepError>, usize) {
        let st = &mut self.stages[k];
        // Its named values are written into its slot of this frame, for this step only.
        if let Some((offset, n)) = st.binding.values {
            // SAFETY: the slot lies inside the frame (from the layout): a header, n f64s.
            t.info.values = unsafe {
                t.base
                    .add(offset + core::mem::size_of::<pliant_sdk::Header>())
            }
            .cast::<f64>();
            t.info.n_values = n as u32;
        }
        t.info.events = self.said.as_mut_ptr();
        t.info.events_cap = self.said.len() as u32;
        t.info.events_said = 0;
        // SAFETY: slots match the plugin's ports (checked by Plan::build) and point into live frames.
        let result = unsafe { st.instance.step(&mut t.info, &st.inputs, &mut st.outputs) };
        t.info.values = core::ptr::null_mut();
        t.info.n_values = 0;
        let said = core::mem::take(&mut t.info.events_said) as usize;
        t.info.events = core::ptr::null_mut();
        t.info.events_cap = 0;
        (result, said)
    }

    /// What stage `k` said in this step becomes events as it is: typed, its template copied,
    /// no formatting here; what did not fit in the slots is counted.
    fn take_said(&mut self, k: usize, seq: u64, said: usize) {
        if said == 0 {
            return;
        }
        let plugin = &self.stages[k].instance.plugin;
        for e in &self.said[..said.min(self.said.len())] {
            self.events.push(RunEvent::StageSaid {
                tick: seq,
                stage: k as u16,
                plugin: Text::of(&plugin.name),
                code: e.code,
                template: Text::of(plugin.events.get(e.code as usize).map_or("", |t| t)),
                n_values: e.n_values.min(pliant_sdk::abi::EVENT_VALUES as u32) as u8,
                values: e.values,
            });
        }
        if said > self.said.len() {
            self.events.push(RunEvent::StageSaidMore {
                tick: seq,
                stage: k as u16,
                more: (said - self.said.len()) as u32,
            });
        }
    }

    /// Keeps stage `k`'s step span from `t0` to now (`StageTiming::Span`).
    fn record_span(&mut self, k: usize, t0: Instant) {
        self.spans[k] = (t0, Instant::now());
    }

    /// Keeps stage `k`'s step time in its histogram (`StageTiming::Every`).
    fn record_step(&mut self, k: usize, ns: u64) {
        self.step_ns[k] = ns;
        let _ = self.stages[k].histogram.record(ns.max(1));
    }

    /// Tells the swap's hand-off how the first step of a stage swapped in went.
    fn note_first_step_after_swap(&mut self, k: usize, seq: u64, result: &Result<(), StepError>) {
        let st = &mut self.stages[k];
        if !st.fresh_from_swap {
            return;
        }
        st.fresh_from_swap = false;
        let outcome = match result {
            Ok(()) => crate::swap::FirstStep::Stepped,
            Err(StepError::Panicked) => crate::swap::FirstStep::Panicked,
            Err(_) => crate::swap::FirstStep::Failed,
        };
        if let Some(side) = &self.swap_side {
            side.first_step
                .store(outcome.encode(seq), Ordering::Release);
        }
    }

    /// A step that succeeded: the outputs it produced are stamped with this tick.
    fn commit_outputs(&mut self, k: usize, t: &TickFrames) {
        let st = &mut self.stages[k];
        st.steps += 1;
        for (slot, &(offset, _)) in st.outputs.iter().zip(&st.binding.outputs) {
            if slot.produced != 0 {
                // SAFETY: the port lies inside the frame and starts with a Header.
                unsafe { stamp(t.base.add(offset), t.info.seq, t.info.stamp_ns) };
            }
        }
    }

    /// A step that failed or panicked: whatever the stage wrote is withdrawn (its outputs
    /// keep last tick's values, stale) and the failure is an event with its message.
    fn withdraw_outputs(&mut self, k: usize, t: &TickFrames, e: StepError) {
        let seq = t.info.seq;
        let st = &mut self.stages[k];
        for &(offset, size) in &st.binding.outputs {
            // SAFETY: same offset and size in both frames.
            unsafe { core::ptr::copy_nonoverlapping(t.prev.add(offset), t.base.add(offset), size) };
        }
        let plugin = Text::of(&st.instance.plugin.name);
        let message = Text::of(st.instance.step_message());
        let stage = k as u16;
        self.events.push(match e {
            StepError::Panicked => {
                st.panicked_at = Some(seq);
                RunEvent::StepPanicked {
                    tick: seq,
                    stage,
                    plugin,
                    message,
                }
            }
            StepError::Failed => {
                st.errors += 1;
                RunEvent::StepFailed {
                    tick: seq,
                    stage,
                    plugin,
                    message,
                }
            }
        });
    }

    /// Keeps this tick's frame for the next one, publishes it, wakes the groups that wait for
    /// it and shows it to the observers.
    fn publish(&mut self, sample: Option<crate::transport::FrameSampleMut<S>>) {
        match (sample, &mut self.private) {
            (Some(sample), _) => {
                self.shadow.copy_from_slice(sample.payload());
                let _ = sample.send();
            }
            (None, Some(own)) => {
                // Into shared memory only for someone to read it; the next tick starts from
                // this frame, off the path to its first stage.
                if self.publisher.subscribers() > 0
                    && let Ok(s) = self.publisher.loan(own)
                {
                    let _ = s.send();
                }
                core::mem::swap(&mut self.shadow, own);
                own.copy_from_slice(&self.shadow);
            }
            (None, None) => unreachable!("a tick has a frame"),
        }
        self.links.notify();
        if self.preloan && self.private.is_none() {
            // Filled with this frame, as a loan at the next tick's start would be.
            self.next_frame = self.publisher.loan(&self.shadow).ok();
        }
        self.publisher.announce_layout();
        if self.board.wanted.load(Ordering::Relaxed) {
            self.fill_board();
        }
        let layout = &self.plan.groups[self.group].layout;
        let frame_bytes = crate::frame::words_as_bytes(&self.shadow);
        for o in self.observers.iter_mut() {
            o.observe(layout, frame_bytes);
        }
    }

    /// This tick's numbers for `pliant top`, while someone watches: plain stores, after the
    /// frame is out.
    fn fill_board(&self) {
        let b = &self.board;
        b.set_tick(self.seq, self.last_stamp, self.pacer.overruns);
        let timed = self.timing == StageTiming::Every;
        for (k, st) in self.stages.iter().enumerate() {
            let step_ns = (timed && self.step_ns[k] > 0).then_some(self.step_ns[k]);
            b.set_stage(k, st.steps, st.errors, st.panicked_at, step_ns);
        }
        for k in 0..b.links() {
            b.set_link(k, self.links.misses(k));
        }
    }

    /// Waits for the next period (real-time clock only), counting and handling overruns.
    /// Groups driven by other groups' frames do not pace themselves: they wait in `tick`.
    /// Returns a stop reason when the overrun policy says to stop.
    pub fn pace(&mut self) -> Option<String> {
        if self.run.simulated || !self.links.clock_driven() {
            return None;
        }
        let cfg = &self.plan.file.config;
        if !self.pacer.pace(cfg.overrun, self.run.wait) {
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

    /// Deadline misses per this-tick link so far.
    pub fn links(&self) -> Vec<LinkStats> {
        self.links.stats(self.plan, self.group)
    }

    /// The wait strategy this group runs with.
    pub fn wait(&self) -> WaitStrategy {
        self.run.wait
    }

    /// Ends the run: stops every stage (reverse wiring order) and tells what happened.
    pub fn finish(mut self, stop_reason: String) -> Summary {
        let mut swap_log = self
            .swap_server
            .take()
            .map(crate::swap::SwapServer::finish)
            .unwrap_or_default();
        self.stop_stages();
        let sink = core::mem::replace(&mut self.events, EventSink::closed());
        let mut events = match self.reporter.take() {
            Some(r) => r.finish(sink),
            None => Vec::new(),
        };
        events.append(&mut swap_log.events);
        // In tick order (the server's events interleave with the loop's); stable.
        events.sort_by_key(|(tick, _)| *tick);
        let events: Vec<String> = events.into_iter().map(|(_, text)| text).collect();
        // The swapped-out plugins' rows, from the server, by stage.
        for run in swap_log.earlier_runs.drain(..) {
            if let Some(st) = self.stages.iter_mut().find(|s| s.name == run.name) {
                st.earlier.push(run);
            }
        }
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
                until_tick: None,
                earlier: s.earlier.clone(),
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
            links: self.links(),
            events,
            swaps: swap_log.records,
            latency_ns: self.probe.as_ref().map(|(_, h)| h.clone()),
            wake_late_ns: self.pacer.wake_late_ns.clone(),
            stop_reason,
        }
        // Stages are destroyed, then ports, then the node, as the fields drop in order.
    }
}

/// What the waiting for other groups needs to know (borrowed field by field, so the links
/// can be waited on while the rest of the runner is borrowed).
fn wait_context<'a>(
    plan: &'a Plan,
    group: usize,
    run: &GroupRun,
    last_seq: u64,
    last_tick: Instant,
    stop: &'a AtomicBool,
) -> WaitContext<'a> {
    WaitContext {
        plan,
        group,
        wait: run.wait,
        simulated: run.simulated,
        period_ns: run.period_ns,
        link_deadline: Duration::from_nanos(run.link_deadline_ns),
        last_seq,
        last_tick,
        stop,
    }
}

/// What went wrong in a lifecycle call, for an event or an error: `failed to stop: …` or
/// `panicked at …: … in stop`.
/// What the event reporter of group `group` needs to name its stages, groups and ports.
fn event_names(plan: &Plan, group: usize, stages: &[BoundStage]) -> Names {
    let cfg = &plan.file.config;
    Names {
        group: plan.groups[group].name.clone(),
        stages: stages.iter().map(|s| s.name.clone()).collect(),
        groups: plan
            .groups
            .iter()
            .map(|g| {
                let names: Vec<&str> = g
                    .stages
                    .iter()
                    .map(|&i| plan.stages[i].name.as_str())
                    .collect();
                (g.name.clone(), names.join(", "))
            })
            .collect(),
        ports: plan.groups[group]
            .layout
            .slots
            .iter()
            .map(|s| (s.offset, s.qualified()))
            .collect(),
        deadlines: plan
            .groups
            .iter()
            .map(|g| match g.remote {
                Some(r) => format!("{} s (remote link)", r.deadline_s()),
                None => format!("{} periods", cfg.deadline_periods),
            })
            .collect(),
    }
}

impl<S: Service + 'static> Drop for Runner<'_, S> {
    /// A runner that ends without [`Runner::finish`] (an error in a tick, a panic in the
    /// host) still stops its started stages, in reverse order.
    fn drop(&mut self) {
        self.stop_stages();
    }
}

/// The stages of group `group`, each with its created instance and its binding.
fn bind_stages(
    plan: &Plan,
    group: usize,
    instances: Vec<StageInstance>,
    run: &GroupRun,
) -> Vec<BoundStage> {
    plan.groups[group]
        .stages
        .iter()
        .zip(instances)
        .zip(&run.stages)
        .map(|((&si, instance), binding)| {
            let (inputs, outputs) = empty_slots(binding.inputs.len(), binding.outputs.len());
            BoundStage {
                name: plan.stages[si].name.clone(),
                inputs,
                outputs,
                binding: binding.clone(),
                histogram: crate::stats::step_histogram(),
                instance,
                steps: 0,
                errors: 0,
                panicked_at: None,
                earlier: Vec::new(),
                fresh_from_swap: false,
                replayed: None,
            }
        })
        .collect()
}

/// Which outputs of each stage a replay writes from the recording instead of stepping it.
fn replay_outputs(
    stages: &mut [BoundStage],
    layout: &crate::frame::FrameLayout,
    replay: &super::replay::Replay,
) -> Result<(), RunError> {
    for st in stages {
        let mut outputs: Vec<(String, usize, usize, u64)> = st
            .binding
            .outputs
            .iter()
            .filter_map(|&(offset, size)| {
                layout
                    .slots
                    .iter()
                    .find(|s| s.offset == offset)
                    .map(|s| (s.qualified(), offset, size, s.type_id))
            })
            .collect();
        // Its named values too, where the recording has them (one made before the stage
        // named any has not): a replayed stage's slot is the recorded one, whole.
        if let Some((offset, _)) = st.binding.values
            && let Some(slot) = layout.slots.iter().find(|s| s.offset == offset)
            && replay.has_port(&slot.qualified())
        {
            outputs.push((slot.qualified(), offset, slot.size, slot.type_id));
        }
        st.replayed = replay
            .ports_of(&st.name, &outputs)
            .map_err(RunError::Replay)?;
    }
    Ok(())
}

/// The frame before the first tick: its header (tick 0), every port never written.
fn first_frame(layout: &crate::frame::FrameLayout) -> Vec<u64> {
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
    shadow
}

/// Stamps the message at `at` (a port in a frame) as written in tick `seq` at `stamp_ns`.
///
/// # Safety
/// `at` points at a message in a live frame; every message starts with a
/// [`pliant_sdk::Header`].
#[inline]
unsafe fn stamp(at: *mut u8, seq: u64, stamp_ns: u64) {
    // SAFETY: as the caller promises.
    unsafe {
        let h = at as *mut pliant_sdk::Header;
        (*h).seq = seq;
        (*h).stamp_ns = stamp_ns;
    }
}

#[cfg(test)]
mod tests {
    use iceoryx2::prelude::local;

    use super::*;
    use crate::testing::{plan_of, stage};

    fn options(prefix: &str) -> RunOptions {
        let mut o = RunOptions::new();
        o.prefix = prefix.to_string();
        o.handle_signals = false;
        o.report_events = false;
        o.live_swap = false;
        o
    }

    fn probe(frame: &[u8], plan: &Plan, group: usize, port: &str) -> pliant_sdk::Probe {
        let slot = plan.groups[group].layout.find(port).expect("a port");
        slot.read(frame).expect("a Probe port inside the frame")
    }

    /// `Stage(name: "fan", plugin: "fanout", config: CONFIG, inputs: {"input": "source.sample"})`.
    fn fanout(config: &str) -> String {
        format!(
            r#"Stage(name: "fan", plugin: "fanout", config: {config}, inputs: {{"input": "source.sample"}})"#
        )
    }

    #[test]
    fn a_stage_takes_its_ports_from_its_config() {
        let plan = plan_of(&format!(
            r#"Pipeline(name: "fan", clock: Simulated, stages: [{}, {}, {}])"#,
            stage("source", "source", &[], &[]),
            fanout("(outputs: 3)"),
            stage("relay", "relay", &[("input", "fan.out2")], &[]),
        ));
        let fan = plan.stages.iter().find(|s| s.name == "fan").unwrap();
        let names: Vec<&str> = fan.plugin.outputs.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["out0", "out1", "out2"]);
        let instances = plan.instantiate().unwrap();
        let mut r =
            Runner::<local::Service>::open(&plan, 0, instances, options("rt_fan_")).unwrap();
        for _ in 0..4 {
            r.tick().unwrap();
        }
        // Tick 4's sample (4 in every value) plus 2, through `out2`.
        assert_eq!(
            probe(r.last_frame(), &plan, 0, "relay.output").value,
            [6.0; 6]
        );
        assert_eq!(probe(r.last_frame(), &plan, 0, "fan.out0").value, [4.0; 6]);
    }

    #[test]
    fn a_port_its_config_does_not_give_is_refused_and_a_config_it_refuses_is_located() {
        let build = |text: String| {
            let file = crate::config::PipelineFile::parse("test.ron", text).unwrap();
            crate::graph::Plan::build(file, &crate::testing::search())
                .err()
                .expect("refused")
                .to_string()
        };
        let err = build(format!(
            r#"Pipeline(name: "fan", clock: Simulated, stages: [{}, {}, {}])"#,
            stage("source", "source", &[], &[]),
            fanout("(outputs: 2)"),
            stage("relay", "relay", &[("input", "fan.out2")], &[]),
        ));
        assert!(
            err.contains("out2") && err.contains("out0") && err.contains("out1"),
            "{err}"
        );
        let err = build(format!(
            "Pipeline(name: \"fan\", clock: Simulated, stages: [{},\n{}])",
            stage("source", "source", &[], &[]),
            fanout("(\n  outputs: 99)"),
        ));
        assert!(err.contains("`outputs` = 99 is not 1…8"), "{err}");
        assert!(err.contains("test.ron:3:3"), "located at the field: {err}");
    }

    #[test]
    fn a_tick_steps_the_stages_in_order_and_stamps_what_they_wrote() {
        let plan = plan_of(&format!(
            r#"Pipeline(name: "one", clock: Simulated, stages: [{}, {}])"#,
            stage("relay", "relay", &[("input", "source.sample")], &[]),
            stage("source", "source", &[], &[]),
        ));
        let instances = plan.instantiate().unwrap();
        let mut r =
            Runner::<local::Service>::open(&plan, 0, instances, options("rt_one_")).unwrap();
        for _ in 0..5 {
            r.tick().unwrap();
        }
        let out = probe(r.last_frame(), &plan, 0, "relay.output");
        assert_eq!(
            (out.header.seq, out.value[0]),
            (5, 5.0),
            "the relay read this tick's sample"
        );
        assert_eq!(
            out.header.stamp_ns,
            5 * 1_000_000,
            "simulated time of validity"
        );
        let s = r.finish("test".into());
        assert_eq!(s.stages.iter().map(|s| s.steps).collect::<Vec<_>>(), [5, 5]);
    }

    #[test]
    fn what_a_stage_says_reaches_the_summary_typed_rendered_and_bounded_per_step() {
        let plan = plan_of(&format!(
            r#"Pipeline(name: "talk", clock: Simulated, stages: [{}, {}])"#,
            stage("source", "source", &[], &[]),
            stage("chatty", "talker", &[("input", "source.sample")], &[]),
        ));
        let instances = plan.instantiate().unwrap();
        let mut r =
            Runner::<local::Service>::open(&plan, 0, instances, options("rt_talk_")).unwrap();
        for _ in 0..20 {
            r.tick().unwrap();
        }
        let s = r.finish("test".into());
        let said = |what: &str| s.events.iter().filter(|e| e.contains(what)).count();
        assert_eq!(
            s.events[0],
            "tick 1: stage `chatty` (plugin talker): 1 ticks past a tenth (joint θ1)"
        );
        assert_eq!(said("ticks past a tenth"), 17);
        // A code beyond its templates is said as such, never indexed past them.
        assert_eq!(
            said("tick 15: stage `chatty` (plugin talker): an event it does not declare (code 7)"),
            1
        );
        // Nine said at tick 10, eight kept, the ninth counted.
        assert_eq!(
            said("tick 10: stage `chatty` (plugin talker): reached 0x000a"),
            8
        );
        assert_eq!(
            said("tick 10: stage `chatty` said 1 more events than one step keeps (8)"),
            1
        );
        assert_eq!(s.stages[1].errors, 0, "saying is not failing");
    }

    /// The CPUs thread `tid` of this process may run on, and its name.
    fn thread_affinity(tid: &str) -> Option<(String, Vec<usize>)> {
        let dir = format!("/proc/self/task/{tid}");
        let name = std::fs::read_to_string(format!("{dir}/comm")).ok()?;
        let status = std::fs::read_to_string(format!("{dir}/status")).ok()?;
        let list = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?
            .trim();
        let mut cpus = Vec::new();
        for part in list.split(',') {
            let (a, b) = part.split_once('-').unwrap_or((part, part));
            cpus.extend(a.parse::<usize>().ok()?..=b.parse::<usize>().ok()?);
        }
        Some((name.trim().to_string(), cpus))
    }

    #[test]
    fn a_pinned_loops_helper_threads_and_its_stages_threads_keep_off_its_cpu() {
        let allowed = crate::os::allowed_cpus();
        let Some(&cpu) = allowed.last().filter(|_| allowed.len() > 1) else {
            eprintln!("one CPU allowed: nothing to keep off (not checked)");
            return;
        };
        let plan = plan_of(&format!(
            r#"Pipeline(name: "pinned", clock: Simulated, cpu: Some({cpu}), stages: [{}, {}])"#,
            stage("source", "source", &[], &[]),
            stage("relay", "spawner", &[("input", "source.sample")], &[]),
        ));
        let (opened_tx, opened_rx) = std::sync::mpsc::channel();
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let runner = std::thread::spawn(move || {
            let instances = plan.instantiate().unwrap();
            let mut o = options("rt_pinned_");
            o.report_events = true;
            let mut r = Runner::<local::Service>::open(&plan, 0, instances, o).unwrap();
            r.tick().unwrap();
            let me = thread_affinity(&unsafe { libc::gettid() }.to_string()).unwrap();
            opened_tx.send(me.1).unwrap();
            let _ = done_rx.recv();
            r.finish("test".into());
        });
        let loop_cpus = opened_rx.recv().unwrap();
        assert_eq!(loop_cpus, [cpu], "the tick thread is pinned");
        let names = ["pliant status", "pliant-events", "stage thread"];
        let list = || -> Vec<(String, Vec<usize>)> {
            std::fs::read_dir("/proc/self/task")
                .unwrap()
                .filter_map(|e| thread_affinity(e.ok()?.file_name().to_str()?))
                .filter(|(name, _)| names.contains(&name.as_str()))
                .collect()
        };
        // A thread takes its name when it first runs: on a loaded machine, wait (up to 10 s)
        // until each has run once.
        let mut helpers = list();
        for _ in 0..1000 {
            if names.iter().all(|n| helpers.iter().any(|(h, _)| h == n)) {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
            helpers = list();
        }
        done_tx.send(()).unwrap();
        runner.join().unwrap();
        let others: Vec<usize> = allowed.iter().copied().filter(|&c| c != cpu).collect();
        // Other tests' loops run unpinned beside this one (their helpers may run anywhere);
        // none may be pinned to the loop's CPU, and this loop's run on the others only — the
        // runtime's helpers and the thread its stage started in `start`.
        for (name, cpus) in &helpers {
            assert_ne!(
                cpus,
                &[cpu],
                "`{name}` inherited the loop's pin: {helpers:?}"
            );
        }
        for name in names {
            assert!(
                helpers.iter().any(|(n, c)| n == name && *c == others),
                "no `{name}` thread kept off CPU {cpu}: {helpers:?}"
            );
        }
    }

    #[test]
    fn two_groups_as_threads_tick_in_lockstep_over_their_link() {
        let plan = plan_of(&format!(
            r#"Pipeline(name: "two", clock: Simulated, duration_s: Some(0.05), stages: [{}, {}],
               groups: [Group(name: "sensing", stages: ["source"])])"#,
            stage("source", "source", &[], &[]),
            stage("relay", "relay", &[("input", "source.sample")], &[]),
        ));
        // The groups' wake-up words are files under the prefix (crate::wake): one of this test
        // process's own, removed at the end.
        let prefix = format!("pliant_test_rt_two_{}_", std::process::id());
        let run_group = |group: usize| {
            let (plan, prefix) = (plan.clone(), prefix.clone());
            std::thread::spawn(move || {
                let instances = plan.instantiate_group(group).unwrap();
                let mut r =
                    Runner::<local::Service>::open(&plan, group, instances, options(&prefix))
                        .unwrap();
                r.stop_after(50);
                let mut outputs = Vec::new();
                loop {
                    let report = r.tick().unwrap();
                    if group == 0 {
                        outputs.push(probe(r.last_frame(), &plan, 0, "relay.output"));
                    }
                    if report.stop_requested {
                        break;
                    }
                }
                (r.finish("test".into()), outputs)
            })
        };
        let sensing = run_group(plan.group_index("sensing").unwrap());
        let main = run_group(0);
        let (main, outputs) = main.join().unwrap();
        let (sensing, _) = sensing.join().unwrap();
        assert_eq!((main.ticks, sensing.ticks), (50, 50));
        for (k, out) in outputs.iter().enumerate() {
            let tick = k as u64 + 1;
            assert_eq!(
                (out.header.seq, out.value[0]),
                (tick, tick as f64),
                "tick {tick}"
            );
        }
        assert_eq!(main.links[0].deadline_misses, 0);
        crate::transport::remove_files_with_prefix(&prefix);
    }

    /// What a busy machine did once to a CI run: a link's connection never formed, so its
    /// first frame never came and each group waited for the other until the lockstep timeout.
    #[test]
    fn a_link_whose_connection_never_formed_subscribes_again_and_gets_the_frame_it_missed() {
        let (ticks, outputs) = run_deafened("Simulated", 5);
        assert_eq!(ticks, 5);
        assert_eq!(
            outputs,
            [1.0, 2.0, 3.0, 4.0, 5.0],
            "tick 1's sample, recovered"
        );
    }

    /// The same in real time: the link is missing for a second, then subscribes again and
    /// reads the producer's samples from then on.
    #[test]
    fn in_real_time_a_link_silent_for_a_second_subscribes_again() {
        let (_, outputs) = run_deafened("RealTime", 10_000);
        let first = outputs
            .iter()
            .position(|&v| v != 0.0)
            .expect("the link came back");
        assert!(
            first > 100,
            "silent for a second first: back at tick {first}"
        );
        let back = &outputs[first..];
        assert_eq!(back.len(), 20, "main ran until 20 samples came");
        // In real time the groups pace themselves: a tick of main may come before the
        // producer's next frame (a busy machine) and read the same sample again, never an
        // older one.
        assert!(
            back.windows(2).all(|w| w[1] >= w[0]) && back[19] > back[0],
            "the producer's samples, never falling: {back:?}"
        );
    }

    /// Runs `relay` (main) and `source` (group `sensing`) under `clock`, main's link deafened
    /// after the start handshake, until main has run `ticks` or read 20 samples; main's tick
    /// count and `relay.output` per tick.
    fn run_deafened(clock: &str, ticks: u64) -> (u64, Vec<f64>) {
        let plan = plan_of(&format!(
            r#"Pipeline(name: "deaf", clock: {clock}, stages: [{}, {}],
               groups: [Group(name: "sensing", stages: ["source"])])"#,
            stage("source", "source", &[], &[]),
            stage("relay", "relay", &[("input", "source.sample")], &[]),
        ));
        let prefix = format!("pliant_test_rt_deaf_{clock}_{}_", std::process::id());
        let connected = Arc::new(std::sync::Barrier::new(2));
        let main_done = Arc::new(AtomicBool::new(false));
        let run_group = |group: usize| {
            let (plan, prefix, connected) = (plan.clone(), prefix.clone(), connected.clone());
            let main_done = main_done.clone();
            std::thread::spawn(move || {
                let instances = plan.instantiate_group(group).unwrap();
                let mut r = Runner::<ipc::Service>::open(&plan, group, instances, options(&prefix))
                    .unwrap();
                if group == 0 {
                    // The link to `sensing` hears nothing from before its first frame on.
                    r.links.deafen(0, &r.node, &plan);
                }
                connected.wait();
                r.stop_after(ticks);
                let mut outputs = Vec::new();
                loop {
                    let report = r.tick().map_err(|e| e.to_string())?;
                    let enough = if group == 0 {
                        outputs.push(probe(r.last_frame(), &plan, 0, "relay.output").value[0]);
                        outputs.iter().filter(|&&v| v != 0.0).count() == 20
                    } else {
                        main_done.load(Ordering::Relaxed)
                    };
                    if report.stop_requested || enough {
                        break;
                    }
                    r.pace();
                }
                if group == 0 {
                    main_done.store(true, Ordering::Relaxed);
                }
                Ok::<_, String>((r.finish("test".into()).ticks, outputs))
            })
        };
        let sensing = run_group(plan.group_index("sensing").unwrap());
        let main = run_group(0);
        let main = main.join().unwrap();
        let sensing = sensing.join().unwrap();
        crate::transport::remove_files_with_prefix(&prefix);
        sensing.expect("the sensing group ran");
        main.expect("the main group ran")
    }
}
