//! Frames from other process groups: subscribing to them, waiting for a tick's frames (always
//! with a timeout), deadline misses and restarts, and waking the groups that wait for ours.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::config::WaitStrategy;
use crate::frame::FrameHeader;
use crate::graph::Plan;
use crate::graph::groups::{GroupRun, LinkKind, LinkPlan};
use crate::scheduler::events::{EventSink, RunEvent};
use crate::scheduler::summary::LinkStats;
use iceoryx2::service::Service;

use crate::transport::{
    FramePublisher, FrameSample, FrameSubscriber, ServiceNode, WakeListener, WakeNotifier,
};

use super::RunError;

/// How long a simulated-clock group waits for a frame before it gives up on the run.
pub(crate) const LOCKSTEP_TIMEOUT: Duration = Duration::from_secs(10);

/// How long a link may stay silent before it subscribes again. iceoryx2 0.10 does not retry a
/// connection that failed to establish (a busy machine at the start) until the ports change:
/// a new subscriber is that change, and it is handed the frame it missed (`FRAME`'s history).
const RESUBSCRIBE_AFTER: Duration = Duration::from_secs(1);

/// One link to another group, at run time.
struct Link<S: Service> {
    plan: LinkPlan,
    subscriber: Option<FrameSubscriber<S>>,
    /// The last few frames received, oldest first (a tick reads the one of its own number).
    frames: VecDeque<FrameSample<S>>,
    /// Tick of the newest frame (0: none yet).
    latest_seq: u64,
    last_open_attempt: Option<Instant>,
    /// Ticks run without its frame of that tick (deadline misses).
    misses: u64,
    /// Currently missing its deadlines (to report the start and the end of an outage once).
    missing: bool,
    /// Its tick numbers went backwards (the producer restarted and counts anew).
    restarted: bool,
    /// Since when it has missed its deadlines (or last subscribed again): real time.
    silent_since: Option<Instant>,
}

impl<S: Service> Link<S> {
    fn this_tick(&self) -> bool {
        self.plan.kind == LinkKind::ThisTick
    }

    /// Whether its lateness is counted (a this-tick link, or a remote group's).
    fn has_deadline(&self) -> bool {
        matches!(self.plan.kind, LinkKind::ThisTick | LinkKind::Remote)
    }

    /// Drops the subscriber so that the next drain opens a new one at once.
    fn resubscribe(&mut self) {
        self.subscriber = None;
        self.last_open_attempt = None;
    }
}

/// What the waiting needs from its runner.
pub(crate) struct WaitContext<'a> {
    pub plan: &'a Plan,
    pub group: usize,
    pub wait: WaitStrategy,
    pub simulated: bool,
    pub period_ns: u64,
    /// How long a this-tick frame may be late ([`GroupRun::link_deadline_ns`]).
    pub link_deadline: Duration,
    /// The tick before the one being waited for (0: none yet).
    pub last_seq: u64,
    pub last_tick: Instant,
    pub stop: &'a AtomicBool,
}

/// A group's links to the other groups: frames in, wake-ups out.
pub(crate) struct Links<S: Service> {
    links: Vec<Link<S>>,
    /// Woken by the producers (none for a group without links).
    wake: Option<WakeListener>,
    /// Wakes the groups that wait for this one's frames.
    notifiers: Vec<WakeNotifier>,
    /// Per link, this tick's and the previous tick's frame (refilled every tick).
    frames: Vec<(*const u8, *const u8)>,
    /// Read by inputs whose upstream frame has not arrived yet: all zeros, "never written".
    zeros: Vec<u64>,
}

impl<S: Service> Links<S> {
    /// Opens the wake-up ports `run` asks for (subscribers open on the first drain).
    pub fn open(
        ipc: &ServiceNode<S>,
        plan: &Plan,
        group: usize,
        run: &GroupRun,
    ) -> Result<Links<S>, RunError> {
        let pipeline = &plan.file.config.name;
        let wake = if run.links.is_empty() {
            None
        } else {
            Some(ipc.wake_listener(pipeline, &plan.groups[group].name)?)
        };
        let notifiers = run
            .wakes
            .iter()
            .map(|&g| ipc.wake_notifier(pipeline, &plan.groups[g].name))
            .collect::<Result<Vec<_>, _>>()?;
        let zeros = vec![
            0u64;
            run.links
                .iter()
                .map(|l| plan.groups[l.group].layout.words)
                .max()
                .unwrap_or(0)
        ];
        Ok(Links {
            links: run
                .links
                .iter()
                .map(|&plan| Link {
                    plan,
                    subscriber: None,
                    frames: VecDeque::new(),
                    latest_seq: 0,
                    last_open_attempt: None,
                    misses: 0,
                    missing: false,
                    restarted: false,
                    silent_since: None,
                })
                .collect(),
            wake,
            notifiers,
            frames: Vec::with_capacity(run.links.len()),
            zeros,
        })
    }

