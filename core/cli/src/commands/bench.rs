//! `pliant bench`: the end-to-end latency harness and its reports.

use std::path::Path;
use std::time::Duration;

use pliant_runtime::config::WaitStrategy;
use pliant_runtime::latency::{self, LatencyOptions, LatencyResult};
use plotters::prelude::*;

/// Parses `sleep`, `spin` or `sleep-then-spin:US`.
pub fn parse_wait(s: &str) -> Result<WaitStrategy, String> {
    match s {
        "sleep" => Ok(WaitStrategy::Sleep),
        "spin" => Ok(WaitStrategy::Spin),
        _ => s
            .strip_prefix("sleep-then-spin:")
            .and_then(|us| us.parse().ok())
            .map(WaitStrategy::SleepThenSpin)
            .ok_or_else(|| {
                format!(
                    "`{s}` is not a wait strategy; write sleep, spin or sleep-then-spin:200 (µs)"
                )
            }),
    }
}

fn wait_label(w: WaitStrategy) -> String {
    match w {
        WaitStrategy::Sleep => "sleep".into(),
        WaitStrategy::Spin => "spin".into(),
        WaitStrategy::SleepThenSpin(us) => format!("sleep-then-spin:{us}"),
    }
}

/// `pliant bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    #[command(flatten)]
    pub pipeline: crate::args::PipelineArg,
    /// Tick rate [Hz].
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Stage where latency starts (default: the first).
    #[arg(long)]
    pub from: Option<String>,
    /// Stage where latency ends (default: the last).
    #[arg(long)]
    pub to: Option<String>,
    /// Wait strategies to compare, e.g. `--wait sleep --wait sleep-then-spin:200 --wait spin`
    /// (default: the file's).
    #[arg(long = "wait", value_parser = parse_wait)]
    pub waits: Vec<WaitStrategy>,
    /// Pin the scheduler to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Time every stage too (per-stage table; adds two clock reads per stage to the loop).
    #[arg(long)]
    pub stage_timing: bool,
    /// Also search the highest rate (1 k … 64 kHz) that runs without overruns.
    #[arg(long)]
    pub search: bool,
    /// Seconds per rate in the search.
    #[arg(long, default_value_t = 3.0)]
    pub search_seconds: f64,
    /// Also run a bare loop (no stages) with the same rate, wait and pinning: what the
    /// machine alone does to the schedule, so overruns can be told from the pipeline's own.
    #[arg(long)]
    pub baseline: bool,
    /// Also measure the machine's floor for a hop between processes: a bare futex
    /// ping-pong between two processes pinned to one CPU, reported beside the figures.
    #[arg(long)]
    pub floor: bool,
    /// Measure each wait strategy twice: alone, and with another process reading every
    /// frame (`pliant echo` of the last stage's output), to show what an observer costs.
    #[arg(long)]
    pub observer: bool,
    /// Measure each wait strategy twice: alone, and with `pliant record` attached (every
    /// port to MCAP from another process); the report gives both and what the recorder
    /// wrote and missed.
    #[arg(long)]
    pub recorder: bool,
    /// Report folder.
    #[arg(long, default_value = "bench/results/latest")]
    pub out: String,
    #[command(flatten)]
    pub vars: crate::args::RunVars,
}

/// `pliant bench`: the arguments resolved (the run folder claimed, the file's wait strategy
/// where none is given), then measured.
pub fn run(a: &BenchArgs) -> Result<crate::error::Done, crate::error::CliError> {
    let file = a.pipeline.file.clone();
    let mut vars = a.vars.pairs();
    crate::run_folder::claim(&file, &mut vars);
    let waits = if a.waits.is_empty() {
        vec![
            pliant_runtime::config::PipelineFile::load(&file)?
                .config
                .wait,
        ]
    } else {
        a.waits.clone()
    };
    let options = LatencyOptions {
        rate_hz: a.rate,
        duration_s: a.duration,
        from: a.from.clone(),
        to: a.to.clone(),
        wait: None,
        cpu: a.cpu,
        stage_timing: a.stage_timing,
        prefix: pliant_runtime::transport::prefix_from_env(),
        vars,
        recorder: false,
    };
    measure(&BenchPlan {
        file,
        options,
        waits,
        search: a.search,
        search_seconds: a.search_seconds,
        baseline: a.baseline,
        floor: a.floor,
        observer: a.observer,
        recorder: a.recorder,
        out: a.out.clone(),
    })
    .map(crate::error::Done::Said)
}

