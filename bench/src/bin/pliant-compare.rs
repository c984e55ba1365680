//! `pliant-compare`: pliant and its peers on the same chain of 9 trivial stages passing a
//! 64-byte message, at the same rate, in one run; a markdown and JSON report with each peer as
//! a ratio to pliant.
//!
//! `cargo build --release && cargo run --release -p pliant-bench --bin pliant-compare`
//! (options: `--rate 1000 --duration 10 --out bench/results/peers`).
//!
//! Peers measured: the chain over Unix domain sockets with serde (postcard), one process per
//! stage; zenoh (bench/peers/zenoh_chain, its own workspace) when built. Not yet: copper-rs.

use std::path::PathBuf;

use hdrhistogram::Histogram;
use pliant_runtime::config::WaitStrategy;
use pliant_runtime::latency::{self, LatencyOptions};

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn q(h: &Histogram<u64>, x: f64) -> f64 {
    h.value_at_quantile(x) as f64 / 1e3
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--relay") {
        let k: usize = args[i + 1].parse().map_err(|_| "--relay takes a number")?;
        let dir = PathBuf::from(
            &args[args
                .iter()
                .position(|a| a == "--dir")
                .ok_or("--dir missing")?
                + 1],
        );
        return pliant_bench::uds::relay(&dir, k).map_err(|e| e.to_string());
    }
    let rate: f64 = arg(&args, "--rate", 1000.0);
    let duration: f64 = arg(&args, "--duration", 10.0);
    let out: String = arg(&args, "--out", "bench/results/peers".to_string());
    let chain = pliant_bench::repo_path("bench/chain9.ron");

    let mut rows: Vec<(String, Histogram<u64>, String)> = Vec::new();
    for (label, wait) in [
        ("pliant, one process, spin", WaitStrategy::Spin),
        ("pliant, one process, sleep", WaitStrategy::Sleep),
    ] {
        eprintln!("measuring {label} …");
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
                prefix: format!("pliant_compare_{}_", std::process::id()),
                vars: Vec::new(),
            },
        )?;
        rows.push((
            label.to_string(),
            r.e2e_ns,
            format!("{} overruns", r.overruns),
        ));
    }
    pliant_runtime::transport::remove_files_with_prefix(&format!(
        "pliant_compare_{}_",
        std::process::id()
    ));
    eprintln!("measuring UDS + serde, 9 processes …");
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let uds = pliant_bench::uds::run_chain(&exe, 9, rate, duration)
        .map_err(|e| format!("UDS chain: {e}"))?;
    rows.push((
        "UDS + serde (postcard), 9 processes, blocking".into(),
        uds,
        String::new(),
    ));
    // zenoh lives in its own crate (its own workspace): built by bench/peers/run.sh.
    let zenoh_bin = PathBuf::from(pliant_bench::repo_path(
        "bench/peers/zenoh_chain/target/release/zenoh_chain",
    ));
    let mut zenoh_row = None;
    if zenoh_bin.exists() {
        eprintln!("measuring zenoh, 9 processes, loopback TCP …");
        let out = std::process::Command::new(&zenoh_bin)
            .args([
                "--stages",
                "9",
                "--rate",
                &rate.to_string(),
                "--duration",
                &duration.to_string(),
            ])
            .output()
            .map_err(|e| format!("zenoh chain: {e}"))?;
        let line = String::from_utf8_lossy(&out.stdout)
            .lines()
            .last()
            .unwrap_or("")
            .to_string();
        zenoh_row = serde_json::from_str::<serde_json::Value>(&line).ok();
    }

    let base = q(&rows[0].1, 0.5).max(1e-3);
    let mut md = format!(
        "# pliant and peers: a chain of 9 trivial stages, 64-byte messages\n\nrate {rate} Hz, {duration} s each, measured one after the other in one run; source → sink latency.\n\n| system | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | p50 ÷ pliant (spin) | notes |\n|---|---|---|---|---|---|---|---|\n"
    );
    for (label, h, note) in &rows {
        md.push_str(&format!(
            "| {label} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1}× | {note} |\n",
            q(h, 0.5),
            q(h, 0.9),
            q(h, 0.99),
            q(h, 0.999),
            h.max() as f64 / 1e3,
            q(h, 0.5) / base
        ));
    }
    match &zenoh_row {
        Some(z) => {
            let f = |k: &str| z[k].as_f64().unwrap_or(f64::NAN);
            md.push_str(&format!(
                "| zenoh 1.10, 9 processes, peer mode, loopback TCP | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1}× | serde (postcard) |\n",
                f("p50_us"), f("p90_us"), f("p99_us"), f("p999_us"), f("max_us"), f("p50_us") / base
            ));
        }
        None => md.push_str("\nzenoh: not built (run `bench/peers/run.sh`, which builds bench/peers/zenoh_chain).\n"),
    }
    md.push_str("\nNot measured yet: copper-rs. pliant runs in one process here; its multi-process figures are in bench/results/chain9-per-stage and chain9-two-processes.\n");
    std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
    std::fs::write(format!("{out}/report.md"), &md).map_err(|e| e.to_string())?;
    let json: Vec<serde_json::Value> = rows
        .iter()
        .map(|(label, h, note)| serde_json::json!({"system": label, "p50_us": q(h, 0.5), "p90_us": q(h, 0.9), "p99_us": q(h, 0.99), "p999_us": q(h, 0.999), "max_us": h.max() as f64 / 1e3, "ratio_p50": q(h, 0.5) / base, "note": note}))
        .collect();
    std::fs::write(
        format!("{out}/report.json"),
        serde_json::to_string_pretty(&json).expect("json"),
    )
    .map_err(|e| e.to_string())?;
    println!("{md}");
    Ok(())
}
