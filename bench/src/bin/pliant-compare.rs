//! `pliant-compare`: pliant and its peers on the same chain of 9 trivial stages passing a
//! 64-byte message, at the same rate, in one run; a markdown and JSON report with each peer as
//! a ratio to pliant.
//!
//! `cargo build --release && cargo run --release -p pliant-bench --bin pliant-compare`
//! (options: `--rate 1000 --duration 10 --out bench/results/peers`).
//!
//! Peers measured: the chain over Unix domain sockets with serde (postcard), one process per
//! stage; copper-rs (bench/peers/copper_chain) in one process and zenoh
//! (bench/peers/zenoh_chain) with one process per stage, each its own workspace, when built.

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
    /// Seconds per measurement.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Report folder.
    #[arg(long, default_value = "bench/results/peers")]
    out: String,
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

fn main() -> Result<(), String> {
    let args = <Args as clap::Parser>::parse();
    if let Some(k) = args.relay {
        let dir = args.dir.ok_or("--relay needs --dir")?;
        return pliant_bench::uds::relay(&dir, k).map_err(|e| e.to_string());
    }
    let (rate, duration, out) = (args.rate, args.duration, args.out);
    let chain = pliant_bench::repo_path("bench/chain9.ron");

    let prefix = format!("pliant_compare_{}_", std::process::id());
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
                prefix: prefix.clone(),
                vars: Vec::new(),
                recorder: false,
            },
        )?;
        rows.push((
            label.to_string(),
            r.e2e_ns,
            format!("{} overruns", r.overruns),
        ));
    }
    pliant_runtime::transport::remove_files_with_prefix(&prefix);
    // pliant with one process per stage, as `pliant bench` runs it (default placement).
    let mut pliant_multi = Err("needs target/release/pliant");
    let pliant_bin = PathBuf::from(pliant_bench::repo_path("target/release/pliant"));
    if pliant_bin.exists() {
        eprintln!("measuring pliant, 9 processes …");
        let dir = std::env::temp_dir().join(format!("pliant-compare-{}", std::process::id()));
        let status = std::process::Command::new(&pliant_bin)
            .args([
                "bench",
                &pliant_bench::repo_path("bench/chain9_per_stage.ron"),
                "--rate",
                &rate.to_string(),
                "--duration",
                &duration.to_string(),
                "--wait",
                "sleep",
                "--out",
                &dir.to_string_lossy(),
            ])
            .stdout(std::process::Stdio::null())
            .status()
            .map_err(|e| format!("pliant bench: {e}"))?;
        if status.success() {
            let text =
                std::fs::read_to_string(dir.join("report.json")).map_err(|e| e.to_string())?;
            let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
            let run = &v["runs"][0];
            let e = &run["e2e_us"];
            pliant_multi = Ok(serde_json::json!({
                "system": "pliant, 9 processes, blocking (one CPU)",
                "p50_us": e["p50"], "p90_us": e["p90"], "p99_us": e["p99"], "p999_us": e["p999"], "max_us": e["max"],
                "note": format!("{} deadline misses", run["deadline_misses"]),
            }));
        } else {
            pliant_multi = Err("`pliant bench bench/chain9_per_stage.ron` failed");
        }
        std::fs::remove_dir_all(&dir).ok();
    }
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    for (label, cpu) in [
        ("UDS + serde (postcard), 9 processes, blocking", None),
        (
            "UDS + serde (postcard), 9 processes, blocking (one CPU)",
            pliant_runtime::os::last_allowed_cpu(),
        ),
    ] {
        eprintln!("measuring {label} …");
        let uds = pliant_bench::uds::run_chain(&exe, 9, rate, duration, cpu)
            .map_err(|e| format!("UDS chain: {e}"))?;
        rows.push((label.into(), uds, String::new()));
    }
    // copper-rs and zenoh live in their own crates (their own workspaces): built by
    // bench/peers/run.sh. Each prints one JSON line per configuration it measured.
    let rate_s = rate.to_string();
    let duration_s = duration.to_string();
    let mut peers: Vec<serde_json::Value> = Vec::new();
    let mut missing: Vec<String> = Vec::new();
    match pliant_multi {
        Ok(row) => peers.push(row),
        Err(why) => missing.push(format!("pliant in 9 processes ({why})")),
    }
    for (name, label, bin, peer_args, note) in [
        (
            "copper-rs",
            "copper-rs 1.3.1, one process",
            "bench/peers/copper_chain/target/release/copper_chain",
            vec![
                "--rate",
                &rate_s,
                "--duration",
                &duration_s,
                "--wait",
                "spin",
            ],
            "spin pacing",
        ),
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
        eprintln!("measuring {label} …");
        let out = std::process::Command::new(&bin)
            .args(&peer_args)
            .output()
            .map_err(|e| format!("{name} chain: {e}"))?;
        for line in String::from_utf8_lossy(&out.stdout).lines() {
            if let Ok(mut v) = serde_json::from_str::<serde_json::Value>(line) {
                if v.get("system").is_none() {
                    v["system"] = label.into();
                }
                v["note"] = note.into();
                peers.push(v);
            }
        }
    }

    let base = q(&rows[0].1, 0.5).max(1e-3);
    let mut md = format!(
        "# pliant and peers: a chain of 9 trivial stages, 64-byte messages\n\n- machine: {}\n- commit: {}\n- rate {rate} Hz, {duration} s each, measured one after the other in one run; source → sink latency\n\n| system | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | p50 ÷ pliant (spin) | notes |\n|---|---|---|---|---|---|---|---|\n",
        latency::machine(),
        latency::commit()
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
    for z in &peers {
        let f = |k: &str| z[k].as_f64().unwrap_or(f64::NAN);
        let mut note = z["note"].as_str().unwrap_or("").to_string();
        if let Some(c) = z["cycle_mean_us"].as_f64() {
            note.push_str(&format!(
                "; cycle mean {c:.2} µs, max {:.0} µs",
                f("cycle_max_us")
            ));
        }
        md.push_str(&format!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1}× | {note} |\n",
            z["system"].as_str().unwrap_or("?"),
            f("p50_us"),
            f("p90_us"),
            f("p99_us"),
            f("p999_us"),
            f("max_us"),
            f("p50_us") / base
        ));
    }
    if !missing.is_empty() {
        md.push_str(&format!(
            "\nNot measured: {} (`bench/peers/run.sh` builds everything the comparison runs).\n",
            missing.join(", ")
        ));
    }
    md.push_str("\npliant runs in one process here; its multi-process figures are in bench/results/chain9-per-stage and chain9-two-processes.\n");
    std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
    std::fs::write(format!("{out}/report.md"), &md).map_err(|e| e.to_string())?;
    let mut json: Vec<serde_json::Value> = rows
        .iter()
        .map(|(label, h, note)| serde_json::json!({"system": label, "p50_us": q(h, 0.5), "p90_us": q(h, 0.9), "p99_us": q(h, 0.99), "p999_us": q(h, 0.999), "max_us": h.max() as f64 / 1e3, "ratio_p50": q(h, 0.5) / base, "note": note}))
        .collect();
    for mut p in peers {
        p["ratio_p50"] = (p["p50_us"].as_f64().unwrap_or(f64::NAN) / base).into();
        json.push(p);
    }
    let json = serde_json::json!({
        "machine": latency::machine(), "commit": latency::commit(),
        "rate_hz": rate, "duration_s": duration, "systems": json,
    });
    std::fs::write(
        format!("{out}/report.json"),
        serde_json::to_string_pretty(&json).expect("json"),
    )
    .map_err(|e| e.to_string())?;
    println!("{md}");
    Ok(())
}