/// What to run: [`BenchArgs`] resolved.
pub struct BenchPlan {
    /// Pipeline file.
    pub file: String,
    /// Base options (rate, duration, stages, prefix, vars).
    pub options: LatencyOptions,
    /// Wait strategies to compare (one run each).
    pub waits: Vec<WaitStrategy>,
    /// Search for the highest overrun-free rate.
    pub search: bool,
    /// Seconds per search trial.
    pub search_seconds: f64,
    /// Also run a bare loop per wait strategy (the machine's own lateness and overruns).
    pub baseline: bool,
    /// Measure each wait strategy again with an observer process reading every frame.
    pub observer: bool,
    /// Measure each wait strategy again with `pliant record` attached.
    pub recorder: bool,
    /// Measure the machine's floor for a hop (a futex ping-pong between two processes).
    pub floor: bool,
    /// Report folder.
    pub out: String,
}

pub use pliant_runtime::latency::cpu_time_s;

/// Writes one group's measurements (a benchmark child): `GROUP.json`, `GROUP.wake.hdr` and,
/// with a latency probe, `GROUP.latency.hdr`.
pub fn write_group_report(
    dir: &str,
    group: &str,
    summary: &pliant_runtime::scheduler::Summary,
    cpu_s: f64,
) -> Result<(), String> {
    use hdrhistogram::serialization::{Serializer, V2Serializer};
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let write_hist = |name: &str, h: &hdrhistogram::Histogram<u64>| -> Result<(), String> {
        let mut bytes = Vec::new();
        V2Serializer::new()
            .serialize(h, &mut bytes)
            .map_err(|e| format!("{e:?}"))?;
        std::fs::write(Path::new(dir).join(name), bytes).map_err(|e| e.to_string())
    };
    if let Some(h) = &summary.latency_ns {
        write_hist(&format!("{group}.latency.hdr"), h)?;
    }
    write_hist(&format!("{group}.wake.hdr"), &summary.wake_late_ns)?;
    let json = serde_json::json!({
        "group": group, "ticks": summary.ticks, "overruns": summary.overruns, "wall_s": summary.wall_s, "cpu_s": cpu_s,
        "deadline_misses": summary.links.iter().map(|l| l.deadline_misses).sum::<u64>(),
        "resident_kib": pliant_runtime::os::resident_kib(),
        "stages": summary.stages.iter().map(|s| serde_json::json!({
            "name": s.name, "plugin": s.plugin, "steps": s.steps, "errors": s.errors,
            "mean_ns": s.mean_ns, "p99_ns": s.p99_ns, "max_ns": s.max_ns,
        })).collect::<Vec<_>>(),
    });
    std::fs::write(
        Path::new(dir).join(format!("{group}.json")),
        json.to_string(),
    )
    .map_err(|e| e.to_string())
}

fn read_hist(path: &Path) -> Option<hdrhistogram::Histogram<u64>> {
    let bytes = std::fs::read(path).ok()?;
    hdrhistogram::serialization::Deserializer::new()
        .deserialize(&mut bytes.as_slice())
        .ok()
}

