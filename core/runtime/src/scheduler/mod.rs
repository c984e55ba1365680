//! The scheduler: steps every stage once per tick, in wiring order, at the configured rate.
//!
//! - [`options`]: how a run is started ([`RunOptions`], [`TickObserver`], [`StageTiming`]);
//! - [`runner`]: one group in motion ([`Runner`]): open ports, bind stages, run ticks;
//! - `links`: frames from other groups (subscribe, wait, deadlines, whom to wake);
//! - `inject`: values written into ports from outside (`pliant send`);
//! - [`pacer`]: the real-time schedule ([`Pacer`], [`bare_loop`]);
//! - [`summary`]: what a run reports ([`Summary`]).

use std::sync::atomic::Ordering;

pub(crate) mod events;
pub(crate) mod inject;
pub(crate) mod links;
pub mod options;
pub mod pacer;
pub mod recorder;
pub mod replay;
pub mod runner;
pub mod status;
pub mod summary;

pub use crate::os::{monotonic_ns, pin_current_thread};
pub use options::{RunOptions, StageTiming, TickObserver};
pub use pacer::{Pacer, bare_loop, wait_until};
pub use runner::Runner;
pub use summary::{LinkStats, StageStats, Summary, TickReport};

use crate::graph::Plan;
use crate::plugin::{CallError, StageInstance};
use crate::transport::TransportError;

/// Why a run could not start or could not go on.
#[derive(Debug)]
pub enum RunError {
    /// Shared memory: a service, port or sample could not be had.
    Transport(TransportError),
    /// A stage's `start` failed or panicked; the stages already started were stopped.
    StartFailed {
        /// The stage.
        stage: String,
        /// Its plugin.
        plugin: String,
        /// What its `start` said.
        error: CallError,
        /// The stages stopped again, in the order they stopped.
        stopped: Vec<String>,
    },
    /// Under the simulated clock, the other groups did not connect in time.
    GroupsDidNotConnect {
        /// This group.
        group: String,
        /// How long it waited [s].
        waited_s: u64,
    },
    /// Under the simulated clock, a linked group did not deliver a tick in time.
    LockstepTimeout {
        /// This group.
        group: String,
        /// The tick it waited for.
        seq: u64,
        /// How long it waited [s].
        waited_s: u64,
        /// The groups it waited for.
        late: String,
    },
    /// The recorder `pliant run --record` started did not listen in time.
    RecorderDidNotAttach {
        /// This group.
        group: String,
        /// How long it waited [s].
        waited_s: u64,
    },
    /// A replayed stage cannot be fed from the recording.
    Replay(String),
    /// The signal handlers could not be installed.
    Signals(std::io::Error),
}

impl core::fmt::Display for RunError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            RunError::Transport(e) => write!(f, "{e}"),
            RunError::StartFailed {
                stage,
                plugin,
                error,
                stopped,
            } => {
                write!(
                    f,
                    "stage `{stage}` (plugin {plugin}) {}",
                    error.during("start")
                )?;
                if !stopped.is_empty() {
                    write!(f, "; stopped again: {}", stopped.join(", "))?;
                }
                Ok(())
            }
            RunError::GroupsDidNotConnect { group, waited_s } => write!(
                f,
                "group `{group}`: the other groups did not connect within {waited_s} s"
            ),
            RunError::LockstepTimeout {
                group,
                seq,
                waited_s,
                late,
            } => write!(
                f,
                "simulated clock: group `{group}` waited {waited_s} s for tick {seq} from {late}; is that group still running?"
            ),
            RunError::RecorderDidNotAttach { group, waited_s } => write!(
                f,
                "group `{group}`: the recorder did not attach within {waited_s} s (its message is above)"
            ),
            RunError::Replay(e) => write!(f, "replay: {e}"),
            RunError::Signals(e) => write!(f, "cannot install a signal handler: {e}"),
        }
    }
}

impl std::error::Error for RunError {}

impl From<TransportError> for RunError {
    fn from(e: TransportError) -> Self {
        RunError::Transport(e)
    }
}

/// Runs `plan` with its created `instances` (from [`Plan::instantiate`]) until the duration,
/// a stop request of a stage, `max_ticks`, or SIGINT/SIGTERM.
pub fn run(
    plan: &Plan,
    instances: Vec<StageInstance>,
    options: RunOptions,
) -> Result<Summary, RunError> {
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
) -> Result<Summary, RunError> {
    if options.handle_signals {
        crate::os::stop_on_signals(&options.stop, crate::os::stop_grace())
            .map_err(RunError::Signals)?;
    }
    let max_ticks = plan.planned_ticks(options.max_ticks);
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
