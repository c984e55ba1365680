//! `pliant-windows`: whether a one-process chain's latency moves with the machine or with where
//! its memory lies. Runs `bench/chain9.ron` (spin) in several Runners one after another in this
//! process — each with its frame, previous frame and stage states at addresses fixed for its
//! life — and prints, per Runner, the end-to-end p50 of consecutive windows of ticks. If the
//! p50 moves between windows of one Runner, placement is not the cause.
//! Needs the release build's plugins: `cargo build --release`.

use clap::Parser;
use hdrhistogram::Histogram;
use pliant_runtime::config::WaitStrategy;
use pliant_runtime::scheduler::{RunOptions, Runner, StageTiming};

/// Windows of one Runner's end-to-end latency, for several Runners in one process.
#[derive(clap::Parser)]
struct Args {
    /// Tick rate [Hz].
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Runners, one after another.
    #[arg(long, default_value_t = 4)]
    runners: usize,
    /// Windows per Runner.
    #[arg(long, default_value_t = 8)]
    windows: usize,
    /// Ticks per window.
    #[arg(long, default_value_t = 500)]
    ticks: usize,
}

fn main() -> Result<(), String> {
    let args = Args::parse();
    let path = pliant_bench::repo_path("bench/chain9.ron");
    println!(
        "bench/chain9.ron at {} Hz, spin: e2e p50 [µs] of {} windows of {} ticks, per Runner",
        args.rate, args.windows, args.ticks
    );
    let prefix = format!("pliant_windows_{}_", std::process::id());
    for k in 0..args.runners {
        let (mut plan, stages) = pliant_runtime::check(&path)
            .map_err(|d| format!("{d}\n(build the plugins first: cargo build --release)"))?;
        plan.file
            .config
            .for_benchmark(args.rate, Some(WaitStrategy::Spin), None);
        let mut options = RunOptions::new();
        options.prefix = prefix.clone();
        options.handle_signals = false;
        options.report_events = false;
        options.live_swap = false;
        let mut runner = Runner::new(&plan, stages, options).map_err(|e| e.to_string())?;
        let last = plan.stages.len() - 1;
        runner.set_timing(StageTiming::Span { from: 0, to: last });
        let mut line = format!("runner {k}:");
        for _ in 0..args.windows {
            let mut e2e = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
            for _ in 0..args.ticks {
                runner.tick().map_err(|e| e.to_string())?;
                let _ = e2e.record(runner.span_ns(0, last).max(1));
                runner.pace();
            }
            line += &format!(" {:.2}", e2e.value_at_quantile(0.5) as f64 / 1e3);
        }
        println!("{line}");
    }
    pliant_runtime::transport::remove_files_with_prefix(&prefix);
    Ok(())
}
