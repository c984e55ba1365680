//! [`Plan::build`] as a series of named passes, each a check of its own (after Drake's
//! `DiagramBuilder`): globals, names, plugins, groups, frame layouts, wiring per stage,
//! execution order, group links, the clock. A pass reports what it finds as located
//! diagnostics and hands its result to the next; the build stops after the wiring when
//! anything was found, so later passes see a consistent pipeline.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use crate::config::{PipelineConfig, PipelineFile};
use crate::diag::{Diagnostic, Diagnostics};
use crate::frame::{FrameLayout, PortSlot};
use crate::plugin::{self, Plugin, PluginSearch};

use super::{GroupPlan, InputWire, Plan, PlannedStage};

/// Per stage of the file, its plugin if it loaded.
type Plugins = Vec<Option<Arc<Plugin>>>;
/// (stage, output port) → (group, slot index in the group's layout).
type SlotIndex = HashMap<(String, String), (usize, usize)>;

impl Plan {
    /// Validates `file`, loading the plugins it names from `search`.
    pub fn build(file: PipelineFile, search: &PluginSearch) -> Result<Plan, Diagnostics> {
        let mut diags = Vec::new();
        let cfg = &file.config;
        if !check_locatable(&file, &mut diags) {
            // Nothing found later could be located: fix the layout first.
            return Err(Diagnostics(diags));
        }
        check_globals(&file, &mut diags);
        super::robot::check_limits(&file, &mut diags);
        let robot = super::robot::load_robot(&file, &mut diags);
        let by_name = index_names(&file, &mut diags);
        let plugins = load_plugins(
            &file,
            search,
            robot.as_ref().map(|r| r.text.as_str()),
            &mut diags,
        );
        check_injectable(&file, &plugins, &mut diags);
        super::robot::check_robot_users(&file, &plugins, robot.as_ref(), &mut diags);
        let (group_names, group_of, automatic) =
            assign_groups(&file, &by_name, &plugins, &mut diags);
        let (group_slots, slot_of) = lay_out_frames(cfg, &plugins, &group_of, group_names.len());
        let wiring = Wiring {
            file: &file,
            by_name: &by_name,
            plugins: &plugins,
            slot_of: &slot_of,
            group_of: &group_of,
        };
        let mut planned = Vec::new();
        let mut edges = Vec::new();
        for i in 0..cfg.stages.len() {
            planned.push(wiring.wire_stage(i, &mut edges, &mut diags));
        }
        if !diags.is_empty() {
            return Err(Diagnostics(diags));
        }
        let order = order_stages(cfg.stages.len(), &edges)
            .map_err(|cycle| Diagnostics(vec![cycle_diagnostic(&file, &cycle)]))?;
        let stages: Vec<PlannedStage> = order
            .into_iter()
            .map(|k| planned[k].take().expect("every stage is planned"))
            .collect();
        let mut groups = link_groups(cfg, &stages, &group_names, &automatic, group_slots);
        check_group_links(&file, &groups).map_err(|d| Diagnostics(vec![d]))?;
        super::remote::check_remote_groups(&file, &stages, &groups)?;
        super::ros2::check_ros2(&file, &groups)?;
        choose_clock(&file, &mut groups).map_err(|d| Diagnostics(vec![d]))?;
        Ok(Plan {
            file,
            search: search.clone(),
            stages,
            groups,
            robot,
        })
    }
}

/// Rate, duration, and that there is something to run.
fn check_globals(file: &PipelineFile, diags: &mut Vec<Diagnostic>) {
    let cfg = &file.config;
    if let Err(why) = pipeline_name_rule(&cfg.name) {
        diags.push(
            Diagnostic::new(format!("pipeline name {:?} {why}", cfg.name))
                .at_opt(file.top_field("name"))
                .help("write 1 to 64 letters, digits, `_` or `-`, for example `name: \"thesis\"`: the name is part of every shared-memory service and zenoh key of the run"),
        );
    }
    for (k, sim) in cfg.simulators.iter().enumerate() {
        use crate::config::SimulatorConfig;
        if let Err(e) = sim.check_options(&cfg.vars) {
            diags.push(
                Diagnostic::new(format!("simulator {}: {e}", k + 1))
                    .at_opt(file.top_item_field("simulators", k, "options"))
                    .help("see the simulator's `--help` for what each option does"),
            );
        }
        match sim {
            SimulatorConfig::NetFt { listen, .. } => {
                let listen = &crate::config::expand_vars(listen, &cfg.vars);
                let ok = listen
                    .parse::<std::net::SocketAddr>()
                    .is_ok_and(|a| a.ip().is_loopback());
                if !ok {
                    diags.push(
                        Diagnostic::new(format!("simulator {} listens on {listen:?}: a simulator listens on a loopback address only", k + 1))
                            .at_opt(file.top_item_field("simulators", k, "listen"))
                            .help("write for example `listen: \"127.0.0.1:49152\"`; a simulated sensor on a network could feed a real pipeline"),
                    );
                }
            }
            SimulatorConfig::CanOpen { interface, .. } => {
                if !interface.starts_with("vcan") {
                    diags.push(
                        Diagnostic::new(format!("simulator {} answers on CAN interface {interface:?}: simulated drives answer on a virtual interface (vcan…) only", k + 1))
                            .at_opt(file.top_item_field("simulators", k, "interface"))
                            .help("write for example `interface: \"vcan0\"`; simulated drives on a real bus would answer for the real ones"),
                    );
                }
            }
        }
    }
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
    for g in &cfg.groups {
        if let crate::config::RestartPolicy::OnFailure {
            max_restarts,
            backoff_s,
        } = g.restart
            && !(backoff_s.is_finite()
                && (0.0..=3600.0).contains(&backoff_s)
                && max_restarts <= 1000)
        {
            diags.push(
                Diagnostic::new(format!(
                    "group `{}`: restart back-off must be 0 to 3600 s and at most 1000 restarts, not {backoff_s:?} s and {max_restarts}",
                    g.name
                ))
                .at_opt(file.top_field("groups"))
                .help("write for example `restart: OnFailure(max_restarts: 3, backoff_s: 0.5)`"),
            );
        }
    }
    if cfg.stages.is_empty() {
        diags.push(
            Diagnostic::new("the pipeline has no stages")
                .at_opt(file.top_field("stages"))
                .help("add at least one `Stage(name: \"…\", plugin: \"…\")`; see pipeline.ron for an example"),
        );
    }
}

