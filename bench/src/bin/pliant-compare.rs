//! `pliant-compare`: pliant and its peers on the same chain of 9 trivial stages passing a
//! 64-byte message, at the same rate, in one run; a markdown and JSON report with each peer as
//! a ratio to pliant. The systems alternate in short rounds (A B C A B C …) and each figure is
//! the median over the rounds with its spread, so a ratio compares systems measured moments
//! apart on a shared machine, not its moods minutes apart.
//!
//! `cargo build --release && cargo run --release -p pliant-bench --bin pliant-compare`
//! (options: `--rate 1000 --duration 2 --rounds 5 --out bench/results/peers`).
//!
//! Peers measured: the chain over Unix domain sockets with serde (postcard), one process per
//! stage; copper-rs (bench/peers/copper_chain) in one process and zenoh
//! (bench/peers/zenoh_chain) with one process per stage, each its own workspace, when built.
//!
//! The thesis loop, second table: pipeline.ron in one process (`pliant bench pipeline.ron
//! --from sensor --to drive`) beside copper-rs running the same ten stages — the same plugin
//! libraries, stepped by copper tasks (bench/peers/copper_chain/src/thesis.rs) — sensor → drive.
//! `--workload thesis` measures only that table, `--workload trivial` only the chain.

use std::path::PathBuf;

use hdrhistogram::Histogram;
use pliant_runtime::config::WaitStrategy;
use pliant_runtime::latency::{self, LatencyOptions};

/// pliant and its peers on one chain of 9 trivial stages, in one run.
#[derive(clap::Parser)]
struct Args {
    /// Tick rate [Hz].
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Seconds per measurement (one system, one round).
    #[arg(long, default_value_t = 2.0)]
    duration: f64,
    /// Rounds: every system once per round, alternating (A B C A B C …); figures are medians
    /// over the rounds.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Report folder.
    #[arg(long, default_value = "bench/results/peers")]
    out: String,
    /// What to compare: `all`, `trivial` (the 9-stage chain) or `thesis` (the thesis loop).
    #[arg(long, default_value = "all", value_parser = ["all", "trivial", "thesis"])]
    workload: String,
    /// Internal: run relay K of the UDS chain (the chain starts this binary with it).
    #[arg(long, hide = true)]
    relay: Option<usize>,
    /// Internal: the UDS chain's socket folder.
    #[arg(long, hide = true)]
    dir: Option<PathBuf>,
}

fn q(h: &Histogram<u64>, x: f64) -> f64 {
    h.value_at_quantile(x) as f64 / 1e3
}

/// One system's figures in one round [µs].
#[derive(Clone, Debug)]
struct Figures {
    /// The mean [µs] (NaN where a peer does not report it).
    mean: f64,
    p50: f64,
    p90: f64,
    p99: f64,
    p999: f64,
    max: f64,
    note: String,
    /// What the machine did during the measurement (from /proc/stat), when known.
    machine: Option<MachineShare>,
}

/// The whole machine's CPU time during one measurement, from `/proc/stat`'s `cpu` line: the
/// share the hypervisor stole from this guest and the share busy (user, system, interrupts),
/// of all CPUs' time [%].
#[derive(Clone, Copy, Debug)]
struct MachineShare {
    steal_pct: f64,
    busy_pct: f64,
}

/// `/proc/stat`'s first line: (total, steal, busy) in clock ticks.
fn cpu_ticks() -> Option<(u64, u64, u64)> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    let line = text.lines().next()?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal guest guest_nice
    let get = |k: usize| v.get(k).copied().unwrap_or(0);
    let total: u64 = v.iter().take(8).sum();
    let busy = get(0) + get(1) + get(2) + get(5) + get(6);
    Some((total, get(7), busy))
}

impl MachineShare {
    fn between(a: (u64, u64, u64), b: (u64, u64, u64)) -> Option<MachineShare> {
        let total = b.0.checked_sub(a.0)?.max(1) as f64;
        Some(MachineShare {
            steal_pct: 100.0 * b.1.saturating_sub(a.1) as f64 / total,
            busy_pct: 100.0 * b.2.saturating_sub(a.2) as f64 / total,
        })
    }
}

