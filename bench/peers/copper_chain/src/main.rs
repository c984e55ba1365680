//! The copper-rs peer of `pliant-compare`: bench/chain9.ron (a source, seven relays, a sink,
//! 64-byte messages) as a cu29 1.3.1 application in one process, driven at a fixed rate with
//! the same pacing as pliant's harness. Latency: from the start of the source's `process` to
//! the end of the sink's, every cycle, in an HDR histogram; one JSON line per configuration
//! on stdout.
//!
//! `copper_chain --rate 1000 --duration 10 [--wait spin|sleep]`
//!
//! `--chain thesis` runs pipeline.ron's ten thesis stages instead (src/thesis.rs: the plugin
//! libraries of pliant's release build, stepped by copper tasks); latency from the start of the
//! sensor's step to the end of the drive's, as `pliant bench pipeline.ron --from sensor --to
//! drive`. `--chain thesis --check N` runs N cycles on the simulated clock and prints the
//! folder of the run log it wrote.

mod thesis;

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use bincode::{Decode, Encode};
use cu29::prelude::*;
use serde::{Deserialize, Serialize};

/// The chain's message: the layout of pliant's `Probe` (tick, stamp, six numbers; 64 bytes).
#[derive(Clone, Debug, Default, PartialEq, Encode, Decode, Serialize, Deserialize, Reflect)]
pub struct ProbeMsg {
    seq: u64,
    stamp_ns: u64,
    value: [f64; 6],
}

static SOURCE_START_NS: AtomicU64 = AtomicU64::new(0);
static SINK_END_NS: AtomicU64 = AtomicU64::new(0);

fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// s0: a counter, like `probe_source` with `signal: Counter`.
#[derive(Default, Reflect)]
pub struct Source {
    seq: u64,
}
impl Freezable for Source {}
impl CuSrcTask for Source {
    type Resources<'r> = ();
    type Output<'m> = output_msg!(ProbeMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        Ok(Self::default())
    }
    fn process(&mut self, _: &CuContext, output: &mut Self::Output<'_>) -> CuResult<()> {
        let now = monotonic_ns();
        SOURCE_START_NS.store(now, Ordering::Relaxed);
        self.seq += 1;
        output.set_payload(ProbeMsg {
            seq: self.seq,
            stamp_ns: now,
            value: [self.seq as f64; 6],
        });
        Ok(())
    }
}

/// s1…s7: copies its input, scaled by a gain of 1, like `probe_relay`.
#[derive(Default, Reflect)]
pub struct Relay;
impl Freezable for Relay {}
impl CuTask for Relay {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(ProbeMsg);
    type Output<'m> = output_msg!(ProbeMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        Ok(Self)
    }
    fn process(
        &mut self,
        _: &CuContext,
        input: &Self::Input<'_>,
        output: &mut Self::Output<'_>,
    ) -> CuResult<()> {
        if let Some(m) = input.payload() {
            let mut m = m.clone();
            for v in m.value.iter_mut() {
                *v *= 1.0;
            }
            output.set_payload(m);
        }
        Ok(())
    }
}

/// s8: takes the last message and stamps the end of the chain.
#[derive(Default, Reflect)]
pub struct Sink {
    last_seq: u64,
}
impl Freezable for Sink {}
impl CuSinkTask for Sink {
    type Resources<'r> = ();
    type Input<'m> = input_msg!(ProbeMsg);
    fn new(_: Option<&ComponentConfig>, _: ()) -> CuResult<Self> {
        Ok(Self::default())
    }
    fn process(&mut self, _: &CuContext, input: &Self::Input<'_>) -> CuResult<()> {
        if let Some(m) = input.payload() {
            self.last_seq = m.seq;
        }
        SINK_END_NS.store(monotonic_ns(), Ordering::Relaxed);
        Ok(())
    }
}

