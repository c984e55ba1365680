//! The swap server: a thread beside a group's tick thread (never on it) that takes requests
//! from `pliant swap` over the pipeline's control services (and, under `pliant run --watch`,
//! edits of the pipeline file and rebuilt libraries), admits the new plugin
//! ([`super::admission`]), creates and starts it, hands it to the tick thread
//! ([`super::handoff`]), stops and destroys the old one it gets back, and answers.
//! It knows nothing of the scheduler: what it tells `pliant top` goes through [`SwapWitness`].

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use pliant_sdk::abi::TickInfo;

use crate::config::PipelineFile;
use crate::graph::Plan;
use crate::graph::groups::StageBinding;
use crate::plugin::{CallError, Plugin, StageInstance};

use super::admission::{PortMapping, port_mapping};
use super::handoff::{FirstStep, Prepared, Retired, TickSide};
use super::wire::{SwapRecord, SwapReply, SwapRequest};
use crate::transport::{IpcNode, TextPublisher};

/// What the server says the most of (later ones are printed, not kept).
const MAX_SAID: usize = 1000;

/// Where the server tells what it did beyond its log: the group's status board, which
/// `pliant top` shows (implemented by the scheduler's board; the server does not know it).
pub(crate) trait SwapWitness: Send + Sync {
    /// A plugin left its stage at `row.until_tick`, with these figures.
    fn retired(&self, row: &crate::stats::StageStats);
}

/// A library file as `--watch` sees it: inode, size and modification time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct LibraryStamp {
    ino: u64,
    size: u64,
    mtime: Option<SystemTime>,
}

impl LibraryStamp {
    fn of(path: &Path) -> Option<LibraryStamp> {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(path).ok()?;
        Some(LibraryStamp {
            ino: m.ino(),
            size: m.size(),
            mtime: m.modified().ok(),
        })
    }
}

/// The most files of a stage's config `--watch` looks at.
const MAX_WATCHED_FILES: usize = 16;

/// What `--watch` looks at for one swappable stage: its plugin's library, and the regular
/// files its config names (a Python stage's module, a table a stage reads), as last seen.
#[derive(Clone, Debug, PartialEq, Eq)]
struct Sources {
    library: Option<LibraryStamp>,
    files: Vec<(PathBuf, Option<LibraryStamp>)>,
}

impl Sources {
    fn of(library: &Path, config_text: &str) -> Sources {
        Sources {
            library: LibraryStamp::of(library),
            files: config_files(config_text)
                .into_iter()
                .map(|p| {
                    let stamp = LibraryStamp::of(&p);
                    (p, stamp)
                })
                .collect(),
        }
    }

    /// The same library and files, looked at again.
    fn again(&self, library: &Path) -> Sources {
        Sources {
            library: LibraryStamp::of(library),
            files: self
                .files
                .iter()
                .map(|(p, _)| (p.clone(), LibraryStamp::of(p)))
                .collect(),
        }
    }

    /// The files whose stamp differs from `earlier`'s.
    fn changed_files(&self, earlier: &Sources) -> Vec<&Path> {
        self.files
            .iter()
            .zip(&earlier.files)
            .filter(|(now, then)| now.1 != then.1)
            .map(|(now, _)| now.0.as_path())
            .collect()
    }
}