/// Pearson's correlation of `xs` and `ys` (NaN when either does not vary).
fn correlation(xs: &[f64], ys: &[f64]) -> f64 {
    let n = xs.len().min(ys.len()) as f64;
    let (mx, my) = (xs.iter().sum::<f64>() / n, ys.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (x, y) in xs.iter().zip(ys) {
        sxy += (x - mx) * (y - my);
        sxx += (x - mx) * (x - mx);
        syy += (y - my) * (y - my);
    }
    sxy / (sxx * syy).sqrt()
}

impl Figures {
    fn of(h: &Histogram<u64>, note: String) -> Figures {
        Figures {
            mean: h.mean() / 1e3,
            p50: q(h, 0.5),
            p90: q(h, 0.9),
            p99: q(h, 0.99),
            p999: q(h, 0.999),
            max: h.max() as f64 / 1e3,
            note,
            machine: None,
        }
    }
    fn of_json(v: &serde_json::Value) -> Figures {
        let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
        let mut note = v["note"].as_str().unwrap_or("").to_string();
        if let Some(c) = v["cycle_mean_us"].as_f64() {
            note.push_str(&format!(
                "; cycle mean {c:.2} µs, max {:.0} µs",
                f("cycle_max_us")
            ));
        }
        Figures {
            mean: f("mean_us"),
            p50: f("p50_us"),
            p90: f("p90_us"),
            p99: f("p99_us"),
            p999: f("p999_us"),
            max: f("max_us"),
            note,
            machine: None,
        }
    }
}

/// The median of `xs` (NaN for none).
fn median(xs: &mut [f64]) -> f64 {
    xs.sort_by(f64::total_cmp);
    match xs.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => xs[n / 2],
        n => (xs[n / 2 - 1] + xs[n / 2]) / 2.0,
    }
}

/// A system measured in every round.
type Measure<'a> = Box<dyn FnMut() -> Result<Vec<(String, Figures)>, String> + 'a>;

fn main() -> Result<(), String> {
    let args = <Args as clap::Parser>::parse();
    if let Some(k) = args.relay {
        let dir = args.dir.ok_or("--relay needs --dir")?;
        return pliant_bench::uds::relay(&dir, k).map_err(|e| e.to_string());
    }
    let (rate, duration, out, rounds) = (args.rate, args.duration, args.out, args.rounds.max(1));
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut systems: Vec<(String, Measure)> = Vec::new();
    let mut missing: Vec<String> = Vec::new();
    let (trivial, thesis) = match args.workload.as_str() {
        "trivial" => (true, false),
        "thesis" => (false, true),
        _ => (true, true),
    };
    if trivial {
        pliant_in_one_process(&mut systems, rate, duration);
        pliant_in_nine_processes(&mut systems, &mut missing, rate, duration);
        uds_chains(&mut systems, &exe, rate, duration);
        peers(&mut systems, &mut missing, rate, duration);
    }
    if thesis {
        pliant_thesis_loop(&mut systems, rate, duration);
        copper_thesis_loop(&mut systems, &mut missing, rate, duration);
    }
    let results = measure_in_rounds(&mut systems, rounds)?;
    report(&results, &missing, rate, duration, rounds, &out)
}

/// pliant's chain in one process, spinning and sleeping.
fn pliant_in_one_process(systems: &mut Vec<(String, Measure)>, rate: f64, duration: f64) {
    let chain = pliant_bench::repo_path("bench/chain9.ron");
    let prefix = format!("pliant_compare_{}_", std::process::id());
    for (label, wait) in [
        ("pliant, one process, spin", WaitStrategy::Spin),
        ("pliant, one process, sleep", WaitStrategy::Sleep),
    ] {
        let (chain, prefix) = (chain.clone(), prefix.clone());
        systems.push((
            label.to_string(),
            Box::new(move || {
                let r = latency::measure(
                    &chain,
                    &LatencyOptions {
                        rate_hz: rate,
                        duration_s: duration,
                        from: None,
                        to: None,
                        wait: Some(wait),
                        cpu: None,
                        stage_timing: false,
                        prefix: prefix.clone(),
                        vars: Vec::new(),
                        recorder: false,
                    },
                )?;
                pliant_runtime::transport::remove_files_with_prefix(&prefix);
                Ok(vec![(
                    label.to_string(),
                    Figures::of(&r.e2e_ns, format!("{} overruns", r.overruns)),
                )])
            }),
        ));
    }
}