/// Measures a multi-process pipeline: starts its groups as `pliant run` does, each with the
/// rate, wait strategy and latency probe of this run, and gathers their reports.
fn measure_multi(
    file: &str,
    pplan: &pliant_runtime::graph::Plan,
    options: &LatencyOptions,
    wait: WaitStrategy,
) -> Result<LatencyResult, String> {
    let to = options
        .to
        .clone()
        .unwrap_or_else(|| pplan.stages.last().expect("stages").name.clone());
    let to_group = pplan
        .stages
        .iter()
        .find(|s| s.name == to)
        .map(|s| pplan.groups[s.group].name.clone())
        .ok_or_else(|| format!("no stage `{to}` in {file}"))?;
    static RUN: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let dir = std::env::temp_dir().join(format!(
        "pliant-bench-{}-{}",
        std::process::id(),
        RUN.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    ));
    let groups = crate::children::RunProcess {
        file: file.to_string(),
        vars: crate::args::RunVars::from_pairs(&options.vars),
        ticks: Some(options.ticks()),
        quiet: true,
        watch: false,
        flags: crate::children::GroupFlags {
            group: None,
            with_recorder: false,
            bench: crate::children::BenchFlags {
                latency_to: Some(to.clone()),
                report_dir: Some(dir.to_string_lossy().into_owned()),
                rate_override: Some(options.rate_hz),
                wait_override: Some(wait_label(wait)),
            },
        },
    };
    // Its own outcome is in the groups' reports, read below.
    let _ = crate::supervisor::supervise(pplan, &groups);
    let (mut overruns, mut misses, mut cpu_s, mut wall_s, mut ticks_run) = (0, 0, 0.0, 0.0_f64, 0);
    let mut resident_kib = Vec::new();
    // Every group times its stages: their rows, in the plan's order.
    let mut stages: Vec<pliant_runtime::stats::StageStats> = Vec::new();
    let mut wake =
        hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
    let groups: Vec<&str> = pplan
        .groups
        .iter()
        .filter(|g| !g.stages.is_empty())
        .map(|g| g.name.as_str())
        .collect();
    for g in &groups {
        let text = std::fs::read_to_string(dir.join(format!("{g}.json")))
            .map_err(|e| format!("group `{g}` wrote no report ({e}); did it fail?"))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| e.to_string())?;
        overruns += v["overruns"].as_u64().unwrap_or(0);
        misses += v["deadline_misses"].as_u64().unwrap_or(0);
        cpu_s += v["cpu_s"].as_f64().unwrap_or(0.0);
        resident_kib.push(v["resident_kib"].as_u64().unwrap_or(0));
        wall_s = wall_s.max(v["wall_s"].as_f64().unwrap_or(0.0));
        if *g == to_group {
            ticks_run = v["ticks"].as_u64().unwrap_or(0);
        }
        for st in v["stages"].as_array().into_iter().flatten() {
            stages.push(pliant_runtime::stats::StageStats {
                name: st["name"].as_str().unwrap_or("").to_string(),
                plugin: st["plugin"].as_str().unwrap_or("").to_string(),
                steps: st["steps"].as_u64().unwrap_or(0),
                errors: st["errors"].as_u64().unwrap_or(0),
                panicked_at: None,
                mean_ns: st["mean_ns"].as_f64().unwrap_or(0.0),
                p99_ns: st["p99_ns"].as_u64().unwrap_or(0),
                max_ns: st["max_ns"].as_u64().unwrap_or(0),
                until_tick: None,
                earlier: Vec::new(),
            });
        }
        if let Some(h) = read_hist(&dir.join(format!("{g}.wake.hdr"))) {
            let _ = wake.add(&h);
        }
    }
    let e2e = read_hist(&dir.join(format!("{to_group}.latency.hdr")))
        .ok_or("the measured group wrote no latency")?;
    std::fs::remove_dir_all(&dir).ok();
    Ok(LatencyResult {
        pipeline: pplan.file.config.name.clone(),
        rate_hz: options.rate_hz,
        wait,
        placement: pplan.placement_summary(Some(wait), pliant_runtime::os::last_allowed_cpu()),
        from: "tick origin".into(),
        to,
        ticks: ticks_run,
        overruns,
        e2e_ns: e2e,
        tick_ns: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("bounds"),
        wake_late_ns: wake,
        cpu_s,
        wall_s,
        stages: {
            let order = |name: &str| pplan.stages.iter().position(|s| s.name == name);
            stages.sort_by_key(|s| order(&s.name));
            stages
        },
        stage_timing: true,
        processes: groups.len(),
        deadline_misses: misses,
        resident_kib,
    })
}