/// The regular files a stage's config names: every string value (at any depth) that is the
/// path of a regular file, relative to the working directory like every path of a pipeline
/// file; at most [`MAX_WATCHED_FILES`]. A device (`/dev/ttyUSB0`), a folder or a name that is
/// no file is not one.
fn config_files(config_text: &str) -> Vec<PathBuf> {
    fn walk(v: &ron::Value, out: &mut Vec<PathBuf>) {
        match v {
            ron::Value::String(s) if !s.is_empty() && s.len() < 4096 => {
                let p = PathBuf::from(s);
                if out.len() < MAX_WATCHED_FILES
                    && !out.contains(&p)
                    && std::fs::metadata(&p).is_ok_and(|m| m.is_file())
                {
                    out.push(p);
                }
            }
            ron::Value::Option(Some(v)) => walk(v, out),
            ron::Value::Seq(items) => items.iter().for_each(|i| walk(i, out)),
            ron::Value::Map(map) => map.iter().for_each(|(_, v)| walk(v, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    if let Ok(value) = pliant_sdk::parse_config::<ron::Value>(config_text) {
        walk(&value, &mut out);
    }
    out
}

/// A swap done and not yet answered: the answer waits for the new plugin's first step.
struct Awaiting {
    id: Option<u64>,
    record: SwapRecord,
    since: Instant,
}

/// What the server recorded, merged into the run's summary.
#[derive(Default)]
pub(crate) struct SwapLog {
    pub records: Vec<SwapRecord>,
    /// What the server said, with the tick it said it at (printed as it happens when the
    /// run reports events).
    pub events: Vec<(u64, String)>,
    /// Print each event to stderr as it happens.
    pub report: bool,
    /// The step statistics of every plugin swapped out, until the tick it left.
    pub earlier_runs: Vec<crate::stats::StageStats>,
}

/// One stage of the group as the server knows it.
struct StageView {
    name: String,
    plugin: Arc<Plugin>,
    config_text: String,
    swappable: bool,
    binding: StageBinding,
}

/// How often an idle server looks for a request or an edit of the watched file [ms].
const IDLE_POLL_MS: u64 = 50;

/// What the server needs from the runner.
pub(crate) struct ServerSetup {
    pub plan: Plan,
    pub group: usize,
    pub prefix: String,
    pub period_ns: u64,
    pub simulated: bool,
    pub report_events: bool,
    /// `Some(vars)`: follow edits of the pipeline file (`--var` overrides to re-apply).
    pub watch: Option<Vec<(String, String)>>,
    /// Per stage of the group (execution order): where its inputs and outputs are.
    pub bindings: Vec<StageBinding>,
    /// The group's status board (`pliant top`): a swapped-out plugin's row goes on it.
    pub board: Option<Arc<dyn SwapWitness>>,
}

/// The running server: a thread and the flag that ends it.
pub(crate) struct SwapServer {
    shutdown: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<SwapLog>>,
    log: Arc<Mutex<SwapLog>>,
}

impl SwapServer {
    /// Starts the server thread.
    pub fn spawn(setup: ServerSetup) -> (SwapServer, TickSide) {
        let (prepared_tx, prepared_rx) = sync_channel::<Prepared>(1);
        let (retired_tx, retired_rx) = sync_channel::<Retired>(1);
        let seq = Arc::new(AtomicU64::new(0));
        let first_step = Arc::new(AtomicU64::new(0));
        let shutdown = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(SwapLog {
            earlier_runs: Vec::new(),
            records: Vec::new(),
            events: Vec::new(),
            report: setup.report_events,
        }));
        let mut state = Server::new(setup, prepared_tx, retired_rx, seq.clone(), log.clone());
        state.first_step = first_step.clone();
        let flag = shutdown.clone();
        let thread = std::thread::Builder::new()
            .name("pliant swap".into())
            .spawn(move || state.run(&flag))
            .ok();
        (
            SwapServer {
                shutdown,
                thread,
                log,
            },
            TickSide {
                incoming: prepared_rx,
                retired: retired_tx,
                seq,
                first_step,
            },
        )
    }

    /// Ends the server (after the swap it is finishing, if any) and returns its log.
    pub fn finish(mut self) -> SwapLog {
        self.shutdown.store(true, Ordering::Relaxed);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(log)) => log,
            _ => core::mem::take(&mut *self.log.lock().unwrap_or_else(|p| p.into_inner())),
        }
    }
}

impl Drop for SwapServer {
    fn drop(&mut self) {
        self.shutdown.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A swap handed to the tick thread and not yet answered.
struct InFlight {
    id: Option<u64>,
    by: String,
    index: usize,
    plugin: Arc<Plugin>,
    config_text: String,
    binding: StageBinding,
}

/// An edit of the pipeline file, created and waiting to be started and swapped in.
struct Edit {
    index: usize,
    map: PortMapping,
    instance: StageInstance,
    config_text: String,
}

/// The pipeline file under `--watch`.
struct Watch {
    path: PathBuf,
    vars: Vec<(String, String)>,
    modified: Option<SystemTime>,
    text: String,
    last_check: Instant,
    /// What each swappable stage is made of as last seen (its library, the files its config
    /// names): a change is swapped in once the files stand still for one look.
    sources: Vec<Option<Sources>>,
    /// Per stage: changed sources seen once (swapped in when the next look sees them again).
    settling: Vec<Option<Sources>>,
    /// The last reason the file could not be read (said once, until it reads again).
    unreadable: Option<String>,
}

struct Server {
    plan: Plan,
    group: usize,
    prefix: String,
    period_ns: u64,
    simulated: bool,
    stages: Vec<StageView>,
    prepared: SyncSender<Prepared>,
    retired: Receiver<Retired>,
    seq: Arc<AtomicU64>,
    in_flight: Option<InFlight>,
    answered: VecDeque<(u64, String)>,
    watch: Option<Watch>,
    /// Edits of the pipeline file waiting to be swapped in.
    edits: VecDeque<Edit>,
    log: Arc<Mutex<SwapLog>>,
    /// Written by the tick thread: how the last swapped-in stage's first step went.
    first_step: Arc<AtomicU64>,
    /// The swap done last, its answer waiting for the new plugin's first step.
    awaiting: Option<Awaiting>,
    board: Option<Arc<dyn SwapWitness>>,
}

impl Server {
    fn new(
        setup: ServerSetup,
        prepared: SyncSender<Prepared>,
        retired: Receiver<Retired>,
        seq: Arc<AtomicU64>,
        log: Arc<Mutex<SwapLog>>,
    ) -> Server {
        let plan = setup.plan;
        let stages: Vec<StageView> = plan.groups[setup.group]
            .stages
            .iter()
            .zip(setup.bindings)
            .map(|(&k, binding)| {
                let s = &plan.stages[k];
                StageView {
                    name: s.name.clone(),
                    plugin: s.plugin.clone(),
                    config_text: s.config_text.clone(),
                    swappable: plan.file.config.stages[s.file_index].swappable,
                    binding,
                }
            })
            .collect();
        let watch = setup.watch.map(|vars| {
            let path = PathBuf::from(&plan.file.path);
            Watch {
                modified: std::fs::metadata(&path).and_then(|m| m.modified()).ok(),
                text: plan.file.text.clone(),
                sources: stages
                    .iter()
                    .map(|s: &StageView| {
                        s.swappable
                            .then(|| Sources::of(&s.plugin.path, &s.config_text))
                    })
                    .collect(),
                settling: vec![None; stages.len()],
                path,
                vars,
                last_check: Instant::now(),
                unreadable: None,
            }
        });
        Server {
            group: setup.group,
            prefix: setup.prefix,
            period_ns: setup.period_ns,
            simulated: setup.simulated,
            plan,
            stages,
            prepared,
            retired,
            seq,
            in_flight: None,
            answered: VecDeque::new(),
            watch,
            edits: VecDeque::new(),
            log,
            first_step: Arc::new(AtomicU64::new(0)),
            awaiting: None,
            board: setup.board.clone(),
        }
    }

    fn event(&self, text: String) {
        let tick = self.seq.load(Ordering::Relaxed);
        let mut log = self.log.lock().unwrap_or_else(|p| p.into_inner());
        if log.report {
            // One write: group processes share the supervisor's stderr.
            use std::io::Write as _;
            let _ = std::io::stderr().write_all(format!("{text}\n").as_bytes());
        }
        if log.events.len() < MAX_SAID {
            log.events.push((tick, text));
        }
    }

    fn tick_info(&self) -> TickInfo {
        let seq = self.seq.load(Ordering::Relaxed);
        let stamp_ns = if self.simulated {
            seq * self.period_ns
        } else {
            0
        };
        TickInfo::new(seq, stamp_ns, self.period_ns, self.simulated)
    }

    fn run(mut self, shutdown: &AtomicBool) -> SwapLog {
        let pipeline = self.plan.file.config.name.clone();
        let group_name = self.plan.groups[self.group].name.clone();
        let ports = IpcNode::new(
            &self.prefix,
            &format!("pliant-{pipeline}-{group_name}-swap"),
        )
        .and_then(|ipc| ipc.swap_server(&pipeline).map(|p| (ipc, p)));
        let (_ipc, (requests, replies)) = match ports {
            Ok(x) => x,
            Err(e) => {
                self.event(format!("group `{group_name}`: live swap unavailable: {e}"));
                return core::mem::take(&mut *self.log.lock().unwrap_or_else(|p| p.into_inner()));
            }
        };
        while !shutdown.load(Ordering::Relaxed) {
            self.collect_retired(&replies);
            self.answer_after_first_step(&replies, false);
            if self.in_flight.is_none() && self.awaiting.is_none() {
                if !self.edits.is_empty() {
                    self.apply_next_edit();
                    continue;
                }
                if let Some(text) = requests.receive() {
                    self.handle_request(&text, &replies);
                    continue;
                }
                self.poll_watch();
            }
            // Every 10 ms while a swap goes on (its hand-over, its first step, its answer);
            // idle, every 50 ms: a request or an edit of the file waits at most that long, and
            // the thread wakes 20 times a second instead of 100 (a wake-up may land on the
            // CPU of an unpinned loop).
            let busy =
                self.in_flight.is_some() || self.awaiting.is_some() || !self.edits.is_empty();
            std::thread::sleep(Duration::from_millis(if busy { 10 } else { IDLE_POLL_MS }));
        }
        // The runner ends: finish a swap it already took; one it did not take is dropped
        // with the channel (its stage is stopped and destroyed then).
        self.collect_retired(&replies);
        self.answer_after_first_step(&replies, true);
        let _ = requests;
        core::mem::take(&mut *self.log.lock().unwrap_or_else(|p| p.into_inner()))
    }

    fn reply(&mut self, replies: &TextPublisher, reply: SwapReply) {
        let text = reply.encode();
        let _ = replies.send(&text);
        if self.answered.len() >= 32 {
            self.answered.pop_front();
        }
        self.answered.push_back((reply.id, text));
    }

    fn handle_request(&mut self, text: &str, replies: &TextPublisher) {
        let Some(req) = SwapRequest::decode(text) else {
            return; // not a request of this version: nobody to answer
        };
        if let Some((_, earlier)) = self.answered.iter().find(|(id, _)| *id == req.id) {
            let _ = replies.send(&earlier.clone()); // a resent request: same answer
            return;
        }
        let Some(index) = self.stages.iter().position(|s| s.name == req.stage) else {
            // Another group's stage, or none: the first group answers for the pipeline.
            if self.group == 0 && !self.plan.stages.iter().any(|s| s.name == req.stage) {
                let names: Vec<&str> = self.plan.stages.iter().map(|s| s.name.as_str()).collect();
                let result = Err(format!(
                    "pipeline `{}` has no stage `{}`; its stages: {}",
                    self.plan.file.config.name,
                    req.stage,
                    names.join(", ")
                ));
                self.reply(replies, SwapReply { id: req.id, result });
            }
            return;
        };
        let base_dir = Path::new(&self.plan.file.path)
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let loaded = self
            .plan
            .search
            .load(&req.plugin, &base_dir)
            .map_err(|e| format!("plugin `{}`: {e}; {}", req.plugin, e.help()));
        let result = loaded.and_then(|plugin| {
            let config = req.config.clone().unwrap_or_else(|| {
                if plugin.path == self.stages[index].plugin.path {
                    self.stages[index].config_text.clone()
                } else {
                    "()".to_string()
                }
            });
            // A plugin whose ports depend on its config is admitted with the ports of this one.
            let plugin = self
                .plan
                .plugin_for_config(&plugin, &config)
                .map_err(|e| refused(&plugin.name, e))?;
            let map = self.admit(index, &plugin)?;
            let instance = self
                .plan
                .create_instance(plugin.clone(), &config)
                .map_err(|e| refused(&plugin.name, e))?;
            self.launch(index, map, instance, config, Some(req.id), "pliant swap")
        });
        if let Err(e) = result {
            let stage = &self.stages[index].name;
            self.event(format!(
                "swap of stage `{stage}` refused, the old stage keeps running: {e}"
            ));
            self.reply(
                replies,
                SwapReply {
                    id: req.id,
                    result: Err(e),
                },
            );
        }
    }

    /// Whether `plugin` may replace stage `index`: the stage is swappable and the ports fit.
    fn admit(&self, index: usize, plugin: &Plugin) -> Result<PortMapping, String> {
        let view = &self.stages[index];
        if !view.swappable {
            return Err(format!(
                "stage `{}` is not swappable: add `swappable: true` to it in {} and restart the pipeline to allow live swaps",
                view.name, self.plan.file.path
            ));
        }
        port_mapping(&view.plugin, plugin)
    }

    /// Starts a created replacement (admitted with `map`) and hands it to the tick thread.
    fn launch(
        &mut self,
        index: usize,
        map: PortMapping,
        mut instance: StageInstance,
        config_text: String,
        id: Option<u64>,
        by: &str,
    ) -> Result<(), String> {
        let plugin = instance.plugin.clone();
        let view = &self.stages[index];
        instance
            .start(&self.tick_info())
            .map_err(|e| format!("plugin {} {}", plugin.name, e.during("start")))?;
        // Named values go on in the stage's slot when the new plugin names the same ones;
        // other names are not kept (the frame's layout is the pipeline's).
        let values = view
            .binding
            .values
            .filter(|_| plugin.values == view.plugin.values);
        if values.is_none() && !plugin.values.is_empty() {
            self.event(format!(
                "stage `{}`: plugin {} names other values ({}) than the stage's slot: they are not recorded; restart the pipeline to record them",
                view.name,
                plugin.name,
                plugin.values.join(", ")
            ));
        }
        let view = &self.stages[index];
        let binding = StageBinding {
            inputs: map.inputs.iter().map(|&k| view.binding.inputs[k]).collect(),
            outputs: map
                .outputs
                .iter()
                .map(|&k| view.binding.outputs[k])
                .collect(),
            values,
        };
        let prepared = Prepared {
            index,
            instance,
            binding: binding.clone(),
            histogram: crate::stats::step_histogram(),
            steps: 0,
            errors: 0,
            panicked_at: None,
        };
        self.prepared
            .send(prepared)
            .map_err(|_| "the pipeline is ending".to_string())?;
        self.in_flight = Some(InFlight {
            id,
            by: by.to_string(),
            index,
            plugin,
            config_text,
            binding,
        });
        Ok(())
    }

    /// Stops and destroys a stage the tick thread swapped out, and answers its request.
    fn collect_retired(&mut self, replies: &TextPublisher) {
        let retired = match self.retired.try_recv() {
            Ok(r) => r,
            Err(TryRecvError::Empty | TryRecvError::Disconnected) => return,
        };
        let Some(flight) = self.in_flight.take() else {
            return;
        };
        let Retired { tick, stage } = retired;
        let earlier = crate::stats::StageStats {
            name: self.stages[flight.index].name.clone(),
            plugin: stage.instance.plugin.name.clone(),
            steps: stage.steps,
            errors: stage.errors,
            panicked_at: stage.panicked_at,
            mean_ns: stage.histogram.mean(),
            p99_ns: stage.histogram.value_at_quantile(0.99),
            max_ns: stage.histogram.max(),
            until_tick: Some(tick),
            earlier: Vec::new(),
        };
        if let Some(board) = &self.board {
            board.retired(&earlier);
        }
        self.log
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .earlier_runs
            .push(earlier);
        let mut old = stage.instance;
        let view = &mut self.stages[flight.index];
        let record = SwapRecord {
            tick,
            stage: view.name.clone(),
            old_plugin: old.plugin.name.clone(),
            new_plugin: flight.plugin.name.clone(),
            by: flight.by.clone(),
            library: flight.plugin.library.display().to_string(),
            hash: flight.plugin.hash.clone(),
            same_bytes: flight.plugin.hash == old.plugin.hash,
        };
        view.plugin = flight.plugin;
        view.config_text = flight.config_text;
        view.binding = flight.binding;
        if let Some(w) = &mut self.watch
            && view.swappable
        {
            // What `--watch` looks at is now the new plugin's and config's.
            w.sources[flight.index] = Some(Sources::of(&view.plugin.path, &view.config_text));
            w.settling[flight.index] = None;
        }
        let stopped = old.stop(&self.tick_info());
        drop(old);
        self.event(record.to_string());
        if let Err(e) = stopped {
            self.event(format!(
                "tick {tick}: stage `{}`: the swapped-out plugin {} failed to stop: {e}",
                record.stage, record.old_plugin
            ));
        }
        self.log
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .records
            .push(record.clone());
        // Answered once the new plugin has stepped: a plugin that panics on its first step
        // is a failed swap, not a done one.
        self.awaiting = Some(Awaiting {
            id: flight.id,
            record,
            since: Instant::now(),
        });
        self.answer_after_first_step(replies, false);
    }

    /// Answers the swap done last once its new plugin has stepped (or failed to), or when
    /// the run ends or 2 s pass without a step (a group that waits for others).
    fn answer_after_first_step(&mut self, replies: &TextPublisher, ending: bool) {
        let Some(a) = &self.awaiting else { return };
        let tick = a.record.tick;
        let outcome = FirstStep::decode(self.first_step.load(Ordering::Acquire))
            .filter(|(seq, _)| *seq >= tick);
        let result = match outcome {
            Some((_, FirstStep::Stepped)) => Ok(a.record.clone()),
            Some((seq, FirstStep::Panicked)) => Err(format!(
                "{}, but the new plugin panicked on its first step (tick {seq}): stage `{}` is not stepped again and its outputs stay stale (the safety stage holds); swap it back with `pliant swap {} {}`",
                a.record, a.record.stage, a.record.stage, a.record.old_plugin
            )),
            Some((seq, FirstStep::Failed)) => Err(format!(
                "{}, but the new plugin failed its first step (tick {seq}): {} now runs in stage `{}` and fails there (the run's log says why); swap it back with `pliant swap {} {}`",
                a.record, a.record.new_plugin, a.record.stage, a.record.stage, a.record.old_plugin
            )),
            None if ending => Err(format!(
                "{}, but the pipeline ended before the new plugin stepped",
                a.record
            )),
            None if a.since.elapsed() > Duration::from_secs(2) => Ok(a.record.clone()),
            None => return,
        };
        let a = self.awaiting.take().expect("checked above");
        if let Err(e) = &result {
            self.event(format!("tick {tick}: {e}"));
        }
        if let Some(id) = a.id {
            self.reply(replies, SwapReply { id, result });
        }
    }

    /// Under `--watch`: applies edits of a stage's `plugin:` or `config:`; reports an invalid
    /// edit (located) or one that needs a restart, and otherwise ignores it.
    fn poll_watch(&mut self) {
        let Some(w) = &mut self.watch else { return };
        if w.last_check.elapsed() < Duration::from_millis(200) {
            return;
        }
        w.last_check = Instant::now();
        self.poll_sources();
        let Some(w) = &mut self.watch else { return };
        let meta = std::fs::metadata(&w.path);
        let modified = meta.as_ref().ok().and_then(|m| m.modified().ok());
        if modified == w.modified && meta.is_ok() && w.unreadable.is_none() {
            return;
        }
        // Only a regular file, within the cap (a FIFO or /dev/zero at the path never blocks
        // this thread or fills its memory); a file gone or replaced is said once.
        let text = match pliant_sdk::files::read_text(&w.path) {
            Ok(t) => {
                w.unreadable = None;
                t
            }
            Err(e) => {
                let why = e.to_string();
                let first = w.unreadable.as_deref() != Some(why.as_str());
                let path = w.path.display().to_string();
                w.unreadable = Some(why.clone());
                if first && self.group == 0 {
                    let seq = self.seq.load(Ordering::Relaxed);
                    self.event(format!(
                        "tick {seq}: the watched file {path} cannot be read: {why}; the pipeline runs on unchanged, and the path is watched on"
                    ));
                }
                return;
            }
        };
        w.modified = modified;
        if text == w.text {
            return;
        }
        w.text = text.clone();
        let path = self.plan.file.path.clone();
        let vars = w.vars.clone();
        let old_config = self.plan.file.config.clone();
        let seq = self.seq.load(Ordering::Relaxed);
        let first_group = self.group == 0;
        let parsed = PipelineFile::parse(&path, text).and_then(|mut file| {
            for (k, v) in &vars {
                file.set_var(k, v);
            }
            Plan::build(file, &self.plan.search)
        });
        let new_plan = match parsed {
            Ok(p) => p,
            Err(d) => {
                if first_group {
                    self.event(format!(
                        "tick {seq}: {path} changed but does not check; the edit is ignored, the pipeline runs on unchanged:\n{d}"
                    ));
                }
                return;
            }
        };
        let differ = new_plan.file.config.needs_restart_against(&old_config);
        if !differ.is_empty() {
            if first_group {
                self.event(format!(
                    "tick {seq}: {path} changed {}: restart `pliant run` to apply that; nothing of this edit is applied (live, only a stage's `plugin:` and `config:` change)",
                    differ.join(", ")
                ));
            }
            return;
        }
        for index in 0..self.stages.len() {
            let view = &self.stages[index];
            let Some(new) = new_plan.stages.iter().find(|s| s.name == view.name) else {
                continue;
            };
            if new.plugin.path == view.plugin.path && new.config_text == view.config_text {
                continue;
            }
            // Admitted and created here, so a rejected config is located in the file.
            let admitted = self.admit(index, &new.plugin).and_then(|map| {
                new_plan
                    .create_stage(new)
                    .map(|instance| (map, instance))
                    .map_err(|d| {
                        format!("{path} changed but does not check; the edit is ignored, the pipeline runs on unchanged:\n{d}")
                    })
            });
            match admitted {
                Ok((map, instance)) => self.edits.push_back(Edit {
                    index,
                    map,
                    instance,
                    config_text: new.config_text.clone(),
                }),
                Err(e) => self.event(format!(
                    "tick {seq}: the edit of stage `{}` is not applied, the old stage keeps running: {e}",
                    self.stages[index].name
                )),
            }
        }
    }

    /// Under `--watch`: a swappable stage whose library file was rebuilt (another file at its
    /// path, standing still for one look) gets the new build swapped in with its config; one
    /// whose config names a file that changed (a Python stage's module) is created again from
    /// it and swapped in.
    fn poll_sources(&mut self) {
        let Some(w) = &mut self.watch else { return };
        let mut changed = Vec::new();
        for (k, view) in self.stages.iter().enumerate() {
            let Some(known) = &w.sources[k] else {
                continue;
            };
            let now = known.again(&view.plugin.path);
            if now == *known {
                w.settling[k] = None;
            } else if w.settling[k].as_ref() == Some(&now) {
                let files: Vec<PathBuf> = now
                    .changed_files(known)
                    .into_iter()
                    .map(Path::to_path_buf)
                    .collect();
                let rebuilt = now.library != known.library;
                w.sources[k] = Some(now);
                w.settling[k] = None;
                changed.push((k, rebuilt, files));
            } else {
                w.settling[k] = Some(now);
            }
        }
        for (index, rebuilt, files) in changed {
            if rebuilt {
                self.swap_rebuilt_library(index);
            } else {
                self.swap_changed_files(index, &files);
            }
        }
    }

    /// Swaps the rebuilt library of stage `index` in with the stage's config.
    fn swap_rebuilt_library(&mut self, index: usize) {
        let seq = self.seq.load(Ordering::Relaxed);
        let view = &self.stages[index];
        let path = view.plugin.path.clone();
        let config_text = view.config_text.clone();
        let loaded = crate::plugin::load(&path)
            .map_err(|e| format!("{e}; {}", e.help()))
            .and_then(|plugin| {
                if plugin.hash == self.stages[index].plugin.hash {
                    return Err(
                        "it holds the same bytes as the running code: nothing to swap".into(),
                    );
                }
                self.created_for_swap(index, &plugin, &config_text)
            });
        let name = self.stages[index].name.clone();
        match loaded {
            Ok((map, instance)) => {
                self.event(format!(
                    "tick {seq}: the library of stage `{name}` was rebuilt ({}): swapping the new build in",
                    path.display()
                ));
                self.edits.push_back(Edit {
                    index,
                    map,
                    instance,
                    config_text,
                });
            }
            Err(e) => self.event(format!(
                "tick {seq}: the library of stage `{name}` changed ({}), not swapped in: {e}",
                path.display()
            )),
        }
    }

    /// Creates stage `index` again from its plugin and config, after `files` (which its config
    /// names) changed, and swaps it in.
    fn swap_changed_files(&mut self, index: usize, files: &[PathBuf]) {
        let seq = self.seq.load(Ordering::Relaxed);
        let view = &self.stages[index];
        let (plugin, config_text, name) = (
            view.plugin.clone(),
            view.config_text.clone(),
            view.name.clone(),
        );
        let which = files
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ");
        match self.created_for_swap(index, &plugin, &config_text) {
            Ok((map, instance)) => {
                self.event(format!(
                    "tick {seq}: {which}, named in stage `{name}`'s config, changed: creating the stage again from it and swapping it in"
                ));
                self.edits.push_back(Edit {
                    index,
                    map,
                    instance,
                    config_text,
                });
            }
            Err(e) => self.event(format!(
                "tick {seq}: {which}, named in stage `{name}`'s config, changed, but the stage cannot be created from it; the old stage keeps running: {e}"
            )),
        }
    }

    /// `plugin` made into stage `index` with `config_text`: its ports for that config,
    /// admitted, and created.
    fn created_for_swap(
        &self,
        index: usize,
        plugin: &Arc<Plugin>,
        config_text: &str,
    ) -> Result<(PortMapping, StageInstance), String> {
        let plugin = self
            .plan
            .plugin_for_config(plugin, config_text)
            .map_err(|e| refused(&plugin.name, e))?;
        let map = self.admit(index, &plugin)?;
        let instance = self
            .plan
            .create_instance(plugin.clone(), config_text)
            .map_err(|e| refused(&plugin.name, e))?;
        Ok((map, instance))
    }

    /// Launches the next queued edit of the pipeline file (one swap at a time).
    fn apply_next_edit(&mut self) {
        let Some(edit) = self.edits.pop_front() else {
            return;
        };
        let index = edit.index;
        let launched = self.launch(
            index,
            edit.map,
            edit.instance,
            edit.config_text,
            None,
            "--watch",
        );
        if let Err(e) = launched {
            let seq = self.seq.load(Ordering::Relaxed);
            self.event(format!(
                "tick {seq}: {}: the edit of stage `{}` is not applied, the old stage keeps running: {e}",
                self.plan.file.path, self.stages[index].name
            ));
        }
    }
}

/// Why plugin `plugin` refused a swap's config (or panicked creating the stage), for the reply.
fn refused(plugin: &str, e: CallError) -> String {
    match e {
        CallError::Failed {
            message,
            location: Some((l, c)),
            in_robot,
        } => format!(
            "plugin {plugin} rejected the {} at line {l}, column {c}: {message}",
            if in_robot {
                "robot description"
            } else {
                "config"
            }
        ),
        CallError::Failed { message, .. } => {
            format!("plugin {plugin} rejected the config: {message}")
        }
        CallError::Panicked(m) => format!("plugin {plugin} {m} in create"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_files_a_config_names_are_its_strings_that_are_regular_files() {
        let dir = std::env::temp_dir().join(format!("pliant-config-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let module = dir.join("stage.py");
        let table = dir.join("table.csv");
        std::fs::write(&module, "").unwrap();
        std::fs::write(&table, "").unwrap();
        let config = format!(
            "(module: {:?}, class: \"Stage\", device: \"/dev/null\", folder: {:?}, gone: {:?}, tables: [Some({:?}), {:?}], gain: 1.0)",
            module.display().to_string(),
            dir.display().to_string(),
            dir.join("gone.py").display().to_string(),
            table.display().to_string(),
            module.display().to_string(),
        );
        let mut found = config_files(&config);
        found.sort();
        let mut expected = vec![module.clone(), table.clone()];
        expected.sort();
        assert_eq!(
            found, expected,
            "a device, a folder, a missing file or a repeat is none"
        );
        assert!(config_files("(gain: 1.0)").is_empty());
        assert!(config_files("not ron (").is_empty());
        // A change of one file is seen as that file's.
        let before = Sources::of(Path::new("/nowhere.so"), &config);
        std::thread::sleep(Duration::from_millis(20));
        std::fs::write(&table, "x,y\n").unwrap();
        let after = before.again(Path::new("/nowhere.so"));
        assert_eq!(after.changed_files(&before), vec![table.as_path()]);
        assert_eq!(after.library, before.library);
        std::fs::remove_dir_all(&dir).ok();
    }
}
