//! What two bridges say when they meet: the pipeline's name and every group's frame layout.
//! A remote group connects only to the pipeline it was built for: another name or another
//! layout of any group it shares is refused, naming both versions.

use pliant_runtime::frame::FrameLayout;
use pliant_runtime::graph::Plan;
use serde::{Deserialize, Serialize};

/// The robot's bridge answers queries on this key with its [`Hello`].
pub const ROBOT_HELLO: &str = "pliant/hello/robot";
/// A remote group's bridge puts its [`Hello`] here on connecting.
pub const REMOTE_HELLO: &str = "pliant/hello/remote";

/// The key of group `group`'s frames.
pub fn frame_key(pipeline: &str, group: &str) -> String {
    format!("pliant/{pipeline}/{group}/frame")
}

/// The key of values sent into group `group`'s ports (`pliant send --remote`).
pub fn inject_key(pipeline: &str, group: &str) -> String {
    format!("pliant/{pipeline}/{group}/inject")
}

/// The liveliness token of remote group `group` while its bridge runs.
pub fn alive_key(pipeline: &str, group: &str) -> String {
    format!("pliant/{pipeline}/{group}/alive")
}

/// The key of group `group`'s status text (`pliant top --remote`).
pub fn status_key(pipeline: &str, group: &str) -> String {
    format!("pliant/{pipeline}/{group}/status")
}

/// One side's view of the pipeline.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Hello {
    /// The pipeline's name.
    pub pipeline: String,
    /// Who says it: `robot`, or `remote group NAME`.
    pub side: String,
    /// Every group's layout (remote groups included).
    pub layouts: Vec<FrameLayout>,
}

impl Hello {
    /// What `plan` says, spoken by `side`.
    pub fn of(plan: &Plan, side: &str) -> Hello {
        Hello {
            pipeline: plan.file.config.name.clone(),
            side: side.to_string(),
            layouts: plan.groups.iter().map(|g| g.layout.clone()).collect(),
        }
    }

    /// As RON text.
    pub fn to_text(&self) -> String {
        ron::ser::to_string(self).expect("a hello serializes")
    }

    /// From RON text.
    pub fn from_text(text: &[u8]) -> Result<Hello, String> {
        let text = core::str::from_utf8(text).map_err(|e| format!("not text: {e}"))?;
        ron::from_str(text).map_err(|e| format!("not a bridge hello: {e}"))
    }

    /// The layout of group `group`.
    pub fn layout(&self, group: &str) -> Option<&FrameLayout> {
        self.layouts.iter().find(|l| l.group == group)
    }

    /// Whether `theirs` is the same pipeline: the same name, and every group both know with
    /// the same layout. The error names both versions.
    pub fn agrees_with(&self, theirs: &Hello) -> Result<(), String> {
        if self.pipeline != theirs.pipeline {
            return Err(format!(
                "refused: the {} runs pipeline `{}`, the {} pipeline `{}`",
                theirs.side, theirs.pipeline, self.side, self.pipeline
            ));
        }
        let mut differ = Vec::new();
        for ours in &self.layouts {
            match theirs.layout(&ours.group) {
                Some(l) if l.hash == ours.hash => {}
                Some(l) => differ.push(format!(
                    "group `{}`: the {} has layout {:016x} [{}], the {} layout {:016x} [{}]",
                    ours.group,
                    theirs.side,
                    l.hash,
                    describe(l),
                    self.side,
                    ours.hash,
                    describe(ours)
                )),
                None => differ.push(format!(
                    "group `{}`: the {} has no such group",
                    ours.group, theirs.side
                )),
            }
        }
        if differ.is_empty() {
            Ok(())
        } else {
            Err(format!(
                "refused: pipeline `{}` differs between the two ends (another build of a stage, or another file): {}; run the same pipeline file and plugin builds on both machines",
                self.pipeline,
                differ.join("; ")
            ))
        }
    }
}

/// A layout's ports: `stage.port: Type`, in frame order.
pub fn describe(layout: &FrameLayout) -> String {
    layout
        .slots
        .iter()
        .map(|s| format!("{}: {}", s.qualified(), short(&s.type_name)))
        .collect::<Vec<_>>()
        .join(", ")
}

fn short(type_name: &str) -> &str {
    type_name.strip_prefix("pliant.").unwrap_or(type_name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pliant_runtime::frame::PortSlot;

    fn layout(group: &str, ports: &[(&str, &str)]) -> FrameLayout {
        let slots = ports
            .iter()
            .map(|(port, ty)| PortSlot {
                stage: "targets".into(),
                port: port.to_string(),
                type_id: pliant_sdk::type_id_of(ty),
                type_name: ty.to_string(),
                offset: 0,
                size: 64,
                injectable: false,
                value_names: Vec::new(),
            })
            .collect();
        FrameLayout::new("thesis", group, slots)
    }

    fn hello(side: &str, layouts: Vec<FrameLayout>) -> Hello {
        Hello {
            pipeline: "thesis".into(),
            side: side.into(),
            layouts,
        }
    }

    #[test]
    fn the_same_layouts_agree_and_another_layout_is_refused_naming_both() {
        let ours = hello(
            "remote group `planner`",
            vec![layout("planner", &[("target", "pliant.CartesianTarget/1")])],
        );
        assert_eq!(ours.agrees_with(&ours.clone()), Ok(()));
        let theirs = hello(
            "robot",
            vec![layout(
                "planner",
                &[
                    ("target", "pliant.CartesianTarget/1"),
                    ("extra", "pliant.Probe/1"),
                ],
            )],
        );
        let e = ours.agrees_with(&theirs).unwrap_err();
        assert!(e.contains("group `planner`"), "{e}");
        assert!(
            e.contains("the robot has layout")
                && e.contains("[targets.target: CartesianTarget/1, targets.extra: Probe/1]"),
            "{e}"
        );
        assert!(
            e.contains("the remote group `planner` layout")
                && e.contains("[targets.target: CartesianTarget/1]"),
            "{e}"
        );
    }

    #[test]
    fn another_pipeline_name_is_refused() {
        let ours = hello("robot", vec![]);
        let mut theirs = ours.clone();
        theirs.pipeline = "other".into();
        theirs.side = "remote group `g`".into();
        let e = ours.agrees_with(&theirs).unwrap_err();
        assert!(
            e.contains("pipeline `other`") && e.contains("pipeline `thesis`"),
            "{e}"
        );
    }
}
