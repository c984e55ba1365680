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

/// Checks `ros2:` against the planned groups' layouts.
pub(super) fn check_ros2(file: &PipelineFile, groups: &[GroupPlan]) -> Result<(), Diagnostics> {
    let Some(ros2) = &file.config.ros2 else {
        return Ok(());
    };
    let mut diags = Vec::new();
    let top = |key: &str| {
        file.top_field_of("ros2", key)
            .or_else(|| file.top_field("ros2"))
    };
    if file.config.bridge.is_none() {
        diags.push(
            Diagnostic::new("`ros2` needs the pipeline's `bridge`: ROS 2 reaches pliant through the bridge's zenoh endpoint, with its secret or TLS")
                .at_opt(file.top_field("ros2"))
                .help("add `bridge: Some(Bridge(endpoint: \"tcp/127.0.0.1:7447\"))` at the top of the file"),
        );
    }
    if ros2.domain_id > MAX_DOMAIN_ID {
        diags.push(
            Diagnostic::new(format!(
                "ROS domain id {} is beyond ROS 2's range 0–{MAX_DOMAIN_ID}",
                ros2.domain_id
            ))
            .at_opt(top("domain_id"))
            .help("write the `ROS_DOMAIN_ID` of your ROS 2 system, e.g. `domain_id: 0`"),
        );
    }
    if !is_ros2_name(&ros2.namespace, true) {
        diags.push(
            Diagnostic::new(format!("{:?} is not a ROS 2 namespace", ros2.namespace))
                .at_opt(top("namespace"))
                .help("write an absolute name of letters, digits and `_`, e.g. `namespace: \"/pliant\"`"),
        );
    }
    if !is_ros2_name(&ros2.node, false) || ros2.node.contains('/') {
        diags.push(
            Diagnostic::new(format!("{:?} is not a ROS 2 node name", ros2.node))
                .at_opt(top("node"))
                .help("write one token of letters, digits and `_`, e.g. `node: \"pliant\"`"),
        );
    }
    let r = ros2.max_rate_hz;
    if !(r.is_finite() && (1.0..=1000.0).contains(&r)) {
        diags.push(
            Diagnostic::new(format!(
                "ROS 2 publishing rate {r} Hz is outside 1–1000 Hz"
            ))
            .at_opt(top("max_rate_hz"))
            .help("write for example `max_rate_hz: 100.0` (each topic at most that often, of pipeline time)"),
        );
    }
    let find = |port: &str| -> Option<(usize, &crate::frame::PortSlot)> {
        groups
            .iter()
            .enumerate()
            .find_map(|(g, gp)| gp.layout.find(port).map(|s| (g, s)))
    };
    let mut seen_topics: Vec<String> = Vec::new();
    let mut topic_ok = |topic: &str, at: Option<Location>, diags: &mut Vec<Diagnostic>| {
        if !is_ros2_name(topic, topic.starts_with('/')) {
            diags.push(
                Diagnostic::new(format!("{topic:?} is not a ROS 2 topic name"))
                    .at_opt(at)
                    .help("write letters, digits and `_` in `/`-separated parts, e.g. `topic: \"wrench\"` (under the namespace) or `topic: \"/tf\"`"),
            );
            return;
        }
        let abs = ros2.absolute(topic);
        if seen_topics.contains(&abs) {
            diags.push(
                Diagnostic::new(format!("topic {abs} is named twice in `ros2`"))
                    .at_opt(at)
                    .help("give each port a topic of its own"),
            );
        }
        seen_topics.push(abs);
    };
    let items = |key: &str, k: usize, field: &str| file.root_item_field(&["ros2", key], k, field);
    for (k, t) in ros2.publish.iter().enumerate() {
        topic_ok(&t.topic, items("publish", k, "topic"), &mut diags);
        match find(&t.port) {
            None => diags.push(
                Diagnostic::new(format!("`ros2` publishes `{}`, which no stage outputs", t.port))
                    .at_opt(items("publish", k, "port"))
                    .help("name an output as `stage.port`, e.g. `port: \"frame.wrench\"` (`pliant graph` lists them)"),
            ),
            Some((_, slot)) if !PUBLISHABLE.contains(&slot.type_id) => diags.push(
                Diagnostic::new(format!(
                    "`{}` carries {}, which has no standard ROS 2 type",
                    t.port,
                    pliant_sdk::type_label(slot.type_id)
                ))
                .at_opt(items("publish", k, "port"))
                .help("publish a Wrench, JointState, WristReference, CartesianTarget or ModeReport port (`pliant record` keeps every port)"),
            ),
            Some(_) => {}
        }
    }
    if let Some(port) = &ros2.tf {
        topic_ok("/tf", top("tf"), &mut diags);
        match find(port) {
            Some((_, s)) if s.type_id == JointState::TYPE_ID => {
                if file.config.robot.is_none() {
                    diags.push(
                        Diagnostic::new("`ros2.tf` poses the arm's links, but the pipeline names no robot description")
                            .at_opt(top("tf"))
                            .help("add `robot: Some(\"robots/thesis_arm.ron\")` at the top of the file"),
                    );
                }
            }
            other => diags.push(
                Diagnostic::new(format!(
                    "`ros2.tf` needs a JointState output; `{port}` {}",
                    match other {
                        Some((_, s)) => format!("carries {}", pliant_sdk::type_label(s.type_id)),
                        None => "is no stage's output".into(),
                    }
                ))
                .at_opt(top("tf"))
                .help("name the drive's joints, e.g. `tf: Some(\"drive.joint_state\")`"),
            ),
        }
    }
    if let Some(t) = &ros2.target {
        let at_port = file
            .root_field(&["ros2", "target", "port"])
            .or_else(|| top("target"));
        topic_ok(
            &t.topic,
            file.root_field(&["ros2", "target", "topic"])
                .or_else(|| top("target")),
            &mut diags,
        );
        match find(&t.port) {
            Some((g, s))
                if s.type_id == CartesianTarget::TYPE_ID
                    && s.injectable
                    && groups[g].remote.is_none() => {}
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
                            groups[g].name
                        ),
                        "name a target port on the robot's computer (the bridge injects only here)"
                            .to_string(),
                    )
                };
                diags.push(
                    Diagnostic::new(format!("ROS 2 targets cannot enter `{}`: it {why}", t.port))
                        .at_opt(at_port)
                        .help(help),
                );
            }
            None => diags.push(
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
    if diags.is_empty() {
        Ok(())
    } else {
        Err(Diagnostics(diags))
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