/// Runs the plan, prints the table and writes report.md, report.json and latency.svg.
fn measure(plan: &BenchPlan) -> Result<String, crate::error::CliError> {
    let mut file = pliant_runtime::config::PipelineFile::load(&plan.file)?;
    for (k, v) in &plan.options.vars {
        file.set_var(k, v);
    }
    let pplan = pliant_runtime::graph::Plan::build(
        file,
        &pliant_runtime::plugin::PluginSearch::from_env(),
    )?;
    let (results, recordings) = measure_each_wait(plan, &pplan)?;
    let measured = Measured {
        results,
        recordings,
        baselines: measure_baselines(plan),
        search: search_rates(plan)?,
        floor: if plan.floor {
            eprintln!(
                "measuring the machine's floor: a futex ping-pong between two processes on one CPU, a cache line handed between two CPUs…"
            );
            Some(pliant_runtime::floor::measure()?)
        } else {
            None
        },
    };
    Ok(write_reports(plan, &measured)?)
}

/// `--search`: the highest rate without overruns, and each rate's measurement.
type RateSearch = (Option<f64>, Vec<LatencyResult>);

/// Everything one `pliant bench` measured, for its reports.
struct Measured {
    results: Vec<LatencyResult>,
    /// What the recorder wrote and missed, per measurement with one.
    recordings: Vec<(String, String)>,
    /// The bare loop per wait strategy: (wait, ticks, its schedule).
    baselines: Vec<(WaitStrategy, u64, pliant_runtime::scheduler::Pacer)>,
    search: Option<RateSearch>,
    floor: Option<Vec<pliant_runtime::floor::Hop>>,
}

/// The pipeline once per wait strategy, and again with an observer or a recorder if asked.
fn measure_each_wait(
    plan: &BenchPlan,
    pplan: &pliant_runtime::graph::Plan,
) -> Result<(Vec<LatencyResult>, Vec<(String, String)>), String> {
    let mut results = Vec::new();
    let mut recordings: Vec<(String, String)> = Vec::new();
    for &w in &plan.waits {
        eprintln!(
            "measuring {} at {} Hz for {} s, wait {}…",
            plan.file,
            plan.options.rate_hz,
            plan.options.duration_s,
            wait_label(w)
        );
        // `recorder`: the loop waits for a recorder before its first tick (one process).
        let measure_with = |recorder: bool| {
            if pplan.is_multi_process() {
                measure_multi(&plan.file, pplan, &plan.options, w)
            } else {
                latency::measure(
                    &plan.file,
                    &LatencyOptions {
                        wait: Some(w),
                        recorder,
                        ..plan.options.clone()
                    },
                )
            }
        };
        let measure = || measure_with(false);
        results.push(measure()?);
        if plan.observer {
            let port = observed_port(pplan, plan.options.to.as_deref());
            eprintln!(
                "… again, with `pliant echo {port}` reading every frame from another process"
            );
            let mut r = with_observer(&port, &plan.options.prefix, measure)?;
            r.pipeline = format!("{} + observer", r.pipeline);
            results.push(r);
        }
        if plan.recorder {
            std::fs::create_dir_all(&plan.out)
                .map_err(|e| format!("cannot create {}: {e}", plan.out))?;
            let out = Path::new(&plan.out)
                .join(format!("recorder-{}.mcap", wait_label(w)))
                .display()
                .to_string();
            eprintln!("… again, with `pliant record` writing every port to {out}");
            let (r, said) =
                with_recorder(&out, &pplan.file.config.name, &plan.options.prefix, || {
                    measure_with(true)
                })?;
            let mut r = r?;
            r.pipeline = format!("{} + recorder", r.pipeline);
            recordings.push((format!("{} (wait {})", r.pipeline, wait_label(w)), said));
            results.push(r);
        }
    }
    Ok((results, recordings))
}