/// The thesis loop of pipeline.ron in one process, sensor → drive, spinning and sleeping.
fn pliant_thesis_loop(systems: &mut Vec<(String, Measure)>, rate: f64, duration: f64) {
    let pipeline = pliant_bench::repo_path("pipeline.ron");
    let prefix = format!("pliant_compare_thesis_{}_", std::process::id());
    for (label, wait) in [
        (THESIS_PLIANT_SPIN, WaitStrategy::Spin),
        (
            "pliant, thesis loop, one process, sleep",
            WaitStrategy::Sleep,
        ),
    ] {
        let (pipeline, prefix) = (pipeline.clone(), prefix.clone());
        systems.push((
            label.to_string(),
            Box::new(move || {
                // The stages open their scenario files relative to the repository.
                std::env::set_current_dir(pliant_bench::repo_path("."))
                    .map_err(|e| e.to_string())?;
                let r = latency::measure(
                    &pipeline,
                    &LatencyOptions {
                        rate_hz: rate,
                        duration_s: duration,
                        from: Some("sensor".into()),
                        to: Some("drive".into()),
                        wait: Some(wait),
                        cpu: None,
                        stage_timing: false,
                        prefix: prefix.clone(),
                        vars: vec![("run_name".into(), "compare_thesis".into())],
                        recorder: false,
                    },
                )?;
                pliant_runtime::transport::remove_files_with_prefix(&prefix);
                std::fs::remove_dir_all(pliant_bench::repo_path("runs/compare_thesis")).ok();
                Ok(vec![(
                    label.to_string(),
                    Figures::of(&r.e2e_ns, format!("{} overruns", r.overruns)),
                )])
            }),
        ));
    }
}

/// The label of the thesis table's reference row.
const THESIS_PLIANT_SPIN: &str = "pliant, thesis loop, one process, spin";

/// copper-rs running the thesis loop's plugin libraries (bench/peers/copper_chain, `--chain
/// thesis`), spinning and sleeping, when built.
fn copper_thesis_loop(
    systems: &mut Vec<(String, Measure)>,
    missing: &mut Vec<String>,
    rate: f64,
    duration: f64,
) {
    let bin = PathBuf::from(pliant_bench::repo_path(
        "bench/peers/copper_chain/target/release/copper_chain",
    ));
    if !bin.exists() {
        missing.push("copper-rs running the thesis loop (not built)".into());
        return;
    }
    for wait in ["spin", "sleep"] {
        let bin = bin.clone();
        let args: Vec<String> = [
            "--chain",
            "thesis",
            "--rate",
            &rate.to_string(),
            "--duration",
            &duration.to_string(),
            "--wait",
            wait,
        ]
        .iter()
        .map(|a| a.to_string())
        .collect();
        systems.push((
            format!("copper-rs thesis loop ({wait})"),
            Box::new(move || {
                let out = std::process::Command::new(&bin)
                    .args(&args)
                    .current_dir(pliant_bench::repo_path("."))
                    .stderr(std::process::Stdio::null())
                    .output()
                    .map_err(|e| format!("copper thesis loop: {e}"))?;
                if !out.status.success() {
                    return Err(format!(
                        "copper thesis loop failed: {}",
                        String::from_utf8_lossy(&out.stdout)
                    ));
                }
                Ok(String::from_utf8_lossy(&out.stdout)
                    .lines()
                    .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                    .map(|mut v| {
                        let system = v["system"].as_str().unwrap_or("copper-rs").to_string();
                        let system = if wait == "sleep" {
                            format!("{system}, sleep")
                        } else {
                            system
                        };
                        v["note"] = format!("{wait} pacing").into();
                        (system, Figures::of_json(&v))
                    })
                    .collect())
            }),
        ));
    }
}

