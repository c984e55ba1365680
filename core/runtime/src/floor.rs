//! The machine's own limits, measured beside pliant's figures (`pliant bench --floor`,
//! `pliant-compare`): a hop between processes on one CPU can be no cheaper than a bare futex
//! ping-pong, a hop between cores no cheaper than handing one cache line over.

use serde::Serialize;

/// One limit: what was measured and the histogram of one hop (half a round trip) [ns].
pub struct Hop {
    /// What was measured, for a report's row.
    pub what: String,
    /// One hop per round trip [ns].
    pub histogram: hdrhistogram::Histogram<u64>,
}

/// A [`Hop`]'s figures, for a report [µs].
#[derive(Debug, Clone, Serialize)]
pub struct HopSummary {
    /// What was measured.
    pub what: String,
    /// Round trips measured.
    pub round_trips: u64,
    /// Median hop [µs].
    pub p50_us: f64,
    /// 90th percentile [µs].
    pub p90_us: f64,
    /// 99th percentile [µs].
    pub p99_us: f64,
    /// 99.9th percentile [µs].
    pub p999_us: f64,
    /// Slowest hop [µs].
    pub max_us: f64,
}

impl Hop {
    /// Its figures [µs].
    pub fn summary(&self) -> HopSummary {
        let h = &self.histogram;
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        HopSummary {
            what: self.what.clone(),
            round_trips: h.len(),
            p50_us: us(0.5),
            p90_us: us(0.9),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: h.max() as f64 / 1e3,
        }
    }
}

/// Measures the floor: 20 000 futex round trips between this process and a forked child on
/// the last CPU this process may use, and (with two CPUs or more) 200 000 cache-line round
/// trips between threads on its first and last CPU.
pub fn measure() -> Result<Vec<Hop>, String> {
    let cpu = crate::os::last_allowed_cpu();
    let mut hops = vec![Hop {
        what: format!(
            "futex ping-pong, two processes on CPU {}",
            cpu.map_or("(any)".to_string(), |c| c.to_string())
        ),
        histogram: futex_ping_pong(20_000, cpu)?,
    }];
    if let [a, .., b] = crate::os::allowed_cpus().as_slice() {
        hops.push(Hop {
            what: format!("cache line handed between two threads spinning on CPUs {a} and {b}"),
            histogram: cache_line_handoff(200_000, (*a, *b)),
        });
    }
    Ok(hops)
}

/// The report section of `hops` (Markdown).
pub fn markdown(hops: &[Hop]) -> String {
    let mut md = String::from(
        "\n## Machine floor\n\nThe machine's own limits, in the same run: one hop is half a round trip. A pliant hop between processes on one CPU can be no cheaper than the futex ping-pong; a hop between cores, no cheaper than the cache-line handoff.\n\n| what | round trips | hop p50 µs | p90 µs | p99 µs | p99.9 µs | max µs |\n|---|---|---|---|---|---|---|\n",
    );
    for h in hops {
        let s = h.summary();
        md.push_str(&format!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.1} |\n",
            s.what, s.round_trips, s.p50_us, s.p90_us, s.p99_us, s.p999_us, s.max_us
        ));
    }
    md
}

