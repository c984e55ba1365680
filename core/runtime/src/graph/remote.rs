//! Groups on other machines: what `pliant check` requires of them and of the bridge that
//! carries their frames. A network link is not real-time, so a remote group is never the
//! clock (see `passes::choose_clock`), needs the real-time clock, and may not hold a stage of
//! the force loop unless the file says so; the bridge listens beyond loopback only with TLS.

use pliant_sdk::{JointCommand, Message, RawCounts, Wrench};

use super::{GroupPlan, PlannedStage};
use crate::config::{Clock, PipelineFile, endpoint_is_loopback};
use crate::diag::{Diagnostic, Diagnostics};

/// Checks every remote group and the pipeline's `bridge`.
pub(super) fn check_remote_groups(
    file: &PipelineFile,
    stages: &[PlannedStage],
    groups: &[GroupPlan],
) -> Result<(), Diagnostics> {
    let cfg = &file.config;
    let mut diags = Vec::new();
    if let Some(bridge) = &cfg.bridge {
        check_bridge(file, bridge, &mut diags);
    }
    let in_loop = force_loop(stages);
    for (g, gp) in groups.iter().enumerate().skip(1) {
        let Some(remote) = gp.remote else { continue };
        let at = || file.top_item_field("groups", g - 1, "remote");
        let name = &gp.name;
        if cfg.clock == Clock::Simulated {
            diags.push(
                Diagnostic::new(format!("group `{name}` runs on another machine, but the pipeline's clock is Simulated: simulated groups tick in lockstep, which a network link cannot keep"))
                    .at_opt(at())
                    .help("write `clock: RealTime` at the top of the file, or remove `remote` from the group"),
            );
        }
        if cfg.bridge.is_none() {
            diags.push(
                Diagnostic::new(format!("group `{name}` runs on another machine, but the pipeline has no `bridge` to carry its frames"))
                    .at_opt(at())
                    .help("add `bridge: Some(Bridge(endpoint: \"tcp/127.0.0.1:7447\"))` at the top of the file (a `tls/…` endpoint and `tls:` to reach another machine)"),
            );
        }
        let d = remote.deadline_s();
        if !(d.is_finite() && d > 0.0 && d <= 60.0) {
            diags.push(
                Diagnostic::new(format!(
                    "group `{name}`: a remote link's deadline must be more than 0 and at most 60 s, not {d}"
                ))
                .at_opt(at())
                .help("write for example `remote: Some(Zenoh(deadline_s: 0.3))`"),
            );
        }
        if !remote.allows_force_loop() {
            let held: Vec<&str> = gp
                .stages
                .iter()
                .filter(|&&k| in_loop[k])
                .map(|&k| stages[k].name.as_str())
                .collect();
            if !held.is_empty() {
                diags.push(
                    Diagnostic::new(format!(
                        "group `{name}` runs on another machine but holds {} of the force loop (between the sensor and the drive): `{}`; a network link is not real-time",
                        if held.len() == 1 { "a stage" } else { "stages" },
                        held.join("`, `")
                    ))
                    .at_opt(at())
                    .help("keep the force loop on the robot's computer; if you mean it (a slow research stage whose stale outputs the safety stage ignores), write `remote: Some(Zenoh(force_loop: true))`"),
                );
            }
        }
    }
    if diags.is_empty() {
        Ok(())
    } else {
        Err(Diagnostics(diags))
    }
}

/// The bridge's endpoint: `tcp/` on loopback, or `tls/` with certificates.
fn check_bridge(
    file: &PipelineFile,
    bridge: &crate::config::BridgeConfig,
    diags: &mut Vec<Diagnostic>,
) {
    let at = || file.top_field_of("bridge", "endpoint");
    let ep = &bridge.endpoint;
    let proto = match crate::config::Endpoint::parse(ep) {
        Ok(e) => Some(e.protocol),
        Err(why) => {
            diags.push(
                Diagnostic::new(format!("bridge endpoint {why}"))
                    .at_opt(at())
                    .help("write `endpoint: \"tcp/127.0.0.1:7447\"` (this machine only) or `endpoint: \"tls/10.0.0.1:7447\"` with `tls: Some(Tls(…))`"),
            );
            return;
        }
    };
    match (&bridge.tls, proto) {
        (None, _) if !endpoint_is_loopback(ep) => diags.push(
            Diagnostic::new(format!("bridge endpoint {ep:?} reaches beyond this machine without TLS: any host could then send targets to the arm"))
                .at_opt(at())
                .help("listen on loopback (`tcp/127.0.0.1:7447`), or use a `tls/…` endpoint with `tls: Some(Tls(root_ca: \"certs/ca.pem\", certificate: \"certs/robot.pem\", private_key: \"certs/robot.key\"))` (see the README's \"Beyond one machine\")"),
        ),
        (None, Some("tls")) => diags.push(
            Diagnostic::new(format!("bridge endpoint {ep:?} is TLS, but the bridge has no certificates"))
                .at_opt(at())
                .help("add `tls: Some(Tls(root_ca: …, certificate: …, private_key: …))` beside the endpoint"),
        ),
        (Some(_), Some("tcp")) => diags.push(
            Diagnostic::new(format!("bridge endpoint {ep:?} is plain TCP, but `tls` is set: the certificates would be ignored"))
                .at_opt(at())
                .help(format!("write `endpoint: \"tls/{}\"`", ep.trim_start_matches("tcp/"))),
        ),
        _ => {}
    }
}

