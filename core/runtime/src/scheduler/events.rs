//! A run's events, as data: the tick thread makes a [`RunEvent`] (names as indices, a stage's
//! message copied into a fixed buffer: no allocation) and hands it through a preallocated
//! channel to a thread of its own, which formats it, prints it (one write per line, repeats of
//! a failing stage thinned out: the first five, then every power of two), tells `pliant top`,
//! and keeps the first [`MAX_EVENTS`] for the summary, in tick order.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};

use super::inject::Refusal;
use super::status::Board;

/// The most events a run keeps for its summary (later ones are printed, not kept).
pub(crate) const MAX_EVENTS: usize = 1000;
/// Events on their way to the reporter at once; more in a burst are counted, not sent.
const IN_FLIGHT: usize = 4096;

/// A short text held inline (a stage's message, cut at a character boundary).
#[derive(Clone, Copy)]
pub(crate) struct Text<const N: usize> {
    len: u16,
    bytes: [u8; N],
}

impl<const N: usize> Text<N> {
    /// `s`, cut to at most `N` bytes at a character boundary (no allocation).
    pub(crate) fn of(s: &str) -> Text<N> {
        let mut n = s.len().min(N);
        while n > 0 && !s.is_char_boundary(n) {
            n -= 1;
        }
        let mut bytes = [0u8; N];
        bytes[..n].copy_from_slice(&s.as_bytes()[..n]);
        Text {
            len: n as u16,
            bytes,
        }
    }

    /// The text.
    pub(crate) fn as_str(&self) -> &str {
        // Cut at a boundary of a str: valid UTF-8.
        core::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("")
    }
}

/// A plugin's name at the time of the event (a stage's plugin changes with a swap).
pub(crate) type PluginName = Text<64>;
/// A stage's message.
pub(crate) type Message = Text<400>;

/// One thing that happened in a run.
#[derive(Clone, Copy)]
pub(crate) enum RunEvent {
    /// Stage `stage`'s step returned an error: its outputs are stale this tick.
    StepFailed {
        tick: u64,
        stage: u16,
        plugin: PluginName,
        message: Message,
    },
    /// Stage `stage`'s step panicked: it is not stepped again.
    StepPanicked {
        tick: u64,
        stage: u16,
        plugin: PluginName,
        message: Message,
    },
    /// Stage `stage`'s stop failed or panicked.
    StopFailed {
        tick: u64,
        stage: u16,
        plugin: PluginName,
        message: Message,
    },
    /// A value sent from another process went into the port at `offset` of the frame.
    Injected { tick: u64, offset: u32 },
    /// A value sent from another process was refused.
    InjectionRefused { tick: u64, why: Refusal },
    /// Group `from`'s frame of this tick did not come within the deadline.
    LinkMissed { tick: u64, from: u16 },
    /// Group `from`'s frames come again, after `misses` deadline misses in all.
    LinkBack { tick: u64, from: u16, misses: u64 },
    /// The group started before every linked group was up.
    StartedEarly,
    /// The recorder acknowledged nothing for `stalled_s` s (it had tick `acked`).
    RecorderStalled {
        tick: u64,
        acked: u64,
        stalled_s: u64,
    },
    /// Stage `stage` said one of its events ([`pliant_sdk::Tick::event`]): its template
    /// (copied: the plugin may be swapped out before it is said) and numbers.
    StageSaid {
        tick: u64,
        stage: u16,
        plugin: PluginName,
        code: u32,
        template: Message,
        n_values: u8,
        values: [f64; pliant_sdk::abi::EVENT_VALUES],
    },
    /// Stage `stage` said `more` events beyond what one step keeps.
    StageSaidMore { tick: u64, stage: u16, more: u32 },
}

impl RunEvent {
    /// The tick it happened at (0: before the first).
    pub(crate) fn tick(&self) -> u64 {
        match *self {
            RunEvent::StepFailed { tick, .. }
            | RunEvent::StepPanicked { tick, .. }
            | RunEvent::StopFailed { tick, .. }
            | RunEvent::Injected { tick, .. }
            | RunEvent::InjectionRefused { tick, .. }
            | RunEvent::LinkMissed { tick, .. }
            | RunEvent::LinkBack { tick, .. }
            | RunEvent::RecorderStalled { tick, .. }
            | RunEvent::StageSaid { tick, .. }
            | RunEvent::StageSaidMore { tick, .. } => tick,
            RunEvent::StartedEarly => 0,
        }
    }
}