/// Every stage config must be found in the text to be handed on: when the location scanner
/// cannot read the file, the configs are refused (once, naming the stages), never replaced by
/// the plugins' defaults; and since no later error could say where it is, the file is refused
/// at the place the scanner stopped. False when it stopped.
fn check_locatable(file: &PipelineFile, diags: &mut Vec<Diagnostic>) -> bool {
    let lost: Vec<&str> = file
        .config
        .stages
        .iter()
        .enumerate()
        .filter(|(i, s)| s.config.is_some() && file.stage_field(*i, "config").is_none())
        .map(|(_, s)| s.name.as_str())
        .collect();
    if !lost.is_empty() {
        diags.push(
            Diagnostic::new(format!(
                "pliant cannot find the config text of stage{} {} in the file, so {} refused rather than dropped",
                if lost.len() > 1 { "s" } else { "" },
                lost.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", "),
                if lost.len() > 1 { "they are" } else { "it is" }
            ))
            .at_opt(file.scan_stopped_at())
            .help("pliant reads the file's layout up to the marked place only; write plain ASCII names and no control characters there, then check it again"),
        );
    } else if let Some(at) = file.scan_stopped_at() {
        diags.push(
            Diagnostic::new("pliant cannot read the layout of the file past here, so it could not say where any other error is")
                .at(at)
                .help("write plain ASCII names and no control characters there, then check it again"),
        );
    }
    file.scan_stopped_at().is_none()
}

/// Message types that command the arm past the safety stage: never writable from outside.
const NEVER_INJECTABLE: [u64; 3] = [
    <pliant_sdk::JointCommand as pliant_sdk::Message>::TYPE_ID,
    <pliant_sdk::WristReference as pliant_sdk::Message>::TYPE_ID,
    <pliant_sdk::JointState as pliant_sdk::Message>::TYPE_ID,
];

/// A stage's `injectable` names its own output ports, and none that would bypass the safety
/// stage.
fn check_injectable(file: &PipelineFile, plugins: &Plugins, diags: &mut Vec<Diagnostic>) {
    for (i, (s, p)) in file.config.stages.iter().zip(plugins).enumerate() {
        let Some(p) = p else { continue };
        for name in &s.injectable {
            let loc = file.stage_field(i, "injectable");
            match p.outputs.iter().find(|o| &o.name == name) {
                None => diags.push(
                    Diagnostic::new(format!(
                        "stage `{}` (plugin {}) has no output port `{name}` to make injectable",
                        s.name, p.name
                    ))
                    .at_opt(loc)
                    .help(port_list("its outputs are", &p.outputs)),
                ),
                Some(o) if NEVER_INJECTABLE.contains(&o.type_id) => diags.push(
                    Diagnostic::new(format!(
                        "`{}.{name}` carries {}: writing it from outside would move the arm past the safety stage",
                        s.name,
                        o.type_label()
                    ))
                    .at_opt(loc)
                    .help("make a command port injectable instead, such as the targets stage's `target`"),
                ),
                Some(_) => {}
            }
        }
    }
}

/// The longest pipeline name: it is part of every iceoryx2 service name and file under the
/// prefix, and of every zenoh key of the bridge.
pub const PIPELINE_NAME_MAX: usize = 64;

/// What a pipeline name must be: 1 to [`PIPELINE_NAME_MAX`] ASCII letters, digits, `_`, `-`
/// (no `/`, `*`, `$`, `?` or `..`, which shared memory and zenoh read as structure).
pub fn pipeline_name_rule(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("is empty".into());
    }
    if name.len() > PIPELINE_NAME_MAX {
        return Err(format!(
            "is {} characters long, more than {PIPELINE_NAME_MAX}",
            name.len()
        ));
    }
    match name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-'))
    {
        Some(c) => Err(format!(
            "holds {c:?}, which is not a letter, digit, `_` or `-`"
        )),
        None => Ok(()),
    }
}

