//! `pliant replay IN.mcap [FILE] --out OUT.mcap`: re-runs a pipeline on a recording. The
//! source stages — by default those with no wired `inputs` (in `pipeline.ron` the sensor and
//! the targets) — are not run: their recorded outputs take their place, tick by tick. Every
//! other stage runs again, the simulated drive included, so the replay is closed-loop through
//! the drive and open-loop through the sensor (its readings are the recorded ones, whatever
//! the arm now does). `--replay sensor,targets,drive` makes the drive's joints recorded too
//! (open loop). The replay runs in one process, whatever groups the file has.

use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::scheduler::{self, replay::Replay};

use crate::recording::Recording;

/// What to replay.
pub struct ReplayPlan {
    /// The recording.
    pub input: String,
    /// The pipeline to run (default: the recorded one's file).
    pub file: Option<String>,
    /// Record the replay here.
    pub out: Option<String>,
    /// 0: as fast as possible (simulated clock); 1: in real time.
    pub speed: f64,
    /// The stages fed from the recording (default: those with no wired inputs).
    pub stages: Option<Vec<String>>,
    /// Variables over the recorded ones.
    pub vars: Vec<(String, String)>,
    /// Do not print stage failures as they happen.
    pub quiet: bool,
}

/// Runs the replay; the run's summary.
pub fn replay(p: &ReplayPlan) -> Result<String, String> {
    let rec = Recording::read(&p.input)?;
    let file = match &p.file {
        Some(f) => f.clone(),
        None => rec.metadata.get("pipeline_file").cloned().ok_or_else(|| {
            format!(
                "{} does not say which pipeline file it was recorded from: name one (`pliant replay {} pipeline.ron`)",
                p.input, p.input
            )
        })?,
    };
    let mut vars: Vec<(String, String)> = rec
        .metadata
        .get("vars")
        .map(|v| {
            v.lines()
                .filter_map(|l| l.split_once('='))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .unwrap_or_default();
    // The replay's own run folder, so the original run's log stays.
    let mut f = pliant_runtime::config::PipelineFile::load(&file).map_err(|d| d.to_string())?;
    let run_name = vars
        .iter()
        .find(|(k, _)| k == "run_name")
        .map(|(_, v)| v.clone())
        .or_else(|| {
            f.config
                .vars
                .iter()
                .find(|(k, _)| k == "run_name")
                .map(|(_, v)| v.clone())
        });
    if let Some(name) = run_name {
        vars.retain(|(k, _)| k != "run_name");
        vars.push(("run_name".into(), format!("{name}-replay")));
    }
    for (k, v) in &p.vars {
        vars.retain(|(x, _)| x != k);
        vars.push((k.clone(), v.clone()));
    }
    for (k, v) in &vars {
        f.set_var(k, v);
    }
    f.config.clock = if p.speed == 0.0 {
        pliant_runtime::config::Clock::Simulated
    } else if p.speed == 1.0 {
        pliant_runtime::config::Clock::RealTime
    } else {
        return Err(format!(
            "--speed {}: write 0 (as fast as possible) or 1 (real time)",
            p.speed
        ));
    };
    f.config.groups.clear();
    f.config.duration_s = None;
    let stages = match &p.stages {
        Some(s) => s.clone(),
        None => f
            .config
            .stages
            .iter()
            .filter(|s| s.inputs.is_empty())
            .map(|s| s.name.clone())
            .collect(),
    };
    for s in &stages {
        if !f.config.stages.iter().any(|c| c.name == *s) {
            return Err(format!(
                "--replay names `{s}`, which is not a stage of {file} (its stages: {})",
                f.config
                    .stages
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    }
    let plan = pliant_runtime::graph::Plan::build(f, &PluginSearch::from_env())
        .map_err(|d| d.to_string())?;
    let instances = plan.instantiate().map_err(|d| d.to_string())?;
    let replay = Replay {
        stages: stages.clone(),
        frames: std::sync::Arc::new(rec.groups),
    };
    let ticks = replay.last_tick();
    if ticks == 0 {
        return Err(format!("{} holds no ticks", p.input));
    }
    eprintln!(
        "replaying {} ({ticks} ticks) through {file}: {} from the recording, every other stage run again",
        p.input,
        stages.join(", ")
    );
    let recorder = match &p.out {
        Some(out) => Some(crate::record::Recorder::start(out, &file, &vars, true)?),
        None => None,
    };
    let mut options = scheduler::RunOptions::new();
    options.max_ticks = Some(ticks);
    options.report_events = !p.quiet;
    options.recorder = recorder.is_some();
    options.replay = Some(replay);
    let result = scheduler::run(&plan, instances, options).map_err(|e| e.to_string());
    if let Some(r) = recorder {
        r.finish_result()?;
    }
    result.map(|s| s.to_string())
}
