//! The framework's own cost: one tick of a chain of N trivial stages (a counter source and
//! N−1 relays of a 64-byte Probe) through the real runtime — plugin libraries, the frame in
//! iceoryx2 shared memory, staleness, publishing. The slope over N is the cost per stage, the
//! intercept the cost per tick. Needs the release build's plugins: `cargo build --release`.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use pliant_runtime::os::StepClock;
use pliant_runtime::scheduler::{RunOptions, Runner, StageTiming};

fn chain(n: usize) -> String {
    let mut s = String::from("Pipeline(name: \"bench_chain\", clock: Simulated, stages: [\n");
    s.push_str("Stage(name: \"s0\", plugin: \"probe_source\", config: (signal: Counter)),\n");
    for i in 1..n {
        let src = if i == 1 {
            "s0.sample".to_string()
        } else {
            format!("s{}.output", i - 1)
        };
        s.push_str(&format!(
            "Stage(name: \"s{i}\", plugin: \"probe_relay\", inputs: {{\"input\": \"{src}\"}}),\n"
        ));
    }
    s.push_str("])\n");
    s
}

fn framework(c: &mut Criterion) {
    let prefix = format!("pliant_bench_{}_", std::process::id());
    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let mut g = c.benchmark_group("tick_of_chain");
    for n in [1usize, 2, 4, 8, 16, 32] {
        let path = dir.join(format!("chain{n}.ron"));
        std::fs::write(&path, chain(n)).unwrap();
        let (plan, stages) = pliant_runtime::check(path.to_str().unwrap())
            .unwrap_or_else(|d| panic!("{d}\n(build the plugins first: cargo build --release)"));
        let mut options = RunOptions::new();
        options.prefix = prefix.clone();
        options.handle_signals = false;
        let mut runner = Runner::new(&plan, stages, options).unwrap();
        runner.set_timing(StageTiming::Span { from: 0, to: n - 1 });
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| runner.tick().unwrap())
        });
        drop(runner);
    }
    g.finish();
    // What timing every stage (the summary's and `pliant top`'s step times, on by default in
    // `pliant run`) costs a tick of 9 stages, in one run: the end-to-end span only (as
    // `pliant bench` measures), one reading of the time-stamp counter between two stages (the
    // default where the kernel keeps time by it), one CLOCK_MONOTONIC reading between two.
    let path = dir.join("chain9.ron");
    std::fs::write(&path, chain(9)).unwrap();
    let mut g = c.benchmark_group("stage_timing");
    for variant in ["span_only", "every_step_tsc", "every_step_monotonic"] {
        let (plan, stages) = pliant_runtime::check(path.to_str().unwrap()).unwrap();
        let mut options = RunOptions::new();
        options.prefix = prefix.clone();
        options.handle_signals = false;
        options.live_swap = false;
        let mut runner = Runner::new(&plan, stages, options).unwrap();
        match variant {
            "span_only" => runner.set_timing(StageTiming::Span { from: 0, to: 8 }),
            "every_step_monotonic" => runner.set_step_clock(StepClock::monotonic()),
            _ => {}
        }
        g.bench_function(variant, |b| b.iter(|| runner.tick().unwrap()));
        drop(runner);
    }
    g.finish();
    // A/B of the tick's bookkeeping, in one run: the next frame loaned right after sending
    // (off the path from the tick's start to the first stage) and the injection service asked
    // only while a sender exists. `start_to_first_stage` is what the first stage (the sensor)
    // waits for; `tick` is the whole tick.
    let path = dir.join("chain4.ron");
    std::fs::write(&path, chain(4)).unwrap();
    let mut g = c.benchmark_group("tick_bookkeeping");
    for (preloan, gate) in [(false, false), (true, false), (false, true), (true, true)] {
        let (plan, stages) = pliant_runtime::check(path.to_str().unwrap()).unwrap();
        let mut options = RunOptions::new();
        options.prefix = prefix.clone();
        options.handle_signals = false;
        options.live_swap = false;
        options.preloan = preloan;
        options.gate_injections = gate;
        let mut runner = Runner::new(&plan, stages, options).unwrap();
        runner.set_timing(StageTiming::Span { from: 0, to: 3 });
        let name = format!(
            "{}+{}",
            if preloan { "preloan" } else { "loan_at_start" },
            if gate {
                "gated_injections"
            } else {
                "polled_injections"
            }
        );
        g.bench_function(BenchmarkId::new("tick", &name), |b| {
            b.iter(|| runner.tick().unwrap())
        });
        g.bench_function(BenchmarkId::new("start_to_first_stage", &name), |b| {
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    let t0 = std::time::Instant::now();
                    runner.tick().unwrap();
                    total += runner.stage_span(0).0 - t0;
                }
                total
            })
        });
        drop(runner);
    }
    g.finish();
    // What publishing costs, from the end of the last stage's step to the end of the tick:
    // with nobody subscribed and with one subscriber reading every frame (what `pliant echo`,
    // the recorder or a bridge is; it drains outside the measured time), the stages writing
    // into the process's own frame, copied into shared memory only while subscribed (the
    // default), or into a frame loaned from shared memory and sent every tick.
    let mut g = c.benchmark_group("publish");
    for (subscribers, only_subscribed) in [(0usize, true), (0, false), (1, true), (1, false)] {
        let (plan, stages) = pliant_runtime::check(path.to_str().unwrap()).unwrap();
        let mut options = RunOptions::new();
        options.prefix = prefix.clone();
        options.handle_signals = false;
        options.live_swap = false;
        options.publish_only_subscribed = only_subscribed;
        let mut runner = Runner::new(&plan, stages, options).unwrap();
        runner.set_timing(StageTiming::Span { from: 0, to: 3 });
        let node = pliant_runtime::transport::IpcNode::new(&prefix, "bench_subscriber").unwrap();
        let subscriber =
            (subscribers == 1).then(|| node.frame_subscriber(&plan.groups[0].layout).unwrap());
        let name = format!(
            "{subscribers}_subscribers+{}",
            if only_subscribed {
                "own_frame"
            } else {
                "shared_frame"
            }
        );
        g.bench_function(BenchmarkId::new("after_last_stage", name), |b| {
            b.iter_custom(|iters| {
                let mut total = std::time::Duration::ZERO;
                for _ in 0..iters {
                    runner.tick().unwrap();
                    let end = std::time::Instant::now();
                    total += end - runner.stage_span(3).1;
                    if let Some(s) = &subscriber {
                        while let Ok(Some(_)) = s.receive() {}
                    }
                }
                total
            })
        });
        drop(subscriber);
        drop(runner);
    }
    g.finish();
    std::fs::remove_dir_all(&dir).ok();
    pliant_runtime::transport::remove_files_with_prefix(&prefix);
}

criterion_group!(benches, framework);
criterion_main!(benches);
