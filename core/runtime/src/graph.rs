//! From a parsed pipeline file to a checked plan: plugins loaded, every port wired to a
//! producer of the same type, stages in an order where every input is written before it is
//! read (feedback edges excepted), and a frame layout giving each output its place in shared
//! memory. Every problem becomes a located [`Diagnostic`].

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use crate::config::PipelineFile;
use crate::diag::{Diagnostic, Diagnostics};
use crate::frame::{FrameLayout, PortSlot};
use crate::plugin::{self, CallError, Plugin, PluginSearch, StageInstance};

/// One input of a planned stage.
#[derive(Debug, Clone)]
pub struct InputWire {
    /// The input port.
    pub port: String,
    /// Producing stage.
    pub source_stage: String,
    /// Producing output port.
    pub source_port: String,
    /// Index of the producer's slot in the frame layout.
    pub slot: usize,
    /// Reads the previous tick's value.
    pub feedback: bool,
}

/// A stage, checked and placed.
#[derive(Debug, Clone)]
pub struct PlannedStage {
    /// Instance name.
    pub name: String,
    /// Its plugin.
    pub plugin: Arc<Plugin>,
    /// Its `config` text.
    pub config_text: String,
    /// Position of the stage in the file's `stages` list.
    pub file_index: usize,
    /// One wire per plugin input, in the plugin's port order.
    pub inputs: Vec<InputWire>,
    /// Frame-layout slot index of each plugin output, in port order.
    pub outputs: Vec<usize>,
}

/// A validated pipeline, ready to instantiate.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The file it came from.
    pub file: PipelineFile,
    /// Stages in execution order.
    pub stages: Vec<PlannedStage>,
    /// Where every output lives in the per-tick frame.
    pub layout: FrameLayout,
}

impl Plan {
    /// Validates `file`, loading the plugins it names from `search`.
    pub fn build(file: PipelineFile, search: &PluginSearch) -> Result<Plan, Diagnostics> {
        let mut diags = Vec::new();
        let cfg = &file.config;
        let base_dir = Path::new(&file.path)
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();

        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0 && cfg.rate_hz <= 1_000_000.0) {
            diags.push(
                Diagnostic::new(format!(
                    "rate_hz must be between 0 and 1000000 Hz, not {}",
                    cfg.rate_hz
                ))
                .at_opt(file.top_field("rate_hz"))
                .help("write for example `rate_hz: 1000.0` (1 kHz)"),
            );
        }
        if let Some(d) = cfg.duration_s
            && !(d.is_finite() && d > 0.0)
        {
            diags.push(
                Diagnostic::new(format!(
                    "duration_s must be a positive number of seconds, not {d}"
                ))
                .at_opt(file.top_field("duration_s"))
                .help("write for example `duration_s: Some(10.0)`, or `None` to run until stopped"),
            );
        }
        if cfg.stages.is_empty() {
            diags.push(Diagnostic::new("the pipeline has no stages")
                .at_opt(file.top_field("stages"))
                .help("add at least one `Stage(name: \"…\", plugin: \"…\")`; see pipeline.ron for an example"));
        }

        // Names.
        let mut by_name: HashMap<&str, usize> = HashMap::new();
        for (i, s) in cfg.stages.iter().enumerate() {
            let valid = !s.name.is_empty()
                && s.name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !valid {
                diags.push(Diagnostic::new(format!("stage name `{}` is not a plain identifier", s.name))
                    .at_opt(file.stage_field(i, "name"))
                    .help("use letters, digits and `_` only, for example \"force_sensor\" (ports are named `stage.port`)"));
            }
            if let Some(&first) = by_name.get(s.name.as_str()) {
                diags.push(
                    Diagnostic::new(format!("two stages are named `{}`", s.name))
                        .at_opt(file.stage_field(i, "name"))
                        .help(format!(
                            "rename one of them; the first is stage number {} in the list",
                            first + 1
                        )),
                );
            } else {
                by_name.insert(&s.name, i);
            }
        }

