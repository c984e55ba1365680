//! `pliant replay IN.mcap [FILE] --out OUT.mcap`: re-runs a pipeline on a recording. The
//! source stages — by default those with no wired `inputs` (in `pipeline.ron` the sensor and
//! the targets) — are not run: their recorded outputs take their place, tick by tick. Every
//! other stage runs again, the simulated drive included, so the replay is closed-loop through
//! the drive and open-loop through the sensor (its readings are the recorded ones, whatever
//! the arm now does). `--replay sensor,targets,drive` makes the drive's joints recorded too
//! (open loop). The replay runs in one process, whatever groups the file has.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::mpsc::{Receiver, sync_channel};
use std::sync::{Arc, Mutex};

use pliant_runtime::plugin::PluginSearch;
use pliant_runtime::scheduler::replay::{RecordedFrames, Replay};
use pliant_runtime::scheduler::{self};

use crate::args::Vars;
use crate::error::{CliError, Done};
use crate::recording::{Item, Overview, Reader, RecordingError};

/// Frames read from the recording while the replay runs, on a thread of their own, a
/// bounded number ahead of the tick: memory stays constant however long the recording.
struct StreamedFrames {
    from_reader: Receiver<(Arc<str>, u64, Vec<u8>)>,
    pending: HashMap<Arc<str>, VecDeque<(u64, Vec<u8>)>>,
    current: HashMap<Arc<str>, (u64, Vec<u8>)>,
    ended: bool,
}

impl StreamedFrames {
    /// Streams the frames of `groups` from `path`.
    fn start(path: &str, groups: Vec<String>) -> Result<StreamedFrames, RecordingError> {
        let mut reader = Reader::open(path)?;
        let (to_replay, from_reader) = sync_channel(1024);
        std::thread::Builder::new()
            .name("replay-reader".into())
            .spawn(move || {
                loop {
                    match reader.next_item() {
                        Ok(Some(Item::Frame { group, seq, data })) => {
                            if groups.iter().any(|g| **g == *group)
                                && to_replay.send((group, seq, data)).is_err()
                            {
                                return; // the replay ended
                            }
                        }
                        Ok(Some(_)) => {}
                        Ok(None) => return,
                        Err(e) => {
                            eprintln!("error: {e}");
                            return;
                        }
                    }
                }
            })
            .map_err(|e| RecordingError::Unreadable(format!("cannot start reading {path}: {e}")))?;
        Ok(StreamedFrames {
            from_reader,
            pending: HashMap::new(),
            current: HashMap::new(),
            ended: false,
        })
    }
}

impl RecordedFrames for StreamedFrames {
    fn frame(&mut self, group: &str, seq: u64) -> Option<&[u8]> {
        if self.current.get(group).is_some_and(|(s, _)| *s == seq) {
            return self.current.get(group).map(|(_, d)| d.as_slice());
        }
        loop {
            if let Some(q) = self.pending.get_mut(group) {
                while q.front().is_some_and(|(s, _)| *s < seq) {
                    q.pop_front();
                }
                match q.front() {
                    Some((s, _)) if *s == seq => {
                        let (key, _) = self.pending.get_key_value(group).expect("there");
                        let key = key.clone();
                        let frame = self.pending.get_mut(group)?.pop_front()?;
                        self.current.insert(key.clone(), frame);
                        return self.current.get(&key).map(|(_, d)| d.as_slice());
                    }
                    Some(_) => return None, // the recording skips this tick
                    None => {}
                }
            }
            if self.ended {
                return None;
            }
            match self.from_reader.recv() {
                Ok((g, s, d)) => self.pending.entry(g).or_default().push_back((s, d)),
                Err(_) => self.ended = true,
            }
        }
    }
}

/// `pliant replay`.
#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recording.
    pub input: String,
    /// The pipeline to run (default: the file the recording was made from), for example
    /// one with another detour rule.
    pub file: Option<String>,
    /// Record the replay to this MCAP file.
    #[arg(long, short = 'o')]
    pub out: Option<String>,
    /// 0: as fast as possible; 1: in real time.
    #[arg(long, default_value = "0", value_parser = speed)]
    pub speed: f64,
    /// The stages fed from the recording, e.g. `sensor,targets,drive` for an open-loop
    /// replay (default: the stages without wired inputs).
    #[arg(long = "replay", value_delimiter = ',')]
    pub stages: Option<Vec<String>>,
    /// Variables over the recorded ones.
    #[command(flatten)]
    pub vars: Vars,
    /// Do not print stage failures as they happen.
    #[arg(long)]
    pub quiet: bool,
}

/// `--speed`: 0 or 1.
fn speed(text: &str) -> Result<f64, String> {
    match text.trim().parse::<f64>() {
        Ok(s) if s == 0.0 || s == 1.0 => Ok(s),
        _ => Err(format!(
            "write 0 (as fast as possible) or 1 (real time), not {text}"
        )),
    }
}

