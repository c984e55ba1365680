//! What a running group says about itself for `pliant top`: a snapshot of its statistics,
//! published four times a second by a thread of its own while someone watches. The tick
//! thread only stores plain numbers into atomics then (a [`Board`]), after its frame is out:
//! no allocation, no lock, no percentile in the loop, and nothing at all when nobody watches.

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
    /// Mean step time [µs] over the steps timed while watched.
    pub mean_us: f64,
    /// 99th percentile step time [µs] over the last 1024 steps timed while watched.
    pub p99_us: f64,
    /// Longest step [µs] while watched.
    pub max_us: f64,
    /// For a plugin swapped out of the stage: the tick it left at.
    #[serde(default)]
    pub until_tick: Option<u64>,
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

/// Now [ms since the Unix epoch].
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Step times kept per stage for the p99 of a snapshot: the last this many.
const RING: usize = 1024;
/// Room kept for a plugin name or the last event (longer ones are cut, never reallocated).
const TEXT_ROOM: usize = 256;

/// What the tick thread shares with the status thread: plain numbers in atomics, filled only
/// while someone watches (`pliant top` is subscribed), so a tick neither allocates, nor locks,
/// nor computes a percentile for it.
pub(crate) struct Board {
    /// Someone watches: the tick thread fills the board.
    pub wanted: AtomicBool,
    tick: AtomicU64,
    stamp_ns: AtomicU64,
    overruns: AtomicU64,
    events: AtomicU64,
    last_event: Mutex<String>,
    stages: Vec<StageBoard>,
    links: Vec<(String, AtomicU64)>,
    /// The plugins swapped out of this group's stages, with their figures (written by the
    /// swap server, never the tick thread).
    earlier: Mutex<Vec<StageStatus>>,
}

struct StageBoard {
    name: String,
    plugin: Mutex<String>,
    steps: AtomicU64,
    errors: AtomicU64,
    /// Tick of a panic (0: none).
    panicked_at: AtomicU64,
    timed: AtomicU64,
    sum_ns: AtomicU64,
    max_ns: AtomicU64,
    ring: Box<[AtomicU32]>,
}

/// Copies `text` into `room` without growing it.
fn put_text(room: &Mutex<String>, text: &str) {
    if let Ok(mut s) = room.try_lock() {
        s.clear();
        let mut end = text.len().min(s.capacity());
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        s.push_str(&text[..end]);
    }
}

impl Board {
    /// A board for these stages (name, plugin) and links (producer group).
    pub(crate) fn new(stages: &[(String, String)], links: Vec<String>) -> Board {
        let room = |t: &str| {
            let mut s = String::with_capacity(TEXT_ROOM);
            s.push_str(&t[..t.len().min(TEXT_ROOM)]);
            Mutex::new(s)
        };
        Board {
            earlier: Mutex::new(Vec::new()),
            wanted: AtomicBool::new(false),
            tick: AtomicU64::new(0),
            stamp_ns: AtomicU64::new(0),
            overruns: AtomicU64::new(0),
            events: AtomicU64::new(0),
            last_event: room(""),
            stages: stages
                .iter()
                .map(|(name, plugin)| StageBoard {
                    name: name.clone(),
                    plugin: room(plugin),
                    steps: AtomicU64::new(0),
                    errors: AtomicU64::new(0),
                    panicked_at: AtomicU64::new(0),
                    timed: AtomicU64::new(0),
                    sum_ns: AtomicU64::new(0),
                    max_ns: AtomicU64::new(0),
                    ring: (0..RING).map(|_| AtomicU32::new(0)).collect(),
                })
                .collect(),
            links: links.into_iter().map(|l| (l, AtomicU64::new(0))).collect(),
        }
    }

    /// The tick's numbers (tick thread).
    pub(crate) fn set_tick(&self, tick: u64, stamp_ns: u64, overruns: u64) {
        self.tick.store(tick, Ordering::Relaxed);
        self.stamp_ns.store(stamp_ns, Ordering::Relaxed);
        self.overruns.store(overruns, Ordering::Relaxed);
    }