/// Per stage (execution order), whether it is in the force loop: reached along this-tick
/// edges from a stage that outputs a force reading (raw counts or a wrench), and reaching a
/// stage that takes joint commands (a drive). A target source or a logger is not in it.
pub(super) fn force_loop(stages: &[PlannedStage]) -> Vec<bool> {
    let index = |name: &str| stages.iter().position(|s| s.name == name);
    // edges[k]: the stages that read stage k's outputs this tick.
    let mut consumers = vec![Vec::new(); stages.len()];
    for (k, s) in stages.iter().enumerate() {
        for w in s.inputs.iter().filter(|w| !w.feedback) {
            if let Some(p) = index(&w.source_stage) {
                consumers[p].push(k);
            }
        }
    }
    let closure = |seeds: Vec<usize>, next: &dyn Fn(usize) -> Vec<usize>| {
        let mut seen = vec![false; stages.len()];
        let mut stack = seeds;
        while let Some(k) = stack.pop() {
            if !std::mem::replace(&mut seen[k], true) {
                stack.extend(next(k));
            }
        }
        seen
    };
    let senses = |s: &PlannedStage| {
        s.plugin
            .outputs
            .iter()
            .any(|p| p.type_id == RawCounts::TYPE_ID || p.type_id == Wrench::TYPE_ID)
    };
    let drives = |s: &PlannedStage| {
        s.plugin
            .inputs
            .iter()
            .any(|p| p.type_id == JointCommand::TYPE_ID)
    };
    let seeds = |f: &dyn Fn(&PlannedStage) -> bool| {
        (0..stages.len())
            .filter(|&k| f(&stages[k]))
            .collect::<Vec<_>>()
    };
    let downstream = closure(seeds(&senses), &|k| consumers[k].clone());
    let upstream = closure(seeds(&drives), &|k| {
        stages[k]
            .inputs
            .iter()
            .filter(|w| !w.feedback)
            .filter_map(|w| index(&w.source_stage))
            .collect()
    });
    downstream
        .iter()
        .zip(upstream)
        .map(|(&d, u)| d && u)
        .collect()
}

#[cfg(test)]
mod tests {
    use crate::graph::groups::{LinkKind, LinkPlan};
    use crate::testing::{plan_of, search, stage};