/// Whether `name` is a plain identifier (letters, digits, `_`).
fn plain_identifier(name: &str) -> bool {
    !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Stage names: plain identifiers, each once. Returns name → index in the file.
fn index_names<'f>(file: &'f PipelineFile, diags: &mut Vec<Diagnostic>) -> HashMap<&'f str, usize> {
    let mut by_name: HashMap<&str, usize> = HashMap::new();
    for (i, s) in file.config.stages.iter().enumerate() {
        if !plain_identifier(&s.name) {
            diags.push(
                Diagnostic::new(format!("stage name `{}` is not a plain identifier", s.name))
                    .at_opt(file.stage_field(i, "name"))
                    .help("use letters, digits and `_` only, for example \"force_sensor\" (ports are named `stage.port`)"),
            );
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
    by_name
}

/// Loads every stage's plugin (names relative to the file's folder); a plugin that does not
/// load is reported at its `plugin:` with what to write instead.
fn load_plugins(
    file: &PipelineFile,
    search: &PluginSearch,
    robot: Option<&str>,
    diags: &mut Vec<Diagnostic>,
) -> Plugins {
    let base_dir = Path::new(&file.path)
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    file.config
        .stages
        .iter()
        .enumerate()
        .map(|(i, s)| match search.load(&s.plugin, &base_dir) {
            // A plugin whose ports depend on its config says them for this stage's.
            Ok(p) => {
                let config = file
                    .stage_config_text(i)
                    .map(|(t, _)| t)
                    .unwrap_or_default();
                match p.for_config(&config, robot, &file.config.limits, file.config.rate_hz) {
                    Ok(p) => Some(p),
                    Err(e) => {
                        diags.push(super::config_error_diagnostic(
                            file, i, &s.name, &p.name, &e,
                        ));
                        None
                    }
                }
            }
            Err(e) => {
                let mut help = e.help();
                if let plugin::LoadError::NotFound { available, .. } = &e
                    && let Some(best) = closest(&s.plugin, available)
                {
                    help = format!("did you mean \"{best}\"?\n{help}");
                }
                diags.push(
                    Diagnostic::new(format!("stage `{}`: plugin \"{}\": {e}", s.name, s.plugin))
                        .at_opt(file.stage_field(i, "plugin"))
                        .help(help),
                );
                None
            }
        })
        .collect()
}

/// Process groups: `main` first, then the listed ones; every stage in exactly one. Returns
/// the group names and each stage's group.
/// A stage whose plugin may stall its thread ([`Plugin::own_process`]) and that no group lists
/// runs in a group of its own, named after it (the returned indices); `Group(name: "main",
/// stages: [...])` keeps listed stages in the loop's process, which says so explicitly.
fn assign_groups(
    file: &PipelineFile,
    by_name: &HashMap<&str, usize>,
    plugins: &Plugins,
    diags: &mut Vec<Diagnostic>,
) -> (Vec<String>, Vec<usize>, Vec<usize>) {
    let cfg = &file.config;
    let mut group_names = vec!["main".to_string()];
    let mut group_of = vec![0usize; cfg.stages.len()];
    let mut assigned: Vec<Option<&str>> = vec![None; cfg.stages.len()];
    let loc = || file.top_field("groups");
    for g in &cfg.groups {
        let valid = plain_identifier(&g.name);
        if g.name == "main" {
            // Places its stages in the loop's process; its settings are the pipeline's own.
            if g.cpu.is_some() || g.wait.is_some() || g.remote.is_some() {
                diags.push(
                    Diagnostic::new("`Group(name: \"main\", …)` only places stages in the loop's process; it takes no `cpu`, `wait` or `remote`")
                        .at_opt(loc())
                        .help("set the loop's `cpu:` and `wait:` at the top of the pipeline file"),
                );
            }
            for st in &g.stages {
                match by_name.get(st.as_str()) {
                    Some(&si) if assigned[si].is_none() => assigned[si] = Some("main"),
                    Some(_) => diags.push(
                        Diagnostic::new(format!(
                            "stage `{st}` is listed in `main` and another group"
                        ))
                        .at_opt(loc())
                        .help("a stage runs in exactly one process; list it in one group only"),
                    ),
                    None => diags.push(
                        Diagnostic::new(format!(
                            "group `main` lists `{st}`, but there is no such stage"
                        ))
                        .at_opt(loc())
                        .help(format!("the stages are: {}", stage_names(cfg).join(", "))),
                    ),
                }
            }
            continue;
        }
        if !valid || group_names.contains(&g.name) {
            diags.push(
                Diagnostic::new(format!(
                    "group name `{}` is {}",
                    g.name,
                    if valid { "taken" } else { "not a plain identifier" }
                ))
                .at_opt(loc())
                .help("give each group its own name of letters, digits and `_` (`main` is the group of unlisted stages)"),
            );
            continue;
        }
        group_names.push(g.name.clone());
        let index = group_names.len() - 1;
        for st in &g.stages {
            match by_name.get(st.as_str()) {
                None => diags.push(
                    Diagnostic::new(format!(
                        "group `{}` lists `{st}`, but there is no such stage",
                        g.name
                    ))
                    .at_opt(loc())
                    .help(format!("the stages are: {}", stage_names(cfg).join(", "))),
                ),
                Some(&si) => match assigned[si] {
                    Some(other) => diags.push(
                        Diagnostic::new(format!(
                            "stage `{st}` is in two groups, `{other}` and `{}`",
                            g.name
                        ))
                        .at_opt(loc())
                        .help("a stage runs in exactly one process; list it in one group only"),
                    ),
                    None => {
                        assigned[si] = Some(&g.name);
                        group_of[si] = index;
                    }
                },
            }
        }
    }
    let mut automatic = Vec::new();
    for (si, s) in cfg.stages.iter().enumerate() {
        let own = plugins[si].as_ref().is_some_and(|p| p.own_process);
        if !own || assigned[si].is_some() {
            continue;
        }
        if group_names.contains(&s.name) {
            diags.push(
                Diagnostic::new(format!("stage `{}` runs in a process of its own (its plugin may stall its thread), named after it, but a group is already named `{}`", s.name, s.name))
                    .at_opt(file.stage_field(si, "plugin"))
                    .help(format!("list `{}` in a group, or rename that group", s.name)),
            );
            continue;
        }
        group_names.push(s.name.clone());
        group_of[si] = group_names.len() - 1;
        automatic.push(group_names.len() - 1);
    }
    (group_names, group_of, automatic)
}

fn stage_names(cfg: &PipelineConfig) -> Vec<String> {
    cfg.stages.iter().map(|s| s.name.clone()).collect()
}

/// Frame layouts: every output of every loaded stage, per group, in file order.
fn lay_out_frames(
    cfg: &PipelineConfig,
    plugins: &Plugins,
    group_of: &[usize],
    n_groups: usize,
) -> (Vec<Vec<PortSlot>>, SlotIndex) {
    let mut group_slots: Vec<Vec<PortSlot>> = vec![Vec::new(); n_groups];
    let mut slot_of = SlotIndex::new();
    for (i, (s, p)) in cfg.stages.iter().zip(plugins).enumerate() {
        if let Some(p) = p {
            let g = group_of[i];
            for o in &p.outputs {
                slot_of.insert((s.name.clone(), o.name.clone()), (g, group_slots[g].len()));
                let mut slot = PortSlot::new(&s.name, o);
                slot.injectable = s.injectable.contains(&o.name);
                group_slots[g].push(slot);
            }
            // Its named values, after its ports: recorded and echoed, never wired.
            if !p.values.is_empty()
                && !p
                    .outputs
                    .iter()
                    .any(|o| o.name == crate::frame::VALUES_PORT)
            {
                slot_of.insert(
                    (s.name.clone(), crate::frame::VALUES_PORT.to_string()),
                    (g, group_slots[g].len()),
                );
                group_slots[g].push(PortSlot::values(&s.name, &p.values));
            }
        }
    }
    (group_slots, slot_of)
}

/// What wiring a stage needs to look up.
struct Wiring<'a> {
    file: &'a PipelineFile,
    by_name: &'a HashMap<&'a str, usize>,
    plugins: &'a Plugins,
    slot_of: &'a SlotIndex,
    group_of: &'a [usize],
}

