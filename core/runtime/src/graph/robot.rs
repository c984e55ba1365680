//! The robot description and the motion ceilings: the two things the runtime hands every
//! stage's `create` besides its own config.
//!
//! The arm (link lengths, joint ranges and speeds, gears, encoders, sensor mounting, tool)
//! lives in one RON file that the pipeline names once (`robot: Some("robots/thesis_arm.ron")`,
//! relative to the working directory, like every path in a pipeline file). Its schema belongs
//! to the stages that read it (`pliant-arm` for the thesis stages); the runtime reads the file,
//! checks its syntax, gives its text to the stages that declare `USES_ROBOT` and to no other,
//! and refuses a stage that would carry an arm of its own next to it.

use crate::config::PipelineFile;
use crate::diag::{Diagnostic, Location};
use crate::plugin::Plugin;
use crate::spans;
use pliant_sdk::MotionLimits;
use std::sync::Arc;

/// The pipeline's robot description, read once.
#[derive(Debug, Clone)]
pub struct RobotDescription {
    /// The path as the pipeline file gives it (used in messages).
    pub path: String,
    /// The file's text, handed to the stages that read it.
    pub text: String,
    /// Its top-level fields: name and byte offset of the key.
    pub fields: Vec<(String, usize)>,
}

impl RobotDescription {
    /// Where byte range `start..end` of the description is.
    pub fn locate(&self, start: usize, end: usize) -> Location {
        Location::of(&self.path, &self.text, start, end)
    }

    /// Where 1-based (line, column) of the description is.
    pub fn locate_line_col(&self, line: u32, col: u32) -> Location {
        let at = spans::offset_of(&self.text, line as usize, col as usize);
        self.locate(at, at + 1)
    }
}

/// Reads and syntax-checks the file the pipeline's `robot:` names, if it names one.
pub(super) fn load_robot(
    file: &PipelineFile,
    diags: &mut Vec<Diagnostic>,
) -> Option<RobotDescription> {
    let path = file.config.robot.as_ref()?;
    let text = match pliant_sdk::files::read_text(path) {
        Ok(t) => t,
        Err(e @ pliant_sdk::files::ReadError::NotUtf8 { .. }) => {
            diags.push(
                Diagnostic::new(format!("the robot description `{path}`: {e}"))
                    .at_opt(file.top_field("robot"))
                    .help("a robot description is a RON file; see robots/thesis_arm.ron"),
            );
            return None;
        }
        Err(e) => {
            diags.push(Diagnostic::new(format!("cannot read the robot description `{path}`: {e}"))
                .at_opt(file.top_field("robot"))
                .help("paths in a pipeline file are relative to the working directory; for the thesis arm write `robot: Some(\"robots/thesis_arm.ron\")` and run from the repository's root"));
            return None;
        }
    };
    // A URDF is a description too, but not the one the thesis stages read: said as such,
    // at the pipeline's `robot:`, rather than as a RON syntax error inside the XML.
    if path.ends_with(".urdf") || text.trim_start().starts_with('<') {
        diags.push(
            Diagnostic::new(format!("the robot description `{path}` is a URDF; `robot:` names the thesis arm's description (RON), which its closed-form stages (sim_ft_sensor, frame_rotation, detour, safety, ik, sim_drive) read"))
                .at_opt(file.top_field("robot"))
                .help("for an arm described by a URDF, give the URDF to the stages that take one — `chain_ik`, `chain_sim_drive` and `chain_frame_rotation`, `config: (urdf: \"robots/ur5e.urdf\", …)`, as arm.ron does — and leave `robot:` out or name robots/thesis_arm.ron"),
        );
        return None;
    }
    if let Err(e) = ron::Options::default().from_str::<ron::Value>(&text) {
        diags.push(crate::config::syntax_diagnostic(path, &text, &e));
        return None;
    }
    let fields = match spans::scan(&text).map(|n| n.kind) {
        Some(spans::Kind::Struct(fields)) => {
            fields.into_iter().map(|f| (f.key, f.key_start)).collect()
        }
        _ => {
            diags.push(Diagnostic::new(format!("the robot description `{path}` is not a struct such as `Robot(geometry: (…), …)`"))
                .at_opt(file.top_field("robot"))
                .help("see robots/thesis_arm.ron for a complete description"));
            return None;
        }
    };
    Some(RobotDescription {
        path: path.clone(),
        text,
        fields,
    })
}

/// A stage that reads the robot gets one, and carries no arm of its own beside it.
pub(super) fn check_robot_users(
    file: &PipelineFile,
    plugins: &[Option<Arc<Plugin>>],
    robot: Option<&RobotDescription>,
    diags: &mut Vec<Diagnostic>,
) {
    let users: Vec<usize> = (0..file.config.stages.len())
        .filter(|&i| plugins[i].as_ref().is_some_and(|p| p.uses_robot))
        .collect();
    let Some(robot) = robot else {
        // A pipeline that names a robot it cannot read has been told so already.
        if file.config.robot.is_none()
            && let Some(&first) = users.first()
        {
            let names: Vec<String> = users
                .iter()
                .map(|&i| format!("`{}`", file.config.stages[i].name))
                .collect();
            diags.push(Diagnostic::new(format!(
                "stage{} {} read{} the robot description, and the pipeline names none",
                if names.len() > 1 { "s" } else { "" }, names.join(", "), if names.len() > 1 { "" } else { "s" }))
                .at_opt(file.stage_field(first, "plugin"))
                .help("add `robot: Some(\"robots/thesis_arm.ron\")` to the pipeline (the thesis arm), or a description of your own arm"));
        }
        return;
    };
    for i in users {
        let stage = &file.config.stages[i];
        for (key, key_start) in file.stage_config_fields(i) {
            if let Some((_, at)) = robot.fields.iter().find(|(k, _)| *k == key) {
                let there = robot.locate(*at, at + key.len());
                diags.push(Diagnostic::new(format!(
                    "stage `{}` sets `{key}` of its own, but the arm is described once, in {}:{}:{} — two stages would use different arms",
                    stage.name, there.file, there.line, there.column))
                    .at(file.locate(key_start, key_start + key.len()))
                    .help(format!("remove `{key}` here and change it in {} instead, so every stage uses the same arm", robot.path)));
            }
        }
    }
}

/// The `limits:` block: every ceiling finite, positive and within pliant's outer bound.
pub(super) fn check_limits(file: &PipelineFile, diags: &mut Vec<Diagnostic>) {
    if let Some((field, what)) = file.config.limits.problem() {
        diags.push(Diagnostic::new(what)
            .at_opt(file.top_field_of("limits", field).or_else(|| file.top_field("limits")))
            .help(format!("the defaults ({}) suit a collaborative arm; raise one only as far as the risk assessment of your cell allows",
                MotionLimits::DEFAULT.each().iter().map(|(c, d, _)| format!("{}: {d}", c.field)).collect::<Vec<_>>().join(", "))));
    }
}