    /// A target source on another machine, read this tick by the loop's `safety`.
    fn planner_pipeline() -> String {
        format!(
            r#"Pipeline(name: "r", clock: RealTime, bridge: Some(Bridge(endpoint: "tcp/127.0.0.1:7447")), stages: [
                {}, {}, {}, {}
            ], groups: [Group(name: "planner", stages: ["targets"], remote: Some(Zenoh(deadline_s: 0.25)))])"#,
            stage("targets", "source", &[], &[]),
            stage("sensor", "source", &[], &[]),
            stage(
                "safety",
                "pair",
                &[("a", "sensor.sample"), ("b", "targets.sample")],
                &[]
            ),
            stage("drive", "relay", &[("input", "safety.output")], &[]),
        )
    }

    #[test]
    fn the_loop_never_waits_for_a_remote_group_which_waits_for_the_clock() {
        let plan = plan_of(&planner_pipeline());
        let g = |n: &str| plan.group_index(n).unwrap();
        let main = plan.group_run(g("main"));
        assert!(
            main.clock_driven(),
            "the earliest source is remote: the loop is the clock all the same"
        );
        assert_eq!(
            main.links,
            vec![LinkPlan {
                group: g("planner"),
                kind: LinkKind::Remote
            }]
        );
        assert_eq!(main.wakes, vec![g("planner")], "the bridge listens there");
        assert_eq!(main.subscribers_expected, 1, "the bridge, once");
        let planner = plan.group_run(g("planner"));
        assert_eq!(
            planner.links,
            vec![LinkPlan {
                group: g("main"),
                kind: LinkKind::ThisTick
            }]
        );
        assert_eq!(planner.link_deadline_ns, 250_000_000, "its own deadline");
        assert_eq!(
            main.link_deadline_ns,
            3 * plan.period_ns(),
            "the pipeline's deadline_periods"
        );
    }

    #[test]
    fn a_pipeline_whose_every_group_is_remote_has_no_clock_and_is_refused() {
        let text = planner_pipeline().replace(
            r#"stages: ["targets"]"#,
            r#"stages: ["targets", "sensor", "safety", "drive"]"#,
        );
        let file = crate::config::PipelineFile::parse("test.ron", text).unwrap();
        let e = crate::graph::Plan::build(file, &search())
            .unwrap_err()
            .to_string();
        assert!(e.contains("a remote group can never be the clock"), "{e}");
    }

    /// What `pliant check` says of pipeline `planner_pipeline` with `bridge` in its place.
    fn check_with_bridge(bridge: &str) -> Result<(), String> {
        let text = planner_pipeline().replace(
            r#"bridge: Some(Bridge(endpoint: "tcp/127.0.0.1:7447"))"#,
            bridge,
        );
        let file = crate::config::PipelineFile::parse("test.ron", text).unwrap();
        crate::graph::Plan::build(file, &search())
            .map(|_| ())
            .map_err(|d| d.to_string())
    }

    #[test]
    fn the_bridge_reaches_beyond_loopback_only_with_tls_and_says_what_to_write() {
        let tls =
            r#"tls: Some(Tls(root_ca: "ca.pem", certificate: "me.pem", private_key: "me.key"))"#;
        assert_eq!(
            check_with_bridge(r#"bridge: Some(Bridge(endpoint: "tcp/[::1]:7447"))"#),
            Ok(())
        );
        assert_eq!(
            check_with_bridge(&format!(
                r#"bridge: Some(Bridge(endpoint: "tls/10.0.0.1:7447", {tls}))"#
            )),
            Ok(())
        );
        let e = check_with_bridge(r#"bridge: Some(Bridge(endpoint: "tls/10.0.0.1:7447"))"#)
            .unwrap_err();
        assert!(e.contains("beyond this machine without TLS"), "{e}");
        let e = check_with_bridge(r#"bridge: Some(Bridge(endpoint: "tls/127.0.0.1:7447"))"#)
            .unwrap_err();
        assert!(
            e.contains("is TLS, but the bridge has no certificates"),
            "{e}"
        );
        let e = check_with_bridge(&format!(
            r#"bridge: Some(Bridge(endpoint: "tcp/10.0.0.1:7447", {tls}))"#
        ))
        .unwrap_err();
        assert!(e.contains("write `endpoint: \"tls/10.0.0.1:7447\"`"), "{e}");
        for bad in [
            "udp/127.0.0.1:7447",
            "tcp/127.0.0.1",
            "127.0.0.1:7447",
            "tcp/:7447",
        ] {
            let e = check_with_bridge(&format!(r#"bridge: Some(Bridge(endpoint: "{bad}"))"#))
                .unwrap_err();
            assert!(
                e.contains("is not a zenoh TCP or TLS endpoint"),
                "{bad}: {e}"
            );
        }
        let e = planner_pipeline().replace("deadline_s: 0.25", "deadline_s: -1.0");
        let file = crate::config::PipelineFile::parse("test.ron", e).unwrap();
        let e = crate::graph::Plan::build(file, &search())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("deadline must be more than 0 and at most 60 s"),
            "{e}"
        );
    }

    #[test]
    fn loopback_endpoints_are_told_apart() {
        use crate::config::endpoint_is_loopback as lo;
        assert!(lo("tcp/127.0.0.1:7447") && lo("tcp/[::1]:7447") && lo("tcp/localhost:1"));
        assert!(!lo("tcp/0.0.0.0:7447") && !lo("tls/10.0.0.2:7447") && !lo("tcp/[::]:7447"));
        assert!(!lo("127.0.0.1:7447"), "no protocol: not an endpoint");
    }

    #[test]
    fn an_endpoint_has_a_protocol_a_host_and_a_port_other_than_0() {
        use crate::config::Endpoint;
        let e = Endpoint::parse("tcp/[::1]:7447#iface=lo").unwrap();
        assert_eq!(
            (e.protocol, e.host, e.port, e.is_loopback()),
            ("tcp", "::1", 7447, true)
        );
        assert!(
            Endpoint::parse("tcp/127.0.0.1:0")
                .unwrap_err()
                .contains("port 0")
        );
        for bad in [
            "garbage",
            "udp/127.0.0.1:7447",
            "tcp/:7447",
            "tcp/127.0.0.1",
            "tcp/h:99999",
        ] {
            assert!(
                Endpoint::parse(bad)
                    .unwrap_err()
                    .contains("not a zenoh TCP or TLS endpoint"),
                "{bad}"
            );
        }
        let e =
            check_with_bridge(r#"bridge: Some(Bridge(endpoint: "tcp/127.0.0.1:0"))"#).unwrap_err();
        assert!(e.contains("port 0"), "{e}");
    }
}