/// The machine alone (`--baseline`): a loop with no stages, same rate, wait and pinning.
fn measure_baselines(
    plan: &BenchPlan,
) -> Vec<(WaitStrategy, u64, pliant_runtime::scheduler::Pacer)> {
    let mut baselines = Vec::new();
    if plan.baseline {
        for &w in &plan.waits {
            eprintln!(
                "measuring a bare loop (no stages) at {} Hz for {} s, wait {}…",
                plan.options.rate_hz,
                plan.options.duration_s,
                wait_label(w)
            );
            let ticks = plan.options.ticks();
            let (pacer, warnings) = pliant_runtime::scheduler::bare_loop(
                plan.options.period(),
                ticks,
                w,
                plan.options.cpu,
            );
            for warning in warnings {
                eprintln!("{warning}");
            }
            baselines.push((w, ticks, pacer));
        }
    }
    baselines
}

/// The highest rate without overruns (`--search`), with the last wait strategy.
fn search_rates(plan: &BenchPlan) -> Result<Option<RateSearch>, String> {
    let mut search = None;
    if plan.search {
        let rates = [1000.0, 2000.0, 4000.0, 8000.0, 16000.0, 32000.0, 64000.0];
        let w = *plan.waits.last().expect("one wait strategy");
        eprintln!(
            "searching the highest rate without overruns ({} s per rate, wait {})…",
            plan.search_seconds,
            wait_label(w)
        );
        search = Some(latency::search_rate(
            &plan.file,
            &LatencyOptions {
                wait: Some(w),
                ..plan.options.clone()
            },
            &rates,
            plan.search_seconds,
        )?);
    }
    Ok(search)
}

/// report.md, report.json and latency.svg in the plan's folder; the Markdown.
fn write_reports(plan: &BenchPlan, m: &Measured) -> Result<String, String> {
    std::fs::create_dir_all(&plan.out).map_err(|e| format!("cannot create {}: {e}", plan.out))?;
    let mut md = markdown(plan, &m.results, m.search.as_ref());
    if let Some(hops) = &m.floor {
        md.push_str(&pliant_runtime::floor::markdown(hops));
    }
    if !m.recordings.is_empty() {
        md.push_str("\n## The recorder\n\n");
        for (run, said) in &m.recordings {
            md.push_str(&format!("- {run}: {said}\n"));
        }
    }
    if !m.baselines.is_empty() {
        md.push_str(&baseline_markdown(&m.baselines));
    }
    std::fs::write(Path::new(&plan.out).join("report.md"), &md).map_err(|e| e.to_string())?;
    let mut json = json(plan, &m.results, m.search.as_ref());
    json["baseline"] = m.baselines
        .iter()
        .map(|(w, ticks, p)| {
            let us = |q: f64| p.wake_late_ns.value_at_quantile(q) as f64 / 1e3;
            serde_json::json!({"wait": wait_label(*w), "ticks": ticks, "overruns": p.overruns,
                "wake_late_us": {"p50": us(0.5), "p99": us(0.99), "p999": us(0.999), "max": p.wake_late_ns.max() as f64 / 1e3}})
        })
        .collect::<Vec<_>>()
        .into();
    json["floor"] = m
        .floor
        .as_ref()
        .map(|hops| {
            serde_json::to_value(hops.iter().map(|h| h.summary()).collect::<Vec<_>>())
                .expect("serialisable")
        })
        .unwrap_or(serde_json::Value::Null);
    json["recorder"] = m
        .recordings
        .iter()
        .map(|(run, said)| serde_json::json!({"run": run, "recorder": said}))
        .collect::<Vec<_>>()
        .into();
    let json = serde_json::to_string_pretty(&json).expect("serialisable");
    std::fs::write(Path::new(&plan.out).join("report.json"), json).map_err(|e| e.to_string())?;
    plot(
        &Path::new(&plan.out).join("latency.svg").to_string_lossy(),
        &m.results,
    )
    .map_err(|e| format!("cannot draw the plot: {e}"))?;
    Ok(md)
}

