//! The pipeline's ROS 2 face (`ros2:`): what `pliant check` requires of it. Every topic names
//! a port of a type ROS 2 has a standard message for, every name is a valid ROS 2 name, the
//! one door in — the target topic — writes only an injectable `CartesianTarget` port on this
//! machine, and the whole of it rides on the pipeline's `bridge` (its endpoint, its secret or
//! TLS): there is no second way in.

use pliant_sdk::{CartesianTarget, JointState, Message, ModeReport, Wrench, WristReference};

use super::GroupPlan;
use crate::config::PipelineFile;
use crate::diag::{Diagnostic, Diagnostics, Location};

/// The catalog types a port published to ROS 2 may carry (each has a standard ROS 2 type in
/// the bridge: WrenchStamped, JointState, PoseStamped ×2, and the mode as a JSON
/// `std_msgs/msg/String`).
pub const PUBLISHABLE: [u64; 5] = [
    Wrench::TYPE_ID,
    JointState::TYPE_ID,
    WristReference::TYPE_ID,
    CartesianTarget::TYPE_ID,
    ModeReport::TYPE_ID,
];

/// The highest ROS domain id (ROS 2's documented range is 0–232).
pub const MAX_DOMAIN_ID: u32 = 232;

/// Whether `name` is a valid ROS 2 name: `/`-separated tokens of `[A-Za-z0-9_]`, none empty or
/// starting with a digit; absolute if `absolute`. `/` alone is the root namespace.
pub fn is_ros2_name(name: &str, absolute: bool) -> bool {
    if absolute && name == "/" {
        return true;
    }
    let body = match (absolute, name.strip_prefix('/')) {
        (true, Some(b)) => b,
        (true, None) => return false,
        (false, Some(b)) => b,
        (false, None) => name,
    };
    !body.is_empty()
        && body.split('/').all(|t| {
            !t.is_empty()
                && !t.starts_with(|c: char| c.is_ascii_digit())
                && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
}

/// Checks `ros2:` against the planned groups' layouts: the node's names and rate, what it
/// publishes, `/tf`, and the target door.
pub(super) fn check_ros2(file: &PipelineFile, groups: &[GroupPlan]) -> Result<(), Diagnostics> {
    let Some(ros2) = &file.config.ros2 else {
        return Ok(());
    };
    let mut c = Ros2Check {
        file,
        ros2,
        groups,
        diags: Vec::new(),
        seen_topics: Vec::new(),
    };
    c.node();
    c.publish();
    c.tf();
    c.target();
    if c.diags.is_empty() {
        Ok(())
    } else {
        Err(Diagnostics(c.diags))
    }
}

/// The port `port` names, and its group.
fn find<'g>(groups: &'g [GroupPlan], port: &str) -> Option<(usize, &'g crate::frame::PortSlot)> {
    groups
        .iter()
        .enumerate()
        .find_map(|(g, gp)| gp.layout.find(port).map(|s| (g, s)))
}

/// One check of a `ros2:` section: what it has found wrong, and the topics named so far.
struct Ros2Check<'a> {
    file: &'a PipelineFile,
    ros2: &'a crate::config::Ros2Config,
    groups: &'a [GroupPlan],
    diags: Vec<Diagnostic>,
    seen_topics: Vec<String>,
}