/// pliant with one process per stage, as `pliant bench` runs it (default placement).
fn pliant_in_nine_processes(
    systems: &mut Vec<(String, Measure)>,
    missing: &mut Vec<String>,
    rate: f64,
    duration: f64,
) {
    let (rate_s, duration_s) = (rate.to_string(), duration.to_string());
    let pliant_bin = PathBuf::from(pliant_bench::repo_path("target/release/pliant"));
    if pliant_bin.exists() {
        let label = "pliant, 9 processes, blocking (one CPU)";
        let (rate_s, duration_s) = (rate_s.clone(), duration_s.clone());
        systems.push((
            label.to_string(),
            Box::new(move || {
                let dir =
                    std::env::temp_dir().join(format!("pliant-compare-{}", std::process::id()));
                let status = std::process::Command::new(&pliant_bin)
                    .args([
                        "bench",
                        &pliant_bench::repo_path("bench/chain9_per_stage.ron"),
                        "--rate",
                        &rate_s,
                        "--duration",
                        &duration_s,
                        "--wait",
                        "sleep",
                        "--out",
                        &dir.to_string_lossy(),
                    ])
                    .stdout(std::process::Stdio::null())
                    .status()
                    .map_err(|e| format!("pliant bench: {e}"))?;
                if !status.success() {
                    return Err("`pliant bench bench/chain9_per_stage.ron` failed".into());
                }
                let text =
                    std::fs::read_to_string(dir.join("report.json")).map_err(|e| e.to_string())?;
                std::fs::remove_dir_all(&dir).ok();
                let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
                let run = &v["runs"][0];
                let e = &run["e2e_us"];
                Ok(vec![(
                    label.to_string(),
                    Figures::of_json(&serde_json::json!({
                        "mean_us": e["mean"], "p50_us": e["p50"], "p90_us": e["p90"], "p99_us": e["p99"], "p999_us": e["p999"], "max_us": e["max"],
                        "note": format!("{} deadline misses", run["deadline_misses"]),
                    })),
                )])
            }),
        ));
    } else {
        missing.push("pliant in 9 processes (needs target/release/pliant)".into());
    }
}

/// The same chain over Unix domain sockets with postcard, on any CPU and on one.
fn uds_chains(
    systems: &mut Vec<(String, Measure)>,
    exe: &std::path::Path,
    rate: f64,
    duration: f64,
) {
    for (label, cpu) in [
        ("UDS + serde (postcard), 9 processes, blocking", None),
        (
            "UDS + serde (postcard), 9 processes, blocking (one CPU)",
            pliant_runtime::os::last_allowed_cpu(),
        ),
    ] {
        let exe = exe.to_path_buf();
        systems.push((
            label.to_string(),
            Box::new(move || {
                let uds = pliant_bench::uds::run_chain(&exe, 9, rate, duration, cpu)
                    .map_err(|e| format!("UDS chain: {e}"))?;
                Ok(vec![(label.to_string(), Figures::of(&uds, String::new()))])
            }),
        ));
    }
}

/// copper-rs and zenoh, when bench/peers/run.sh has built them.
fn peers(
    systems: &mut Vec<(String, Measure)>,
    missing: &mut Vec<String>,
    rate: f64,
    duration: f64,
) {
    let (rate_s, duration_s) = (rate.to_string(), duration.to_string());
    // copper-rs and zenoh live in their own crates (their own workspaces): built by
    // bench/peers/run.sh. Each prints one JSON line per configuration it measured.
    let copper = |wait: &'static str| {
        let spin = wait == "spin";
        (
            "copper-rs",
            if spin {
                "copper-rs 1.3.1, one process"
            } else {
                "copper-rs 1.3.1, one process, sleep"
            },
            "bench/peers/copper_chain/target/release/copper_chain",
            vec!["--rate", &rate_s, "--duration", &duration_s, "--wait", wait],
            if spin { "spin pacing" } else { "sleep pacing" },
        )
    };
    for (name, label, bin, peer_args, note) in [
        copper("spin"),
        copper("sleep"),
        (
            "zenoh",
            "zenoh 1.10, 9 processes, peer mode, loopback TCP",
            "bench/peers/zenoh_chain/target/release/zenoh_chain",
            vec![
                "--stages",
                "9",
                "--rate",
                &rate_s,
                "--duration",
                &duration_s,
            ],
            "serde (postcard)",
        ),
    ] {
        let bin = PathBuf::from(pliant_bench::repo_path(bin));
        if !bin.exists() {
            missing.push(format!("{name} (not built)"));
            continue;
        }
        let peer_args: Vec<String> = peer_args.iter().map(|a| a.to_string()).collect();
        systems.push((
            label.to_string(),
            Box::new(move || {
                let out = std::process::Command::new(&bin)
                    .args(&peer_args)
                    .output()
                    .map_err(|e| format!("{name} chain: {e}"))?;
                Ok(String::from_utf8_lossy(&out.stdout)
                    .lines()
                    .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
                    .map(|mut v| {
                        let system = v["system"].as_str().unwrap_or(label).to_string();
                        // The same peer paced another way is another system of the report.
                        let system = match note {
                            "sleep pacing" => format!("{system}, sleep"),
                            _ => system,
                        };
                        v["note"] = note.into();
                        (system, Figures::of_json(&v))
                    })
                    .collect())
            }),
        ));
    }
}