    /// Stage `k`'s counts and, when timed, this tick's step time (tick thread).
    pub(crate) fn set_stage(
        &self,
        k: usize,
        steps: u64,
        errors: u64,
        panicked_at: Option<u64>,
        step_ns: Option<u64>,
    ) {
        let Some(s) = self.stages.get(k) else { return };
        s.steps.store(steps, Ordering::Relaxed);
        s.errors.store(errors, Ordering::Relaxed);
        s.panicked_at
            .store(panicked_at.unwrap_or(0), Ordering::Relaxed);
        if let Some(ns) = step_ns {
            let n = s.timed.load(Ordering::Relaxed);
            s.ring[n as usize % RING].store(ns.min(u32::MAX as u64) as u32, Ordering::Relaxed);
            s.sum_ns
                .store(s.sum_ns.load(Ordering::Relaxed) + ns, Ordering::Relaxed);
            if ns > s.max_ns.load(Ordering::Relaxed) {
                s.max_ns.store(ns, Ordering::Relaxed);
            }
            s.timed.store(n + 1, Ordering::Relaxed);
        }
    }

    /// A swapped-in plugin's name (tick thread; never allocates).
    pub(crate) fn set_plugin(&self, k: usize, plugin: &str) {
        if let Some(s) = self.stages.get(k) {
            put_text(&s.plugin, plugin);
        }
    }

    /// The event count, and the last event if it changed (tick thread).
    pub(crate) fn set_events(&self, count: u64, last: Option<&str>) {
        if self.events.load(Ordering::Relaxed) != count {
            if let Some(e) = last {
                put_text(&self.last_event, e);
            }
            self.events.store(count, Ordering::Relaxed);
        }
    }

    /// Link `k`'s deadline misses (tick thread).
    pub(crate) fn set_link(&self, k: usize, misses: u64) {
        if let Some((_, m)) = self.links.get(k) {
            m.store(misses, Ordering::Relaxed);
        }
    }

    /// A plugin swapped out of a stage, with its figures (the swap server, off the loop).
    fn add_earlier(&self, row: StageStatus) {
        if let Ok(mut e) = self.earlier.lock()
            && e.len() < 256
        {
            e.push(row);
        }
    }

    /// Whether the board has link `k`.
    pub(crate) fn links(&self) -> usize {
        self.links.len()
    }

    /// The snapshot (status thread): p99 over the last step times kept, mean and max over
    /// the steps timed while watched.
    fn snapshot(&self, pipeline: &str, group: &str, start: Instant) -> GroupStatus {
        let text = |m: &Mutex<String>| m.lock().map(|s| s.clone()).unwrap_or_default();
        let last_event = text(&self.last_event);
        GroupStatus {
            pipeline: pipeline.to_string(),
            group: group.to_string(),
            pid: std::process::id(),
            sent_at_ms: unix_ms(),
            tick: self.tick.load(Ordering::Relaxed),
            pipeline_s: self.stamp_ns.load(Ordering::Relaxed) as f64 * 1e-9,
            wall_s: start.elapsed().as_secs_f64(),
            overruns: self.overruns.load(Ordering::Relaxed),
            stages: self
                .stages
                .iter()
                .flat_map(|s| {
                    let earlier: Vec<StageStatus> = self
                        .earlier
                        .lock()
                        .map(|e| e.iter().filter(|r| r.name == s.name).cloned().collect())
                        .unwrap_or_default();
                    earlier.into_iter().chain([self.stage_now(s)])
                })
                .collect(),
            links: self
                .links
                .iter()
                .map(|(l, m)| (l.clone(), m.load(Ordering::Relaxed)))
                .collect(),
            events: self.events.load(Ordering::Relaxed),
            last_event: (!last_event.is_empty()).then_some(last_event),
        }
    }

