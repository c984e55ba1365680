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
    /// The producer's process group (index into [`Plan::groups`]).
    pub group: usize,
    /// Index of the producer's slot in its group's frame layout.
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
    /// Its process group (index into [`Plan::groups`]).
    pub group: usize,
    /// Slot index in its group's frame layout of each plugin output, in port order.
    pub outputs: Vec<usize>,
}

/// A validated pipeline, ready to instantiate.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The file it came from.
    pub file: PipelineFile,
    /// Stages in execution order.
    pub stages: Vec<PlannedStage>,
    /// Process groups; `groups[0]` is `main`. Each has its own per-tick frame.
    pub groups: Vec<GroupPlan>,
}

/// One process group of a plan.
#[derive(Debug, Clone)]
pub struct GroupPlan {
    /// Group name.
    pub name: String,
    /// Restart policy.
    pub restart: crate::config::RestartPolicy,
    /// Its stages (indices into [`Plan::stages`], execution order).
    pub stages: Vec<usize>,
    /// Where its outputs live in its frame.
    pub layout: FrameLayout,
    /// Groups whose frame of the same tick it waits for: those whose this-tick outputs it reads
    /// and, for a group that reads none, the clock group. Empty for the clock group.
    pub upstream: Vec<usize>,
    /// Groups whose previous-tick outputs it reads (feedback edges across processes).
    pub feedback_upstream: Vec<usize>,
    /// Groups that read its outputs: it wakes them after each tick.
    pub consumers: Vec<usize>,
}

impl Plan {
    /// The layout of the one-process case, or of group 0.
    pub fn layout(&self) -> &FrameLayout {
        &self.groups[0].layout
    }
    /// Whether the pipeline runs in more than one process.
    pub fn is_multi_process(&self) -> bool {
        self.groups.len() > 1
    }

    /// The CPU group `group` (0: `main`) is pinned to when it waits with `wait`: its own
    /// `cpu`, else the pipeline's, else, in a multi-process pipeline placed
    /// [`OneCore`](crate::config::Placement::OneCore), the shared CPU for blocking groups.
    pub fn group_cpu(&self, group: usize, wait: crate::config::WaitStrategy) -> Option<usize> {
        let cfg = &self.file.config;
        let own = if group == 0 {
            None
        } else {
            cfg.groups[group - 1].cpu
        };
        own.or(cfg.cpu).or_else(|| {
            (self.is_multi_process()
                && cfg.placement == crate::config::Placement::OneCore
                && wait == crate::config::WaitStrategy::Sleep)
                .then(last_allowed_cpu)
                .flatten()
        })
    }

    /// One line saying where the groups run, for reports.
    /// `wait` replaces the pipeline's `wait` when given (as `pliant bench --wait` does).
    pub fn placement_summary(&self, wait: Option<crate::config::WaitStrategy>) -> String {
        let cfg = &self.file.config;
        let base = wait.unwrap_or(cfg.wait);
        let wait_of = |g: usize| {
            if g == 0 {
                base
            } else {
                cfg.groups[g - 1].wait.unwrap_or(base)
            }
        };
        let parts: Vec<String> = (0..self.groups.len())
            .filter(|&g| !self.groups[g].stages.is_empty())
            .map(|g| match self.group_cpu(g, wait_of(g)) {
                Some(c) => format!("{} on CPU {c}", self.groups[g].name),
                None => format!("{} unpinned", self.groups[g].name),
            })
            .collect();
        parts.join(", ")
    }
    /// Index of group `name`.
    pub fn group_index(&self, name: &str) -> Option<usize> {
        self.groups.iter().position(|g| g.name == name)
    }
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