impl Ros2Check<'_> {
    /// Where field `key` of `ros2` is (the section itself without it).
    fn top(&self, key: &str) -> Option<Location> {
        self.file
            .top_field_of("ros2", key)
            .or_else(|| self.file.top_field("ros2"))
    }

    /// Where `field` of item `k` of list `key` of `ros2` is.
    fn item(&self, key: &str, k: usize, field: &str) -> Option<Location> {
        self.file.root_item_field(&["ros2", key], k, field)
    }

    /// A topic name: valid, and not named before.
    fn topic(&mut self, topic: &str, at: Option<Location>) {
        if !is_ros2_name(topic, topic.starts_with('/')) {
            self.diags.push(
                Diagnostic::new(format!("{topic:?} is not a ROS 2 topic name"))
                    .at_opt(at)
                    .help("write letters, digits and `_` in `/`-separated parts, e.g. `topic: \"wrench\"` (under the namespace) or `topic: \"/tf\"`"),
            );
            return;
        }
        let abs = self.ros2.absolute(topic);
        if self.seen_topics.contains(&abs) {
            self.diags.push(
                Diagnostic::new(format!("topic {abs} is named twice in `ros2`"))
                    .at_opt(at)
                    .help("give each port a topic of its own"),
            );
        }
        self.seen_topics.push(abs);
    }

    /// The bridge it rides on, the domain, the node's names, the rate.
    fn node(&mut self) {
        if self.file.config.bridge.is_none() {
            self.diags.push(
            Diagnostic::new("`ros2` needs the pipeline's `bridge`: ROS 2 reaches pliant through the bridge's zenoh endpoint, with its secret or TLS")
                .at_opt(self.file.top_field("ros2"))
                .help("add `bridge: Some(Bridge(endpoint: \"tcp/127.0.0.1:7447\"))` at the top of the file"),
        );
        }
        if self.ros2.domain_id > MAX_DOMAIN_ID {
            self.diags.push(
                Diagnostic::new(format!(
                    "ROS domain id {} is beyond ROS 2's range 0–{MAX_DOMAIN_ID}",
                    self.ros2.domain_id
                ))
                .at_opt(self.top("domain_id"))
                .help("write the `ROS_DOMAIN_ID` of your ROS 2 system, e.g. `domain_id: 0`"),
            );
        }
        if !is_ros2_name(&self.ros2.namespace, true) {
            self.diags.push(
            Diagnostic::new(format!("{:?} is not a ROS 2 namespace", self.ros2.namespace))
                .at_opt(self.top("namespace"))
                .help("write an absolute name of letters, digits and `_`, e.g. `namespace: \"/pliant\"`"),
        );
        }
        if !is_ros2_name(&self.ros2.node, false) || self.ros2.node.contains('/') {
            self.diags.push(
                Diagnostic::new(format!("{:?} is not a ROS 2 node name", self.ros2.node))
                    .at_opt(self.top("node"))
                    .help("write one token of letters, digits and `_`, e.g. `node: \"pliant\"`"),
            );
        }
        let r = self.ros2.max_rate_hz;
        if !(r.is_finite() && (1.0..=1000.0).contains(&r)) {
            self.diags.push(
            Diagnostic::new(format!(
                "ROS 2 publishing rate {r} Hz is outside 1–1000 Hz"
            ))
            .at_opt(self.top("max_rate_hz"))
            .help("write for example `max_rate_hz: 100.0` (each topic at most that often, of pipeline time)"),
        );
        }
    }

    /// Every published port: an output of a type with a standard ROS 2 message.
    fn publish(&mut self) {
        for (k, t) in self.ros2.publish.iter().enumerate() {
            self.topic(&t.topic, self.item("publish", k, "topic"));
            match find(self.groups, &t.port) {
            None => self.diags.push(
                Diagnostic::new(format!("`ros2` publishes `{}`, which no stage outputs", t.port))
                    .at_opt(self.item("publish", k, "port"))
                    .help("name an output as `stage.port`, e.g. `port: \"frame.wrench\"` (`pliant graph` lists them)"),
            ),
            Some((_, slot)) if !PUBLISHABLE.contains(&slot.type_id) => self.diags.push(
                Diagnostic::new(format!(
                    "`{}` carries {}, which has no standard ROS 2 type",
                    t.port,
                    pliant_sdk::type_label(slot.type_id)
                ))
                .at_opt(self.item("publish", k, "port"))
                .help("publish a Wrench, JointState, WristReference, CartesianTarget or ModeReport port (`pliant record` keeps every port)"),
            ),
            Some(_) => {}
        }
        }
    }

    /// `/tf`: a JointState output, and the robot description that poses it.
    fn tf(&mut self) {
        if let Some(port) = &self.ros2.tf {
            self.topic("/tf", self.top("tf"));
            match find(self.groups, port) {
                Some((_, s)) if s.type_id == JointState::TYPE_ID => {
                    if self.file.config.robot.is_none() {
                        self.diags.push(
                        Diagnostic::new("`ros2.tf` poses the arm's links, but the pipeline names no robot description")
                            .at_opt(self.top("tf"))
                            .help("add `robot: Some(\"robots/thesis_arm.ron\")` at the top of the file"),
                    );
                    }
                }
                other => self.diags.push(
                    Diagnostic::new(format!(
                        "`ros2.tf` needs a JointState output; `{port}` {}",
                        match other {
                            Some((_, s)) =>
                                format!("carries {}", pliant_sdk::type_label(s.type_id)),
                            None => "is no stage's output".into(),
                        }
                    ))
                    .at_opt(self.top("tf"))
                    .help("name the drive's joints, e.g. `tf: Some(\"drive.joint_state\")`"),
                ),
            }
        }
    }

    /// The one door in: an injectable CartesianTarget port on this machine.
    fn target(&mut self) {
        if let Some(t) = &self.ros2.target {
            let at_port = self
                .file
                .root_field(&["ros2", "target", "port"])
                .or_else(|| self.top("target"));
            self.topic(
                &t.topic,
                self.file
                    .root_field(&["ros2", "target", "topic"])
                    .or_else(|| self.top("target")),
            );
            match find(self.groups, &t.port) {
            Some((g, s))
                if s.type_id == CartesianTarget::TYPE_ID
                    && s.injectable
                    && self.groups[g].remote.is_none() => {}
            Some((g, s)) => {
                let (why, help) = if s.type_id != CartesianTarget::TYPE_ID {
                    (
                        format!(
                            "carries {}, not a CartesianTarget",
                            pliant_sdk::type_label(s.type_id)
                        ),
                        "name the target source's output, e.g. `port: \"targets.target\"`"
                            .to_string(),
                    )
                } else if !s.injectable {
                    (
                        "does not take values from other processes".to_string(),
                        format!(
                            "list it on its stage: `injectable: [\"{}\"]` on stage `{}`",
                            s.port, s.stage
                        ),
                    )
                } else {
                    (
                        format!(
                            "is in group `{}`, which runs on another machine",
                            self.groups[g].name
                        ),
                        "name a target port on the robot's computer (the bridge injects only here)"
                            .to_string(),
                    )
                };
                self.diags.push(
                    Diagnostic::new(format!("ROS 2 targets cannot enter `{}`: it {why}", t.port))
                        .at_opt(at_port)
                        .help(help),
                );
            }
            None => self.diags.push(
                Diagnostic::new(format!(
                    "ROS 2 targets would enter `{}`, which no stage outputs",
                    t.port
                ))
                .at_opt(at_port)
                .help(
                    "name the target source's injectable output, e.g. `port: \"targets.target\"`",
                ),
            ),
        }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros2_names_are_tokens_of_letters_digits_and_underscores() {
        for ok in ["/pliant", "/", "/a/b_2", "/_x"] {
            assert!(is_ros2_name(ok, true), "{ok}");
        }
        for ok in ["wrench", "a/b", "/tf"] {
            assert!(is_ros2_name(ok, false), "{ok}");
        }
        for bad in ["pliant", "//a", "/a/", "/2a", "/a-b", "/a b", "/a/%"] {
            assert!(!is_ros2_name(bad, true), "{bad}");
        }
        for bad in ["", "a//b", "w.rench", "1x", "a/"] {
            assert!(!is_ros2_name(bad, false), "{bad}");
        }
    }

    /// What `pliant check` says of the thesis-like pipeline with `ros2` set to `ros2`.
    fn check(ros2: &str, bridge: bool) -> Result<(), String> {
        let text = format!(
            r#"Pipeline(name: "r", clock: RealTime, {} ros2: Some({ros2}), stages: [
                Stage(name: "targets", plugin: "target_script", config: (scenario: "scenarios/detour_1.ron"), injectable: ["target"]),
            ])"#,
            if bridge {
                r#"bridge: Some(Bridge(endpoint: "tcp/127.0.0.1:7447")),"#
            } else {
                ""
            }
        );
        let file = PipelineFile::parse("ros2.ron", text).map_err(|d| d.to_string())?;
        super::super::Plan::build(file, &crate::plugin::PluginSearch::from_env())
            .map(|_| ())
            .map_err(|d| d.to_string())
    }

    #[test]
    fn check_refuses_a_ros2_face_that_is_not_sound_and_says_where() {
        assert_eq!(
            check(
                r#"Ros2(target: Some(Topic(topic: "target", port: "targets.target")))"#,
                true
            ),
            Ok(())
        );
        let e = check(
            r#"Ros2(target: Some(Topic(topic: "target", port: "targets.target")))"#,
            false,
        )
        .unwrap_err();
        assert!(e.contains("`ros2` needs the pipeline's `bridge`"), "{e}");
        let e = check(
            r#"Ros2(domain_id: 300, namespace: "pliant", node: "a/b", max_rate_hz: 0.0)"#,
            true,
        )
        .unwrap_err();
        for said in [
            "domain id 300",
            "not a ROS 2 namespace",
            "not a ROS 2 node name",
            "outside 1–1000 Hz",
        ] {
            assert!(e.contains(said), "{said}: {e}");
        }
        let e = check(
            r#"Ros2(publish: [Topic(port: "targets.nothing", topic: "w-x")])"#,
            true,
        )
        .unwrap_err();
        assert!(
            e.contains("which no stage outputs") && e.contains("not a ROS 2 topic name"),
            "{e}"
        );
        assert!(e.contains("ros2.ron:1:"), "located: {e}");
        let e = check(
            r#"Ros2(publish: [Topic(port: "targets.target", topic: "t")], target: Some(Topic(topic: "t", port: "targets.target")))"#,
            true,
        )
        .unwrap_err();
        assert!(e.contains("topic /pliant/t is named twice"), "{e}");
        let e = check(r#"Ros2(tf: Some("targets.target"))"#, true).unwrap_err();
        assert!(e.contains("`ros2.tf` needs a JointState output"), "{e}");
    }
}
