//! From a parsed pipeline file to a checked plan: plugins loaded, every port wired to a
//! producer of the same type, stages in an order where every input is written before it is
//! read (feedback edges excepted), and a frame layout giving each output its place in shared
//! memory. Every problem becomes a located [`Diagnostic`].

use std::sync::Arc;

pub mod groups;
mod passes;
mod remote;
mod robot;
pub mod ros2;

pub use robot::RobotDescription;

use crate::config::PipelineFile;
use crate::diag::{Diagnostic, Diagnostics};
use crate::frame::FrameLayout;
use crate::plugin::{CallError, Plugin, PluginSearch, StageInstance};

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
    /// Slot index of its named values, if its plugin declares any.
    pub values: Option<usize>,
}

/// A validated pipeline, ready to instantiate.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The file it came from.
    pub file: PipelineFile,
    /// Where its plugins were found (a live swap or a re-read of the file looks there too).
    pub search: PluginSearch,
    /// Stages in execution order.
    pub stages: Vec<PlannedStage>,
    /// Process groups; `groups[0]` is `main`. Each has its own per-tick frame.
    pub groups: Vec<GroupPlan>,
    /// The robot description the pipeline names, read once.
    pub robot: Option<RobotDescription>,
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
    /// Set when it runs on another machine, behind the pipeline's zenoh bridge.
    pub remote: Option<crate::config::RemoteConfig>,
    /// Made by the plan for a stage that runs in a process of its own (its plugin may stall
    /// its thread), not written in the file.
    pub automatic: bool,
}

/// Where a group's thread runs ([`Plan::group_pinning`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pinning {
    /// On this CPU (the file's `cpu`).
    Cpu(usize),
    /// On the last CPU the process may use (blocking groups of a `OneCore` placement).
    LastAllowedCpu,
    /// Wherever the kernel puts it.
    Unpinned,
}

impl Pinning {
    /// The CPU, the last allowed one being `last_allowed` (`os::last_allowed_cpu()`).
    pub fn resolve(self, last_allowed: Option<usize>) -> Option<usize> {
        match self {
            Pinning::Cpu(c) => Some(c),
            Pinning::LastAllowedCpu => last_allowed,
            Pinning::Unpinned => None,
        }
    }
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

    /// Where group `group` (0: `main`) runs when it waits with `wait`: on its own `cpu`, else
    /// the pipeline's, else, in a multi-process pipeline placed
    /// [`OneCore`](crate::config::Placement::OneCore), a blocking group on the last CPU the
    /// process may use — which the plan does not look up (it depends on the caller's
    /// affinity): [`Pinning::resolve`] does, where the thread is pinned.
    pub fn group_pinning(&self, group: usize, wait: crate::config::WaitStrategy) -> Pinning {
        let cfg = &self.file.config;
        let own = cfg
            .declared_group(&self.groups[group].name)
            .and_then(|g| g.cpu);
        match own.or(cfg.cpu) {
            Some(cpu) => Pinning::Cpu(cpu),
            None if self.is_multi_process()
                && cfg.placement == crate::config::Placement::OneCore
                && wait == crate::config::WaitStrategy::Sleep =>
            {
                Pinning::LastAllowedCpu
            }
            None => Pinning::Unpinned,
        }
    }

    /// One line saying where the groups run, for reports, the last allowed CPU being
    /// `last_allowed` (the caller's). `wait` replaces the pipeline's `wait` when given (as
    /// `pliant bench --wait` does).
    pub fn placement_summary(
        &self,
        wait: Option<crate::config::WaitStrategy>,
        last_allowed: Option<usize>,
    ) -> String {
        let wait_of = |g: usize| self.group_wait(g, wait);
        let parts: Vec<String> = (0..self.groups.len())
            .filter(|&g| !self.groups[g].stages.is_empty())
            .map(
                |g| match self.group_pinning(g, wait_of(g)).resolve(last_allowed) {
                    Some(c) => format!("{} on CPU {c}", self.groups[g].name),
                    None => format!("{} unpinned", self.groups[g].name),
                },
            )
            .collect();
        parts.join(", ")
    }
    /// Whether group `group` runs on another machine.
    pub fn is_remote(&self, group: usize) -> bool {
        self.groups[group].remote.is_some()
    }

    /// Index of group `name`.
    pub fn group_index(&self, name: &str) -> Option<usize> {
        self.groups.iter().position(|g| g.name == name)
    }
}

