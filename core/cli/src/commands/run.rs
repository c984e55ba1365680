//! `pliant run`: check the file, start its simulators, bridge and recorder, then run the
//! pipeline in this process or supervise its group processes; a group process
//! (`--group`, started by the supervisor) runs its own stages only.

use std::time::Duration;

use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::scheduler;

use crate::args::{PipelineArg, RunVars};
use crate::children::{GroupFlags, RunProcess};
use crate::commands::{bench, record};
use crate::error::{CliError, Done};
use crate::{bridge, run_folder, supervisor};

/// `pliant run`.
#[derive(clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub pipeline: PipelineArg,
    /// Stop after this many ticks (overrides the file's duration_s); at least 1.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub ticks: Option<u64>,
    /// Do not print stage failures as they happen (the summary still lists them).
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub vars: RunVars,
    /// Follow edits of the pipeline file: a changed `plugin:` or `config:` of a stage
    /// marked `swappable: true` is swapped in live (re-checked first; a broken edit is
    /// reported, located, and ignored; other changes need a restart and are reported).
    #[arg(long)]
    pub watch: bool,
    /// Record every port to this MCAP file (`pliant record` in a process of its own, started
    /// before the first tick and stopped after the last).
    #[arg(long, value_name = "OUT.mcap")]
    pub record: Option<String>,
    /// How `--record` writes messages: `json` (every port, the frames, the 3-D scene) or
    /// `ros2` (ROS 2's standard types as `ros2msg` + `cdr`, for `ros2 bag`).
    #[arg(long, value_enum, default_value_t = record::Encoding::Json, requires = "record")]
    pub record_encoding: record::Encoding,
    #[command(flatten)]
    pub child: GroupFlags,
}

impl RunArgs {
    /// This command line as a child's ([`RunProcess`]): what group processes are started
    /// with, the group left to the supervisor.
    pub fn process(&self) -> RunProcess {
        RunProcess {
            file: self.pipeline.file.clone(),
            vars: self.vars.clone(),
            ticks: self.ticks,
            quiet: self.quiet,
            watch: self.watch,
            flags: GroupFlags {
                with_recorder: self.child.with_recorder || self.record.is_some(),
                ..self.child.clone()
            },
        }
    }
}

pub fn run(a: RunArgs) -> Result<Done, CliError> {
    let file = a.pipeline.file.as_str();
    let mut pairs = a.vars.pairs();
    // A group's process builds the whole plan but creates only its own stages.
    if let Some(group) = &a.child.group {
        return run_one_group(&a, &pairs, group).map_err(|e| e.in_group(group));
    }
    // A folder of its own (an earlier run's files are never replaced), handed to the group
    // processes as it is.
    let mut children = a.process();
    if let Some(dir) = run_folder::claim(file, &mut pairs) {
        let name = dir
            .strip_prefix(run_folder::RUNS)
            .unwrap_or(&dir)
            .display()
            .to_string();
        children.vars.vars.vars.push(crate::args::Var {
            name: "run_name".into(),
            value: name,
        });
    }
    // Nothing is started from a file that does not check: the simulators come after.
    let (plan, instances) = pliant_runtime::check_with(file, &PluginSearch::from_env(), &pairs)?;
    // The pipeline's device simulators run for as long as the run (stopped when this ends).
    let _simulators = Simulators::start(&plan.file)?;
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
    let _bridge = bridge::Bridge::for_run(file, &plan)?;
    // The recorder, in a process of its own, listening before the first tick.
    let recorder = a
        .record
        .as_deref()
        .map(|out| record::Recorder::start(out, file, &pairs, false, a.record_encoding))
        .transpose()?;
    if plan.is_multi_process() {
        drop(instances);
        let supervised = supervisor::supervise(&plan, &children).map(|()| String::new());
        return record::finish_run(recorder, supervised);
    }
    let mut options = scheduler::RunOptions::new();
    options.recorder = recorder.is_some();
    options.max_ticks = a.ticks;
    options.report_events = !a.quiet;
    options.watch = a.watch.then(|| pairs.clone());
    if cfg.clock == pliant_runtime::config::Clock::Simulated {
        let planned = plan.planned_ticks(a.ticks);
        options.observers.push(Box::new(Progress::new(planned)));
    }
    let result = scheduler::run(&plan, instances, options)
        .map(|summary| summary.to_string())
        .map_err(|e| e.to_string());
    record::finish_run(recorder, result)
}

/// The child side of a multi-process run: one group.
fn run_one_group(a: &RunArgs, vars: &[(String, String)], group: &str) -> Result<Done, CliError> {
    let file = a.pipeline.file.as_str();
    let bench_flags = &a.child.bench;
    let mut f = pliant_runtime::config::PipelineFile::load(file)?;
    for (k, v) in vars {
        f.set_var(k, v);
    }
    let wait = bench_flags
        .wait_override
        .as_deref()
        .map(bench::parse_wait)
        .transpose()?;
    if let Some(rate) = bench_flags.rate_override {
        f.config.for_benchmark(rate, wait, None);
    }
    let plan = pliant_runtime::graph::Plan::build(f, &PluginSearch::from_env())?;
    let g = plan
        .group_index(group)
        .ok_or_else(|| format!("no group `{group}` in {file}"))?;
    // A remote group runs here with its bridge beside it, connected to the robot and agreed
    // on the pipeline before any stage is created.
    let _bridge = plan
        .is_remote(g)
        .then(|| bridge::Bridge::for_remote_group(file, group))
        .transpose()?;
    let instances = plan.instantiate_group(g)?;
    let mut options = scheduler::RunOptions::new();
    options.max_ticks = a.ticks;
    options.report_events = !a.quiet;
    options.latency_to = bench_flags.latency_to.clone();
    options.watch = a.watch.then(|| vars.to_vec());
    options.recorder = a.child.with_recorder;
    // A benchmark child measures the loop alone.
    options.live_swap = bench_flags.report_dir.is_none();
    let cpu0 = bench::cpu_time_s();
    let summary = scheduler::run_group(&plan, g, instances, options).map_err(|e| e.to_string())?;
    match &bench_flags.report_dir {
        Some(dir) => {
            bench::write_group_report(dir, group, &summary, bench::cpu_time_s() - cpu0)?;
            Ok(Done::Said(String::new()))
        }
        None => Ok(Done::Said(summary.to_string())),
    }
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
            supervisor::wait_or_kill(c, std::time::Instant::now() + Duration::from_secs(3));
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
