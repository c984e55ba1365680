//! One module per command: each owns its arguments (a clap `Args` struct) and its `run`,
//! which ends in [`Done`] or [`CliError`] (printed and mapped to the exit code by
//! [`crate::error::finish`]). This file is the table of commands and nothing else.

use crate::error::{CliError, Done};

pub mod bench;
pub mod bench_stage;
pub mod check;
pub mod diff;
pub mod echo;
pub mod graph;
pub mod new;
pub mod plugins;
pub mod record;
pub mod replay;
pub mod run;
pub mod send;
pub mod swap;
pub mod sweep;
pub mod top;
pub mod urdf;
pub mod view;

/// The commands.
#[derive(clap::Subcommand)]
pub enum Command {
    /// Run a pipeline until its duration ends, a stage asks to stop, or SIGINT/SIGTERM.
    Run(run::RunArgs),
    /// Record every port of a running pipeline (every group) to an MCAP file, from another
    /// process: a JSON channel per port (Foxglove, Lichtblick), the exact frames, the metadata.
    Record(record::RecordArgs),
    /// Compare two recordings port by port: the first tick where they differ, how many ticks
    /// differ, the largest difference per field; exits 0 when they are the same.
    Diff(diff::DiffArgs),
    /// Re-run a pipeline on a recording: the source stages' recorded outputs (by default the
    /// stages without wired inputs: sensor and targets) take their place, every other stage
    /// runs again; `--out` records the replay, `pliant diff` compares.
    Replay(replay::ReplayArgs),
    /// Watch a running pipeline, every group: per stage step times and errors, overruns,
    /// deadline misses per link, each group's state, the safety mode, target and collisions.
    Top(top::TopArgs),
    /// Validate a pipeline file without running it; exits non-zero on errors.
    Check(check::CheckArgs),
    /// Print the wiring of a pipeline as a DOT or Mermaid graph.
    Graph(graph::GraphArgs),
    /// List the plugins found in the plugin directories, with their ports and types.
    Plugins,
    /// Print the values of a port of a running pipeline, live, from another process.
    Echo(echo::EchoArgs),
    /// Measure one stage fed the inputs a recording holds, in a tight loop: its step time (p50,
    /// p99, max; ns) and the allocations a step makes.
    BenchStage(bench_stage::BenchStageArgs),
    /// Measure end-to-end latency: run a pipeline in real time and record, per tick, the time
    /// from the first stage's step (the sensor sample) to the last stage's step (the drive
    /// write); write report.md, report.json and latency.svg.
    Bench(bench::BenchArgs),
    /// Run a pipeline over a grid of variables on the simulated clock, in parallel over the
    /// CPUs, and tabulate every run's summary: runs/NAME/sweep.md, sweep.csv, sweep.svg. For
    /// example `pliant sweep --scenario bottle_speed --var rate_hz=100,250,1000,4000
    /// --var speed=0.10,0.17,0.24`. `rate_hz` is the loop rate; other names are the pipeline's
    /// variables (`speed`: every target's approach speed in the default pipeline).
    Sweep(sweep::SweepArgs),
    /// Replace a stage of a running pipeline, at a tick boundary, without stopping it: the
    /// new plugin must have the same ports, and the stage must be marked `swappable: true`.
    Swap(swap::SwapArgs),
    /// Send a value into a port of a running pipeline (from another process).
    Send(send::SendArgs),
    /// Create something new from a template.
    New(new::NewArgs),
    /// Write the URDF of a robot description (RON), for robotics tools (Foxglove, RViz,
    /// Pinocchio): `pliant urdf robots/thesis_arm.ron --out robots/thesis_arm.urdf`.
    Urdf(urdf::UrdfArgs),
    /// Serve a running pipeline to Foxglove (or Lichtblick) over the Foxglove WebSocket
    /// protocol, live: every port as a JSON channel and, with `--file`, the 3-D scene (the arm
    /// from its URDF on `/tf`, the wrench, target, detour point and obstacles on `/scene`).
    /// Loopback by default; read-only.
    View(view::ViewArgs),
}

impl Command {
    /// A tool's `--remote`, if it has one.
    pub fn remote(&self) -> Option<&crate::bridge::RemoteArgs> {
        match self {
            Command::Record(a) => Some(&a.remote),
            Command::Top(a) => Some(&a.remote),
            Command::Echo(a) => Some(&a.remote),
            Command::Send(a) => Some(&a.remote),
            Command::View(a) => Some(&a.remote),
            _ => None,
        }
    }

    /// Runs the command.
    pub fn run(self) -> Result<Done, CliError> {
        match self {
            Command::Run(a) => run::run(a),
            Command::Record(a) => record::run(&a),
            Command::Diff(a) => diff::run(&a),
            Command::Replay(a) => replay::run(&a),
            Command::Top(a) => top::run(&a),
            Command::Check(a) => check::run(&a),
            Command::Graph(a) => graph::run(&a),
            Command::Plugins => plugins::run(),
            Command::Echo(a) => echo::run(&a),
            Command::BenchStage(a) => bench_stage::run(&a),
            Command::Bench(a) => bench::run(&a),
            Command::Sweep(a) => sweep::run(&a),
            Command::Swap(a) => swap::run(&a),
            Command::Send(a) => send::run(&a),
            Command::New(a) => new::run(&a),
            Command::Urdf(a) => urdf::run(&a),
            Command::View(a) => view::run(&a),
        }
    }
}
