//! `pliant swap`: replace a stage of a running pipeline at a tick boundary.

use std::time::Duration;

use pliant_runtime::transport;

use crate::error::{CliError, Done};

/// `pliant swap`.
#[derive(clap::Args)]
pub struct SwapArgs {
    /// The stage to replace, e.g. `detour`.
    pub stage: String,
    /// The plugin to put in its place: a name (PLIANT_PLUGIN_DIR, next to `pliant`) or a
    /// path to a plugin file.
    pub plugin: String,
    /// Its config (RON), e.g. `--config '(gain: 300.0)'`; default: the stage's own if the
    /// plugin stays the same, else `()`.
    #[arg(long)]
    pub config: Option<String>,
    /// The pipeline, when more than one runs.
    #[arg(long)]
    pub pipeline: Option<String>,
    /// How long to wait for the pipeline (while it starts) and for its answer [s].
    #[arg(long, default_value = "10", value_parser = crate::args::wait)]
    pub timeout: Duration,
}

/// `pliant swap`: asks the running pipeline to replace a stage and waits for its answer.
pub fn run(a: &SwapArgs) -> Result<Done, CliError> {
    swap(a).map(Done::Said).map_err(CliError::Failed)
}

fn swap(a: &SwapArgs) -> Result<String, String> {
    use pliant_runtime::swap::{SwapReply, SwapRequest};
    let (stage, plugin, config, pipeline) = (
        a.stage.as_str(),
        a.plugin.as_str(),
        a.config.clone(),
        a.pipeline.clone(),
    );
    let limit = a.timeout;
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
                "pipeline `{pipeline}` did not answer within {} s; is the group running stage `{stage}` alive?",
                limit.as_secs_f64()
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