/// Runs `measure` while another process (`pliant echo PORT`) reads every frame, then stops
/// that process and reclaims its port.
fn with_observer<T>(
    port: &str,
    prefix: &str,
    measure: impl FnOnce() -> Result<T, String>,
) -> Result<T, String> {
    let observer = crate::children::ObserverProcess {
        port: port.to_string(),
        timeout: Duration::from_secs(10),
    };
    let mut echo = crate::children::command(&observer.args())?
        .env("PLIANT_IPC_PREFIX", prefix)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot start the observer: {e}"))?;
    let r = measure();
    crate::supervisor::signal(&echo, libc::SIGTERM);
    crate::supervisor::wait_or_kill(
        &mut echo,
        std::time::Instant::now() + Duration::from_secs(2),
    );
    pliant_runtime::transport::remove_if_unused(prefix);
    r
}

/// Runs `measure` while `pliant record` writes every port of pipeline `pipeline` to `out`;
/// the measurement and the recorder's last line (frames written and missed).
fn with_recorder<T>(
    out: &str,
    pipeline: &str,
    prefix: &str,
    measure: impl FnOnce() -> Result<T, String>,
) -> Result<(Result<T, String>, String), String> {
    let log = format!("{out}.log");
    let recorder = crate::children::RecorderProcess {
        out: out.to_string(),
        pipeline: Some(pipeline.to_string()),
        timeout: Duration::from_secs(30),
        ..Default::default()
    };
    let mut rec = crate::children::command(&recorder.args())?
        .env("PLIANT_IPC_PREFIX", prefix)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).map_err(|e| format!("cannot create {log}: {e}"))?)
        .spawn()
        .map_err(|e| format!("cannot start the recorder: {e}"))?;
    let r = measure();
    // It stops on the run's last frame; one still waiting (a run that failed) is told to.
    let t0 = std::time::Instant::now();
    while matches!(rec.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    crate::supervisor::signal(&rec, libc::SIGTERM);
    crate::supervisor::wait_or_kill(&mut rec, std::time::Instant::now() + Duration::from_secs(3));
    let said = std::fs::read_to_string(&log)
        .unwrap_or_default()
        .lines()
        .rfind(|l| l.starts_with(crate::children::RecorderProcess::DONE) || l.starts_with("error:"))
        .unwrap_or("the recorder said nothing")
        .to_string();
    pliant_runtime::transport::remove_if_unused(prefix);
    Ok((r, said))
}

/// The port an observer reads: the first output of `to` (default: the last stage).
fn observed_port(pplan: &pliant_runtime::graph::Plan, to: Option<&str>) -> String {
    let stage = to
        .and_then(|n| pplan.stages.iter().find(|s| s.name == n))
        .or_else(|| pplan.stages.iter().rev().find(|s| !s.outputs.is_empty()))
        .expect("a stage");
    let slot = stage.outputs.first().copied().unwrap_or(0);
    pplan.groups[stage.group].layout.slots[slot].qualified()
}

/// The bare-loop table: the machine's own overruns and lateness per wait strategy.
fn baseline_markdown(
    baselines: &[(WaitStrategy, u64, pliant_runtime::scheduler::Pacer)],
) -> String {
    let mut s = String::from(
        "\nMachine baseline: a bare loop with no stages, same rate, wait and pinning (`--baseline`). Overruns and lateness here are the machine's, not the pipeline's.\n\n| wait | ticks | overruns | wake-up late p50 µs | p99 µs | p99.9 µs | max µs |\n|---|---|---|---|---|---|---|\n",
    );
    for (w, ticks, p) in baselines {
        let us = |q: f64| p.wake_late_ns.value_at_quantile(q) as f64 / 1e3;
        s.push_str(&format!(
            "| {} | {ticks} | {} | {:.1} | {:.1} | {:.1} | {:.0} |\n",
            wait_label(*w),
            p.overruns,
            us(0.5),
            us(0.99),
            us(0.999),
            p.wake_late_ns.max() as f64 / 1e3
        ));
    }
    s
}