        // Plugins.
        let plugins: Vec<Option<Arc<Plugin>>> = cfg
            .stages
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let loaded = search
                    .resolve(&s.plugin, &base_dir)
                    .and_then(|p| plugin::load(&p));
                match loaded {
                    Ok(p) => Some(p),
                    Err(e) => {
                        let mut help = e.help();
                        if let plugin::LoadError::NotFound { available, .. } = &e
                            && let Some(best) = closest(&s.plugin, available)
                        {
                            help = format!("did you mean \"{best}\"?\n{help}");
                        }
                        diags.push(
                            Diagnostic::new(format!(
                                "stage `{}`: plugin \"{}\": {e}",
                                s.name, s.plugin
                            ))
                            .at_opt(file.stage_field(i, "plugin"))
                            .help(help),
                        );
                        None
                    }
                }
            })
            .collect();

        // Frame layout: every output of every loaded stage, in file order.
        let mut slots = Vec::new();
        let mut slot_of: HashMap<(String, String), usize> = HashMap::new();
        for (s, p) in cfg.stages.iter().zip(&plugins) {
            if let Some(p) = p {
                for o in &p.outputs {
                    slot_of.insert((s.name.clone(), o.name.clone()), slots.len());
                    slots.push(PortSlot::new(&s.name, o));
                }
            }
        }
        let layout = FrameLayout::new(&cfg.name, slots);

        // Wiring.
        let mut planned: Vec<Option<PlannedStage>> = Vec::new();
        let mut edges: Vec<(usize, usize)> = Vec::new(); // (producer, consumer), this-tick only
        for (i, (s, p)) in cfg.stages.iter().zip(&plugins).enumerate() {
            let Some(p) = p else {
                planned.push(None);
                continue;
            };
            let mut wires: Vec<Option<InputWire>> = vec![None; p.inputs.len()];
            let mut wired_at: Vec<Option<(&str, usize)>> = vec![None; p.inputs.len()];
            let mut ok = true;
            for (map, feedback) in [("inputs", false), ("feedback", true)] {
                let entries = if feedback { &s.feedback } else { &s.inputs };
                for (e, (port, source)) in entries.iter().enumerate() {
                    let key_loc = file.wiring_entry(i, map, e, true);
                    let val_loc = file.wiring_entry(i, map, e, false);
                    let Some(pi) = p.inputs.iter().position(|x| &x.name == port) else {
                        diags.push(
                            Diagnostic::new(format!(
                                "stage `{}` (plugin {}) has no input port `{port}`",
                                s.name, p.name
                            ))
                            .at_opt(key_loc)
                            .help(port_list("its inputs are", &p.inputs)),
                        );
                        ok = false;
                        continue;
                    };
                    if let Some((other_map, _)) = wired_at[pi] {
                        diags.push(Diagnostic::new(format!("input `{}.{port}` has two producers", s.name))
                            .at_opt(key_loc)
                            .help(format!("an input reads exactly one output; keep one of the two entries (the other is in `{other_map}`)")));
                        ok = false;
                        continue;
                    }
                    wired_at[pi] = Some((map, e));
                    let Some((src_stage, src_port)) = source.split_once('.') else {
                        diags.push(
                            Diagnostic::new(format!("`{source}` does not name an output port"))
                                .at_opt(val_loc)
                                .help("write \"stage.port\", for example \"calibration.wrench\""),
                        );
                        ok = false;
                        continue;
                    };
                    let Some(&si) = by_name.get(src_stage) else {
                        let names: Vec<String> =
                            cfg.stages.iter().map(|s| s.name.clone()).collect();
                        let mut help = format!("the stages are: {}", names.join(", "));
                        if let Some(best) = closest(src_stage, &names) {
                            help = format!("did you mean \"{best}.{src_port}\"?\n{help}");
                        }
                        diags.push(Diagnostic::new(format!("input `{}.{port}` reads from `{source}`, but there is no stage `{src_stage}`", s.name))
                            .at_opt(val_loc)
                            .help(help));
                        ok = false;
                        continue;
                    };
                    let Some(src_plugin) = &plugins[si] else {
                        ok = false; // already reported
                        continue;
                    };
                    let Some(out) = src_plugin.outputs.iter().find(|o| o.name == src_port) else {
                        diags.push(
                            Diagnostic::new(format!(
                                "stage `{src_stage}` (plugin {}) has no output port `{src_port}`",
                                src_plugin.name
                            ))
                            .at_opt(val_loc)
                            .help(port_list("its outputs are", &src_plugin.outputs)),
                        );
                        ok = false;
                        continue;
                    };
                    let inp = &p.inputs[pi];
                    if out.type_id != inp.type_id {
                        diags.push(
                            Diagnostic::new(format!(
                                "type mismatch: `{}.{port}` takes {}, but `{source}` gives {}",
                                s.name,
                                inp.type_label(),
                                out.type_label()
                            ))
                            .at_opt(val_loc)
                            .help(format!(
                                "wire an output that gives {}{}",
                                inp.type_label(),
                                producers_of(inp.type_id, &s.name, cfg, &plugins)
                            )),
                        );
                        ok = false;
                        continue;
                    }
                    if !feedback {
                        edges.push((si, i));
                    }
                    wires[pi] = Some(InputWire {
                        port: port.clone(),
                        source_stage: src_stage.to_string(),
                        source_port: src_port.to_string(),
                        slot: slot_of[&(src_stage.to_string(), src_port.to_string())],
                        feedback,
                    });
                }
            }
            for (pi, w) in wired_at.iter().enumerate() {
                if w.is_none() {
                    let inp = &p.inputs[pi];
                    let loc = file
                        .stage_field(i, "inputs")
                        .or_else(|| file.stage_start(i));
                    diags.push(Diagnostic::new(format!("input `{}.{}` ({}) is not wired", s.name, inp.name, inp.type_label()))
                        .at_opt(loc)
                        .help(format!("add `\"{}\": \"stage.port\"` to the stage's `inputs` (or `feedback`, to read the previous tick){}", inp.name, producers_of(inp.type_id, &s.name, cfg, &plugins))));
                    ok = false;
                }
            }
            let outputs = p
                .outputs
                .iter()
                .map(|o| slot_of[&(s.name.clone(), o.name.clone())])
                .collect();
            planned.push(ok.then(|| {
                PlannedStage {
                    name: s.name.clone(),
                    plugin: p.clone(),
                    config_text: file.stage_config_text(i).0,
                    file_index: i,
                    inputs: wires
                        .into_iter()
                        .map(|w| w.expect("checked above"))
                        .collect(),
                    outputs,
                }
            }));
        }

        if !diags.is_empty() {
            return Err(Diagnostics(diags));
        }

        // Order: Kahn's algorithm over this-tick edges, ties broken by file order.
        let n = cfg.stages.len();
        let mut indegree = vec![0usize; n];
        for &(_, c) in &edges {
            indegree[c] += 1;
        }
        let mut order = Vec::with_capacity(n);
        let mut done = vec![false; n];
        while order.len() < n {
            let Some(next) = (0..n).find(|&k| !done[k] && indegree[k] == 0) else {
                break;
            };
            done[next] = true;
            order.push(next);
            for &(p, c) in &edges {
                if p == next {
                    indegree[c] -= 1;
                }
            }
        }
        if order.len() < n {
            let cycle = find_cycle(n, &edges, &done);
            let names: Vec<&str> = cycle.iter().map(|&k| cfg.stages[k].name.as_str()).collect();
            let first = cycle[0];
            let last = *cycle.last().expect("a cycle has stages");
            let entry = cfg.stages[first]
                .inputs
                .iter()
                .position(|(_, src)| src.split('.').next() == Some(cfg.stages[last].name.as_str()));
            let loc = entry.and_then(|e| file.wiring_entry(first, "inputs", e, true));
            let (port, src) = entry
                .map(|e| cfg.stages[first].inputs[e].clone())
                .unwrap_or_default();
            return Err(Diagnostics(vec![Diagnostic::new(format!(
                "the wiring has a cycle without a feedback edge: {} -> {}",
                names.join(" -> "),
                names[0]
            ))
            .at_opt(loc)
            .help(format!(
                "a loop must read one value from the previous tick: move `\"{port}\": \"{src}\"` from `inputs` to `feedback` in stage `{}`",
                cfg.stages[first].name
            ))]));
        }

        let mut by_index: Vec<Option<PlannedStage>> = planned;
        let stages = order
            .into_iter()
            .map(|k| by_index[k].take().expect("all planned"))
            .collect();
        Ok(Plan {
            file,
            stages,
            layout,
        })
    }

    /// Creates every stage (calling each plugin's `create` with its config); a rejected config
    /// is reported at its place in the file with the plugin's own message.
    pub fn instantiate(&self) -> Result<Vec<StageInstance>, Diagnostics> {
        let mut diags = Vec::new();
        let mut instances = Vec::new();
        for s in &self.stages {
            match StageInstance::create(s.plugin.clone(), &s.config_text) {
                Ok(inst) => instances.push(inst),
                Err(e) => diags.push(self.create_diagnostic(s, &e)),
            }
        }
        if diags.is_empty() {
            Ok(instances)
        } else {
            Err(Diagnostics(diags))
        }
    }

    fn create_diagnostic(&self, s: &PlannedStage, e: &CallError) -> Diagnostic {
        let file = &self.file;
        let (_, cfg_offset) = file.stage_config_text(s.file_index);
        match e {
            CallError::Panicked(m) => Diagnostic::new(format!("stage `{}` (plugin {}) panicked while starting: {m}", s.name, s.plugin.name))
                .at_opt(file.stage_field(s.file_index, "plugin"))
                .help("this is a bug in the plugin; its author should return an error instead of panicking"),
            CallError::Failed { message, location } => {
                let loc = match (location, cfg_offset) {
                    (Some((line, col)), Some(base)) => {
                        let (bl, bc) = crate::spans::line_col(&file.text, base);
                        let (l, c) = if *line == 1 { (bl, bc + *col as usize - 1) } else { (bl + *line as usize - 1, *col as usize) };
                        let at = crate::spans::offset_of(&file.text, l, c);
                        Some(file.locate(at, at + 1))
                    }
                    _ => file.stage_field(s.file_index, "config").or_else(|| file.stage_start(s.file_index)),
                };
                Diagnostic::new(format!("stage `{}` (plugin {}) rejected its config: {message}", s.name, s.plugin.name))
                    .at_opt(loc)
                    .help(format!("fix the stage's `config: (…)`; `pliant plugins` lists what {} reads", s.plugin.name))
            }
        }
    }
}