/// What the reporter needs to name things: the group's stages, the pipeline's groups, the
/// frame's ports.
pub(crate) struct Names {
    /// This group's name.
    pub group: String,
    /// This group's stages, by index.
    pub stages: Vec<String>,
    /// Every group of the pipeline, by index, with the names of its stages.
    pub groups: Vec<(String, String)>,
    /// The frame's ports: (offset, `stage.port`).
    pub ports: Vec<(usize, String)>,
    /// How long a link may be late, said in a missed deadline (per group index).
    pub deadlines: Vec<String>,
}

impl Names {
    fn stage(&self, k: u16) -> &str {
        self.stages.get(k as usize).map_or("?", String::as_str)
    }

    fn port(&self, offset: u32) -> String {
        self.ports
            .iter()
            .find(|(o, _)| *o == offset as usize)
            .map_or_else(|| format!("byte {offset}"), |(_, p)| format!("`{p}`"))
    }

    /// The event in words, as the run prints it.
    pub(crate) fn say(&self, e: &RunEvent) -> String {
        match e {
            RunEvent::StepFailed {
                tick,
                stage,
                plugin,
                message,
            } => format!(
                "tick {tick}: stage `{}` (plugin {}) failed: {}; its outputs are stale this tick",
                self.stage(*stage),
                plugin.as_str(),
                message.as_str()
            ),
            RunEvent::StepPanicked {
                tick,
                stage,
                plugin,
                message,
            } => format!(
                "tick {tick}: stage `{}` (plugin {}) {}; it is not stepped again and its outputs stay stale",
                self.stage(*stage),
                plugin.as_str(),
                message.as_str()
            ),
            RunEvent::StopFailed {
                tick,
                stage,
                plugin,
                message,
            } => format!(
                "tick {tick}: stage `{}` (plugin {}) {}",
                self.stage(*stage),
                plugin.as_str(),
                message.as_str()
            ),
            RunEvent::Injected { tick, offset } => format!(
                "tick {tick}: a value sent from another process was written into {}",
                self.port(*offset)
            ),
            RunEvent::InjectionRefused { tick, why } => {
                format!(
                    "tick {tick}: ignored a value sent from another process: {}",
                    why.say(|offset| self.port(offset as u32))
                )
            }
            RunEvent::LinkMissed { tick, from } => {
                let (name, stages) = self
                    .groups
                    .get(*from as usize)
                    .map_or(("?", ""), |(n, s)| (n.as_str(), s.as_str()));
                let within = self
                    .deadlines
                    .get(*from as usize)
                    .map_or("", String::as_str);
                format!(
                    "tick {tick}: group `{}`: no frame from group `{name}` ({stages}) within {within} (deadline missed): it is dead or stalled; ticking on with its outputs stale",
                    self.group
                )
            }
            RunEvent::LinkBack { tick, from, misses } => format!(
                "tick {tick}: group `{}` receives group `{}` again ({misses} deadline misses so far)",
                self.group,
                self.groups
                    .get(*from as usize)
                    .map_or("?", |(n, _)| n.as_str())
            ),
            RunEvent::StartedEarly => format!(
                "group `{}`: starting before every linked group is up",
                self.group
            ),
            RunEvent::RecorderStalled {
                tick,
                acked,
                stalled_s,
            } => format!(
                "tick {tick}: the recorder wrote nothing for {stalled_s} s (at tick {acked}); going on without waiting for it"
            ),
            RunEvent::StageSaid {
                tick,
                stage,
                plugin,
                code,
                template,
                n_values,
                values,
            } => {
                let said = if template.as_str().is_empty() {
                    format!("an event it does not declare (code {code})")
                } else {
                    pliant_sdk::events::render(template.as_str(), &values[..*n_values as usize])
                };
                format!(
                    "tick {tick}: stage `{}` (plugin {}): {said}",
                    self.stage(*stage),
                    plugin.as_str()
                )
            }
            RunEvent::StageSaidMore { tick, stage, more } => format!(
                "tick {tick}: stage `{}` said {more} more events than one step keeps ({})",
                self.stage(*stage),
                pliant_sdk::abi::EVENTS_PER_STEP
            ),
        }
    }
}