fn row(r: &LatencyResult) -> String {
    format!(
        "| {} | {} | {} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {} | {} | {:.0} / {:.0} | {:.0} % | {:.1} |",
        r.pipeline,
        r.processes,
        r.rate_hz,
        wait_label(r.wait),
        r.ticks,
        r.e2e_ns.mean() / 1e3,
        r.e2e_us(0.5),
        r.e2e_us(0.9),
        r.e2e_us(0.99),
        r.e2e_us(0.999),
        r.e2e_ns.max() as f64 / 1e3,
        r.tick_ns.value_at_quantile(0.5) as f64 / 1e3,
        r.overruns,
        r.deadline_misses,
        r.wake_late_ns.value_at_quantile(0.99) as f64 / 1e3,
        r.wake_late_ns.max() as f64 / 1e3,
        100.0 * r.cpu_s / r.wall_s.max(1e-9),
        r.resident_kib.iter().sum::<u64>() as f64 / 1024.0
    )
}

fn markdown(
    plan: &BenchPlan,
    results: &[LatencyResult],
    search: Option<&(Option<f64>, Vec<LatencyResult>)>,
) -> String {
    let mut s = format!(
        "# pliant latency report\n\n- pipeline file: `{}`\n- machine: {}\n- commit: {}\n- measured: `{}` → `{}` step end, every tick (one process: from the first stage's step start; several: from the tick's origin in the clock group, the sensor sample)\n- placement: {}\n- clock reads in the loop: {}\n\n",
        plan.file,
        latency::machine(),
        latency::commit(),
        results.first().map_or("-", |r| r.from.as_str()),
        results.first().map_or("-", |r| r.to.as_str()),
        {
            let mut p: Vec<String> = Vec::new();
            for r in results {
                let line = format!("{} ({})", r.placement, wait_label(r.wait));
                if !p.contains(&line) {
                    p.push(line);
                }
            }
            p.join("; ")
        },
        if plan.options.stage_timing {
            "every stage (`--stage-timing`)"
        } else if results.iter().any(|r| r.processes > 1) {
            "every stage (a pipeline of several processes: each group times its stages)"
        } else {
            "first and last measured stage only (add `--stage-timing` for per-stage times)"
        },
    );
    s.push_str("| pipeline | processes | rate Hz | wait | ticks | e2e mean µs | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | tick p50 µs | overruns | deadline misses | wake-up late p99 / max µs | CPU | RSS MiB |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in results {
        s.push_str(&row(r));
        s.push('\n');
    }
    if let Some(r) = results.first().filter(|r| r.stage_timing) {
        s.push_str("\nPer-stage step time (first run):\n\n| stage | plugin | mean µs | p99 µs | max µs |\n|---|---|---|---|---|\n");
        for st in &r.stages {
            s.push_str(&format!(
                "| {} | {} | {:.3} | {:.3} | {:.3} |\n",
                st.name,
                st.plugin,
                st.mean_ns / 1e3,
                st.p99_ns as f64 / 1e3,
                st.max_ns as f64 / 1e3
            ));
        }
    }
    s.push_str("\nAn overrun is a tick that ended after its period. `wake-up late` is how late ticks *started*: when it is large while `tick p50` is small, the thread was descheduled (VM or kernel), not slowed by the stages.\n");
    if let Some((best, trials)) = search {
        s.push_str(&format!(
            "\nHighest rate without overruns ({} s per trial): **{}**\n\n| pipeline | processes | rate Hz | wait | ticks | e2e mean µs | p50 µs | p90 µs | p99 µs | p99.9 µs | max µs | tick p50 µs | overruns | deadline misses | wake-up late p99 / max µs | CPU | RSS MiB |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
            plan.search_seconds,
            best.map_or("none of the rates tried".to_string(), |b| format!("{b} Hz"))
        ));
        for r in trials {
            s.push_str(&row(r));
            s.push('\n');
        }
    }
    s
}