        // Process groups: `main` first, then the listed ones; every stage in exactly one.
        let mut group_names = vec!["main".to_string()];
        let mut group_of = vec![0usize; cfg.stages.len()];
        let mut assigned: Vec<Option<String>> = vec![None; cfg.stages.len()];
        for (gi, g) in cfg.groups.iter().enumerate() {
            let loc = || file.top_field("groups");
            let valid = !g.name.is_empty()
                && g.name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !valid || g.name == "main" || group_names.contains(&g.name) {
                diags.push(Diagnostic::new(format!("group name `{}` is {}", g.name, if valid { "taken" } else { "not a plain identifier" }))
                    .at_opt(loc())
                    .help("give each group its own name of letters, digits and `_` (`main` is the group of unlisted stages)"));
                continue;
            }
            group_names.push(g.name.clone());
            for st in &g.stages {
                match by_name.get(st.as_str()) {
                    None => diags.push(
                        Diagnostic::new(format!(
                            "group `{}` lists `{st}`, but there is no such stage",
                            g.name
                        ))
                        .at_opt(loc())
                        .help(format!(
                            "the stages are: {}",
                            cfg.stages
                                .iter()
                                .map(|s| s.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        )),
                    ),
                    Some(&si) => {
                        if let Some(other) = &assigned[si] {
                            diags.push(Diagnostic::new(format!("stage `{st}` is in two groups, `{other}` and `{}`", g.name))
                                .at_opt(loc())
                                .help("a stage runs in exactly one process; list it in one group only"));
                        } else {
                            assigned[si] = Some(g.name.clone());
                            group_of[si] = gi + 1;
                        }
                    }
                }
            }
        }
        let group_of = group_of;

        // Frame layouts: every output of every loaded stage, per group, in file order.
        let mut group_slots: Vec<Vec<PortSlot>> = vec![Vec::new(); group_names.len()];
        let mut slot_of: HashMap<(String, String), (usize, usize)> = HashMap::new();
        for (i, (s, p)) in cfg.stages.iter().zip(&plugins).enumerate() {
            if let Some(p) = p {
                let g = group_of[i];
                for o in &p.outputs {
                    slot_of.insert((s.name.clone(), o.name.clone()), (g, group_slots[g].len()));
                    group_slots[g].push(PortSlot::new(&s.name, o));
                }
            }
        }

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
                    let (group, slot) = slot_of[&(src_stage.to_string(), src_port.to_string())];
                    wires[pi] = Some(InputWire {
                        port: port.clone(),
                        source_stage: src_stage.to_string(),
                        source_port: src_port.to_string(),
                        group,
                        slot,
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
                .map(|o| slot_of[&(s.name.clone(), o.name.clone())].1)
                .collect();
            planned.push(ok.then(|| {
                PlannedStage {
                    name: s.name.clone(),
                    plugin: p.clone(),
                    config_text: file.stage_config_text(i).0,
                    file_index: i,
                    group: group_of[i],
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
        let stages: Vec<PlannedStage> = order
            .into_iter()
            .map(|k| by_index[k].take().expect("all planned"))
            .collect();

        // Group plans and the links between groups.
        let mut groups: Vec<GroupPlan> = group_names
            .iter()
            .zip(group_slots)
            .enumerate()
            .map(|(g, (name, slots))| GroupPlan {
                name: name.clone(),
                restart: if g == 0 {
                    Default::default()
                } else {
                    cfg.groups[g - 1].restart
                },
                stages: stages
                    .iter()
                    .enumerate()
                    .filter(|(_, s)| s.group == g)
                    .map(|(k, _)| k)
                    .collect(),
                layout: FrameLayout::new(&cfg.name, name, slots),
                upstream: Vec::new(),
                feedback_upstream: Vec::new(),
                consumers: Vec::new(),
            })
            .collect();
        for s in &stages {
            for w in s.inputs.iter().filter(|w| w.group != s.group) {
                let list = if w.feedback {
                    &mut groups[s.group].feedback_upstream
                } else {
                    &mut groups[s.group].upstream
                };
                if !list.contains(&w.group) {
                    list.push(w.group);
                }
                if !groups[w.group].consumers.contains(&s.group) {
                    groups[w.group].consumers.push(s.group);
                }
            }
        }
        // Within a tick, groups must form a chain without loops, or they would wait on each other.
        for (g, gp) in groups.iter().enumerate() {
            for &u in &gp.upstream {
                if groups[u].upstream.contains(&g) || reaches(&groups, u, g) {
                    return Err(Diagnostics(vec![Diagnostic::new(format!(
                        "groups `{}` and `{}` read each other's outputs within one tick: neither process could start its tick first",
                        gp.name, groups[u].name
                    ))
                    .at_opt(file.top_field("groups"))
                    .help("put the stages of that loop in one group, or make one of the edges a `feedback` edge")]));
                }
            }
        }
        // A listed group needs stages (`main` may be empty when every stage is listed elsewhere:
        // then it is not started).
        if let Some(empty) = groups.iter().skip(1).find(|g| g.stages.is_empty()) {
            return Err(Diagnostics(vec![Diagnostic::new(format!("group `{}` has no stages", empty.name))
            .at_opt(file.top_field("groups"))
            .help("every group needs at least one stage; leave some stages unlisted for `main`, or remove the empty group")]));
        }
        // One clock: the source group holding the earliest stage ticks on the clock; every
        // other group without a this-tick producer waits for its frames (reading nothing from
        // them), so all processes work on the same tick numbers.
        if groups.len() > 1 {
            let clock = groups
                .iter()
                .enumerate()
                .filter(|(_, g)| g.upstream.is_empty() && !g.stages.is_empty())
                .min_by_key(|(_, g)| g.stages[0])
                .map(|(i, _)| i)
                .expect("an acyclic group graph has a source");
            for g in 0..groups.len() {
                if g != clock && groups[g].upstream.is_empty() && !groups[g].stages.is_empty() {
                    groups[g].upstream.push(clock);
                    if !groups[clock].consumers.contains(&g) {
                        groups[clock].consumers.push(g);
                    }
                }
            }
        }
        Ok(Plan {
            file,
            stages,
            groups,
        })
    }

    /// Creates every stage (calling each plugin's `create` with its config); a rejected config
    /// is reported at its place in the file with the plugin's own message.
    pub fn instantiate(&self) -> Result<Vec<StageInstance>, Diagnostics> {
        self.create_stages(self.stages.iter())
    }

    /// Creates the stages of process group `group` only, in execution order.
    pub fn instantiate_group(&self, group: usize) -> Result<Vec<StageInstance>, Diagnostics> {
        self.create_stages(self.groups[group].stages.iter().map(|&k| &self.stages[k]))
    }

    /// Creates one planned stage; a rejected config is located in the file.
    pub fn create_stage(&self, stage: &PlannedStage) -> Result<StageInstance, Diagnostics> {
        StageInstance::create(stage.plugin.clone(), &stage.config_text)
            .map_err(|e| Diagnostics(vec![self.create_diagnostic(stage, &e)]))
    }

    fn create_stages<'a>(
        &'a self,
        stages: impl Iterator<Item = &'a PlannedStage>,
    ) -> Result<Vec<StageInstance>, Diagnostics> {
        let mut diags = Vec::new();
        let mut instances = Vec::new();
        for s in stages {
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
            CallError::Panicked(m) => Diagnostic::new(format!("stage `{}` (plugin {}) panicked in create: {m}", s.name, s.plugin.name))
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

/// Whether group `from` reaches group `to` along this-tick edges (from consumer to producer).
fn reaches(groups: &[GroupPlan], from: usize, to: usize) -> bool {
    let mut stack = vec![from];
    let mut seen = vec![false; groups.len()];
    while let Some(g) = stack.pop() {
        if g == to {
            return true;
        }
        if !std::mem::replace(&mut seen[g], true) {
            stack.extend(groups[g].upstream.iter().copied());
        }
    }
    false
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

/// The highest-numbered CPU this process may run on (the shared CPU of
/// [`Placement::OneCore`](crate::config::Placement::OneCore)).
pub fn last_allowed_cpu() -> Option<usize> {
    // SAFETY: plain libc calls on a zeroed cpu_set_t.
    unsafe {
        let mut set: libc::cpu_set_t = core::mem::zeroed();
        if libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return None;
        }
        (0..libc::CPU_SETSIZE as usize)
            .rev()
            .find(|&c| libc::CPU_ISSET(c, &set))
    }
}