fn port_list(lead: &str, ports: &[plugin::PortInfo]) -> String {
    if ports.is_empty() {
        return format!("{lead}: none");
    }
    let items: Vec<String> = ports
        .iter()
        .map(|p| format!("{} ({})", p.name, p.type_label()))
        .collect();
    format!("{lead}: {}", items.join(", "))
}

fn producers_of(
    type_id: u64,
    consumer: &str,
    cfg: &crate::config::PipelineConfig,
    plugins: &[Option<Arc<Plugin>>],
) -> String {
    let mut v = Vec::new();
    for (s, p) in cfg
        .stages
        .iter()
        .zip(plugins)
        .filter(|(s, _)| s.name != consumer)
    {
        if let Some(p) = p {
            for o in p.outputs.iter().filter(|o| o.type_id == type_id) {
                v.push(format!("\"{}.{}\"", s.name, o.name));
            }
        }
    }
    if v.is_empty() {
        String::new()
    } else {
        format!("; in this pipeline: {}", v.join(", "))
    }
}

fn find_cycle(n: usize, edges: &[(usize, usize)], done: &[bool]) -> Vec<usize> {
    // Walk backwards along producers among the remaining stages until a stage repeats.
    let start = (0..n).find(|&k| !done[k]).expect("a remaining stage");
    let mut path = vec![start];
    let mut cur = start;
    loop {
        let prev = edges
            .iter()
            .find(|&&(p, c)| c == cur && !done[p])
            .map(|&(p, _)| p)
            .expect("in a cycle");
        if let Some(pos) = path.iter().position(|&k| k == prev) {
            let mut cycle: Vec<usize> = path[pos..].to_vec();
            cycle.reverse(); // producer order
            // Start the cycle at the stage earliest in the file, for a stable message.
            let min_pos = cycle
                .iter()
                .enumerate()
                .min_by_key(|(_, k)| **k)
                .map(|(i, _)| i)
                .unwrap_or(0);
            cycle.rotate_left(min_pos);
            return cycle;
        }
        path.push(prev);
        cur = prev;
    }
}

/// The candidate nearest to `word` by edit distance, if it is near enough to be a typo.
fn closest(word: &str, candidates: &[String]) -> Option<String> {
    fn dist(a: &str, b: &str) -> usize {
        let b: Vec<char> = b.chars().collect();
        let mut row: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut prev = row[0];
            row[0] = i + 1;
            for j in 0..b.len() {
                let cur = row[j + 1];
                row[j + 1] = (prev + (ca != b[j]) as usize).min(row[j] + 1).min(cur + 1);
                prev = cur;
            }
        }
        row[b.len()]
    }
    candidates
        .iter()
        .map(|c| (dist(word, c), c))
        .filter(|(d, c)| *d <= (c.len() / 3).max(1))
        .min()
        .map(|(_, c)| c.clone())
}