fn result_json(r: &LatencyResult) -> serde_json::Value {
    let q = |x: f64| r.e2e_us(x);
    serde_json::json!({
        "pipeline": r.pipeline, "rate_hz": r.rate_hz, "wait": wait_label(r.wait), "placement": r.placement,
        "from": r.from, "to": r.to, "ticks": r.ticks, "overruns": r.overruns, "processes": r.processes, "deadline_misses": r.deadline_misses,
        "e2e_us": {"mean": r.e2e_ns.mean() / 1e3, "p50": q(0.5), "p90": q(0.9), "p99": q(0.99), "p999": q(0.999), "max": r.e2e_ns.max() as f64 / 1e3},
        "tick_us": {"p50": r.tick_ns.value_at_quantile(0.5) as f64 / 1e3, "p99": r.tick_ns.value_at_quantile(0.99) as f64 / 1e3, "max": r.tick_ns.max() as f64 / 1e3},
        "wake_late_us": {"p50": r.wake_late_ns.value_at_quantile(0.5) as f64 / 1e3, "p99": r.wake_late_ns.value_at_quantile(0.99) as f64 / 1e3, "max": r.wake_late_ns.max() as f64 / 1e3},
        "cpu_s": r.cpu_s, "wall_s": r.wall_s, "resident_kib": r.resident_kib,
        "stages": r.stages.iter().map(|s| serde_json::json!({"name": s.name, "plugin": s.plugin, "mean_us": s.mean_ns / 1e3, "p99_us": s.p99_ns as f64 / 1e3, "max_us": s.max_ns as f64 / 1e3})).collect::<Vec<_>>(),
    })
}

fn json(
    plan: &BenchPlan,
    results: &[LatencyResult],
    search: Option<&(Option<f64>, Vec<LatencyResult>)>,
) -> serde_json::Value {
    serde_json::json!({
        "file": plan.file, "machine": latency::machine(), "commit": latency::commit(),
        "runs": results.iter().map(result_json).collect::<Vec<_>>(),
        "rate_search": search.map(|(best, trials)| serde_json::json!({"best_hz": best, "seconds": plan.search_seconds, "trials": trials.iter().map(result_json).collect::<Vec<_>>()})),
    })
}

/// Latency against percentile ("nines" on x: 0 = p0, 1 = p90, 2 = p99, 3 = p99.9).
/// The percentile at `nines` nines on the x axis: 0 → p0, 1 → p90, 2 → p99, 3 → p99.9 …
fn percentile_label(nines: &f64) -> String {
    let n = nines.round() as i32;
    if (nines - f64::from(n)).abs() > 1e-9 {
        return String::new();
    }
    match n {
        0 => "p0".into(),
        1 => "p90".into(),
        n => format!("p99{}", ".".to_string() + &"9".repeat((n - 2) as usize))
            .trim_end_matches('.')
            .to_string(),
    }
}

fn plot(file: &str, results: &[LatencyResult]) -> Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::new(file, (900, 450)).into_drawing_area();
    root.fill(&WHITE)?;
    // A log scale: medians of 0.2 µs and stalls of 100 ms both stay readable.
    let max_us = results
        .iter()
        .map(|r| r.e2e_ns.max() as f64 / 1e3)
        .fold(0.1_f64, f64::max)
        * 1.5;
    let min_us = results
        .iter()
        .map(|r| r.e2e_us(0.0))
        .fold(max_us, f64::min)
        .max(0.001)
        * 0.8;
    let mut chart = ChartBuilder::on(&root)
        .caption("end-to-end latency by percentile", ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..4.0, (min_us..max_us).log_scale())?;
    chart
        .configure_mesh()
        .x_labels(5)
        .x_label_formatter(&percentile_label)
        .x_desc("percentile (each step one more nine)")
        .y_desc("end-to-end latency [µs, log scale]")
        .draw()?;
    let colors = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    for (k, r) in results.iter().enumerate() {
        let color = colors[k % colors.len()];
        let points: Vec<(f64, f64)> = (0..=400)
            .map(|i| {
                let nines = i as f64 / 100.0;
                let q = 1.0 - 10f64.powf(-nines);
                (nines, r.e2e_us(q.min(1.0)).max(min_us))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(points, &color))?
            .label(format!(
                "{} {} Hz {}",
                r.pipeline,
                r.rate_hz,
                wait_label(r.wait)
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart
        .configure_series_labels()
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()?;
    root.present()?;
    Ok(())
}
