//! `pliant`: run, check and inspect pliant pipelines.
//!
//! This file parses the command line and hands it to its command; each command lives in
//! `commands/<command>.rs` with its arguments, and ends in [`error::Done`] or
//! [`error::CliError`], printed and mapped to the exit code in one place ([`error::finish`]).
//! What several commands take is written once in [`args`]; how `pliant` starts itself, in
//! [`children`].

use std::process::ExitCode;

use clap::Parser;

mod alloc_count;
mod args;
mod bridge;
mod children;
mod commands;
mod encoding;
mod error;
mod foxglove_ws;
mod recording;
mod run_folder;
mod scene;
mod supervisor;

/// pliant: a real-time robot force-control runtime built from stage plugins.
#[derive(Parser)]
#[command(name = "pliant", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: commands::Command,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // With `--remote`, the tool works on a mirror of the remote pipeline under a prefix of
    // its own, kept while it runs.
    let _mirror = match cli.command.remote().map(bridge::Bridge::mirror).transpose() {
        Ok(m) => m.flatten(),
        Err(e) => return error::finish(Err(error::CliError::Failed(e))),
    };
    error::finish(cli.command.run())
}