/// Runs the replay; the run's summary.
pub fn run(p: &ReplayArgs) -> Result<Done, CliError> {
    // The whole file is checked first: a damaged recording replays nothing.
    let rec = Overview::of(&p.input)?;
    if rec.cut_short {
        eprintln!(
            "note: {} ends early (a recorder stopped outright); it is replayed up to its last whole chunk",
            p.input
        );
    }
    let file = match &p.file {
        Some(f) => f.clone(),
        None => rec.metadata.get("pipeline_file").cloned().ok_or_else(|| {
            format!(
                "{} does not say which pipeline file it was recorded from: name one (`pliant replay {} pipeline.ron`)",
                p.input, p.input
            )
        })?,
    };
    let (f, vars) = replay_file(p, &rec, &file)?;
    let stages = replayed_stages(p, &f, &file)?;
    let plan = pliant_runtime::graph::Plan::build(f, &PluginSearch::from_env())?;
    let instances = plan.instantiate()?;
    // Only the groups that hold a replayed stage's port are streamed.
    let layouts: BTreeMap<String, _> = rec
        .groups
        .iter()
        .map(|(g, o)| (g.clone(), o.layout.clone()))
        .collect();
    let streamed: Vec<String> = layouts
        .iter()
        .filter(|(_, l)| l.slots.iter().any(|s| stages.contains(&s.stage)))
        .map(|(g, _)| g.clone())
        .collect();
    let ticks = rec.groups.values().map(|g| g.last_tick).max().unwrap_or(0);
    if ticks == 0 {
        return Err(CliError::Failed(format!("{} holds no ticks", p.input)));
    }
    let frames = StreamedFrames::start(&p.input, streamed)?;
    let replay = Replay {
        stages: stages.clone(),
        layouts,
        last_tick: ticks,
        frames: Arc::new(Mutex::new(Box::new(frames))),
    };
    eprintln!(
        "replaying {} ({ticks} ticks) through {file}: {} from the recording, every other stage run again",
        p.input,
        stages.join(", ")
    );
    let recorder = match &p.out {
        Some(out) => Some(crate::commands::record::Recorder::start(
            out,
            &file,
            &vars,
            true,
            crate::commands::record::Encoding::Json,
        )?),
        None => None,
    };
    let mut options = scheduler::RunOptions::new();
    options.max_ticks = Some(ticks);
    options.report_events = !p.quiet;
    options.recorder = recorder.is_some();
    options.replay = Some(replay);
    let result = scheduler::run(&plan, instances, options)
        .map(|s| s.to_string())
        .map_err(|e| e.to_string());
    crate::commands::record::finish_run(recorder, result)
}

/// The pipeline file as the replay runs it: the recording's variables (its own run folder,
/// `NAME-replay`, so the original run's log stays), the command line's over them, one
/// process, the clock `--speed` asks for, no duration. Notes a file that is not the text
/// recorded.
fn replay_file(
    p: &ReplayArgs,
    rec: &Overview,
    file: &str,
) -> Result<(pliant_runtime::config::PipelineFile, Vec<(String, String)>), CliError> {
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
    let mut f = pliant_runtime::config::PipelineFile::load(file)?;
    if let Some(recorded) = rec.metadata.get("pipeline_text")
        && *recorded != f.text
    {
        let differ = recorded
            .lines()
            .zip(f.text.lines())
            .filter(|(a, b)| a != b)
            .count()
            + recorded.lines().count().abs_diff(f.text.lines().count());
        eprintln!(
            "note: {file} is not the text {} was recorded from ({differ} line{} differ): the replay runs {file} as it is now",
            p.input,
            if differ == 1 { "" } else { "s" }
        );
    }
    if let Some(name) = crate::run_folder::run_name(&f, &vars) {
        // A folder of its own: the original run's log stays, and so does an earlier replay's.
        let name = crate::run_folder::free_name(&format!("{name}-replay"));
        vars.retain(|(k, _)| k != "run_name");
        vars.push(("run_name".into(), name));
    }
    for (k, v) in &p.vars.pairs() {
        vars.retain(|(x, _)| x != k);
        vars.push((k.clone(), v.clone()));
    }
    for (k, v) in &vars {
        f.set_var(k, v);
    }
    // `--speed` is 0 or 1 (its parser).
    f.config.clock = if p.speed == 0.0 {
        pliant_runtime::config::Clock::Simulated
    } else {
        pliant_runtime::config::Clock::RealTime
    };
    f.config.groups.clear();
    f.config.duration_s = None;
    Ok((f, vars))
}

/// The stages whose outputs come from the recording: `--replay`'s (each a stage of the file),
/// else the sources (the stages without inputs).
fn replayed_stages(
    p: &ReplayArgs,
    f: &pliant_runtime::config::PipelineFile,
    file: &str,
) -> Result<Vec<String>, CliError> {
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
            return Err(CliError::Failed(format!(
                "--replay names `{s}`, which is not a stage of {file} (its stages: {})",
                f.config
                    .stages
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    }
    Ok(stages)
}