impl Wiring<'_> {
    /// Wires every input of stage `i` (file order) to a producer of its type; this-tick edges
    /// go to `edges` as (producer, consumer). `None` when the stage cannot be planned.
    fn wire_stage(
        &self,
        i: usize,
        edges: &mut Vec<(usize, usize)>,
        diags: &mut Vec<Diagnostic>,
    ) -> Option<PlannedStage> {
        let s = &self.file.config.stages[i];
        if s.config.is_some() && self.file.stage_field(i, "config").is_none() {
            return None; // refused by `check_locatable`
        }
        let config_text = match self.file.stage_config_text(i) {
            Ok((text, _)) => text,
            Err(why) => {
                diags.push(
                    Diagnostic::new(format!("stage `{}`: {why}", s.name))
                        .at_opt(self.file.stage_field(i, "config"))
                        .help("a variable may refer to later ones, but not so that the text multiplies; give the values directly"),
                );
                return None;
            }
        };
        let p = self.plugins[i].as_ref()?;
        let mut wires: Vec<Option<InputWire>> = vec![None; p.inputs.len()];
        let mut wired_in: Vec<Option<&str>> = vec![None; p.inputs.len()];
        let mut ok = true;
        for (map, feedback) in [("inputs", false), ("feedback", true)] {
            let entries = if feedback { &s.feedback } else { &s.inputs };
            for (e, (port, source)) in entries.iter().enumerate() {
                match self.wire_entry(i, map, e, port, source, feedback, &mut wired_in) {
                    Ok((pi, wire, producer)) => {
                        if !feedback {
                            edges.push((producer, i));
                        }
                        wires[pi] = Some(wire);
                    }
                    Err(Some(d)) => {
                        diags.push(d);
                        ok = false;
                    }
                    Err(None) => ok = false, // reported where the producer's plugin failed
                }
            }
        }
        for (pi, w) in wired_in.iter().enumerate() {
            if w.is_none() {
                diags.push(self.unwired(i, &p.inputs[pi]));
                ok = false;
            }
        }
        let outputs = p
            .outputs
            .iter()
            .map(|o| self.slot_of[&(s.name.clone(), o.name.clone())].1)
            .collect();
        let values = (!p.values.is_empty())
            .then(|| {
                self.slot_of
                    .get(&(s.name.clone(), crate::frame::VALUES_PORT.to_string()))
                    .map(|&(_, k)| k)
            })
            .flatten();
        ok.then(|| PlannedStage {
            values,
            name: s.name.clone(),
            plugin: p.clone(),
            config_text,
            file_index: i,
            group: self.group_of[i],
            inputs: wires
                .into_iter()
                .map(|w| w.expect("checked above"))
                .collect(),
            outputs,
        })
    }

    /// Entry `e` of map `map` of stage `i`: `port` reads `source`. Returns the input's index,
    /// its wire and the producer's index; `Err(None)` when the producer's plugin did not load
    /// (already reported).
    #[allow(clippy::too_many_arguments)]
    fn wire_entry(
        &self,
        i: usize,
        map: &'static str,
        e: usize,
        port: &str,
        source: &str,
        feedback: bool,
        wired_in: &mut [Option<&'static str>],
    ) -> Result<(usize, InputWire, usize), Option<Diagnostic>> {
        let (file, cfg) = (self.file, &self.file.config);
        let s = &cfg.stages[i];
        let p = self.plugins[i].as_ref().expect("wired only when loaded");
        let key_loc = file.wiring_entry(i, map, e, true);
        let val_loc = file.wiring_entry(i, map, e, false);
        let Some(pi) = p.inputs.iter().position(|x| x.name == port) else {
            return Err(Some(
                Diagnostic::new(format!(
                    "stage `{}` (plugin {}) has no input port `{port}`",
                    s.name, p.name
                ))
                .at_opt(key_loc)
                .help(port_list("its inputs are", &p.inputs)),
            ));
        };
        if let Some(other_map) = wired_in[pi] {
            return Err(Some(
                Diagnostic::new(format!("input `{}.{port}` has two producers", s.name))
                    .at_opt(key_loc)
                    .help(format!("an input reads exactly one output; keep one of the two entries (the other is in `{other_map}`)")),
            ));
        }
        wired_in[pi] = Some(map);
        let Some((src_stage, src_port)) = source.split_once('.') else {
            return Err(Some(
                Diagnostic::new(format!("`{source}` does not name an output port"))
                    .at_opt(val_loc)
                    .help("write \"stage.port\", for example \"calibration.wrench\""),
            ));
        };
        let Some(&si) = self.by_name.get(src_stage) else {
            let names = stage_names(cfg);
            let mut help = format!("the stages are: {}", names.join(", "));
            if let Some(best) = closest(src_stage, &names) {
                help = format!("did you mean \"{best}.{src_port}\"?\n{help}");
            }
            return Err(Some(
                Diagnostic::new(format!(
                    "input `{}.{port}` reads from `{source}`, but there is no stage `{src_stage}`",
                    s.name
                ))
                .at_opt(val_loc)
                .help(help),
            ));
        };
        let src_plugin = self.plugins[si].as_ref().ok_or(None)?;
        let Some(out) = src_plugin.outputs.iter().find(|o| o.name == src_port) else {
            return Err(Some(
                Diagnostic::new(format!(
                    "stage `{src_stage}` (plugin {}) has no output port `{src_port}`",
                    src_plugin.name
                ))
                .at_opt(val_loc)
                .help(port_list("its outputs are", &src_plugin.outputs)),
            ));
        };
        let inp = &p.inputs[pi];
        if out.type_id != inp.type_id {
            return Err(Some(
                Diagnostic::new(format!(
                    "type mismatch: `{}.{port}` takes {}, but `{source}` gives {}",
                    s.name,
                    inp.type_label(),
                    out.type_label()
                ))
                .at_opt(val_loc)
                .help(format!(
                    "wire an output that gives {}{}{}",
                    inp.type_label(),
                    producers_of(inp.type_id, &s.name, cfg, self.plugins),
                    other_arm(
                        (&p.name, &inp.type_label()),
                        (&src_plugin.name, &out.type_label()),
                        source
                    )
                )),
            ));
        }
        let (group, slot) = self.slot_of[&(src_stage.to_string(), src_port.to_string())];
        let wire = InputWire {
            port: port.to_string(),
            source_stage: src_stage.to_string(),
            source_port: src_port.to_string(),
            group,
            slot,
            feedback,
        };
        Ok((pi, wire, si))
    }

    /// An input of stage `i` that no entry wires.
    fn unwired(&self, i: usize, inp: &plugin::PortInfo) -> Diagnostic {
        let (file, cfg) = (self.file, &self.file.config);
        let s = &cfg.stages[i];
        let loc = file
            .stage_field(i, "inputs")
            .or_else(|| file.stage_start(i));
        Diagnostic::new(format!(
            "input `{}.{}` ({}) is not wired",
            s.name,
            inp.name,
            inp.type_label()
        ))
        .at_opt(loc)
        .help(format!(
            "add `\"{}\": \"stage.port\"` to the stage's `inputs` (or `feedback`, to read the previous tick){}",
            inp.name,
            producers_of(inp.type_id, &s.name, cfg, self.plugins)
        ))
    }
}