/// One copper application per task graph: `copper_runtime` compiles the RON file into the
/// struct, so each configuration is its own type; `run` drives it like pliant's harness.
macro_rules! chain_app {
    ($module:ident, $app:ident, $config:literal) => {
        mod $module {
            use super::*;
            #[copper_runtime(config = $config)]
            struct $app {}

            pub fn run(
                log: &std::path::Path,
                bytes: Option<usize>,
                rate: f64,
                duration: f64,
                spin: bool,
            ) -> CuResult<Figures> {
                let app = $app::builder().with_log_path(log, bytes)?.build()?;
                let mut running = app.start()?;
                let f = drive(rate, duration, spin, || running.run_one_iteration());
                drop(running.stop()?);
                Ok(f)
            }

            /// `cycles` cycles unpaced on the simulated clock (tick k at k periods).
            #[allow(dead_code)]
            pub fn run_simulated(
                log: &std::path::Path,
                bytes: Option<usize>,
                cycles: u64,
                period_ns: u64,
            ) -> CuResult<()> {
                let app = $app::builder().with_log_path(log, bytes)?.build()?;
                let mut running = app.start()?;
                for seq in 1..=cycles {
                    thesis::set_tick(seq, seq * period_ns);
                    running.run_one_iteration()?;
                }
                drop(running.stop()?);
                Ok(())
            }
        }
    };
}

// Copper's default: every CopperList is logged to the unified log.
chain_app!(logged, ChainLogged, "chain9.ron");
// Task logging off.
chain_app!(unlogged, ChainUnlogged, "chain9_nolog.ron");
// The thesis loop (src/thesis.rs), logged and not.
chain_app!(thesis_logged, ThesisLogged, "thesis.ron");
chain_app!(thesis_unlogged, ThesisUnlogged, "thesis_nolog.ron");

/// Option `name`'s value, `default` when absent; a value that does not parse (or a missing
/// one) ends the program with a usage error instead of running with the default.
fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    let Some(i) = args.iter().position(|a| a == name) else {
        return default;
    };
    match args.get(i + 1).map(|v| (v, v.parse())) {
        Some((_, Ok(v))) => v,
        Some((v, Err(_))) => usage(&format!("{name} {v}: not a valid value")),
        None => usage(&format!("{name} needs a value")),
    }
}

fn usage(why: &str) -> ! {
    eprintln!(
        "copper_chain: {why}\nusage: copper_chain [--rate HZ] [--duration S] [--wait spin|sleep] [--chain trivial|thesis] [--check N] [--scenario FILE] [--plugins DIR]"
    );
    std::process::exit(2)
}

/// Figures of one run.
pub struct Figures {
    e2e: hdrhistogram::Histogram<u64>,
    cycle: hdrhistogram::Histogram<u64>,
    overruns: u64,
}

/// Runs `iterate` (one copper cycle) at `rate` for `duration`, pacing like pliant's harness.
fn drive(
    rate: f64,
    duration: f64,
    spin: bool,
    mut iterate: impl FnMut() -> CuResult<()>,
) -> Figures {
    let mut e2e = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
    let mut cycle = e2e.clone();
    let period = Duration::from_secs_f64(1.0 / rate);
    let mut overruns = 0;
    let mut next = Instant::now() + period;
    for seq in 1..=(duration * rate) as u64 {
        let c0 = monotonic_ns();
        thesis::set_tick(seq, c0);
        iterate().expect("copper cycle");
        let c1 = monotonic_ns();
        let _ = cycle.record((c1 - c0).max(1));
        let (s, e) = (
            SOURCE_START_NS.load(Ordering::Relaxed),
            SINK_END_NS.load(Ordering::Relaxed),
        );
        let _ = e2e.record(e.saturating_sub(s).max(1));
        let now = Instant::now();
        if now > next {
            overruns += 1;
            while next <= now {
                next += period; // skip the missed periods, as pliant's `overrun: Skip`
            }
        }
        if spin {
            while Instant::now() < next {
                core::hint::spin_loop();
            }
        } else {
            std::thread::sleep(next - Instant::now());
        }
        next += period;
    }
    Figures {
        e2e,
        cycle,
        overruns,
    }
}