/// The machine's floor for a hop between processes: `n` round trips of a futex ping-pong
/// between this process and a forked child, both pinned to `cpu`; the histogram of one hop
/// (half a round trip) [ns]. The child only spins on raw syscalls and leaves with `_exit`.
fn futex_ping_pong(n: usize, cpu: Option<usize>) -> Result<hdrhistogram::Histogram<u64>, String> {
    use std::sync::atomic::{AtomicU32, Ordering};
    // SAFETY: an anonymous shared page, unmapped below; both processes see the same words.
    let page = unsafe {
        libc::mmap(
            core::ptr::null_mut(),
            4096,
            libc::PROT_READ | libc::PROT_WRITE,
            libc::MAP_SHARED | libc::MAP_ANONYMOUS,
            -1,
            0,
        )
    };
    if page == libc::MAP_FAILED {
        return Err(format!("mmap: {}", std::io::Error::last_os_error()));
    }
    // Word 0: whose turn (0 parent, 1 child); word 1: stop.
    // SAFETY: the page is mapped, aligned and zeroed; AtomicU32 has u32's layout.
    let (turn, stop) = unsafe {
        (
            &*(page as *const AtomicU32),
            &*((page as *const AtomicU32).add(1)),
        )
    };
    let wait = |w: &AtomicU32, while_is: u32| {
        while w.load(Ordering::Acquire) == while_is {
            // SAFETY: a futex wait on a mapped word.
            unsafe {
                libc::syscall(
                    libc::SYS_futex,
                    w.as_ptr(),
                    libc::FUTEX_WAIT,
                    while_is,
                    core::ptr::null::<libc::timespec>(),
                )
            };
        }
    };
    let wake = |w: &AtomicU32| {
        // SAFETY: a futex wake on a mapped word.
        unsafe { libc::syscall(libc::SYS_futex, w.as_ptr(), libc::FUTEX_WAKE, 1) };
    };
    let pin = || {
        if let Some(c) = cpu {
            // SAFETY: a CPU set on the stack, for this thread.
            unsafe {
                let mut set: libc::cpu_set_t = core::mem::zeroed();
                libc::CPU_SET(c, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set);
            }
        }
    };
    // SAFETY: the child runs only the loop below (atomics and raw syscalls) and `_exit`s.
    let child = unsafe { libc::fork() };
    if child < 0 {
        return Err(format!("fork: {}", std::io::Error::last_os_error()));
    }
    if child == 0 {
        pin();
        loop {
            wait(turn, 0);
            if stop.load(Ordering::Acquire) != 0 {
                // SAFETY: leaving the child without running the parent's destructors.
                unsafe { libc::_exit(0) };
            }
            turn.store(0, Ordering::Release);
            wake(turn);
        }
    }
    pin();
    let mut h =
        hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
    for _ in 0..n {
        let t0 = std::time::Instant::now();
        turn.store(1, Ordering::Release);
        wake(turn);
        wait(turn, 1);
        let _ = h.record(((t0.elapsed().as_nanos() as u64) / 2).max(1));
    }
    stop.store(1, Ordering::Release);
    turn.store(1, Ordering::Release);
    wake(turn);
    // SAFETY: reaping our child, then unmapping the page nobody uses any more.
    unsafe {
        libc::waitpid(child, core::ptr::null_mut(), 0);
        libc::munmap(page, 4096);
    }
    // The parent ran pinned: let it run anywhere again.
    if cpu.is_some() {
        crate::os::unpin_current_thread();
    }
    Ok(h)
}

/// The machine's floor for a hop between cores: `n` round trips of one cache line handed
/// between two threads pinned to CPUs `a` and `b`, each spinning until the line says it is its
/// turn; the histogram of one hop (half a round trip) [ns].
fn cache_line_handoff(n: usize, (a, b): (usize, usize)) -> hdrhistogram::Histogram<u64> {
    use std::sync::atomic::{AtomicU64, Ordering};
    /// The line, alone in its 128 bytes (two lines: adjacent-line prefetch).
    #[repr(align(128))]
    struct Line(AtomicU64);
    let line = Line(AtomicU64::new(0));
    let mut h =
        hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
    std::thread::scope(|s| {
        s.spawn(|| {
            let _ = crate::os::pin_current_thread(b);
            // Odd values are the other thread's turn to answer; u64::MAX stops.
            let mut seen = 0;
            loop {
                let v = line.0.load(Ordering::Acquire);
                if v == u64::MAX {
                    return;
                }
                if v != seen && v % 2 == 1 {
                    seen = v + 1;
                    line.0.store(seen, Ordering::Release);
                }
                core::hint::spin_loop();
            }
        });
        let _ = crate::os::pin_current_thread(a);
        let mut v = 0;
        for _ in 0..n {
            let t0 = std::time::Instant::now();
            line.0.store(v + 1, Ordering::Release);
            while line.0.load(Ordering::Acquire) != v + 2 {
                core::hint::spin_loop();
            }
            v += 2;
            let _ = h.record(((t0.elapsed().as_nanos() as u64) / 2).max(1));
        }
        line.0.store(u64::MAX, Ordering::Release);
    });
    // The caller ran pinned: let it run anywhere again.
    crate::os::unpin_current_thread();
    h
}
