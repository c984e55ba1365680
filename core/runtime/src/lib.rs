//! # pliant-runtime
//!
//! Reads a pipeline file ([`config`]), loads the stage plugins it names ([`plugin`]), checks
//! the wiring and orders the stages ([`graph`]), lays out their ports in a per-tick frame of
//! shared memory ([`frame`], [`transport`]) and steps them at the configured rate
//! ([`scheduler`]). Every error about the file is a located [`diag::Diagnostic`].
//!
//! ```no_run
//! use pliant_runtime::{check, scheduler};
//! let (plan, stages) = check("pipeline.ron")?; // located diagnostics
//! let summary = scheduler::run(&plan, stages, scheduler::RunOptions::new())?; // a RunError
//! println!("{summary}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod config;
pub mod diag;
pub mod floor;
pub mod frame;
pub mod graph;
pub mod latency;
pub mod os;
pub mod plugin;
pub mod scheduler;
pub mod spans;
pub mod stats;
pub mod swap;
#[cfg(test)]
mod testing;
pub mod transport;
pub mod wake;

use diag::Diagnostics;
use graph::Plan;
use plugin::{PluginSearch, StageInstance};

/// Loads, validates and instantiates the pipeline at `path` with the default plugin search.
/// This is what `pliant check` does (and `pliant run` before it runs).
pub fn check(path: &str) -> Result<(Plan, Vec<StageInstance>), Diagnostics> {
    check_with(path, &PluginSearch::from_env(), &[])
}

/// [`check`] with an explicit plugin search path and variable overrides (`name`, `value`).
pub fn check_with(
    path: &str,
    search: &PluginSearch,
    vars: &[(String, String)],
) -> Result<(Plan, Vec<StageInstance>), Diagnostics> {
    let mut file = config::PipelineFile::load(path)?;
    file.check_vars(vars)?;
    for (k, v) in vars {
        file.set_var(k, v);
    }
    let plan = Plan::build(file, search)?;
    let instances = plan.instantiate()?;
    Ok((plan, instances))
}
