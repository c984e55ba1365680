//! The real-time schedule: fixed periods, overruns, and how late each start was.

use std::time::{Duration, Instant};

use hdrhistogram::Histogram;

use crate::config::{OverrunPolicy, WaitStrategy};
use crate::os::apply_thread_settings;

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