/// Every system once per round, `rounds` times; per system, its figures of each round.
fn measure_in_rounds(
    systems: &mut [(String, Measure)],
    rounds: usize,
) -> Result<Vec<(String, Vec<Figures>)>, String> {
    // Every system once per round, in the same order (A B C A B C …), so each
    // figure is compared against the others measured moments apart, not minutes.
    let mut results: Vec<(String, Vec<Figures>)> = Vec::new();
    for round in 1..=rounds {
        for (label, measure) in systems.iter_mut() {
            eprintln!("round {round}/{rounds}: {label} …");
            let before = cpu_ticks();
            let figures = measure()?;
            let share = before
                .zip(cpu_ticks())
                .and_then(|(a, b)| MachineShare::between(a, b));
            for (system, mut f) in figures {
                f.machine = share;
                match results.iter_mut().find(|(s, _)| *s == system) {
                    Some((_, v)) => v.push(f),
                    None => results.push((system, vec![f])),
                }
            }
        }
    }
    Ok(results)
}

/// The machine around each round: steal and busy shares beside each system's p50 and p99.9,
/// and how far the p50 follows them across the rounds (what the variance is not, or is).
fn machine_section(results: &[(String, Vec<Figures>)]) -> String {
    let thp = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
        .map(|t| t.trim().to_string())
        .unwrap_or_else(|_| "unknown".into());
    let freq = std::path::Path::new("/sys/devices/system/cpu/cpu0/cpufreq").exists();
    let mut md = format!(
        "\n## The machine around each round\n\nFrom /proc/stat around each measurement: the share of all CPUs' time the hypervisor stole, and the share busy (user, system, interrupts — this run's processes included). Transparent huge pages: `{thp}`; CPU frequency {}.\n\n| system | round | p50 µs | p99.9 µs | steal % | busy % |\n|---|---|---|---|---|---|\n",
        if freq {
            "readable (cpufreq)"
        } else {
            "not exposed to this guest (no cpufreq): not measured"
        }
    );
    let mut summary = String::from(
        "\n| system | r(p50, steal) | r(p50, busy) | steal % (min–max) |\n|---|---|---|---|\n",
    );
    for (system, v) in results {
        for (k, f) in v.iter().enumerate() {
            if let Some(m) = f.machine {
                md.push_str(&format!(
                    "| {system} | {} | {:.2} | {:.2} | {:.2} | {:.1} |\n",
                    k + 1,
                    f.p50,
                    f.p999,
                    m.steal_pct,
                    m.busy_pct
                ));
            }
        }
        let with: Vec<(f64, MachineShare)> = v
            .iter()
            .filter_map(|f| f.machine.map(|m| (f.p50, m)))
            .collect();
        if with.len() >= 3 {
            let p50: Vec<f64> = with.iter().map(|(p, _)| *p).collect();
            let steal: Vec<f64> = with.iter().map(|(_, m)| m.steal_pct).collect();
            let busy: Vec<f64> = with.iter().map(|(_, m)| m.busy_pct).collect();
            summary.push_str(&format!(
                "| {system} | {:.2} | {:.2} | {:.2}–{:.2} |\n",
                correlation(&p50, &steal),
                correlation(&p50, &busy),
                steal.iter().copied().fold(f64::INFINITY, f64::min),
                steal.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ));
        }
    }
    md + &summary
}

/// The median over the rounds of one figure.
fn med(v: &[Figures], get: fn(&Figures) -> f64) -> f64 {
    median(&mut v.iter().map(get).collect::<Vec<_>>())
}