impl Plan {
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
        self.create_instance(stage.plugin.clone(), &stage.config_text)
            .map_err(|e| Diagnostics(vec![self.create_diagnostic(stage, &e)]))
    }

    /// Calls `plugin`'s create with `config`, this pipeline's robot description and ceilings.
    pub fn create_instance(
        &self,
        plugin: Arc<Plugin>,
        config: &str,
    ) -> Result<StageInstance, CallError> {
        let robot = self.robot.as_ref().map(|r| r.text.as_str());
        StageInstance::create(
            plugin,
            config,
            robot,
            &self.file.config.limits,
            self.file.config.rate_hz,
        )
    }

    /// `plugin` as the stage `config` describes ([`Plugin::for_config`]: the ports of a plugin
    /// whose ports depend on its config), with this pipeline's robot description and ceilings.
    pub fn plugin_for_config(
        &self,
        plugin: &Arc<Plugin>,
        config: &str,
    ) -> Result<Arc<Plugin>, CallError> {
        plugin.for_config(
            config,
            self.robot.as_ref().map(|r| r.text.as_str()),
            &self.file.config.limits,
            self.file.config.rate_hz,
        )
    }

    fn create_stages<'a>(
        &'a self,
        stages: impl Iterator<Item = &'a PlannedStage>,
    ) -> Result<Vec<StageInstance>, Diagnostics> {
        let mut diags = Vec::new();
        let mut instances = Vec::new();
        for s in stages {
            match self.create_instance(s.plugin.clone(), &s.config_text) {
                Ok(inst) => instances.push(inst),
                Err(e) => {
                    let d = self.create_diagnostic(s, &e);
                    // Every stage that reads the robot rejects a bad description alike: once.
                    let robot_error = matches!(e, CallError::Failed { in_robot: true, .. });
                    if !(robot_error && diags.iter().any(|o: &Diagnostic| o.location == d.location))
                    {
                        diags.push(d);
                    }
                }
            }
        }
        if diags.is_empty() {
            Ok(instances)
        } else {
            Err(Diagnostics(diags))
        }
    }

    fn create_diagnostic(&self, s: &PlannedStage, e: &CallError) -> Diagnostic {
        if let CallError::Failed {
            message,
            location,
            in_robot: true,
        } = e
        {
            let robot = self.robot.as_ref();
            let loc = match (location, robot) {
                (Some((line, col)), Some(r)) => Some(r.locate_line_col(*line, *col)),
                _ => self.file.top_field("robot"),
            };
            return Diagnostic::new(format!(
                "the robot description {} is rejected by stage `{}` (plugin {}): {message}",
                robot.map_or("", |r| r.path.as_str()),
                s.name,
                s.plugin.name
            ))
            .at_opt(loc)
            .help("fix the robot description; robots/thesis_arm.ron is a complete example");
        }
        config_error_diagnostic(&self.file, s.file_index, &s.name, &s.plugin.name, e)
    }
}

/// Stage `stage` (the file's `index`-th, plugin `plugin`) refused its config (`create`, or a
/// plugin saying its ports) or panicked: located in the pipeline file where the plugin says.
pub(crate) fn config_error_diagnostic(
    file: &PipelineFile,
    index: usize,
    stage: &str,
    plugin: &str,
    e: &CallError,
) -> Diagnostic {
    let cfg_offset = file.stage_config_text(index).ok().and_then(|(_, at)| at);
    match e {
        CallError::Panicked(m) => Diagnostic::new(format!(
            "stage `{stage}` (plugin {plugin}) panicked in create: {m}"
        ))
        .at_opt(file.stage_field(index, "plugin"))
        .help(
            "this is a bug in the plugin; its author should return an error instead of panicking",
        ),
        CallError::Failed {
            message, location, ..
        } => {
            let loc = match (location, cfg_offset) {
                (Some((line, col)), Some(base)) => {
                    let (bl, bc) = crate::spans::line_col(&file.text, base);
                    let (l, c) = if *line == 1 {
                        (bl, bc + *col as usize - 1)
                    } else {
                        (bl + *line as usize - 1, *col as usize)
                    };
                    let at = crate::spans::offset_of(&file.text, l, c);
                    Some(file.locate(at, at + 1))
                }
                _ => file
                    .stage_field(index, "config")
                    .or_else(|| file.stage_start(index)),
            };
            Diagnostic::new(format!(
                "stage `{stage}` (plugin {plugin}) rejected its config: {message}"
            ))
            .at_opt(loc)
            .help(format!(
                "fix the stage's `config: (…)`; `pliant plugins` lists what {plugin} reads"
            ))
        }
    }
}