/// Execution order: Kahn's algorithm over this-tick edges (producer, consumer), ties broken
/// by file order. `Err(cycle)`: stages of a cycle, in producer order, starting at the one
/// earliest in the file.
fn order_stages(n: usize, edges: &[(usize, usize)]) -> Result<Vec<usize>, Vec<usize>> {
    let mut indegree = vec![0usize; n];
    for &(_, c) in edges {
        indegree[c] += 1;
    }
    let mut order = Vec::with_capacity(n);
    let mut done = vec![false; n];
    while order.len() < n {
        let Some(next) = (0..n).find(|&k| !done[k] && indegree[k] == 0) else {
            return Err(find_cycle(n, edges, &done));
        };
        done[next] = true;
        order.push(next);
        for &(p, c) in edges {
            if p == next {
                indegree[c] -= 1;
            }
        }
    }
    Ok(order)
}

/// The diagnostic for a cycle without a feedback edge, at the edge that closes it.
fn cycle_diagnostic(file: &PipelineFile, cycle: &[usize]) -> Diagnostic {
    let cfg = &file.config;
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
    Diagnostic::new(format!(
        "the wiring has a cycle without a feedback edge: {} -> {}",
        names.join(" -> "),
        names[0]
    ))
    .at_opt(loc)
    .help(format!(
        "a loop must read one value from the previous tick: move `\"{port}\": \"{src}\"` from `inputs` to `feedback` in stage `{}`",
        cfg.stages[first].name
    ))
}

