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
