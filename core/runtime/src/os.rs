//! Every call into the operating system the loop makes, in one place: the clock, CPU pinning
//! and the real-time scheduling class.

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
pub fn apply_thread_settings(cpu: Option<usize>, fifo: Option<i32>) -> Vec<String> {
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

/// Lets the calling thread run on any CPU again (after [`pin_current_thread`]).
pub fn unpin_current_thread() {
    // SAFETY: a full CPU set for this thread; the kernel keeps it within the cgroup's CPUs.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        for c in 0..libc::CPU_SETSIZE as usize {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
    }
}

/// The CPUs this process may run on, lowest first (empty when the kernel does not say).
pub fn allowed_cpus() -> Vec<usize> {
    // SAFETY: plain libc calls on a zeroed cpu_set_t.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Vec::new();
        }
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect()
    }
}

/// Keeps the calling thread, and the threads and processes it starts afterwards, off `cpu`
/// (the CPU a loop runs on: a tool beside it must not take its time). `Ok(false)` when `cpu`
/// is the only CPU allowed (nothing to move to).
pub fn keep_off_cpu(cpu: usize) -> std::io::Result<bool> {
    let others: Vec<usize> = allowed_cpus().into_iter().filter(|&c| c != cpu).collect();
    if others.is_empty() {
        return Ok(false);
    }
    // SAFETY: plain libc calls on a zeroed cpu_set_t.
    let r = unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        for c in others {
            libc::CPU_SET(c, &mut set);
        }
        libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
    };
    if r == 0 {
        Ok(true)
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Called by a loop's thread before it starts its helpers and stages and pins itself: keeps it
/// off the CPU the loop will be pinned to, `loop_cpu`, where there is another CPU to run on,
/// so every thread it starts meanwhile inherits that placement. A helper started after the pin
/// would inherit the pin, one started with no placement could run on the loop's CPU: either
/// way its wake-ups take the loop's CPU for microseconds. Advice: when it cannot move, it
/// shares the CPU.
pub fn keep_off_loop_cpu(loop_cpu: Option<usize>) {
    if let Some(cpu) = loop_cpu {
        let _ = keep_off_cpu(cpu);
    }
}

/// The highest-numbered CPU this process may run on (the shared CPU of
/// [`Placement::OneCore`](crate::config::Placement::OneCore)).
pub fn last_allowed_cpu() -> Option<usize> {
    allowed_cpus().last().copied()
}

/// How long a process may take to end after a stop signal before it is ended at once: 15 s,
/// or `PLIANT_STOP_GRACE_S` (0.1…600 s).
pub fn stop_grace() -> std::time::Duration {
    std::env::var("PLIANT_STOP_GRACE_S")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|s| (0.1..=600.0).contains(s))
        .map_or(
            std::time::Duration::from_secs(15),
            std::time::Duration::from_secs_f64,
        )
}

/// A second stop signal this soon after the first is the same request (a wrapper forwarding
/// a signal it got itself, a process group signalled twice), not an insistence.
pub const SECOND_SIGNAL_AFTER: std::time::Duration = std::time::Duration::from_millis(200);

/// Stops on SIGINT/SIGTERM, always within a bounded time: the first signal sets `stop` (the
/// loop ends after its tick and stops the stages, the drive holding); a second signal (more
/// than [`SECOND_SIGNAL_AFTER`] after the first) ends the process at once (exit 130), and so
/// does `grace` passing after the first without the
/// process having ended — whatever a stage is doing (a plot that never finishes, a device that
/// does not answer). What a forced exit leaves in shared memory the next `pliant run` reclaims.
pub fn stop_on_signals(
    stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
    grace: std::time::Duration,
) -> std::io::Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    use std::sync::atomic::{AtomicU64, Ordering};
    // When the first signal came [ns, CLOCK_MONOTONIC]; 0: none yet.
    static FIRST_NS: AtomicU64 = AtomicU64::new(0);
    for sig in [SIGINT, SIGTERM] {
        let flag = stop.clone();
        // SAFETY: the handler only reads the clock (clock_gettime is async-signal-safe),
        // touches atomics and calls _exit.
        unsafe {
            signal_hook::low_level::register(sig, move || {
                let now = monotonic_ns().max(1);
                let first = FIRST_NS.load(Ordering::Relaxed);
                if first == 0 || !flag.load(Ordering::Relaxed) {
                    FIRST_NS.store(now, Ordering::Relaxed);
                    flag.store(true, Ordering::Relaxed);
                } else if now.saturating_sub(first) > SECOND_SIGNAL_AFTER.as_nanos() as u64 {
                    libc::_exit(130);
                }
            })?;
        }
    }
    static WATCHDOG: std::sync::Once = std::sync::Once::new();
    let flag = stop.clone();
    WATCHDOG.call_once(move || {
        let spawned = std::thread::Builder::new()
            .name("pliant-stop-watchdog".into())
            .spawn(move || {
                while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                    std::thread::sleep(std::time::Duration::from_millis(200));
                }
                std::thread::sleep(grace);
                eprintln!(
                    "pliant: still running {:.0} s after the stop signal (a stage does not return); ending the process now",
                    grace.as_secs_f64()
                );
                // SAFETY: ends the process without running destructors that may hang too.
                unsafe { libc::_exit(130) };
            });
        if let Err(e) = spawned {
            eprintln!("warning: no stop watchdog ({e}); a second Ctrl-C still ends the process");
        }
    });
    Ok(())
}

