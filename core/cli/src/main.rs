//! `pliant`: run, check and inspect pliant pipelines.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand, ValueEnum};
use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::{scheduler, transport};

mod alloc_count;
mod bench;
mod bench_stage;
mod bridge;
mod diff;
mod encoding;
mod new_stage;
mod record;
mod recording;
mod replay;
mod run_folder;
mod supervisor;
mod sweep;
mod top;

/// pliant: a real-time robot force-control runtime built from stage plugins.
#[derive(Parser)]
#[command(name = "pliant", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a pipeline until its duration ends, a stage asks to stop, or SIGINT/SIGTERM.
    Run {
        /// The pipeline file.
        #[arg(default_value = "pipeline.ron")]
        file: String,
        /// Stop after this many ticks (overrides the file's duration_s); at least 1.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        ticks: Option<u64>,
        /// Do not print stage failures as they happen (the summary still lists them).
        #[arg(long)]
        quiet: bool,
        /// Set a text variable of the pipeline: `--var scenario=scenarios/detour_1.ron`; `--var rate_hz=100` sets the loop rate.
        #[arg(long = "var", value_name = "NAME=VALUE")]
        vars: Vec<String>,
        /// Shorthand for `--var scenario=scenarios/NAME.ron --var run_name=NAME`
        /// (compliance_circles, detour_1, detour_2, detour_3, bottle_speed, sensor_faults); it
        /// wins over `--var scenario`, and an explicit `--var run_name` wins over it.
        #[arg(long)]
        scenario: Option<String>,
        /// Run only this process group (what the supervisor starts each child with).
        #[arg(long, hide = true)]
        group: Option<String>,
        /// Follow edits of the pipeline file: a changed `plugin:` or `config:` of a stage
        /// marked `swappable: true` is swapped in live (re-checked first; a broken edit is
        /// reported, located, and ignored; other changes need a restart and are reported).
        #[arg(long)]
        watch: bool,
        /// Record every port to an MCAP file.
        #[command(flatten)]
        recording: RecordRun,
        /// Benchmark children: overrides and where to write the group's report.
        #[command(flatten)]
        bench_child: BenchChild,
    },
    /// Record every port of a running pipeline (every group) to an MCAP file, from another
    /// process: a JSON channel per port (Foxglove, Lichtblick), the exact frames, the metadata.
    Record {
        /// Reach a pipeline on another machine (`--remote ENDPOINT`).
        #[command(flatten)]
        remote: bridge::RemoteArgs,
        /// The MCAP file to write.
        #[arg(long, short = 'o', default_value = "recording.mcap")]
        out: String,
        /// The pipeline, when more than one runs.
        #[arg(long)]
        pipeline: Option<String>,
        /// The pipeline file: its text and plugins go into the metadata, and every group it
        /// has is waited for.
        #[arg(long)]
        file: Option<String>,
        /// The pipeline file's variables, as given to `pliant run`.
        #[arg(long = "var", value_name = "NAME=VALUE")]
        vars: Vec<String>,
        /// Stop after this many seconds (default: when the pipeline ends, or Ctrl-C).
        #[arg(long)]
        duration: Option<f64>,
        /// How long to wait for a running pipeline [s].
        #[arg(long, default_value_t = 10.0)]
        timeout: f64,
        /// Started by `pliant run --record`: keep the run's last frames after a Ctrl-C.
        #[arg(long, hide = true)]
        follow_run: bool,
        /// The file's stages run in one process (`pliant replay`), whatever its groups.
        #[arg(long, hide = true)]
        one_process: bool,
    },
    /// Compare two recordings port by port: the first tick where they differ, how many ticks
    /// differ, the largest difference per field; exits 0 when they are the same.
    Diff {
        /// A recording (`pliant record`, `pliant run --record`, `pliant replay`).
        a: String,
        /// The other.
        b: String,
    },
    /// Re-run a pipeline on a recording: the source stages' recorded outputs (by default the
    /// stages without wired inputs: sensor and targets) take their place, every other stage
    /// runs again; `--out` records the replay, `pliant diff` compares.
    Replay {
        /// The recording.
        input: String,
        /// The pipeline to run (default: the file the recording was made from), for example
        /// one with another detour rule.
        file: Option<String>,
        /// Record the replay to this MCAP file.
        #[arg(long, short = 'o')]
        out: Option<String>,
        /// 0: as fast as possible; 1: in real time.
        #[arg(long, default_value_t = 0.0)]
        speed: f64,
        /// The stages fed from the recording, e.g. `sensor,targets,drive` for an open-loop
        /// replay (default: the stages without wired inputs).
        #[arg(long, value_delimiter = ',')]
        replay: Option<Vec<String>>,
        /// Set a pipeline variable over the recorded ones.
        #[arg(long = "var", value_name = "NAME=VALUE")]
        vars: Vec<String>,
        /// Do not print stage failures as they happen.
        #[arg(long)]
        quiet: bool,
    },
    /// Watch a running pipeline, every group: per stage step times and errors, overruns,
    /// deadline misses per link, each group's state, the safety mode, target and collisions.
    Top {
        /// Reach a pipeline on another machine (`--remote ENDPOINT`).
        #[command(flatten)]
        remote: bridge::RemoteArgs,
        /// The pipeline, when more than one runs.
        #[arg(long)]
        pipeline: Option<String>,
        /// Print one snapshot and exit (for scripts; with `--json`, as JSON).
        #[arg(long)]
        once: bool,
        /// With `--once`: JSON.
        #[arg(long, requires = "once")]
        json: bool,
        /// How long to wait for a running pipeline [s].
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
    /// Validate a pipeline file without running it; exits non-zero on errors.
    Check {
        /// The pipeline file.
        #[arg(default_value = "pipeline.ron")]
        file: String,
        /// Check with a text variable set, as `pliant run --var NAME=VALUE` would run it.
        #[arg(long = "var", value_name = "NAME=VALUE")]
        vars: Vec<String>,
        /// Shorthand for `--var scenario=scenarios/NAME.ron`, as for `pliant run`.
        #[arg(long)]
        scenario: Option<String>,
    },
    /// Print the wiring of a pipeline as a DOT or Mermaid graph.
    Graph {
        /// The pipeline file.
        #[arg(default_value = "pipeline.ron")]
        file: String,
        /// Output format.
        #[arg(long, value_enum, default_value_t = GraphFormat::Dot)]
        format: GraphFormat,
    },
    /// List the plugins found in the plugin directories, with their ports and types.
    Plugins,
    /// Print the values of a port of a running pipeline, live, from another process.
    Echo {
        /// Reach a pipeline on another machine (`--remote ENDPOINT`).
        #[command(flatten)]
        remote: bridge::RemoteArgs,
        /// The port, as `stage.port`.
        port: String,
        /// Stop after printing this many values.
        #[arg(long, short = 'n')]
        count: Option<u64>,
        /// Print at most one value per this many milliseconds (0 prints every tick).
        #[arg(long, default_value_t = 100)]
        every_ms: u64,
        /// Fail unless the port carries this message type (e.g. `Wrench`).
        #[arg(long = "type")]
        expect_type: Option<String>,
        /// How long to wait for a running pipeline [s].
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
    /// Measure one stage fed the inputs a recording holds, in a tight loop: its step time (p50,
    /// p99, max; ns) and the allocations a step makes.
    BenchStage {
        /// The stage, by its name in the pipeline file (e.g. `admittance`).
        stage: String,
        /// The recording (`pliant run --record`, `pliant record`).
        input: String,
        /// The pipeline file whose stage (plugin and config) is measured (default: the one the
        /// recording names); a stage of your own in a copy of it is measured the same way.
        file: Option<String>,
        /// Passes over the recorded ticks.
        #[arg(long, default_value_t = 3)]
        rounds: u32,
        /// At most this many recorded ticks.
        #[arg(long)]
        ticks: Option<u64>,
    },
    /// Measure end-to-end latency: run a pipeline in real time and record, per tick, the time
    /// from the first stage's step (the sensor sample) to the last stage's step (the drive
    /// write); write report.md, report.json and latency.svg.
    Bench {
        /// The pipeline file.
        #[arg(default_value = "pipeline.ron")]
        file: String,
        /// Tick rate [Hz].
        #[arg(long, default_value_t = 1000.0)]
        rate: f64,
        /// Seconds per measurement.
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
        /// Stage where latency starts (default: the first).
        #[arg(long)]
        from: Option<String>,
        /// Stage where latency ends (default: the last).
        #[arg(long)]
        to: Option<String>,
        /// Wait strategies to compare, e.g. `--wait sleep --wait sleep-then-spin:200 --wait spin`
        /// (default: the file's).
        #[arg(long = "wait")]
        waits: Vec<String>,
        /// Pin the scheduler to this CPU.
        #[arg(long)]
        cpu: Option<usize>,
        /// Time every stage too (per-stage table; adds two clock reads per stage to the loop).
        #[arg(long)]
        stage_timing: bool,
        /// Also search the highest rate (1 k … 64 kHz) that runs without overruns.
        #[arg(long)]
        search: bool,
        /// Seconds per rate in the search.
        #[arg(long, default_value_t = 3.0)]
        search_seconds: f64,
        /// Also run a bare loop (no stages) with the same rate, wait and pinning: what the
        /// machine alone does to the schedule, so overruns can be told from the pipeline's own.
        #[arg(long)]
        baseline: bool,
        /// Also measure the machine's floor for a hop between processes: a bare futex
        /// ping-pong between two processes pinned to one CPU, reported beside the figures.
        #[arg(long)]
        floor: bool,
        /// Measure each wait strategy twice: alone, and with another process reading every
        /// frame (`pliant echo` of the last stage's output), to show what an observer costs.
        #[arg(long)]
        observer: bool,
        /// Measure each wait strategy twice: alone, and with `pliant record` attached (every
        /// port to MCAP from another process); the report gives both and what the recorder
        /// wrote and missed.
        #[arg(long)]
        recorder: bool,
        /// Report folder.
        #[arg(long, default_value = "bench/results/latest")]
        out: String,
        /// Set a pipeline variable (`NAME=VALUE`).
        #[arg(long = "var", value_name = "NAME=VALUE")]
        vars: Vec<String>,
        /// Shorthand for `--var scenario=scenarios/NAME.ron`.
        #[arg(long)]
        scenario: Option<String>,
    },
    /// Run a pipeline over a grid of variables on the simulated clock, in parallel over the
    /// CPUs, and tabulate every run's summary: runs/NAME/sweep.md, sweep.csv, sweep.svg. For
    /// example `pliant sweep --scenario bottle_speed --var rate_hz=100,250,1000,4000
    /// --var speed=0.10,0.17,0.24`. `rate_hz` is the loop rate; other names are the pipeline's
    /// variables (`speed`: every target's approach speed in the default pipeline).
    Sweep {
        /// The pipeline file.
        #[arg(default_value = "pipeline.ron")]
        file: String,
        /// A grid axis: `NAME=V1,V2,…` (repeat for more axes; the first is the plot's x axis).
        #[arg(long = "var", value_name = "NAME=V1,V2,…", required = true)]
        vars: Vec<String>,
        /// Shorthand for `--var scenario=scenarios/NAME.ron` on every run.
        #[arg(long)]
        scenario: Option<String>,
        /// Runs at once (default: the CPUs this process may use).
        #[arg(long)]
        jobs: Option<usize>,
        /// The folder under runs/ (default: sweep_SCENARIO).
        #[arg(long)]
        name: Option<String>,
        /// The summary field plotted against the first axis.
        #[arg(long, default_value = "peak_force_n")]
        plot: String,
    },
    /// Replace a stage of a running pipeline, at a tick boundary, without stopping it: the
    /// new plugin must have the same ports, and the stage must be marked `swappable: true`.
    Swap {
        /// The stage to replace, e.g. `detour`.
        stage: String,
        /// The plugin to put in its place: a name (PLIANT_PLUGIN_DIR, next to `pliant`) or a
        /// path to a plugin file.
        plugin: String,
        /// Its config (RON), e.g. `--config '(gain: 300.0)'`; default: the stage's own if the
        /// plugin stays the same, else `()`.
        #[arg(long)]
        config: Option<String>,
        /// The pipeline, when more than one runs.
        #[arg(long)]
        pipeline: Option<String>,
        /// How long to wait for the pipeline (while it starts) and for its answer [s].
        #[arg(long, default_value_t = 10.0)]
        timeout: f64,
    },
    /// Send a value into a port of a running pipeline (from another process).
    Send {
        #[command(subcommand)]
        what: SendWhat,
        /// Reach a pipeline on another machine (`--remote ENDPOINT`).
        #[command(flatten)]
        remote: bridge::RemoteArgs,
    },
    /// Create something new from a template.
    New {
        #[command(subcommand)]
        what: NewWhat,
    },
}

#[derive(Subcommand)]
enum NewWhat {
    /// A stage plugin crate that builds and loads without touching the core.
    Stage {
        /// Plugin name (letters, digits, `_`), e.g. `my_detour_rule`.
        name: String,
        /// Directory to create it in (the crate is DIR/NAME). Inside the pliant workspace it
        /// becomes a member; anywhere else, a crate of its own that builds with
        /// `cargo build --release` and loads via PLIANT_PLUGIN_DIR.
        #[arg(long, visible_alias = "dir", default_value = "plugins")]
        out: PathBuf,
        /// The pliant-sdk crate a crate outside the workspace depends on (default: the one
        /// this pliant was built from).
        #[arg(long)]
        sdk: Option<PathBuf>,
    },
}

/// `pliant run --record`.
#[derive(clap::Args, Default, Clone)]
pub struct RecordRun {
    /// Record every port to this MCAP file (`pliant record` in a process of its own, started
    /// before the first tick and stopped after the last).
    #[arg(long, value_name = "OUT.mcap")]
    pub record: Option<String>,
    /// A group process of a recorded run: wait for the recorder (set by the supervisor).
    #[arg(long, hide = true)]
    pub with_recorder: bool,
}

/// Hidden options with which `pliant bench` starts the group processes of a multi-process
/// pipeline.
#[derive(clap::Args, Default, Clone)]
pub struct BenchChild {
    /// Record latency from the tick origin to the end of this stage.
    #[arg(long, hide = true)]
    pub latency_to: Option<String>,
    /// Write the group's measurements into this folder (`GROUP.json`, `GROUP.latency.hdr`).
    #[arg(long, hide = true)]
    pub report_dir: Option<String>,
    /// Override the tick rate [Hz] and use the real-time clock.
    #[arg(long, hide = true)]
    pub rate_override: Option<f64>,
    /// Override the wait strategy.
    #[arg(long, hide = true)]
    pub wait_override: Option<String>,
}

#[derive(Subcommand)]
enum SendWhat {
    /// A Cartesian target for the safety stage: `pliant send target 0.3 -0.1 -0.2`.
    Target {
        /// x [m], base frame.
        #[arg(allow_hyphen_values = true)]
        x: f64,
        /// y [m].
        #[arg(allow_hyphen_values = true)]
        y: f64,
        /// z [m].
        #[arg(allow_hyphen_values = true)]
        z: f64,
        /// Cruise speed [m/s]; default: the safety stage's.
        #[arg(long)]
        speed: Option<f64>,
        /// The port to write (default: the pipeline's only CartesianTarget output).
        #[arg(long)]
        port: Option<String>,
        /// How long to wait for a running pipeline [s].
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
    /// Bias (zero) the force/torque sensor: its present reading becomes zero. Only with the
    /// arm still and nothing touching the tool. Needs a sensor stage with a `DeviceCommand`
    /// port listed in its `injectable` (netft_sensor's `command`).
    Bias {
        /// The port to write (default: the pipeline's only DeviceCommand port).
        #[arg(long)]
        port: Option<String>,
        /// How long to wait for a running pipeline and for the sensor's answer [s].
        #[arg(long, default_value_t = 5.0)]
        timeout: f64,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum GraphFormat {
    Dot,
    Mermaid,
}

impl Command {
    /// A tool's `--remote`, if it has one.
    fn remote(&self) -> Option<&bridge::RemoteArgs> {
        match self {
            Command::Record { remote, .. }
            | Command::Top { remote, .. }
            | Command::Echo { remote, .. }
            | Command::Send { remote, .. } => Some(remote),
            _ => None,
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // With `--remote`, the tool works on a mirror of the remote pipeline under a prefix of
    // its own, kept while it runs.
    let _mirror = match cli.command.remote().map(bridge::Bridge::mirror).transpose() {
        Ok(m) => m.flatten(),
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    match cli.command {
        Command::Run {
            file,
            ticks,
            quiet,
            vars,
            scenario,
            group,
            watch,
            recording,
            bench_child,
        } => run(
            &file,
            ticks,
            quiet,
            vars,
            scenario,
            group,
            watch,
            recording,
            bench_child,
        ),
        Command::Replay {
            input,
            file,
            out,
            speed,
            replay,
            vars,
            quiet,
        } => match parse_vars(vars, None) {
            Err(e) => outcome(Err(e)),
            Ok(vars) => match replay::replay(&replay::ReplayPlan {
                input,
                file,
                out,
                speed,
                stages: replay,
                vars,
                quiet,
            }) {
                Ok(summary) => outcome(Ok(summary)),
                // A damaged or unreadable recording: exit 2, as `pliant diff`.
                Err(replay::ReplayError::Recording(e)) => {
                    eprintln!("error: {e}");
                    ExitCode::from(2)
                }
                Err(replay::ReplayError::Failed(e)) => outcome(Err(e)),
            },
        },
        Command::Top {
            pipeline,
            once,
            json,
            timeout,
            ..
        } => {
            outcome(wait_limit(timeout).and_then(|t| top::top(pipeline.as_deref(), once, json, t)))
        }
        Command::Diff { a, b } => match diff::diff(&a, &b) {
            Ok((text, same)) => {
                print!("{text}");
                if !text.ends_with('\n') {
                    println!();
                }
                if same {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::FAILURE
                }
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Command::Record {
            out,
            pipeline,
            file,
            vars,
            duration,
            timeout,
            follow_run,
            one_process,
            ..
        } => {
            let result = parse_vars(vars, None).and_then(|pairs| {
                if let Some(d) = duration
                    && !(d.is_finite() && d > 0.0)
                {
                    return Err(format!(
                        "--duration must be a positive number of seconds, not {d:?}"
                    ));
                }
                record::record(&record::RecordPlan {
                    out,
                    pipeline,
                    file: file.map(|f| (f, pairs)),
                    duration_s: duration,
                    timeout: wait_limit(timeout)?,
                    follow_run,
                    one_process,
                })
            });
            match result {
                Ok(said) => {
                    eprintln!("{said}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Swap {
            stage,
            plugin,
            config,
            pipeline,
            timeout,
        } => outcome(swap(&stage, &plugin, config, pipeline, timeout)),
        Command::BenchStage {
            stage,
            input,
            file,
            rounds,
            ticks,
        } => outcome(bench_stage::run(&bench_stage::StageBench {
            stage,
            input,
            file,
            rounds,
            ticks,
        })),
        Command::Check {
            file,
            vars,
            scenario,
        } => match parse_vars(vars, scenario) {
            Ok(pairs) => check(&file, &pairs),
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        },
        Command::Graph { file, format } => graph(&file, format),
        Command::Plugins => plugins(),
        Command::Echo {
            port,
            count,
            every_ms,
            expect_type,
            timeout,
            ..
        } => echo(&port, count, every_ms, expect_type, timeout),
        Command::Sweep {
            file,
            vars,
            scenario,
            jobs,
            name,
            plot,
        } => {
            let axes = match sweep::axes(&vars) {
                Ok(a) => a,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::FAILURE;
                }
            };
            let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
            let name = name
                .unwrap_or_else(|| format!("sweep_{}", scenario.as_deref().unwrap_or("pipeline")));
            if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
                eprintln!(
                    "error: `--name {name}` must be a plain folder name under runs/, for example --name bottle"
                );
                return ExitCode::FAILURE;
            }
            sweep::sweep(&sweep::Sweep {
                file,
                scenario,
                axes,
                jobs: jobs.unwrap_or(cpus).clamp(1, 64),
                name,
                plot,
            })
        }
        Command::Bench {
            file,
            rate,
            duration,
            from,
            to,
            waits,
            cpu,
            stage_timing,
            search,
            search_seconds,
            baseline,
            floor,
            observer,
            recorder,
            out,
            vars,
            scenario,
        } => {
            let result = (|| -> Result<String, String> {
                let mut vars = parse_vars(vars, scenario)?;
                run_folder::claim(&file, &mut vars);
                let file_wait = pliant_runtime::config::PipelineFile::load(&file)
                    .map_err(|d| d.to_string())?
                    .config
                    .wait;
                let waits = if waits.is_empty() {
                    vec![file_wait]
                } else {
                    waits
                        .iter()
                        .map(|w| bench::parse_wait(w))
                        .collect::<Result<_, _>>()?
                };
                let options = pliant_runtime::latency::LatencyOptions {
                    rate_hz: rate,
                    duration_s: duration,
                    from,
                    to,
                    wait: None,
                    cpu,
                    stage_timing,
                    prefix: transport::prefix_from_env(),
                    vars,
                    recorder: false,
                };
                bench::run(&bench::BenchPlan {
                    file,
                    options,
                    waits,
                    search,
                    search_seconds,
                    baseline,
                    floor,
                    observer,
                    recorder,
                    out,
                })
            })();
            outcome(result)
        }
        Command::Send {
            what:
                SendWhat::Target {
                    x,
                    y,
                    z,
                    speed,
                    port,
                    timeout,
                },
            ..
        } => outcome(send_target([x, y, z], speed, port, timeout)),
        Command::Send {
            what: SendWhat::Bias { port, timeout },
            ..
        } => outcome(send_bias(port, timeout)),
        Command::New {
            what: NewWhat::Stage { name, out, sdk },
        } => outcome(new_stage::create(&name, &out, sdk.as_deref())),
    }
}

#[allow(clippy::too_many_arguments)]
fn run(
    file: &str,
    ticks: Option<u64>,
    quiet: bool,
    vars: Vec<String>,
    scenario: Option<String>,
    group: Option<String>,
    watch: bool,
    recording: RecordRun,
    bench_child: BenchChild,
) -> ExitCode {
    let var_args: Vec<String> = vars
        .iter()
        .flat_map(|v| ["--var".to_string(), v.clone()])
        .chain(
            scenario
                .iter()
                .flat_map(|s| ["--scenario".to_string(), s.clone()]),
        )
        .chain(watch.then(|| "--watch".to_string()))
        .chain(
            recording
                .record
                .is_some()
                .then(|| "--with-recorder".to_string()),
        )
        .collect();
    let mut pairs = match parse_vars(vars, scenario) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    // A group's process builds the whole plan but creates only its own stages.
    if let Some(group) = group {
        return run_one_group(
            file,
            &pairs,
            &group,
            ticks,
            quiet,
            watch,
            recording.with_recorder,
            &bench_child,
        );
    }
    // A folder of its own (an earlier run's files are never replaced), handed to the group
    // processes as it is.
    let mut var_args = var_args;
    if let Some(dir) = run_folder::claim(file, &mut pairs) {
        let name = dir
            .strip_prefix(run_folder::RUNS)
            .unwrap_or(&dir)
            .display()
            .to_string();
        var_args.extend(["--var".to_string(), format!("run_name={name}")]);
    }
    // Nothing is started from a file that does not check: the simulators come after.
    let (plan, instances) =
        match pliant_runtime::check_with(file, &PluginSearch::from_env(), &pairs) {
            Ok(x) => x,
            Err(d) => {
                eprintln!("{d}");
                return ExitCode::FAILURE;
            }
        };
    // The pipeline's device simulators run for as long as the run (stopped when this ends).
    let _simulators = match Simulators::start(&plan.file) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let cfg = &plan.file.config;
    let order = plan
        .stages
        .iter()
        .map(|s| s.name.as_str())
        .collect::<Vec<_>>()
        .join(" → ");
    eprintln!(
        "running `{}`: {} stages at {} Hz, {:?} clock; order: {order}",
        cfg.name,
        plan.stages.len(),
        cfg.rate_hz,
        cfg.clock
    );
    // A raised ceiling is a decision someone made for this cell: say it every time.
    for (ceiling, default) in cfg.limits.raised() {
        eprintln!(
            "limits: {} raised to {} {} (default {default} {}) by the pipeline's `limits:` block",
            ceiling.field, ceiling.value, ceiling.unit, ceiling.unit
        );
    }
    // The pipeline's door to other machines, a process of its own, up before the first tick.
    let _bridge = match bridge::Bridge::for_run(file, &plan) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    // The recorder, in a process of its own, listening before the first tick.
    let recorder = match &recording.record {
        Some(out) => match record::Recorder::start(out, file, &pairs, false) {
            Ok(r) => Some(r),
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::FAILURE;
            }
        },
        None => None,
    };
    if plan.is_multi_process() {
        drop(instances);
        let code = supervisor::supervise(file, &plan, &var_args, ticks, quiet);
        return record::finish_run(recorder, code);
    }
    let mut options = scheduler::RunOptions::new();
    options.recorder = recorder.is_some();
    options.max_ticks = ticks;
    options.report_events = !quiet;
    options.watch = watch.then(|| pairs.clone());
    if cfg.clock == pliant_runtime::config::Clock::Simulated {
        let planned = plan.planned_ticks(ticks);
        options.observers.push(Box::new(Progress::new(planned)));
    }
    let code = match scheduler::run(&plan, instances, options) {
        Ok(summary) => {
            println!("{summary}");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    };
    record::finish_run(recorder, code)
}

/// The child side of a multi-process run: one group.
fn run_one_group(
    file: &str,
    vars: &[(String, String)],
    group: &str,
    ticks: Option<u64>,
    quiet: bool,
    watch: bool,
    recorder: bool,
    bench_child: &BenchChild,
) -> ExitCode {
    let result = (|| -> Result<scheduler::Summary, String> {
        let mut f = pliant_runtime::config::PipelineFile::load(file).map_err(|d| d.to_string())?;
        for (k, v) in vars {
            f.set_var(k, v);
        }
        let wait = bench_child
            .wait_override
            .as_deref()
            .map(bench::parse_wait)
            .transpose()?;
        if let Some(rate) = bench_child.rate_override {
            f.config.for_benchmark(rate, wait, None);
        }
        let plan = pliant_runtime::graph::Plan::build(f, &PluginSearch::from_env())
            .map_err(|d| d.to_string())?;
        let g = plan
            .group_index(group)
            .ok_or_else(|| format!("no group `{group}` in {file}"))?;
        // A remote group runs here with its bridge beside it, connected to the robot and
        // agreed on the pipeline before any stage is created.
        let _bridge = plan
            .is_remote(g)
            .then(|| bridge::Bridge::for_remote_group(file, group))
            .transpose()?;
        let instances = plan.instantiate_group(g).map_err(|d| d.to_string())?;
        let mut options = scheduler::RunOptions::new();
        options.max_ticks = ticks;
        options.report_events = !quiet;
        options.latency_to = bench_child.latency_to.clone();
        options.watch = watch.then(|| vars.to_vec());
        options.recorder = recorder;
        // A benchmark child measures the loop alone.
        options.live_swap = bench_child.report_dir.is_none();
        let cpu0 = bench::cpu_time_s();
        let summary =
            scheduler::run_group(&plan, g, instances, options).map_err(|e| e.to_string())?;
        if let Some(dir) = &bench_child.report_dir {
            bench::write_group_report(dir, group, &summary, bench::cpu_time_s() - cpu0)?;
        }
        Ok(summary)
    })();
    match result {
        Ok(summary) => {
            if bench_child.report_dir.is_none() {
                println!("{summary}");
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: group `{group}`: {e}");
            ExitCode::FAILURE
        }
    }
}

fn check(file: &str, vars: &[(String, String)]) -> ExitCode {
    match pliant_runtime::check_with(file, &PluginSearch::from_env(), vars) {
        Ok((plan, _instances)) => {
            let ports = plan
                .groups
                .iter()
                .map(|g| g.layout.slots.len())
                .sum::<usize>();
            println!(
                "ok: pipeline `{}` in {file}: {} stages, {ports} ports, frame of {} bytes; order: {}",
                plan.file.config.name,
                plan.stages.len(),
                plan.groups.iter().map(|g| g.layout.bytes()).sum::<usize>(),
                plan.stages
                    .iter()
                    .map(|s| s.name.as_str())
                    .collect::<Vec<_>>()
                    .join(" → ")
            );
            ExitCode::SUCCESS
        }
        Err(d) => {
            eprintln!("{d}");
            ExitCode::FAILURE
        }
    }
}

fn graph(file: &str, format: GraphFormat) -> ExitCode {
    let plan = match pliant_runtime::config::PipelineFile::load(file)
        .and_then(|f| pliant_runtime::graph::Plan::build(f, &PluginSearch::from_env()))
    {
        Ok(p) => p,
        Err(d) => {
            eprintln!("{d}");
            return ExitCode::FAILURE;
        }
    };
    let mut out = String::new();
    match format {
        GraphFormat::Dot => {
            out.push_str(&format!(
                "digraph \"{}\" {{\n  rankdir=LR;\n  node [shape=box];\n",
                plan.file.config.name
            ));
            for s in &plan.stages {
                out.push_str(&format!(
                    "  \"{}\" [label=\"{}\\n({})\"];\n",
                    s.name, s.name, s.plugin.name
                ));
            }
            for s in &plan.stages {
                for (w, p) in s.inputs.iter().zip(&s.plugin.inputs) {
                    let style = if w.feedback {
                        ", style=dashed, constraint=false"
                    } else {
                        ""
                    };
                    out.push_str(&format!(
                        "  \"{}\" -> \"{}\" [label=\"{}→{}\\n{}\"{style}];\n",
                        w.source_stage,
                        s.name,
                        w.source_port,
                        w.port,
                        p.type_label()
                    ));
                }
            }
            out.push_str("}\n");
        }
        GraphFormat::Mermaid => {
            out.push_str("flowchart LR\n");
            for s in &plan.stages {
                out.push_str(&format!(
                    "  {}[\"{}<br/>({})\"]\n",
                    s.name, s.name, s.plugin.name
                ));
            }
            for s in &plan.stages {
                for (w, p) in s.inputs.iter().zip(&s.plugin.inputs) {
                    let arrow = if w.feedback { "-.->" } else { "-->" };
                    out.push_str(&format!(
                        "  {} {arrow}|\"{}→{} ({})\"| {}\n",
                        w.source_stage,
                        w.source_port,
                        w.port,
                        p.type_label(),
                        s.name
                    ));
                }
            }
        }
    }
    print!("{out}");
    ExitCode::SUCCESS
}

fn plugins() -> ExitCode {
    let search = PluginSearch::from_env();
    let candidates = search.candidates();
    if candidates.is_empty() {
        eprintln!(
            "no plugin libraries found in: {}\nbuild them with `cargo build --release`, or set PLIANT_PLUGIN_DIR",
            search
                .dirs
                .iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        return ExitCode::FAILURE;
    }
    for (name, path) in candidates {
        match pliant_runtime::plugin::load(&path) {
            Ok(p) => {
                println!(
                    "{name} {} (sdk {})  {}",
                    p.version,
                    p.sdk_version,
                    path.display()
                );
                for i in &p.inputs {
                    println!("    in   {:<16} {}", i.name, i.type_label());
                }
                for o in &p.outputs {
                    println!("    out  {:<16} {}", o.name, o.type_label());
                }
                if !p.values.is_empty() {
                    println!("    values           {}", p.values.join(", "));
                }
            }
            Err(e) => println!("{name}  {}\n    not loadable: {e}", path.display()),
        }
    }
    ExitCode::SUCCESS
}

fn echo(
    port: &str,
    count: Option<u64>,
    every_ms: u64,
    expect_type: Option<String>,
    timeout: f64,
) -> ExitCode {
    outcome(echo_inner(port, count, every_ms, expect_type, timeout).map(|()| String::new()))
}

fn echo_inner(
    port: &str,
    count: Option<u64>,
    every_ms: u64,
    expect_type: Option<String>,
    timeout: f64,
) -> Result<(), String> {
    if !port.contains('.') {
        return Err(format!(
            "`{port}` is not a port; write `stage.port`, for example `calibration.wrench`"
        ));
    }
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-echo-{}", std::process::id()),
    )?;
    let timeout = wait_limit(timeout)?;
    let layout = ipc.find_port(port, timeout)?;
    let slot = layout.find(port).expect("find_port checked").clone();
    let info = pliant_sdk::MessageInfo::by_id(slot.type_id);
    let label = if slot.type_id == pliant_runtime::frame::STAGE_VALUES_TYPE_ID {
        format!("named values: {}", slot.value_names.join(", "))
    } else {
        info.map_or(slot.type_name.clone(), |m| m.short_name.to_string())
    };
    if let Some(t) = &expect_type {
        let wanted = pliant_sdk::MessageInfo::by_name(t).ok_or_else(|| {
            let names: Vec<&str> = pliant_sdk::CATALOG.iter().map(|m| m.short_name).collect();
            format!(
                "unknown message type `{t}`; the catalog has: {}",
                names.join(", ")
            )
        })?;
        if wanted.type_id != slot.type_id {
            return Err(format!(
                "type mismatch: `{port}` carries {label}, not {}",
                wanted.short_name
            ));
        }
    }
    if let Some(m) = info
        && m.size != slot.size
    {
        return Err(format!(
            "`{port}` says {label} is {} bytes but this pliant's catalog says {}; rebuild one of them",
            slot.size, m.size
        ));
    }
    let subscriber = ipc.frame_subscriber(&layout)?;
    eprintln!("echo {port} ({label}) from pipeline `{}`", layout.pipeline);
    let mut printed = 0u64;
    let mut last_print: Option<std::time::Instant> = None;
    let mut last_frame = std::time::Instant::now();
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        let mut got = false;
        while let Ok(Some(sample)) = subscriber.receive() {
            got = true;
            last_frame = std::time::Instant::now();
            let words = sample.payload();
            let bytes = pliant_runtime::frame::words_as_bytes(words);
            if bytes.len() < layout.bytes() {
                return Err("received a frame shorter than its layout".into());
            }
            let Some(header) = pliant_runtime::frame::FrameHeader::read(bytes) else {
                return Err("received a frame shorter than its header".into());
            };
            if header.layout_hash != layout.hash {
                return Err("the pipeline's layout changed; run echo again".into());
            }
            let tick = header.seq;
            let now = std::time::Instant::now();
            if every_ms > 0 && last_print.is_some_and(|t| now - t < Duration::from_millis(every_ms))
            {
                continue;
            }
            last_print = Some(now);
            let msg = &bytes[slot.offset..slot.offset + slot.size];
            let age = match pliant_runtime::frame::staleness(
                pliant_runtime::frame::message_seq(msg, 0),
                tick,
            ) {
                None => "never written".to_string(),
                Some(0) => "fresh".to_string(),
                Some(n) => format!("stale {n} ticks"),
            };
            let text = match (slot.read_values(bytes), info) {
                // A stage's named values, by name.
                (Some((_, values)), _) => values
                    .iter()
                    .map(|(n, v)| format!("{n}: {v}"))
                    .collect::<Vec<_>>()
                    .join(", "),
                (None, Some(m)) => (m.format)(msg),
                (None, None) => format!("{msg:02x?}"),
            };
            println!("tick {tick} [{age}] {text}");
            printed += 1;
            if count.is_some_and(|c| printed >= c) {
                return Ok(());
            }
        }
        if !got {
            if last_frame.elapsed() > timeout {
                return Err(format!(
                    "no frame from pipeline `{}` for {:.1} s; it has stopped",
                    layout.pipeline,
                    timeout.as_secs_f64()
                ));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    Ok(())
}

/// Sends a target and waits until the pipeline shows it in the port.
/// `pliant swap`: asks the running pipeline to replace a stage and waits for its answer.
fn swap(
    stage: &str,
    plugin: &str,
    config: Option<String>,
    pipeline: Option<String>,
    timeout: f64,
) -> Result<String, String> {
    use pliant_runtime::swap::{SwapReply, SwapRequest};
    let limit = wait_limit(timeout)?;
    if let Some(c) = &config
        && c.len() > transport::MAX_CONTROL_MESSAGE / 2
    {
        return Err(format!(
            "the config is {} bytes; at most {} fit in a swap request",
            c.len(),
            transport::MAX_CONTROL_MESSAGE / 2
        ));
    }
    // A path is resolved here, where the user typed it; a name where the pipeline runs.
    let looks_like_path = plugin.contains('/') || plugin.ends_with(std::env::consts::DLL_SUFFIX);
    let plugin = if looks_like_path {
        std::fs::canonicalize(plugin)
            .map_err(|e| format!("plugin file `{plugin}`: {e}"))?
            .display()
            .to_string()
    } else {
        plugin.to_string()
    };
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-swap-{}", std::process::id()),
    )?;
    // A pipeline that is still starting is waited for, up to `--timeout`, as `send`, `echo`
    // and `top` wait for it.
    let t_start = std::time::Instant::now();
    let running = loop {
        let running = ipc.pipelines_taking_swaps();
        let found = match &pipeline {
            Some(p) => running.contains(p),
            None => !running.is_empty(),
        };
        if found || t_start.elapsed() >= limit {
            break running;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let pipeline = match (pipeline, running.as_slice()) {
        (Some(p), _) if running.contains(&p) => p,
        (Some(p), _) => {
            return Err(format!(
                "pipeline `{p}` is not running (running: {})",
                if running.is_empty() {
                    "none".to_string()
                } else {
                    running.join(", ")
                }
            ));
        }
        (None, []) => return Err(ipc.nothing_running().into()),
        (None, [one]) => one.clone(),
        (None, many) => {
            return Err(format!(
                "{} pipelines are running ({}); name one with --pipeline",
                many.len(),
                many.join(", ")
            ));
        }
    };
    let (requests, replies) = ipc.swap_client(&pipeline)?;
    let id = (std::process::id() as u64) << 32
        | std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos() as u64);
    let request = SwapRequest {
        id,
        stage: stage.to_string(),
        plugin: plugin.clone(),
        config,
    };
    let text = request.encode();
    let t0 = std::time::Instant::now();
    let mut last_send: Option<std::time::Instant> = None;
    loop {
        // Resent until answered: a sample sent before the pipeline's subscriber saw this new
        // publisher can be lost; the pipeline answers a repeated id once.
        if last_send.is_none_or(|t| t.elapsed() > Duration::from_millis(300)) {
            requests.send(&text)?;
            last_send = Some(std::time::Instant::now());
        }
        while let Some(answer) = replies.receive() {
            let Some(reply) = SwapReply::decode(&answer) else {
                continue;
            };
            if reply.id != id {
                continue;
            }
            return match reply.result {
                Ok(r) => Ok(format!(
                    "swapped stage `{}` of pipeline `{pipeline}`: {} → {} at tick {}; loaded {}",
                    r.stage,
                    r.old_plugin,
                    r.new_plugin,
                    r.tick,
                    r.code()
                )),
                Err(e) => Err(format!(
                    "stage `{stage}` not swapped (it keeps running as it was): {e}"
                )),
            };
        }
        if t0.elapsed() > limit {
            return Err(format!(
                "pipeline `{pipeline}` did not answer within {timeout} s; is the group running stage `{stage}` alive?"
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn send_target(
    position: [f64; 3],
    speed: Option<f64>,
    port: Option<String>,
    timeout: f64,
) -> Result<String, String> {
    use pliant_sdk::CartesianTarget;
    // A speed so small the arm would never arrive (1e-300 m/s) is no speed: at least 1 mm/s.
    if position.iter().any(|v| !v.is_finite())
        || speed.is_some_and(|s| !(s.is_finite() && s >= 1e-3))
    {
        return Err(
            "the position must be three finite numbers [m] and the speed a number of at least 0.001 m/s (1 mm/s)"
                .into(),
        );
    }
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-send-{}", std::process::id()),
    )?;
    let timeout = wait_limit(timeout)?;
    let (layout, slot) = injectable_port::<CartesianTarget>(&ipc, port.as_deref(), timeout)?;
    // A fresh id, so the safety stage sees a new target.
    let id = (pliant_runtime::scheduler::monotonic_ns() % 1_000_000_000) as u32 | 0x4000_0000;
    let target = CartesianTarget {
        position,
        speed: speed.unwrap_or(0.0),
        id,
        ..Default::default()
    };
    let frames = ipc.frame_subscriber(&layout)?;
    let injector = ipc.injector(&layout)?;
    for _attempt in 0..3 {
        injector.send(&slot, pliant_sdk::as_bytes(&target))?;
        let until = std::time::Instant::now() + Duration::from_millis(500);
        while std::time::Instant::now() < until {
            while let Ok(Some(sample)) = frames.receive() {
                let words = sample.payload();
                let bytes = pliant_runtime::frame::words_as_bytes(words);
                let Some(seen) = slot.read::<CartesianTarget>(bytes) else {
                    continue;
                };
                if seen.id == id {
                    let taken = format!(
                        "target #{id} ({:.3}, {:.3}, {:.3}) m sent to `{}` of pipeline `{}`, taken at tick {}",
                        position[0],
                        position[1],
                        position[2],
                        slot.qualified(),
                        layout.pipeline,
                        seen.header.seq
                    );
                    let first = bytes.to_vec();
                    drop(sample);
                    return await_decision(&ipc, &layout, &frames, &first, id, timeout)
                        .map(|verdict| format!("{taken}; {verdict}"))
                        .map_err(|why| format!("{taken}, and {why}"));
                }
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    Err(format!(
        "pipeline `{}` did not take the target within 1.5 s; is it still running?",
        layout.pipeline
    ))
}

/// The port `port` names (`stage.port`), or the running pipeline's only port of type `T`,
/// checked to carry `T` and to take values from other processes.
fn injectable_port<T: pliant_sdk::Message>(
    ipc: &transport::IpcNode,
    port: Option<&str>,
    timeout: Duration,
) -> Result<
    (
        pliant_runtime::frame::FrameLayout,
        pliant_runtime::frame::PortSlot,
    ),
    String,
> {
    let name = pliant_sdk::type_label(T::TYPE_ID);
    let of_type = |l: &pliant_runtime::frame::FrameLayout| {
        l.slots.iter().filter(|s| s.type_id == T::TYPE_ID).count() == 1
    };
    let layout = match port {
        Some(p) => ipc.find_port(p, timeout)?,
        None => ipc.find_layout_among_running(of_type, timeout).map_err(|seen| {
            if seen.is_empty() {
                ipc.nothing_running().to_string()
            } else {
                format!(
                    "no running pipeline has exactly one {name} port; name one with --port stage.port"
                )
            }
        })?,
    };
    let slot = match port {
        Some(p) => layout.find(p),
        None => layout.slots.iter().find(|s| s.type_id == T::TYPE_ID),
    }
    .expect("found")
    .clone();
    if slot.type_id != T::TYPE_ID {
        return Err(format!(
            "type mismatch: `{}` carries {}, not {name}",
            slot.qualified(),
            pliant_sdk::type_label(slot.type_id)
        ));
    }
    if !slot.injectable {
        return Err(format!(
            "port `{}` does not take values from other processes; the pipeline file must list it, e.g. `injectable: [\"{}\"]` on stage `{}`",
            slot.qualified(),
            slot.port,
            slot.stage
        ));
    }
    Ok((layout, slot))
}

/// `pliant send bias`: asks the sensor stage to bias its sensor and waits for its answer.
fn send_bias(port: Option<String>, timeout: f64) -> Result<String, String> {
    use pliant_sdk::{DeviceCommand, DeviceCommandCode, DeviceCommandResult};
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-send-{}", std::process::id()),
    )?;
    let limit = wait_limit(timeout)?;
    let (layout, slot) = injectable_port::<DeviceCommand>(&ipc, port.as_deref(), limit)?;
    let frames = ipc.frame_subscriber(&layout)?;
    let injector = ipc.injector(&layout)?;
    // The port's present value: its `done` and `result` are kept, so only a new id is news.
    let t0 = std::time::Instant::now();
    let present = loop {
        if let Ok(Some(sample)) = frames.receive() {
            let bytes = pliant_runtime::frame::words_as_bytes(sample.payload());
            if let Some(v) = slot.read::<DeviceCommand>(bytes) {
                break v;
            }
        }
        if t0.elapsed() > limit {
            return Err(format!(
                "pipeline `{}` sent no frame within {timeout} s; is it still running?",
                layout.pipeline
            ));
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let id = (pliant_runtime::scheduler::monotonic_ns() % 1_000_000_000) as u32 | 0x4000_0000;
    let request = present.asking(id, DeviceCommandCode::BIAS);
    let mut last_send: Option<std::time::Instant> = None;
    loop {
        // Sent again until answered: a sample sent before the pipeline's subscriber saw this
        // new publisher can be lost; the stage answers an id once.
        if last_send.is_none_or(|t| t.elapsed() > Duration::from_millis(300)) {
            injector.send(&slot, pliant_sdk::as_bytes(&request))?;
            last_send = Some(std::time::Instant::now());
        }
        while let Ok(Some(sample)) = frames.receive() {
            let bytes = pliant_runtime::frame::words_as_bytes(sample.payload());
            let Some(seen) = slot.read::<DeviceCommand>(bytes) else {
                continue;
            };
            if seen.done != id {
                continue;
            }
            let at = format!(
                "`{}` of pipeline `{}` at tick {}",
                slot.stage, layout.pipeline, seen.header.seq
            );
            return match seen.result {
                DeviceCommandResult::DONE => Ok(format!(
                    "sensor biased by {at}: its present reading is now zero"
                )),
                DeviceCommandResult::UNKNOWN_COMMAND => Err(format!(
                    "{at} does not know the bias command (is it a force/torque sensor stage?)"
                )),
                other => Err(format!(
                    "the bias failed in {at} ({other}); the pipeline's log says why"
                )),
            };
        }
        if t0.elapsed() > limit {
            return Err(format!(
                "stage `{}` of pipeline `{}` did not answer the bias request within {timeout} s; is it running?",
                slot.stage, layout.pipeline
            ));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// What the pipeline's safety stage (the one `ModeReport` port) decided about target `id`:
/// Ok with "accepted" or "queued", Err with the reason it was rejected. Without a mode report
/// in the pipeline there is nobody to decide, and the target counts as taken.
fn await_decision(
    ipc: &transport::IpcNode,
    target_layout: &pliant_runtime::frame::FrameLayout,
    target_frames: &transport::FrameSubscriber,
    taken_frame: &[u8],
    id: u32,
    timeout: Duration,
) -> Result<String, String> {
    use pliant_sdk::{Message, ModeReport, SafetyEvent};
    let has_report = |l: &pliant_runtime::frame::FrameLayout| {
        l.slots
            .iter()
            .filter(|s| s.type_id == ModeReport::TYPE_ID)
            .count()
            == 1
    };
    let other;
    let (layout, frames, first) =
        if has_report(target_layout) {
            (target_layout, target_frames, Some(taken_frame))
        } else {
            let pipeline = target_layout.pipeline.clone();
            match ipc.find_layout(
                |l| l.pipeline == pipeline && has_report(l),
                Duration::from_secs(1),
            ) {
                Ok(l) => {
                    other = (ipc.frame_subscriber(&l).map_err(|e| e.to_string())?, l);
                    (&other.1, &other.0, None)
                }
                Err(_) => return Ok(
                    "the pipeline has no safety stage (no ModeReport port) to accept or refuse it"
                        .into(),
                ),
            }
        };
    let slot = layout
        .slots
        .iter()
        .find(|s| s.type_id == ModeReport::TYPE_ID)
        .expect("found");
    let by = slot.stage.as_str();
    let verdict = |bytes: &[u8]| -> Option<Result<String, String>> {
        let report = slot.read::<ModeReport>(bytes)?;
        if report.decided_id != id {
            return None;
        }
        Some(match report.event {
            SafetyEvent::TARGET_QUEUED => Ok(format!(
                "queued by `{by}` (the sensor is taring): it is taken when the arm is ready"
            )),
            SafetyEvent::TARGET_REJECTED => Err(format!(
                "rejected by `{by}`: {} (the pipeline's output gives the numbers)",
                report.refusal
            )),
            // Accepted — or accepted and already further along (contact, detour, reached).
            _ => Ok(format!("accepted by `{by}`")),
        })
    };
    if let Some(v) = first.and_then(verdict) {
        return v;
    }
    let deadline = std::time::Instant::now() + timeout.max(Duration::from_secs(1));
    while std::time::Instant::now() < deadline {
        while let Ok(Some(sample)) = frames.receive() {
            if let Some(v) = verdict(pliant_runtime::frame::words_as_bytes(sample.payload())) {
                return v;
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Err(format!(
        "`{}` said nothing about it within {:.1} s",
        slot.stage,
        timeout.max(Duration::from_secs(1)).as_secs_f64()
    ))
}

/// The device simulators a pipeline asks for (`simulators:`), as child processes: started
/// before the stages, stopped (SIGTERM, then SIGKILL) when dropped.
struct Simulators(Vec<(String, std::process::Child)>);

impl Simulators {
    /// Starts the simulators of a checked file (its variables set).
    fn start(f: &pliant_runtime::config::PipelineFile) -> Result<Simulators, String> {
        let exe_dir = std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(|p| p.to_path_buf()))
            .unwrap_or_default();
        let mut started = Simulators(Vec::new());
        for sim in &f.config.simulators {
            let (program, args) = sim.command(&f.config.vars);
            let path = exe_dir.join(program);
            let child = std::process::Command::new(&path)
                .args(&args)
                .spawn()
                .map_err(|e| format!("cannot start the simulator {}: {e}; build the workspace (`cargo build --release`)", path.display()))?;
            eprintln!(
                "started simulator {program} {} (pid {})",
                args.join(" "),
                child.id()
            );
            started.0.push((program.to_string(), child));
        }
        if !started.0.is_empty() {
            std::thread::sleep(Duration::from_millis(200));
            for (name, c) in &mut started.0 {
                if let Ok(Some(status)) = c.try_wait() {
                    return Err(format!(
                        "the simulator {name} ended at once ({status}); its message is above"
                    ));
                }
            }
        }
        Ok(started)
    }
}

impl Drop for Simulators {
    fn drop(&mut self) {
        for (name, c) in &mut self.0 {
            supervisor::signal(c, libc::SIGTERM);
            let t0 = std::time::Instant::now();
            while c.try_wait().ok().flatten().is_none() {
                if t0.elapsed() > Duration::from_secs(3) {
                    let _ = c.kill();
                    let _ = c.wait();
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            eprintln!("stopped simulator {name}");
        }
    }
}

/// A progress bar for simulated runs (drawn only on a terminal).
struct Progress {
    bar: indicatif::ProgressBar,
    ticks: u64,
}

impl Progress {
    fn new(planned_ticks: Option<u64>) -> Progress {
        let bar = match planned_ticks {
            Some(n) => indicatif::ProgressBar::new(n).with_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} ticks  {msg}  {elapsed}",
                )
                .expect("valid template"),
            ),
            None => indicatif::ProgressBar::new_spinner().with_style(
                indicatif::ProgressStyle::with_template("{spinner} {pos} ticks  {msg}  {elapsed}")
                    .expect("valid template"),
            ),
        };
        Progress { bar, ticks: 0 }
    }
}

impl scheduler::TickObserver for Progress {
    fn observe(&mut self, _layout: &pliant_runtime::frame::FrameLayout, frame: &[u8]) {
        self.ticks += 1;
        if self.ticks % 100 == 0
            && let Some(header) = pliant_runtime::frame::FrameHeader::read(frame)
        {
            self.bar.set_position(self.ticks);
            self.bar.set_message(format!(
                "pipeline time {:.1} s",
                header.stamp_ns as f64 * 1e-9
            ));
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// `--var NAME=VALUE` pairs, plus `--scenario NAME` as `scenario` and `run_name`.
fn parse_vars(
    vars: Vec<String>,
    scenario: Option<String>,
) -> Result<Vec<(String, String)>, String> {
    let mut pairs = Vec::new();
    for v in vars {
        let (k, val) = v
            .split_once('=')
            .ok_or_else(|| format!("`--var {v}` needs the form NAME=VALUE, for example --var scenario=scenarios/detour_1.ron"))?;
        if k == pliant_runtime::config::RATE_VAR
            && !val
                .trim()
                .parse::<f64>()
                .is_ok_and(|r| r > 0.0 && r <= 1_000_000.0)
        {
            return Err(format!(
                "`--var rate_hz={val}`: the loop rate must be a number of Hz above 0 and at most 1000000, for example --var rate_hz=100"
            ));
        }
        pairs.push((k.to_string(), val.to_string()));
    }
    if let Some(s) = scenario {
        let path = if s.ends_with(".ron") {
            s
        } else {
            format!("scenarios/{s}.ron")
        };
        let name = std::path::Path::new(&path)
            .file_stem()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        pairs.retain(|(k, _)| k != "scenario");
        pairs.push(("scenario".into(), path));
        // An explicit `--var run_name=…` wins over the scenario's name.
        if !pairs.iter().any(|(k, _)| k == "run_name") {
            pairs.push(("run_name".into(), name));
        }
    }
    Ok(pairs)
}

/// A tool's `--timeout` [s] as a duration: from 0.1 s to a day (NaN or larger values are
/// refused rather than overflowing).
fn wait_limit(timeout_s: f64) -> Result<Duration, String> {
    if !(timeout_s.is_finite() && (0.0..=86_400.0).contains(&timeout_s)) {
        return Err(format!(
            "--timeout must be a number of seconds from 0 to 86400, not {timeout_s:?}"
        ));
    }
    Ok(Duration::from_secs_f64(timeout_s.max(0.1)))
}

/// The one way a command ends: its message on stdout and success, or `error: …` on stderr
/// and failure.
fn outcome(result: Result<String, String>) -> ExitCode {
    match result {
        Ok(msg) => {
            if !msg.is_empty() {
                println!("{msg}");
            }
            ExitCode::SUCCESS
        }
        // Located diagnostics (a pipeline that does not check) say `error:` themselves.
        Err(e) if e.starts_with("error") => {
            eprintln!("{e}");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
