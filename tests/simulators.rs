//! The device simulators a pipeline starts (`simulators:`): nothing is started from a file that
//! does not check, and `options:` passes only what each simulator takes.

use std::process::Command;

use pliant_runtime::config::SimulatorConfig;
use pliant_tests::{IpcPrefix, pliant, target_dir, workspace_root};

fn write(prefix: &IpcPrefix, text: &str) -> String {
    let dir = std::env::temp_dir().join(format!("pliant-sim-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("pipeline.ron");
    std::fs::write(&path, text).unwrap();
    path.to_string_lossy().into_owned()
}

/// The flags `--help` of a simulator program lists (`--name`), without help and version.
fn help_flags(program: &str) -> Vec<String> {
    let out = Command::new(target_dir().join(program))
        .arg("--help")
        .output()
        .expect("the simulators are built with the workspace");
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let mut flags: Vec<String> = text
        .split_whitespace()
        .filter(|w| w.starts_with("--") && w.len() > 2)
        .map(|w| {
            w.trim_end_matches(|c: char| !(c.is_ascii_alphanumeric() || c == '-'))
                .to_string()
        })
        .filter(|w| w != "--help" && w != "--version")
        .collect();
    flags.sort();
    flags.dedup();
    flags
}

#[test]
fn the_options_a_pipeline_may_pass_are_the_simulators_own_less_the_checked_ones() {
    let sims = [
        SimulatorConfig::NetFt {
            listen: String::new(),
            scenario: String::new(),
            options: vec![],
        },
        SimulatorConfig::CanOpen {
            interface: String::new(),
            scenario: String::new(),
            options: vec![],
        },
    ];
    for sim in sims {
        let (program, _) = sim.command(&[]);
        let mut listed: Vec<String> = sim
            .allowed_options()
            .iter()
            .map(|(f, _)| f.to_string())
            .chain(sim.fixed_options().iter().map(|(f, _)| f.to_string()))
            .collect();
        listed.sort();
        assert_eq!(
            listed,
            help_flags(program),
            "{program}: SimulatorConfig::allowed_options/fixed_options and the program's --help differ"
        );
    }
}

#[test]
fn a_simulator_of_a_file_that_does_not_check_is_never_started() {
    let prefix = IpcPrefix::new();
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let pipeline = |sim: &str, relay: &str| {
        format!(
            r#"Pipeline(
    name: "sims",
    rate_hz: 100.0,
    simulators: [{sim}],
    stages: [
        Stage(name: "source", plugin: "probe_source"),
        Stage(name: "relay", plugin: "{relay}", inputs: {{"input": "source.sample"}}),
    ],
)"#
        )
    };
    let root = workspace_root();
    let scenario = root.join("scenarios/compliance_circles.ron");
    let scenario = scenario.to_string_lossy();
    for (why, text) in [
        (
            "listens beyond loopback",
            pipeline(
                &format!(r#"NetFt(listen: "0.0.0.0:{port}", scenario: "{scenario}")"#),
                "probe_relay",
            ),
        ),
        (
            "an option overrides `listen:`",
            pipeline(
                &format!(
                    r#"NetFt(listen: "127.0.0.1:{port}", scenario: "{scenario}", options: ["--listen", "0.0.0.0:{port}"])"#
                ),
                "probe_relay",
            ),
        ),
        (
            "a stage's plugin does not exist",
            pipeline(
                &format!(r#"NetFt(listen: "127.0.0.1:{port}", scenario: "{scenario}")"#),
                "no_such_plugin",
            ),
        ),
    ] {
        let path = write(&prefix, &text);
        let out = pliant(&prefix, &["run", &path, "--ticks", "10"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{why}: {err}");
        assert!(
            !err.contains("started simulator"),
            "{why}: a simulator started before the check: {err}"
        );
        assert!(err.contains(&path), "{why}: the error is located: {err}");
        // And nothing listens on the port.
        assert!(
            std::net::UdpSocket::bind(("0.0.0.0", port)).is_ok(),
            "{why}: something holds port {port}"
        );
        let check = pliant(&prefix, &["check", &path]);
        assert!(!check.status.success(), "{why}: check accepts it");
    }
}

#[test]
fn a_port_in_use_is_said_with_how_to_choose_another() {
    let taken = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let out = Command::new(target_dir().join("pliant-netft-sim"))
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .current_dir(workspace_root())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains(&format!("cannot listen on UDP 127.0.0.1:{port}"))
            && err.contains("--var netft_port="),
        "{err}"
    );
    // devices.ron's port is a variable: another one checks.
    let prefix = IpcPrefix::new();
    let check = pliant(
        &prefix,
        &["check", "devices.ron", "--var", "netft_port=49153"],
    );
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
}