/// This process's resident memory [KiB] (`VmRSS` of /proc/self/status; 0 where unknown).
pub fn resident_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.split_whitespace().next()?.parse().ok())
        })
        .unwrap_or(0)
}

/// The clock that times stage steps for the summary and `pliant top`: read between every two
/// stages of every tick, so its cost is on the loop's path. Where the kernel itself keeps time
/// by the CPU's time-stamp counter (clocksource `tsc`: invariant and synchronised across
/// CPUs), one `rdtsc` (≈ 12 ns on this VM) instead of `clock_gettime` (≈ 50 ns), converted to
/// nanoseconds by a factor measured against CLOCK_MONOTONIC when the clock is made; anywhere
/// else CLOCK_MONOTONIC itself.
#[derive(Clone, Copy, Debug)]
pub struct StepClock {
    /// Nanoseconds per count, in 32.32 fixed point; `None`: the counts are nanoseconds.
    ns_per_count_q32: Option<u64>,
}

impl StepClock {
    /// How long the counter is measured against CLOCK_MONOTONIC: ≈ 1e-4 relative error from
    /// the two clocks' reads (≈ 50 ns each) over this span.
    const CALIBRATION_NS: u64 = 1_000_000;

    /// The counter where the kernel trusts it, measured; else CLOCK_MONOTONIC.
    pub fn new() -> StepClock {
        StepClock {
            ns_per_count_q32: Self::kernel_keeps_time_by_tsc()
                .then(Self::calibrate)
                .flatten(),
        }
    }

    /// CLOCK_MONOTONIC only (for comparisons, and where the counter is not wanted).
    pub fn monotonic() -> StepClock {
        StepClock {
            ns_per_count_q32: None,
        }
    }

    /// Whether the time-stamp counter is used.
    pub fn uses_tsc(&self) -> bool {
        self.ns_per_count_q32.is_some()
    }

    /// A reading, in counts.
    #[inline]
    pub fn read(&self) -> u64 {
        #[cfg(target_arch = "x86_64")]
        if self.ns_per_count_q32.is_some() {
            // SAFETY: rdtsc has no preconditions on x86_64.
            return unsafe { core::arch::x86_64::_rdtsc() };
        }
        monotonic_ns()
    }

    /// Nanoseconds between two readings (0 if `later` is not later).
    #[inline]
    pub fn ns_between(&self, earlier: u64, later: u64) -> u64 {
        let counts = later.saturating_sub(earlier);
        match self.ns_per_count_q32 {
            Some(q) => ((counts as u128 * q as u128) >> 32) as u64,
            None => counts,
        }
    }

    fn kernel_keeps_time_by_tsc() -> bool {
        cfg!(target_arch = "x86_64")
            && std::fs::read_to_string(
                "/sys/devices/system/clocksource/clocksource0/current_clocksource",
            )
            .is_ok_and(|s| s.trim() == "tsc")
    }

    #[allow(unreachable_code)]
    fn calibrate() -> Option<u64> {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: rdtsc has no preconditions on x86_64.
            let tsc = || unsafe { core::arch::x86_64::_rdtsc() };
            let (t0, c0) = (monotonic_ns(), tsc());
            let (mut t1, mut c1) = (t0, c0);
            while t1 - t0 < Self::CALIBRATION_NS {
                (t1, c1) = (monotonic_ns(), tsc());
            }
            let counts = c1.checked_sub(c0).filter(|&c| c > 0)?;
            return Some((((t1 - t0) as u128) << 32).checked_div(counts as u128)? as u64);
        }
        None
    }
}

impl Default for StepClock {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod step_clock_tests {
    use super::*;

    #[test]
    fn a_step_clock_measures_nanoseconds_as_the_monotonic_clock_does() {
        let clock = StepClock::new();
        // A sleep of 20 ms measured by both clocks: the same to within 2 % (the two reads
        // of each are not simultaneous; the sleep itself may be longer, for both alike).
        let (t0, c0) = (monotonic_ns(), clock.read());
        std::thread::sleep(std::time::Duration::from_millis(20));
        let (c1, t1) = (clock.read(), monotonic_ns());
        let by_clock = clock.ns_between(c0, c1) as f64;
        let by_monotonic = (t1 - t0) as f64;
        assert!(
            (by_clock - by_monotonic).abs() < 0.02 * by_monotonic,
            "step clock {by_clock} ns against CLOCK_MONOTONIC {by_monotonic} ns (tsc: {})",
            clock.uses_tsc()
        );
        assert_eq!(clock.ns_between(c1, c0), 0, "a reading before is no time");
        let m = StepClock::monotonic();
        assert!(!m.uses_tsc());
        assert_eq!(m.ns_between(10, 25), 15);
    }
}
