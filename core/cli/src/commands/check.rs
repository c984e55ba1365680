//! `pliant check`: validate a pipeline file (and its plugins, configs, wiring) without
//! running it.

use pliant_runtime::plugin::PluginSearch;

use crate::args::{PipelineArg, RunVars};
use crate::error::{CliError, Done};

/// `pliant check`.
#[derive(clap::Args)]
pub struct CheckArgs {
    #[command(flatten)]
    pub pipeline: PipelineArg,
    /// The variables it is checked with, as `pliant run` would run it.
    #[command(flatten)]
    pub vars: RunVars,
}

pub fn run(a: &CheckArgs) -> Result<Done, CliError> {
    let file = a.pipeline.file.as_str();
    let (plan, _instances) =
        pliant_runtime::check_with(file, &PluginSearch::from_env(), &a.vars.pairs())?;
    {
        {
            let ports = plan
                .groups
                .iter()
                .map(|g| g.layout.slots.len())
                .sum::<usize>();
            Ok(Done::Said(format!(
                "ok: pipeline `{}` in {file}: {} stages, {ports} ports, frame of {} bytes; order: {}",
                plan.file.config.name,
                plan.stages.len(),
                plan.groups.iter().map(|g| g.layout.bytes()).sum::<usize>(),
                plan.stages
                    .iter()
                    .map(|s| s.name.as_str())
                    .collect::<Vec<_>>()
                    .join(" → ")
            )))
        }
    }
}