/// One table of systems measuring the same workload, each with its ratio to the first (pliant
/// spinning); their JSON records appended to `json`.
fn table(results: &[&(String, Vec<Figures>)], json: &mut Vec<serde_json::Value>) -> String {
    let spread = |v: &[Figures], get: fn(&Figures) -> f64| {
        let xs: Vec<f64> = v.iter().map(get).collect();
        (
            xs.iter().copied().fold(f64::INFINITY, f64::min),
            xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    };
    let base = med(&results[0].1, |f| f.p50).max(1e-3);
    let mut md = format!(
        "| system | mean µs | p50 µs | p50 spread | p90 µs | p99 µs | p99.9 µs | p99.9 spread | max µs | p50 ÷ {} | notes |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
        results[0].0
    );
    for (system, v) in results.iter().map(|r| (&r.0, &r.1)) {
        let (p50_lo, p50_hi) = spread(v, |f| f.p50);
        let (p999_lo, p999_hi) = spread(v, |f| f.p999);
        let p50 = med(v, |f| f.p50);
        let note = v.last().map(|f| f.note.clone()).unwrap_or_default();
        md.push_str(&format!(
            "| {system} | {:.2} | {p50:.2} | {p50_lo:.2}–{p50_hi:.2} | {:.2} | {:.2} | {:.2} | {p999_lo:.2}–{p999_hi:.2} | {:.2} | {:.1}× | {note} |\n",
            med(v, |f| f.mean),
            med(v, |f| f.p90),
            med(v, |f| f.p99),
            med(v, |f| f.p999),
            med(v, |f| f.max),
            p50 / base
        ));
        json.push(serde_json::json!({
            "system": system, "rounds": v.len(), "mean_us": med(v, |f| f.mean),
            "p50_us": p50, "p90_us": med(v, |f| f.p90), "p99_us": med(v, |f| f.p99),
            "p999_us": med(v, |f| f.p999), "max_us": med(v, |f| f.max),
            "p50_spread_us": [p50_lo, p50_hi], "p999_spread_us": [p999_lo, p999_hi],
            "ratio_p50": p50 / base, "note": note,
            "per_round": v.iter().map(|f| serde_json::json!({"mean_us": f.mean, "p50_us": f.p50, "p99_us": f.p99, "p999_us": f.p999, "steal_pct": f.machine.map(|m| m.steal_pct), "busy_pct": f.machine.map(|m| m.busy_pct)})).collect::<Vec<_>>(),
        }));
    }
    md
}

/// report.md and report.json in `out`: per system the medians over the rounds with their
/// spread, its ratio to pliant's spin p50, and the machine's floor measured right after.
fn report(
    results: &[(String, Vec<Figures>)],
    missing: &[String],
    rate: f64,
    duration: f64,
    rounds: usize,
    out: &str,
) -> Result<(), String> {
    // The machine's own limits, right after the rounds, so each ratio has its floor beside it.
    eprintln!("the machine's floor: a futex ping-pong on one CPU, a cache line between two …");
    let floor = pliant_runtime::floor::measure()?;
    let is_thesis = |system: &str| system.contains("thesis loop");
    let (trivial, thesis): (Vec<_>, Vec<_>) =
        results.iter().partition(|(system, _)| !is_thesis(system));
    let mut md = format!(
        "# pliant and peers\n\n- machine: {}\n- commit: {}\n- rate {rate} Hz; {rounds} rounds of {duration} s per system, the systems alternating within each round; each figure is the median over the rounds, with the spread (lowest–highest round) for p50 and p99.9\n",
        latency::machine(),
        latency::commit()
    );
    let mut json: Vec<serde_json::Value> = Vec::new();
    if !trivial.is_empty() {
        md.push_str("\n## A chain of 9 trivial stages, 64-byte messages (source → sink)\n\n");
        md.push_str(&table(&trivial, &mut json));
    }
    if !thesis.is_empty() {
        md.push_str("\n## The thesis loop: pipeline.ron's ten stages, the same plugin libraries in both (sensor → drive)\n\n");
        md.push_str(&table(&thesis, &mut json));
    }
    if !missing.is_empty() {
        md.push_str(&format!(
            "\nNot measured: {} (`bench/peers/run.sh` builds everything the comparison runs).\n",
            missing.join(", ")
        ));
    }
    md.push_str(&machine_section(results));
    md.push_str(&pliant_runtime::floor::markdown(&floor));
    std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
    std::fs::write(format!("{out}/report.md"), &md).map_err(|e| e.to_string())?;
    let json = serde_json::json!({
        "machine": latency::machine(), "commit": latency::commit(),
        "rate_hz": rate, "duration_s": duration, "rounds": rounds, "systems": json,
        "floor": floor.iter().map(|h| h.summary()).collect::<Vec<_>>(),
    });
    std::fs::write(
        format!("{out}/report.json"),
        serde_json::to_string_pretty(&json).expect("json"),
    )
    .map_err(|e| e.to_string())?;
    println!("{md}");
    Ok(())
}