/// The group plans and the links between groups (who reads whom, this tick or as feedback).
fn link_groups(
    cfg: &PipelineConfig,
    stages: &[PlannedStage],
    group_names: &[String],
    automatic: &[usize],
    group_slots: Vec<Vec<PortSlot>>,
) -> Vec<GroupPlan> {
    let mut groups: Vec<GroupPlan> = group_names
        .iter()
        .zip(group_slots)
        .enumerate()
        .map(|(g, (name, slots))| GroupPlan {
            name: name.clone(),
            restart: cfg
                .declared_group(name)
                .map_or_else(Default::default, |d| d.restart),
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
            remote: cfg.declared_group(name).and_then(|d| d.remote),
            automatic: automatic.contains(&g),
        })
        .collect();
    // Every layout names the groups that run (an empty `main` is not started), so a tool
    // knows when it has heard from all of them.
    let running: Vec<String> = groups
        .iter()
        .filter(|g| !g.stages.is_empty())
        .map(|g| g.name.clone())
        .collect();
    for g in &mut groups {
        g.layout.pipeline_groups = running.clone();
    }
    for s in stages {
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
    groups
}

/// Within a tick, groups must form a chain without loops (or they would wait on each
/// other), and every listed group needs stages (`main` may be empty when every stage is
/// listed elsewhere: then it is not started).
fn check_group_links(file: &PipelineFile, groups: &[GroupPlan]) -> Result<(), Diagnostic> {
    for (g, gp) in groups.iter().enumerate() {
        for &u in gp.upstream.iter().filter(|&&u| waits_for(groups, g, u)) {
            if reaches(groups, u, g) {
                let cycle = Diagnostic::new(format!(
                    "groups `{}` and `{}` read each other's outputs within one tick: neither process could start its tick first",
                    gp.name, groups[u].name
                ));
                // A group the plan made for a stage that may stall: say why it is apart.
                if let Some(own) = [gp, &groups[u]].into_iter().find(|x| x.automatic) {
                    return Err(cycle
                        .at_opt(file.top_field("stages"))
                        .help(format!("stage `{0}` runs in a process of its own by default: its plugin may stall its thread (an interpreter lock, a garbage collector) and so delay the loop. Keep it in the loop's process by saying so — `groups: [Group(name: \"main\", stages: [\"{0}\"])]` — or make one of its edges a `feedback` edge (read a tick later)", own.name)));
                }
                return Err(cycle
                    .at_opt(file.top_field("groups"))
                    .help("put the stages of that loop in one group, or make one of the edges a `feedback` edge"));
            }
        }
    }
    if let Some(empty) = groups.iter().skip(1).find(|g| g.stages.is_empty()) {
        return Err(Diagnostic::new(format!("group `{}` has no stages", empty.name))
            .at_opt(file.top_field("groups"))
            .help("every group needs at least one stage; leave some stages unlisted for `main`, or remove the empty group"));
    }
    Ok(())
}

/// One clock: the source group holding the earliest stage ticks on the clock; every other
/// group without a this-tick producer waits for its frames (reading nothing from them), so
/// all processes work on the same tick numbers. A remote group is never the clock (a network
/// link is not real-time): a remote source waits for the clock's frames like the others.
fn choose_clock(file: &PipelineFile, groups: &mut [GroupPlan]) -> Result<(), Diagnostic> {
    if groups.len() < 2 {
        return Ok(());
    }
    // Whether group g waits for a this-tick producer.
    let paced = |groups: &[GroupPlan], g: usize| {
        groups[g].upstream.iter().any(|&u| waits_for(groups, g, u))
    };
    let clock = groups
        .iter()
        .enumerate()
        .filter(|&(k, g)| !paced(groups, k) && !g.stages.is_empty() && g.remote.is_none())
        .min_by_key(|(_, g)| g.stages[0])
        .map(|(i, _)| i)
        .ok_or_else(|| {
            Diagnostic::new("every group that could be the clock runs on another machine: a remote group can never be the clock")
                .at_opt(file.top_field("groups"))
                .help("keep the stage that starts each tick (the sensor) in a group on this machine, without `remote`")
        })?;
    for g in 0..groups.len() {
        // A group on this machine that reads this tick only from remote groups never waits
        // for them: the clock's frames pace it.
        if g != clock && !paced(groups, g) && !groups[g].stages.is_empty() {
            groups[g].upstream.push(clock);
            if !groups[clock].consumers.contains(&g) {
                groups[clock].consumers.push(g);
            }
        }
    }
    Ok(())
}

/// Whether group `g` waits for producer `u`'s frame of a tick: a group on this machine never
/// waits for a remote one (it reads the remote group's newest frame, see
/// [`crate::graph::groups::LinkKind::Remote`]).
fn waits_for(groups: &[GroupPlan], g: usize, u: usize) -> bool {
    groups[u].remote.is_none() || groups[g].remote.is_some()
}

/// Whether group `from` reaches group `to` along this-tick edges it waits on (from consumer
/// to producer).
fn reaches(groups: &[GroupPlan], from: usize, to: usize) -> bool {
    let mut stack = vec![from];
    let mut seen = vec![false; groups.len()];
    while let Some(g) = stack.pop() {
        if g == to {
            return true;
        }
        if !std::mem::replace(&mut seen[g], true) {
            stack.extend(
                groups[g]
                    .upstream
                    .iter()
                    .copied()
                    .filter(|&u| waits_for(groups, g, u)),
            );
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

/// `; in this pipeline: "a.b", …` — the outputs of type `type_id` another stage could read.
/// The thesis arm's stages and their counterparts for any arm from its URDF (`ArmJointState`,
/// `ArmJointCommand` instead of the thesis's four-joint `JointState`, `JointCommand`).
const ARM_COUNTERPARTS: [(&str, &str); 8] = [
    ("ik", "chain_reference_ik"),
    ("sim_drive", "chain_sim_drive"),
    ("frame_rotation", "chain_frame_rotation"),
    ("sim_ft_sensor", "chain_sim_sensor"),
    ("detour_thesis", "chain_detour"),
    ("detour_slide", "chain_detour_slide"),
    ("safety", "chain_safety"),
    ("run_log", "chain_run_log"),
];

/// When a stage of one arm kind reads the joints of the other (`consumer` and `producer` as
/// plugin and type): what to use instead.
fn other_arm(consumer: (&str, &str), producer: (&str, &str), source: &str) -> String {
    let thesis = ["JointState", "JointCommand"];
    let any_arm = ["ArmJointState", "ArmJointCommand"];
    let chain_of = |plugin: &str| ARM_COUNTERPARTS.iter().find(|(t, _)| *t == plugin);
    let thesis_of = |plugin: &str| ARM_COUNTERPARTS.iter().find(|(_, c)| *c == plugin);
    let (plugin, takes) = consumer;
    if thesis.contains(&takes) && any_arm.contains(&producer.1) {
        let instead = match chain_of(plugin) {
            Some((_, chain)) => format!("use plugin `{chain}` in its place"),
            None => "it has no counterpart for other arms yet (README, \"Other arms\")".into(),
        };
        format!(
            "\nplugin `{plugin}` is written for the thesis arm (four joints, its closed form), and `{source}` is the joints of an arm from a URDF: {instead}"
        )
    } else if any_arm.contains(&takes) && thesis.contains(&producer.1) {
        let instead = match (chain_of(producer.0), thesis_of(plugin)) {
            (Some((_, there)), Some((here, _))) => {
                format!("use plugin `{there}` there, or plugin `{here}` here for the thesis arm")
            }
            (Some((_, there)), None) => format!("use plugin `{there}` there"),
            (None, Some((here, _))) => format!("use plugin `{here}` here for the thesis arm"),
            (None, None) => "drive the thesis arm from its URDF too (plugin `chain_sim_drive`, `urdf: \"robots/thesis_arm.urdf\"`)".into(),
        };
        format!(
            "\nplugin `{plugin}` takes the joints of the arm its URDF describes, and `{source}` is the thesis arm's four (plugin `{}`): {instead}",
            producer.0
        )
    } else {
        String::new()
    }
}

fn producers_of(type_id: u64, consumer: &str, cfg: &PipelineConfig, plugins: &Plugins) -> String {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{search, stage};

    fn file(text: &str) -> PipelineFile {
        PipelineFile::parse("test.ron", text.to_string()).unwrap_or_else(|d| panic!("{d}"))
    }

    fn build_err(text: &str) -> String {
        Plan::build(file(text), &search()).unwrap_err().to_string()
    }

    #[test]
    fn globals_refuse_a_rate_of_zero_and_an_empty_pipeline() {
        let mut diags = Vec::new();
        check_globals(
            &file(r#"Pipeline(name: "g", rate_hz: 0.0, stages: [])"#),
            &mut diags,
        );
        let text: Vec<String> = diags.iter().map(|d| d.message.clone()).collect();
        assert_eq!(
            text,
            [
                "rate_hz must be between 0 and 1000000 Hz, not 0",
                "the pipeline has no stages"
            ]
        );
    }

    #[test]
    fn a_pipeline_name_fits_shared_memory_and_zenoh_keys() {
        for bad in ["", "a/b", "*", "../../etc", "a b", "x$y"] {
            let mut diags = Vec::new();
            check_globals(
                &file(&format!(
                    "Pipeline(\n  name: {bad:?}, stages: [{}])",
                    stage("a", "source", &[], &[])
                )),
                &mut diags,
            );
            assert_eq!(diags.len(), 1, "{bad:?}: {diags:?}");
            assert!(
                diags[0].message.starts_with("pipeline name"),
                "{:?}",
                diags[0]
            );
            assert_eq!(
                diags[0].location.as_ref().map(|l| l.line),
                Some(2),
                "{bad:?} located"
            );
        }
        assert!(pipeline_name_rule(&"n".repeat(PIPELINE_NAME_MAX)).is_ok());
        assert!(pipeline_name_rule(&"n".repeat(300)).is_err());
        assert!(pipeline_name_rule("thesis-2_b").is_ok());
    }

    #[test]
    fn simulator_options_that_override_checked_fields_or_are_unknown_are_refused() {
        let with = |options: &str| {
            let mut diags = Vec::new();
            check_globals(
                &file(&format!(
                    r#"Pipeline(name: "s", simulators: [NetFt(listen: "127.0.0.1:49152", scenario: "x.ron", options: {options})], stages: [{}])"#,
                    stage("a", "source", &[], &[])
                )),
                &mut diags,
            );
            diags.into_iter().map(|d| d.message).collect::<Vec<_>>()
        };
        assert!(with(r#"["--rate", "500", "--loss=0.1"]"#).is_empty());
        let e = with(r#"["--listen", "0.0.0.0:49152"]"#);
        assert!(
            e[0].contains("overrides the simulator's `listen:`"),
            "{e:?}"
        );
        let e = with(r#"["--scenario=y.ron"]"#);
        assert!(e[0].contains("`scenario:`"), "{e:?}");
        let e = with(r#"["--bogus", "1"]"#);
        assert!(
            e[0].contains("not an option") && e[0].contains("`--rate`"),
            "{e:?}"
        );
        let e = with(r#"["--rate"]"#);
        assert!(e[0].contains("needs a value"), "{e:?}");
        let e = with(r#"["--rate", "fast"]"#);
        assert!(e[0].contains("finite number"), "{e:?}");
    }

    #[test]
    fn names_must_be_plain_and_unique() {
        let f = file(&format!(
            r#"Pipeline(name: "n", stages: [{}, {}, {}])"#,
            stage("a", "source", &[], &[]),
            stage("a", "source", &[], &[]),
            stage("b-c", "source", &[], &[])
        ));
        let mut diags = Vec::new();
        let by_name = index_names(&f, &mut diags);
        assert_eq!(by_name.len(), 2);
        assert!(diags[0].message.contains("two stages are named `a`"));
        assert!(diags[1].message.contains("`b-c` is not a plain identifier"));
    }

    #[test]
    fn a_stage_that_may_stall_runs_apart_unless_the_file_keeps_it_in_main() {
        let fan = r#"Stage(name: "fan", plugin: "fanout_apart", config: (outputs: 1), inputs: {"input": "source.sample"})"#;
        let pipeline = |more: &str, groups: &str| {
            format!(
                r#"Pipeline(name: "n", clock: Simulated, {groups} stages: [{}, {fan}{more}])"#,
                stage("source", "source", &[], &[])
            )
        };
        // Alone at the end of the chain: its own process, named after it.
        let plan = crate::testing::plan_of(&pipeline("", ""));
        let names: Vec<&str> = plan.groups.iter().map(|g| g.name.as_str()).collect();
        assert_eq!(names, ["main", "fan"]);
        assert!(plan.groups[1].automatic && !plan.groups[0].automatic);
        // In the middle of the loop's tick: a cycle between the processes, and the way out said.
        let relay = format!(
            ", {}",
            stage("relay", "relay", &[("input", "fan.out0")], &[])
        );
        let f = file(&pipeline(&relay, ""));
        let err = Plan::build(f, &crate::testing::search())
            .err()
            .expect("a cycle")
            .to_string();
        assert!(
            err.contains("stage `fan` runs in a process of its own by default"),
            "{err}"
        );
        assert!(
            err.contains(r#"groups: [Group(name: "main", stages: ["fan"])]"#),
            "{err}"
        );
        // Said so: in the loop's process.
        let kept = crate::testing::plan_of(&pipeline(
            &relay,
            r#"groups: [Group(name: "main", stages: ["fan"])],"#,
        ));
        assert_eq!(kept.groups.len(), 1);
    }

    #[test]
    fn a_misnamed_group_does_not_shift_the_next_groups_stages() {
        // `bad-name` is refused; `g` still gets its stage, and no index runs off the end.
        let f = file(&format!(
            r#"Pipeline(name: "n", stages: [{}, {}], groups: [Group(name: "bad-name", stages: ["a"]), Group(name: "g", stages: ["b"])])"#,
            stage("a", "source", &[], &[]),
            stage("b", "source", &[], &[])
        ));
        let mut diags = Vec::new();
        let by_name = index_names(&f, &mut diags);
        let (names, group_of, automatic) =
            assign_groups(&f, &by_name, &vec![None, None], &mut diags);
        assert!(automatic.is_empty());
        assert_eq!(names, ["main", "g"]);
        assert_eq!(group_of, [0, 1]);
        assert_eq!(diags.len(), 1);
    }

    #[test]
    fn the_order_follows_this_tick_edges_and_a_cycle_is_named_from_its_first_stage() {
        assert_eq!(order_stages(3, &[(2, 0), (0, 1)]), Ok(vec![2, 0, 1]));
        assert_eq!(
            order_stages(3, &[]),
            Ok(vec![0, 1, 2]),
            "file order breaks ties"
        );
        assert_eq!(order_stages(3, &[(1, 2), (2, 1), (0, 1)]), Err(vec![1, 2]));
    }

    #[test]
    fn wiring_errors_are_located_and_say_what_to_write() {
        let e = build_err(&format!(
            r#"Pipeline(name: "w", stages: [{}, {}])"#,
            stage("s", "source", &[], &[]),
            stage("r", "relay", &[("input", "s.smaple")], &[])
        ));
        assert!(
            e.contains("stage `s` (plugin source) has no output port `smaple`"),
            "{e}"
        );
        assert!(e.contains("its outputs are: sample (Probe)"), "{e}");
        let e = build_err(&format!(
            r#"Pipeline(name: "w", stages: [{}])"#,
            stage("r", "relay", &[], &[])
        ));
        assert!(e.contains("input `r.input` (Probe) is not wired"), "{e}");
        let e = build_err(&format!(
            r#"Pipeline(name: "w", stages: [{}, {}])"#,
            stage("a", "relay", &[("input", "b.output")], &[]),
            stage("b", "relay", &[("input", "a.output")], &[])
        ));
        assert!(
            e.contains("cycle without a feedback edge: a -> b -> a"),
            "{e}"
        );
    }

    #[test]
    fn groups_that_read_each_other_within_a_tick_are_refused_and_one_clock_is_chosen() {
        // No stage cycle (a → b → c), but `x` holds a and c: x waits for y (c reads b this
        // tick) and y for x (b reads a this tick). Only the group check can refuse it.
        let e = build_err(&format!(
            r#"Pipeline(name: "g", stages: [{}, {}, {}], groups: [Group(name: "x", stages: ["a", "c"]), Group(name: "y", stages: ["b"])])"#,
            stage("a", "source", &[], &[]),
            stage("b", "relay", &[("input", "a.sample")], &[]),
            stage("c", "relay", &[("input", "b.output")], &[])
        ));
        assert!(
            e.contains("groups `x` and `y` read each other's outputs within one tick"),
            "{e}"
        );
        assert!(!e.contains("cycle without a feedback edge"), "{e}");
        let plan = Plan::build(
            file(&format!(
                r#"Pipeline(name: "g", stages: [{}, {}], groups: [Group(name: "x", stages: ["b"])])"#,
                stage("a", "source", &[], &[]),
                stage("b", "source", &[], &[])
            )),
            &search(),
        )
        .unwrap();
        // Two sources: the group of the earlier one is the clock; the other waits for it.
        assert_eq!(plan.groups[1].upstream, vec![0]);
        assert_eq!(plan.groups[0].consumers, vec![1]);
    }
}