/// The tick thread's end: hands events over without allocating or blocking.
pub(crate) struct EventSink {
    to_reporter: Option<SyncSender<RunEvent>>,
    /// Events that found the channel full (a burst of thousands in one tick).
    pub(crate) dropped: u64,
    /// Events made so far.
    pub(crate) count: u64,
}

impl EventSink {
    /// Hands `event` to the reporter.
    #[inline]
    pub(crate) fn push(&mut self, event: RunEvent) {
        self.count += 1;
        if let Some(tx) = &self.to_reporter
            && let Err(TrySendError::Full(_)) = tx.try_send(event)
        {
            self.dropped += 1;
        }
    }

    /// A sink whose events go nowhere (after the reporter has finished; tests).
    pub(crate) fn closed() -> EventSink {
        EventSink {
            to_reporter: None,
            dropped: 0,
            count: 0,
        }
    }
}

/// The reporter thread; [`Reporter::finish`] gives what it kept.
pub(crate) struct Reporter {
    thread: Option<std::thread::JoinHandle<Vec<(u64, String)>>>,
}

impl Reporter {
    /// Starts the reporter of a group named by `names`; `report`: print as they happen.
    pub(crate) fn start(names: Names, report: bool, board: Arc<Board>) -> (EventSink, Reporter) {
        let (tx, rx) = sync_channel::<RunEvent>(IN_FLIGHT);
        let thread = std::thread::Builder::new()
            .name("pliant-events".into())
            .spawn(move || report_events(rx, &names, report, &board))
            .ok();
        let sink = EventSink {
            to_reporter: thread.is_some().then_some(tx),
            dropped: 0,
            count: 0,
        };
        (sink, Reporter { thread })
    }

    /// Ends the reporter (after `sink`'s last event) and gives the events it kept, in tick
    /// order, with a note of any that could not be handed over.
    pub(crate) fn finish(mut self, sink: EventSink) -> Vec<(u64, String)> {
        let dropped = sink.dropped;
        drop(sink);
        let mut kept = self
            .thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default();
        if dropped > 0 {
            kept.push((
                u64::MAX,
                format!(
                    "{dropped} events came faster than they could be reported and are not listed"
                ),
            ));
        }
        kept.sort_by_key(|(tick, _)| *tick);
        kept
    }
}

/// The reporter's loop: format, print (thinned), tell the board, keep.
fn report_events(
    rx: Receiver<RunEvent>,
    names: &Names,
    report: bool,
    board: &Board,
) -> Vec<(u64, String)> {
    let mut kept = Vec::new();
    let mut failures = vec![0u64; names.stages.len()];
    // How often each stage said each of its events (thinned like failures).
    let mut said = std::collections::HashMap::<(u16, u32), u64>::new();
    let mut count = 0u64;
    for event in rx {
        count += 1;
        let text = names.say(&event);
        let loud = match event {
            RunEvent::StepFailed { stage, .. } => {
                let n = failures.get_mut(stage as usize).map_or(1, |n| {
                    *n += 1;
                    *n
                });
                n <= 5 || n.is_power_of_two()
            }
            RunEvent::StageSaid { stage, code, .. } => {
                let n = said.entry((stage, code)).or_insert(0);
                *n += 1;
                *n <= 5 || n.is_power_of_two()
            }
            _ => true,
        };
        if report && loud {
            // One write: group processes share the supervisor's stderr, and a line written in
            // pieces would interleave with theirs.
            use std::io::Write as _;
            let _ = std::io::stderr().write_all(format!("{text}\n").as_bytes());
        }
        board.set_events(count, Some(&text));
        if kept.len() < MAX_EVENTS {
            kept.push((event.tick(), text));
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_text_is_cut_at_a_character_boundary() {
        let t = Text::<5>::of("θ1 ok");
        assert_eq!(t.as_str(), "θ1 o");
        let t = Text::<3>::of("θθ");
        assert_eq!(t.as_str(), "θ");
        assert_eq!(Text::<8>::of("").as_str(), "");
    }
}