    /// Stage `s` as its board says now.
    fn stage_now(&self, s: &StageBoard) -> StageStatus {
        let text = |m: &Mutex<String>| m.lock().map(|s| s.clone()).unwrap_or_default();
        {
            {
                let timed = s.timed.load(Ordering::Relaxed);
                let mut kept: Vec<u32> = s.ring[..(timed as usize).min(RING)]
                    .iter()
                    .map(|v| v.load(Ordering::Relaxed))
                    .collect();
                kept.sort_unstable();
                let p99 = kept
                    .get(((kept.len() as f64 * 0.99) as usize).min(kept.len().saturating_sub(1)))
                    .copied()
                    .unwrap_or(0);
                StageStatus {
                    name: s.name.clone(),
                    plugin: text(&s.plugin),
                    steps: s.steps.load(Ordering::Relaxed),
                    errors: s.errors.load(Ordering::Relaxed),
                    panicked_at: match s.panicked_at.load(Ordering::Relaxed) {
                        0 => None,
                        t => Some(t),
                    },
                    mean_us: if timed > 0 {
                        s.sum_ns.load(Ordering::Relaxed) as f64 / timed as f64 / 1e3
                    } else {
                        0.0
                    },
                    p99_us: p99 as f64 / 1e3,
                    max_us: s.max_ns.load(Ordering::Relaxed) as f64 / 1e3,
                    until_tick: None,
                }
            }
        }
    }
}

/// The status thread of a group: publishes the board's snapshot four times a second while
/// someone is subscribed, and tells the tick thread whether to fill the board.
pub(crate) struct StatusThread {
    shutdown: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl StatusThread {
    /// Starts it (no thread when its service cannot be had: a status is advice).
    pub(crate) fn spawn<S: iceoryx2::prelude::Service + 'static>(
        board: Arc<Board>,
        prefix: String,
        pipeline: String,
        group: String,
    ) -> StatusThread {
        let shutdown = Arc::new(AtomicBool::new(false));
        let flag = shutdown.clone();
        let start = Instant::now();
        let thread = std::thread::Builder::new()
            .name("pliant status".into())
            .spawn(move || {
                let Ok(node) = crate::transport::ServiceNode::<S>::new(
                    &prefix,
                    &format!("pliant-status-{pipeline}-{group}-{}", std::process::id()),
                ) else {
                    return;
                };
                let Ok(publisher) = node.status_publisher(&pipeline, &group) else {
                    return;
                };
                let mut next = Instant::now();
                while !flag.load(Ordering::Relaxed) {
                    let now = Instant::now();
                    if now < next {
                        // Woken four times a second, and at once by `Drop` (unpark): a wake-up
                        // is a thread the kernel may put on the loop's CPU, ahead of the loop.
                        std::thread::park_timeout(next - now);
                        continue;
                    }
                    next = now + Duration::from_millis(250);
                    let watched = publisher.subscribers() > 0;
                    // The first snapshot of a watch comes a period after the board fills.
                    let filled = board.wanted.swap(watched, Ordering::Relaxed);
                    if watched && filled {
                        publisher.send(&board.snapshot(&pipeline, &group, start).encode());
                    }
                }
            })
            .ok();
        StatusThread { shutdown, thread }
    }
}

impl Drop for StatusThread {
    fn drop(&mut self) {
        self.shutdown.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

impl crate::swap::SwapWitness for Board {
    fn retired(&self, e: &crate::stats::StageStats) {
        self.add_earlier(StageStatus {
            name: e.name.clone(),
            plugin: e.plugin.clone(),
            steps: e.steps,
            errors: e.errors,
            panicked_at: e.panicked_at,
            mean_us: e.mean_ns / 1e3,
            p99_us: e.p99_ns as f64 / 1e3,
            max_us: e.max_ns as f64 / 1e3,
            until_tick: e.until_tick,
        });
    }
}