fn report(label: &str, f: &Figures) {
    let q = |h: &hdrhistogram::Histogram<u64>, x: f64| h.value_at_quantile(x) as f64 / 1e3;
    println!(
        "{{\"system\": \"{label}\", \"mean_us\": {:.3}, \"p50_us\": {:.3}, \"p90_us\": {:.3}, \"p99_us\": {:.3}, \"p999_us\": {:.3}, \"max_us\": {:.3}, \"count\": {}, \"cycle_mean_us\": {:.3}, \"cycle_p999_us\": {:.3}, \"cycle_max_us\": {:.3}, \"overruns\": {}}}",
        f.e2e.mean() / 1e3,
        q(&f.e2e, 0.5),
        q(&f.e2e, 0.9),
        q(&f.e2e, 0.99),
        q(&f.e2e, 0.999),
        f.e2e.max() as f64 / 1e3,
        f.e2e.len(),
        f.cycle.mean() / 1e3,
        q(&f.cycle, 0.999),
        f.cycle.max() as f64 / 1e3,
        f.overruns
    );
}

fn main() -> CuResult<()> {
    let args: Vec<String> = std::env::args().collect();
    let rate: f64 = arg(&args, "--rate", 1000.0);
    let duration: f64 = arg(&args, "--duration", 10.0);
    if !(rate.is_finite() && rate > 0.0 && rate <= 1e6) {
        usage(&format!(
            "--rate {rate}: a rate in Hz, above 0 and at most 1e6"
        ));
    }
    if !(duration.is_finite() && duration > 0.0 && duration * rate <= 1e9) {
        usage(&format!(
            "--duration {duration}: seconds, above 0 and at most 1e9 cycles"
        ));
    }
    let spin = arg(&args, "--wait", "spin".to_string()) == "spin";
    let dir = std::env::temp_dir().join(format!("copper_chain_{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| CuError::from(e.to_string()))?;
    // Room for every CopperList of the run (9 × 64-byte messages plus metadata per cycle).
    let log_bytes = Some(((duration * rate) as usize * 4096).max(64 << 20));
    if arg(&args, "--chain", "trivial".to_string()) == "thesis" {
        return run_thesis(&args, &dir, log_bytes, rate, duration, spin);
    }

    let f = logged::run(&dir.join("logged.copper"), log_bytes, rate, duration, spin)?;
    report("copper-rs 1.3.1, task logging on (default)", &f);
    let f = unlogged::run(
        &dir.join("unlogged.copper"),
        log_bytes,
        rate,
        duration,
        spin,
    )?;
    report("copper-rs 1.3.1, task logging off", &f);
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

/// The thesis loop: both logging configurations, or `--check N` on the simulated clock.
fn run_thesis(
    args: &[String],
    dir: &std::path::Path,
    log_bytes: Option<usize>,
    rate: f64,
    duration: f64,
    spin: bool,
) -> CuResult<()> {
    let plugin_dir: String = arg(args, "--plugins", "target/release".to_string());
    let robot = std::fs::read_to_string("robots/thesis_arm.ron").map_err(|e| {
        CuError::from(format!(
            "robots/thesis_arm.ron: {e} (run from pliant's root)"
        ))
    })?;
    let period_ns = (1e9 / rate).round() as u64;
    let settings = |run_dir: std::path::PathBuf, simulated: bool| thesis::Settings {
        plugin_dir: plugin_dir.clone().into(),
        robot: robot.clone(),
        run_dir,
        scenario: arg(
            args,
            "--scenario",
            "scenarios/compliance_circles.ron".to_string(),
        ),
        simulated,
        period_ns,
    };
    let check: u64 = arg(args, "--check", 0);
    if check > 0 {
        // Unpaced, on the simulated clock: tick k at k periods, as `clock: Simulated`.
        let run_dir = dir.join("check");
        thesis::configure(settings(run_dir.clone(), true));
        thesis_unlogged::run_simulated(&dir.join("check.copper"), log_bytes, check, period_ns)?;
        println!("{}", run_dir.display());
        return Ok(());
    }
    thesis::configure(settings(dir.join("logged"), false));
    let f = thesis_logged::run(
        &dir.join("thesis_logged.copper"),
        log_bytes,
        rate,
        duration,
        spin,
    )?;
    report(
        "copper-rs 1.3.1, thesis loop, task logging on (default)",
        &f,
    );
    thesis::configure(settings(dir.join("unlogged"), false));
    let f = thesis_unlogged::run(
        &dir.join("thesis_unlogged.copper"),
        log_bytes,
        rate,
        duration,
        spin,
    )?;
    report("copper-rs 1.3.1, thesis loop, task logging off", &f);
    std::fs::remove_dir_all(dir).ok();
    Ok(())
}