    /// Test: link `k` loses its connection the way a connection that failed to form does —
    /// its subscriber stays, on a frame service nobody publishes to.
    #[cfg(test)]
    pub(crate) fn deafen(&mut self, k: usize, ipc: &ServiceNode<S>, plan: &Plan) {
        let mut layout = plan.groups[self.links[k].plan.group].layout.clone();
        layout.group.push_str("-deaf");
        let _nobody = ipc.frame_publisher(&layout).unwrap();
        self.links[k].subscriber = Some(ipc.link_subscriber(&layout).unwrap());
    }

    /// Whether the group reads any other group's frames.
    pub fn is_empty(&self) -> bool {
        self.links.is_empty()
    }

    /// Whether it runs on its own clock (no this-tick link).
    pub fn clock_driven(&self) -> bool {
        !self.links.iter().any(|l| l.this_tick())
    }

    /// Startup handshake: opens every link and waits until `subscribers_expected` groups
    /// subscribe to `publisher`, so no frame is lost at the start. Returns the tick to
    /// continue from (a restarted group continues the numbering it finds upstream).
    pub fn connect(
        &mut self,
        ipc: &ServiceNode<S>,
        ctx: &WaitContext,
        publisher: &FramePublisher<S>,
        subscribers_expected: usize,
        events: &mut EventSink,
    ) -> Result<u64, RunError> {
        if self.links.is_empty() && subscribers_expected == 0 {
            return Ok(0);
        }
        let group = &ctx.plan.groups[ctx.group].name;
        let limit = if ctx.simulated {
            LOCKSTEP_TIMEOUT
        } else {
            Duration::from_secs(3)
        };
        let t0 = Instant::now();
        loop {
            self.drain(ipc, ctx.plan, true);
            let connected = self.links.iter().all(|u| u.subscriber.is_some());
            if connected && publisher.subscribers() >= subscribers_expected {
                break;
            }
            if t0.elapsed() > limit {
                if ctx.simulated {
                    return Err(RunError::GroupsDidNotConnect {
                        group: group.clone(),
                        waited_s: limit.as_secs(),
                    });
                }
                events.push(RunEvent::StartedEarly);
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        if ctx.simulated {
            return Ok(0);
        }
        std::thread::sleep(Duration::from_millis(20));
        self.drain(ipc, ctx.plan, false);
        Ok(self.links.iter().map(|u| u.latest_seq).max().unwrap_or(0))
    }

    /// The frame of link `k` for tick `want`: the newest received with a tick ≤ `want` (so a
    /// tick never reads a later tick's data), else the oldest held.
    fn frame_for(&self, k: usize, want: u64) -> Option<&FrameSample<S>> {
        let frames = &self.links[k].frames;
        frames
            .iter()
            .rev()
            .find(|f| FrameHeader::of_words(f.payload()).seq <= want)
            .or_else(|| frames.front())
    }

    /// Whether the latest frame of link `k` is its group's last (it stopped after it). A
    /// remote group's end ends nothing here: its outputs just age.
    fn ended(&self, k: usize) -> bool {
        self.links[k].plan.kind != LinkKind::Remote
            && self.links[k]
                .frames
                .back()
                .is_some_and(|s| FrameHeader::of_words(s.payload()).flags & FrameHeader::LAST != 0)
    }

    /// Whether any linked group has ended.
    pub fn any_ended(&self) -> bool {
        (0..self.links.len()).any(|k| self.ended(k))
    }

    /// Whether a linked group ended before tick `seq` (its last frame is older).
    pub fn ended_before(&self, seq: u64) -> bool {
        (0..self.links.len()).any(|k| self.ended(k) && self.links[k].latest_seq < seq)
    }

    /// Takes the newest frames of every link (opening links not yet open: at once when
    /// `eager_open`, else every 100 ms).
    fn drain(&mut self, ipc: &ServiceNode<S>, plan: &Plan, eager_open: bool) {
        for u in self.links.iter_mut() {
            if u.subscriber.is_none() {
                let due = eager_open
                    || u.last_open_attempt
                        .is_none_or(|t| t.elapsed() > Duration::from_millis(100));
                if due {
                    u.last_open_attempt = Some(Instant::now());
                    u.subscriber = ipc.link_subscriber(&plan.groups[u.plan.group].layout).ok();
                }
            }
            let Some(sub) = &u.subscriber else { continue };
            while let Ok(Some(sample)) = sub.receive() {
                let seq = FrameHeader::of_words(sample.payload()).seq;
                if seq < u.latest_seq {
                    u.restarted = true;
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

    /// Whether every link is as far as tick `seq` needs (a link whose group has ended is as
    /// ready as it will be).
    fn ready(&self, seq: u64, simulated: bool) -> bool {
        (0..self.links.len()).all(|k| self.link_ready(k, seq, simulated))
    }

    /// Whether link `k` has what tick `seq` needs from it.
    fn link_ready(&self, k: usize, seq: u64, simulated: bool) -> bool {
        let u = &self.links[k];
        if self.ended(k) {
            true
        } else if u.this_tick() {
            u.latest_seq >= seq || u.restarted
        } else if simulated {
            u.latest_seq + 1 >= seq
        } else {
            true
        }
    }

    /// Waits until every this-tick link has delivered frame `seq` (and, under the simulated
    /// clock, every other link frame `seq − 1`), or the link deadline passes. Returns the tick
    /// to run: `seq`, or the producers' if they jumped (a restart, or this group fell behind).
    /// `publisher` (this group's) connects to re-subscribed links while the group waits.
    pub fn await_inputs(
        &mut self,
        ipc: &ServiceNode<S>,
        ctx: &WaitContext,
        publisher: &FramePublisher<S>,
        seq: u64,
        events: &mut EventSink,
    ) -> Result<u64, RunError> {
        let deadline = if ctx.simulated {
            Instant::now() + LOCKSTEP_TIMEOUT
        } else if ctx.last_seq == 0 {
            // The first frame: the others are starting.
            Instant::now() + ctx.link_deadline.max(Duration::from_secs(1))
        } else {
            ctx.last_tick + ctx.link_deadline
        };
        // A notification left over from a tick that needed no wait ends the next wait at once:
        // one spurious look, never a lost wake-up (crate::wake).
        let mut silent_since: Option<Instant> = None;
        loop {
            self.drain(ipc, ctx.plan, false);
            if ctx.stop.load(Ordering::Relaxed) || self.ready(seq, ctx.simulated) {
                break; // (a signal: the runner ends the run)
            }
            let now = Instant::now();
            if ctx.simulated {
                // Waiting long: the frame may have been lost to a connection that never
                // formed. Subscribe again to the links still missing it, and let the links
                // re-subscribed to this group find its last frame.
                let since = *silent_since.get_or_insert(now);
                if now - since >= RESUBSCRIBE_AFTER {
                    silent_since = Some(now);
                    for k in 0..self.links.len() {
                        if !self.link_ready(k, seq, true) {
                            self.links[k].resubscribe();
                        }
                    }
                }
                if now - since >= Duration::from_millis(10) {
                    publisher.refresh_connections();
                }
            }
            if now >= deadline {
                if ctx.simulated {
                    let late: Vec<&str> = (0..self.links.len())
                        .filter(|&k| !self.link_ready(k, seq, true))
                        .map(|k| ctx.plan.groups[self.links[k].plan.group].name.as_str())
                        .collect();
                    return Err(RunError::LockstepTimeout {
                        group: ctx.plan.groups[ctx.group].name.clone(),
                        seq,
                        waited_s: LOCKSTEP_TIMEOUT.as_secs(),
                        late: late.join(", "),
                    });
                }
                break;
            }
            self.wait_a_little(ctx, now, deadline);
        }
        let run_seq = self.tick_to_run(seq);
        self.count_deadlines(ctx, run_seq, events);
        Ok(run_seq)
    }

    /// One wait of the group's strategy: block on the wake-up event, poll for a while first,
    /// or poll only (burns a core, saves the wake-up). `SleepThenSpin(us)` blocks until `us`
    /// before the frame is due (one period after the last tick), then polls.
    fn wait_a_little(&self, ctx: &WaitContext, now: Instant, deadline: Instant) {
        let due = ctx.last_tick + Duration::from_nanos(ctx.period_ns);
        let spin = match ctx.wait {
            WaitStrategy::Spin => true,
            WaitStrategy::SleepThenSpin(us) => now + Duration::from_micros(us) >= due,
            WaitStrategy::Sleep => false,
        };
        match (&self.wake, spin) {
            (_, true) => core::hint::spin_loop(),
            (Some(w), false) => {
                let mut until = deadline.min(now + Duration::from_millis(50));
                if let WaitStrategy::SleepThenSpin(us) = ctx.wait {
                    let spin_from = due.checked_sub(Duration::from_micros(us));
                    until = until.min(spin_from.unwrap_or(now).max(now + Duration::from_micros(1)));
                }
                let _ = w.timed_wait(until - now);
            }
            (None, false) => std::thread::sleep(Duration::from_micros(50)),
        }
    }

    /// The tick to run after waiting for `seq`: `seq`, or later if every this-tick producer
    /// is ahead (this group fell behind), or a restarted producer's new numbering.
    fn tick_to_run(&self, seq: u64) -> u64 {
        if self.clock_driven() {
            return seq;
        }
        let this_tick = || self.links.iter().filter(|u| u.this_tick());
        if let Some(u) = this_tick().find(|u| u.restarted) {
            return u.latest_seq.max(1);
        }
        // Follow the producers that are alive (a dead one's last frame is old).
        match this_tick()
            .map(|u| u.latest_seq)
            .filter(|&l| l >= seq)
            .min()
        {
            Some(min) if min > seq => min,
            _ => seq,
        }
    }

    /// Deadline bookkeeping per this-tick link: a miss when its frame of `run_seq` is not
    /// there; the start and the end of an outage are events.
    fn count_deadlines(&mut self, ctx: &WaitContext, run_seq: u64, events: &mut EventSink) {
        let clock_driven = self.clock_driven();
        for u in self.links.iter_mut().filter(|u| u.has_deadline()) {
            let from = &ctx.plan.groups[u.plan.group];
            let arrived = match from.remote {
                // A remote group's newest frame is at most its deadline old.
                Some(r) if u.plan.kind == LinkKind::Remote => {
                    let age_ns = run_seq.saturating_sub(u.latest_seq) * ctx.period_ns;
                    u.latest_seq > 0 && age_ns as f64 <= r.deadline_s() * 1e9
                }
                _ if clock_driven => continue,
                _ => u.latest_seq >= run_seq || u.restarted,
            };
            u.restarted = false;
            if arrived {
                u.silent_since = None;
                if u.missing {
                    u.missing = false;
                    events.push(RunEvent::LinkBack {
                        tick: run_seq,
                        from: u.plan.group as u16,
                        misses: u.misses,
                    });
                }
            } else {
                u.misses += 1;
                // A second of silence: subscribe again, in case the connection never formed
                // (a clock read per missed tick only).
                let now = Instant::now();
                let since = *u.silent_since.get_or_insert(now);
                if now - since >= RESUBSCRIBE_AFTER {
                    u.silent_since = Some(now);
                    u.resubscribe();
                }
                if !u.missing {
                    u.missing = true;
                    events.push(RunEvent::LinkMissed {
                        tick: run_seq,
                        from: u.plan.group as u16,
                    });
                }
            }
        }
    }

    /// The header of tick `seq` as the clock group wrote it, from a this-tick link.
    pub fn clock_header(&self, seq: u64) -> Option<FrameHeader> {
        (0..self.links.len())
            .filter(|&k| self.links[k].this_tick())
            .find_map(|k| {
                self.frame_for(k, seq)
                    .map(|f| FrameHeader::of_words(f.payload()))
                    .filter(|h| h.seq == seq)
            })
    }

    /// Points every link at its frames of tick `seq` and `seq − 1` (zeros where none has
    /// arrived); reuses its buffer, so a tick allocates nothing.
    pub fn bind_frames(&mut self, seq: u64) {
        let zeros = self.zeros.as_ptr() as *const u8;
        let mut frames = core::mem::take(&mut self.frames);
        frames.clear();
        for k in 0..self.links.len() {
            let at = |want: u64| {
                self.frame_for(k, want)
                    .map_or(zeros, |f| f.payload().as_ptr() as *const u8)
            };
            frames.push((at(seq), at(seq - 1)));
        }
        self.frames = frames;
    }

    /// Link `k`'s frame of this tick and of the previous one (after [`Links::bind_frames`]).
    #[inline]
    pub fn frames(&self, k: usize) -> (*const u8, *const u8) {
        self.frames[k]
    }

    /// Wakes every group that waits for this group's frames.
    pub fn notify(&self) {
        for n in &self.notifiers {
            n.notify();
        }
    }

    /// Deadline misses per this-tick link so far.
    /// Deadline misses of the `k`-th this-tick link (the order of [`Links::stats`]).
    pub(crate) fn misses(&self, k: usize) -> u64 {
        self.links
            .iter()
            .filter(|u| u.has_deadline())
            .nth(k)
            .map_or(0, |u| u.misses)
    }

    pub fn stats(&self, plan: &Plan, group: usize) -> Vec<LinkStats> {
        let me = &plan.groups[group].name;
        self.links
            .iter()
            .filter(|u| u.has_deadline())
            .map(|u| LinkStats {
                from: plan.groups[u.plan.group].name.clone(),
                to: me.clone(),
                deadline_misses: u.misses,
            })
            .collect()
    }
}
