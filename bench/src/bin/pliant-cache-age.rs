//! `pliant-cache-age`: whether this machine takes a loop's data out of the cache while the loop
//! waits. Touches a buffer (one read per 64-byte line) once a period, spinning in between as
//! `wait: Spin` does, and prints the touch's p50 and p90 for periods of 10 µs to 10 ms. If the
//! 1 ms touch costs what the 10 µs touch costs, a 1 kHz tick finds its data where it left it,
//! and what makes the tick slower than back-to-back ticks lies elsewhere (code, predictors,
//! the hypervisor).

use std::io::Write;
use std::time::{Duration, Instant};

use clap::Parser;

/// The time to read a buffer again after waiting a period, for several periods.
#[derive(clap::Parser)]
struct Args {
    /// Buffer sizes [KiB] (the machine's L1d is 32–64 KiB, its L2 512 KiB–1 MiB).
    /// 1 KiB to 1 GiB each.
    #[arg(long, default_values_t = [64u64, 256],
          value_parser = clap::value_parser!(u64).range(1..=1 << 20))]
    kib: Vec<u64>,
}

fn main() {
    let args = Args::parse();
    for kib in args.kib.iter().map(|&k| k as usize) {
        let buf: Vec<u8> = (0..kib * 1024).map(|i| i as u8).collect();
        for period_us in [10u64, 100, 1000, 10_000] {
            let mut times = Vec::new();
            let mut next = Instant::now();
            for _ in 0..(2_000_000 / period_us).clamp(200, 3000) {
                next += Duration::from_micros(period_us);
                while Instant::now() < next {
                    std::hint::spin_loop();
                }
                let t0 = Instant::now();
                let mut sum = 0u64;
                for line in buf.chunks(64) {
                    // SAFETY: a read of an initialised byte of the buffer.
                    sum = sum.wrapping_add(unsafe { std::ptr::read_volatile(&line[0]) } as u64);
                }
                std::hint::black_box(sum);
                times.push(t0.elapsed().as_nanos() as u64);
            }
            times.sort_unstable();
            let n = times.len();
            if writeln!(
                std::io::stdout(),
                "{kib} KiB ({} lines) read after {period_us} µs of spinning: p50 {} ns, p90 {} ns",
                kib * 1024 / 64,
                times[n / 2],
                times[n * 9 / 10]
            )
            .is_err()
            {
                return; // the reader went away (`| head`): nothing more to say
            }
        }
    }
}
