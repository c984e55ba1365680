//! `pliant` as a user runs it: separate processes sharing iceoryx2 memory, signals, `new stage`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pliant_sdk::{SafetyEvent, SafetyMode};
use pliant_tests::{
    IpcPrefix, assert_success, echoed_event, echoed_mode, pliant, pliant_bin, run_in_root,
    shm_files, target_dir, workspace_root,
};

fn write_pipeline(prefix: &IpcPrefix, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("pliant-cli-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("pipeline.ron");
    std::fs::write(&path, text).unwrap();
    path
}

/// `pliant run FILE` in the background, under the test's iceoryx2 prefix.
fn spawn_run(prefix: &IpcPrefix, path: &std::path::Path) -> std::process::Child {
    Command::new(pliant_bin())
        .args(["run", path.to_str().unwrap()])
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

const REALTIME: &str = r#"Pipeline(
    name: "echo_test",
    rate_hz: 1000.0,
    clock: RealTime,
    stages: [
        Stage(name: "source", plugin: "probe_source"),
        Stage(name: "relay", plugin: "probe_relay", config: (gain: 3.0), inputs: {"input": "source.sample"}),
    ],
)"#;

fn terminate(child: &std::process::Child) {
    // SAFETY: sending a signal to our own child.
    unsafe { libc_kill(child.id() as i32, 15) };
}

unsafe extern "C" {
    #[link_name = "kill"]
    fn libc_kill(pid: i32, sig: i32) -> i32;
}

#[test]
fn echo_prints_a_port_of_a_pipeline_running_in_another_process() {
    let prefix = IpcPrefix::new();
    let path = write_pipeline(&prefix, REALTIME);
    let run = spawn_run(&prefix, &path);
    let echo = Command::new(pliant_bin())
        .args([
            "echo",
            "relay.output",
            "-n",
            "3",
            "--every-ms",
            "0",
            "--type",
            "Probe",
        ])
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .output()
        .unwrap();
    // The same as JSON lines, the value as the recorder encodes it.
    let json = pliant(
        &prefix,
        &[
            "echo",
            "relay.output",
            "-n",
            "3",
            "--every-ms",
            "0",
            "--json",
        ],
    );
    // A wrong type is refused, by name.
    let wrong = pliant(
        &prefix,
        &["echo", "relay.output", "-n", "1", "--type", "Wrench"],
    );
    let missing = pliant(
        &prefix,
        &["echo", "relay.nothing", "-n", "1", "--timeout", "0.5"],
    );
    terminate(&run);
    let out = run.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&echo.stdout);
    assert!(
        echo.status.success(),
        "echo failed: {}",
        String::from_utf8_lossy(&echo.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 3, "{stdout}");
    for l in &lines {
        assert!(
            l.starts_with("tick ") && l.contains("[fresh] Probe {"),
            "{l}"
        );
    }
    let json = String::from_utf8_lossy(&json.stdout);
    let values = pliant_tests::echoed_values(&json);
    assert_eq!(values.len(), 3, "{json}");
    for (line, e) in json.lines().zip(&values) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["port"], "relay.output", "{line}");
        assert_eq!(v["type"], "Probe", "{line}");
        assert!(e.is_fresh(), "{line}");
        assert_eq!(
            e.seq(),
            e.tick,
            "a fresh value was written in its tick: {line}"
        );
        assert_eq!(e.numbers("value").len(), 6, "{line}");
    }
    assert!(values.windows(2).all(|w| w[1].tick > w[0].tick), "{json}");
    assert!(!wrong.status.success());
    assert!(
        String::from_utf8_lossy(&wrong.stderr)
            .contains("type mismatch: `relay.output` carries Probe, not Wrench")
    );
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no running pipeline has a port `relay.nothing`; the ports are: source.sample, relay.output"), "{}", String::from_utf8_lossy(&missing.stderr));
    // SIGTERM stops the run cleanly, with a summary.
    assert!(
        out.status.success(),
        "run exited with {:?}: {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(
        summary.contains("stopped: stop requested (signal)"),
        "{summary}"
    );
    assert!(
        summary.contains("relay") && summary.contains("p99 µs"),
        "{summary}"
    );
    std::fs::remove_dir_all(path.parent().unwrap()).ok();
    // The run's last node, ending, removed what iceoryx2 keeps (the node counter included).
    assert_eq!(pliant_tests::ipc_leftovers(&prefix.0), Vec::<String>::new());
}

#[test]
fn tools_with_no_pipeline_running_leave_nothing_in_shared_memory() {
    let prefix = IpcPrefix::new();
    for args in [
        &["echo", "drive.joint_state", "--timeout", "0.3"][..],
        &["top", "--once", "--timeout", "0.3"],
        &["send", "target", "0.3", "0", "0", "--timeout", "0.3"],
        &["swap", "drive", "sim_drive", "--timeout", "0.3"],
        &["record", "--out", "/dev/null", "--timeout", "0.3"],
    ] {
        let out = pliant_tests::pliant(&prefix, args);
        assert!(
            !out.status.success(),
            "`pliant {}` with no pipeline succeeded",
            args.join(" ")
        );
        assert_eq!(
            pliant_tests::ipc_leftovers(&prefix.0),
            Vec::<String>::new(),
            "after `pliant {}`",
            args.join(" ")
        );
    }
}

#[test]
fn sigint_stops_a_run_cleanly() {
    let prefix = IpcPrefix::new();
    let path = write_pipeline(&prefix, REALTIME);
    let run = spawn_run(&prefix, &path);
    let t0 = Instant::now();
    while shm_files(&prefix.0).is_empty() && t0.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));
    // SAFETY: signal to our child.
    unsafe { libc_kill(run.id() as i32, 2) };
    let out = run.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{:?} {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("stopped: stop requested (signal)"));
    std::fs::remove_dir_all(path.parent().unwrap()).ok();
}

#[test]
fn check_and_graph_and_plugins_work_on_the_default_pipeline() {
    let root = workspace_root();
    let graph = Command::new(pliant_bin())
        .args(["graph", "pipeline.ron", "--format", "mermaid"])
        .current_dir(&root)
        .output()
        .unwrap();
    assert!(graph.status.success());
    assert!(String::from_utf8_lossy(&graph.stdout).starts_with("flowchart LR"));
    let dot = Command::new(pliant_bin())
        .args(["graph", "pipeline.ron"])
        .current_dir(&root)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&dot.stdout).contains("digraph"));
    let plugins = Command::new(pliant_bin()).arg("plugins").output().unwrap();
    let text = String::from_utf8_lossy(&plugins.stdout);
    assert!(
        text.contains("probe_relay") && text.contains("in   input            Probe"),
        "{text}"
    );
    // The test fixtures are not offered as plugins (the wrong-ABI refusal is a golden file).
    for fixture in [
        "wrong_abi",
        "not_a_plugin",
        "fault_stage",
        "test_rebuilt_v1",
    ] {
        assert!(!text.contains(fixture), "{fixture} listed: {text}");
    }
    let missing = Command::new(pliant_bin())
        .args(["check", "no/such/file.ron"])
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&missing.stderr)
            .contains("cannot read pipeline file `no/such/file.ron`")
    );
}

#[test]
fn new_stage_out_of_the_repository_builds_on_its_own_and_loads_from_plugin_dir() {
    let dir = std::env::temp_dir().join(format!("pliant-new-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(pliant_bin())
        .args(["new", "stage", "my_gain", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert_success(&out);
    let said = String::from_utf8_lossy(&out.stdout);
    let krate = dir.join("my_gain");
    assert!(said.contains("PLIANT_PLUGIN_DIR="), "{said}");
    let manifest = std::fs::read_to_string(krate.join("Cargo.toml")).unwrap();
    assert!(
        manifest.contains("pliant-sdk = { path = ") && manifest.contains("[workspace]"),
        "{manifest}"
    );
    // Exactly what the user does: `cargo build --release` in the crate, nothing else.
    let build = Command::new(env!("CARGO"))
        .args(["build", "--release", "--offline", "--quiet"])
        .current_dir(&krate)
        .env_remove("CARGO_TARGET_DIR")
        .output()
        .unwrap();
    assert_success(&build);
    let plugin_dir = krate.join("target/release");
    assert!(plugin_dir.join("libmy_gain.so").exists());
    // The thesis pipeline with the new stage reading the calibrated wrench, found by name.
    let pipeline = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replacen(
            "stages: [",
            "stages: [\n        Stage(name: \"gain\", plugin: \"my_gain\", config: (gain: 2.0), inputs: {\"wrench\": \"calibration.wrench\"}),",
            1,
        );
    let file = dir.join("with_gain.ron");
    std::fs::write(&file, pipeline).unwrap();
    let prefix = IpcPrefix::new();
    let run = Command::new(pliant_bin())
        .args(["run", file.to_str().unwrap(), "--ticks", "300", "--quiet"])
        .args(["--var", "run_name=new_stage_test"])
        .current_dir(workspace_root())
        .env("PLIANT_PLUGIN_DIR", &plugin_dir)
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .output()
        .unwrap();
    assert_success(&run);
    let summary = String::from_utf8_lossy(&run.stdout);
    let row = summary
        .lines()
        .find(|l| l.starts_with("gain "))
        .unwrap_or_else(|| panic!("{summary}"));
    assert!(row.contains("my_gain") && row.contains(" 300 "), "{row}");
    std::fs::remove_dir_all(workspace_root().join("runs/new_stage_test")).ok();
    // Without the plugin directory it is not found, and the error says where pliant looked.
    let without = pliant(&prefix, &["check", file.to_str().unwrap()]);
    assert!(!without.status.success());
    assert!(String::from_utf8_lossy(&without.stderr).contains("no plugin named `my_gain`"));
    let again = Command::new(pliant_bin())
        .args(["new", "stage", "my_gain", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!again.status.success());
    let bad = Command::new(pliant_bin())
        .args(["new", "stage", "My-Gain", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not a valid plugin name"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn send_target_injects_a_target_into_a_running_thesis_pipeline() {
    let prefix = IpcPrefix::new();
    let root = workspace_root();
    let text = std::fs::read_to_string(root.join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let path = write_pipeline(&prefix, &text);
    let run_name = format!("test_send_{}", prefix.0);
    let run = Command::new(pliant_bin())
        .args([
            "run",
            path.to_str().unwrap(),
            "--var",
            "scenario=tests/scenarios/idle.ron",
            "--var",
        ])
        .arg(format!("run_name={run_name}"))
        .current_dir(&root)
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pliant = |args: &[&str]| {
        Command::new(pliant_bin())
            .args(args)
            .env("PLIANT_IPC_PREFIX", &prefix.0)
            .output()
            .unwrap()
    };
    let mode = || {
        String::from_utf8_lossy(
            &pliant(&[
                "echo",
                "safety.mode",
                "-n",
                "1",
                "--every-ms",
                "0",
                "--json",
            ])
            .stdout,
        )
        .into_owned()
    };
    // Wait until the arm is in standby (tared, ready).
    let t0 = Instant::now();
    while echoed_mode(&mode()) != Some(SafetyMode::STANDBY) {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the pipeline never reached standby"
        );
    }
    let sent = pliant(&["send", "target", "0.3", "-0.2", "-0.2"]);
    let said = String::from_utf8_lossy(&sent.stdout);
    assert!(
        sent.status.success()
            && said.contains("sent to `targets.target` of pipeline `thesis`, taken at tick")
            && said.contains("accepted by `safety`"),
        "{said}{}",
        String::from_utf8_lossy(&sent.stderr)
    );
    let id: String = said
        .split('#')
        .nth(1)
        .unwrap()
        .chars()
        .take_while(|c| c.is_ascii_digit())
        .collect();
    let t0 = Instant::now();
    loop {
        let m = mode();
        if pliant_tests::echoed(&m).is_some_and(|e| e.value["target_id"].to_string() == id)
            && echoed_event(&m) == Some(SafetyEvent::TARGET_REACHED)
        {
            break; // reached
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "target not reached: {m}"
        );
    }
    // The thesis's safety-test target is out of reach: rejected, the arm stays, and `send`
    // says so and fails.
    let far = pliant(&["send", "target", "0.45", "-0.1", "-0.3"]);
    let err = String::from_utf8_lossy(&far.stderr);
    assert!(
        !far.status.success() && err.contains("rejected by `safety`: out of reach"),
        "{err}"
    );
    assert_eq!(echoed_event(&mode()), Some(SafetyEvent::TARGET_REJECTED));
    // A speed above the pipeline's ceiling (0.25 m/s) is refused, however it is asked for.
    let fast = pliant(&["send", "target", "0.3", "-0.15", "-0.2", "--speed", "1e9"]);
    let err = String::from_utf8_lossy(&fast.stderr);
    assert!(
        !fast.status.success() && err.contains("speed above ceiling"),
        "{err}"
    );
    // Bad input to `send` itself.
    let nan = pliant(&["send", "target", "nan", "0", "0"]);
    assert!(!nan.status.success());
    let wrong = pliant(&[
        "send",
        "target",
        "0.3",
        "0",
        "-0.3",
        "--port",
        "safety.mode",
    ]);
    assert!(
        String::from_utf8_lossy(&wrong.stderr)
            .contains("type mismatch: `safety.mode` carries ModeReport, not CartesianTarget")
    );
    // Many senders at once: each is taken, or told the pipeline is busy — never a raw
    // iceoryx2 error.
    let senders: Vec<_> = (0..16)
        .map(|k| {
            Command::new(pliant_bin())
                .args([
                    "send",
                    "target",
                    "0.3",
                    &format!("{:.3}", -0.2 + 0.001 * k as f64),
                    "-0.2",
                ])
                .env("PLIANT_IPC_PREFIX", &prefix.0)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for s in senders {
        let out = s.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success() || err.contains("the pipeline is busy"),
            "{err}"
        );
        assert!(!err.contains("Exceeds"), "{err}");
    }
    terminate(&run);
    let out = run.wait_with_output().unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("rejected: unreachable: the target is 550 mm from the shoulder, the arm reaches 18…522 mm; the arm stays where it is"), "{stderr}");
    assert!(stderr.contains("rejected: its speed 1000000000 m/s is above the pipeline's ceiling 0.25 m/s (limits: cartesian_speed_m_s)"), "{stderr}");
    std::fs::remove_dir_all(root.join("runs").join(&run_name)).ok();
    std::fs::remove_dir_all(path.parent().unwrap()).ok();
}

#[test]
fn the_latency_harness_runs_and_writes_its_reports() {
    // A smoke test of `pliant bench`: it runs and reports. No timing is asserted.
    let prefix = IpcPrefix::new();
    let out = std::env::temp_dir().join(format!("pliant-bench-{}", prefix.0));
    let run = pliant(
        &prefix,
        &[
            "bench",
            "bench/chain9.ron",
            "--duration",
            "0.3",
            "--wait",
            "sleep",
            "--wait",
            "spin",
            "--baseline",
            "--observer",
            "--recorder",
            "--floor",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_success(&run);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    // And with a recorder attached: both rows in one report, and what it wrote.
    assert!(
        md.contains("| chain9 + recorder | 1 | 1000 | spin | 300 |")
            && md.contains("## The recorder")
            && md.contains("pliant record: the pipeline ended; wrote "),
        "{md}"
    );
    assert!(out.join("recorder-spin.mcap").is_file());
    // The machine's floor for a hop, in the same report.
    assert!(
        md.contains("## Machine floor")
            && md.contains("| futex ping-pong, two processes on CPU")
            && (std::thread::available_parallelism().map_or(1, |n| n.get()) < 2
                || md.contains("| cache line handed between two threads spinning on CPUs")),
        "{md}"
    );
    assert!(
        md.contains("| chain9 | 1 | 1000 | sleep | 300 |")
            && md.contains("| chain9 | 1 | 1000 | spin | 300 |"),
        "{md}"
    );
    // Each wait strategy again with `pliant echo` reading every frame from another process,
    // which leaves nothing behind in shared memory.
    assert!(
        md.contains("| chain9 + observer | 1 | 1000 | sleep | 300 |"),
        "{md}"
    );
    assert!(
        pliant_tests::shm_files(&prefix.0).is_empty(),
        "{:?}",
        pliant_tests::shm_files(&prefix.0)
    );
    // The bare loop's row for each wait strategy: the machine's own lateness.
    assert!(
        md.contains("Machine baseline")
            && md.contains("| sleep | 300 |")
            && md.contains("| spin | 300 |"),
        "{md}"
    );
    let json = std::fs::read_to_string(out.join("report.json")).unwrap();
    assert!(json.contains("\"p999\"") && json.contains("\"overruns\""));
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["baseline"].as_array().map(|b| b.len()), Some(2), "{json}");
    let plot = std::fs::read_to_string(out.join("latency.svg")).unwrap();
    for label in ["p90", "p99", "p99.9", "p99.99", "percentile", "latency [µs"] {
        assert!(plot.contains(label), "latency.svg lacks `{label}`");
    }
    let bad = pliant(&prefix, &["bench", "bench/chain9.ron", "--from", "nowhere"]);
    assert!(
        String::from_utf8_lossy(&bad.stderr)
            .contains("no stage `nowhere` in bench/chain9.ron; the stages are: s0, s1")
    );
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn with_every_stage_timed_the_harness_still_measures_end_to_end() {
    // `--stage-timing` used to leave the end-to-end columns at 0.00 (the span it read is kept
    // only when two stages are timed). Not a timing assertion: a latency of zero is no
    // measurement.
    let prefix = IpcPrefix::new();
    let out = std::env::temp_dir().join(format!("pliant-bench-every-{}", prefix.0));
    let run = pliant(
        &prefix,
        &[
            "bench",
            "bench/chain9.ron",
            "--duration",
            "0.2",
            "--wait",
            "spin",
            "--stage-timing",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_success(&run);
    let json = std::fs::read_to_string(out.join("report.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let run = &v["runs"][0];
    let e2e = |q: &str| run["e2e_us"][q].as_f64().unwrap_or(0.0);
    let stage_sum: f64 = run["stages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["mean_us"].as_f64().unwrap_or(0.0))
        .sum();
    assert!(e2e("p50") > 0.0 && e2e("max") >= e2e("p50"), "{json}");
    // From s0's step start to s8's step end: every stage's step lies inside it.
    assert!(e2e("mean") >= 0.9 * stage_sum, "{json}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("Per-stage step time") && md.contains("| s8 | probe_relay |"),
        "{md}"
    );
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn the_peer_comparison_runs_pliant_and_the_uds_chain_in_one_run() {
    // A smoke test of `pliant-compare` (copper-rs and zenoh are skipped unless
    // bench/peers/run.sh built them). No timing is asserted.
    let prefix = IpcPrefix::new();
    let out = std::env::temp_dir().join(format!("pliant-compare-{}", prefix.0));
    let bin = pliant_tests::target_dir().join("pliant-compare");
    assert!(
        bin.exists(),
        "{} is missing: run `cargo build --workspace`",
        bin.display()
    );
    let run = run_in_root(
        &bin,
        &prefix,
        &[
            "--duration",
            "0.2",
            "--rounds",
            "2",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_success(&run);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for row in [
        "| pliant, one process, spin |",
        "| UDS + serde (postcard), 9 processes, blocking |",
        "| UDS + serde (postcard), 9 processes, blocking (one CPU) |",
        // The thesis loop, its own table (copper-rs's rows when bench/peers built it).
        "## The thesis loop: pipeline.ron's ten stages",
        "| pliant, thesis loop, one process, spin |",
        "| pliant, thesis loop, one process, sleep |",
        "## Machine floor",
        "| futex ping-pong, two processes on CPU",
    ] {
        assert!(md.contains(row), "{row} missing:\n{md}");
    }
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(v["machine"].is_string() && v["systems"].as_array().unwrap().len() >= 4);
    assert!(v["floor"][0]["p50_us"].as_f64().unwrap() > 0.0, "{v}");
    // Every system measured in each of the two alternating rounds, a median with its spread.
    for sys in v["systems"].as_array().unwrap() {
        assert_eq!(sys["rounds"], 2, "{sys}");
        assert_eq!(sys["p50_spread_us"].as_array().unwrap().len(), 2, "{sys}");
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn out_of_range_numbers_on_the_command_line_are_refused_not_panicked_on() {
    let prefix = IpcPrefix::new();
    for args in [
        vec!["run", "--ticks", "0"],
        vec!["echo", "safety.mode", "--timeout", "1e300"],
        vec!["send", "target", "0.3", "0", "-0.2", "--timeout", "NaN"],
        vec!["swap", "detour", "detour_slide", "--timeout=-1"],
        vec!["record", "--timeout", "NaN"],
        vec!["record", "--duration", "inf"],
        vec!["top", "--once", "--timeout", "1e300"],
        vec!["replay", "x.mcap", "--speed", "NaN"],
    ] {
        let out = pliant(&prefix, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        // Refused by the option's value parser: a usage error, exit 2, naming the option.
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("invalid value"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn a_plugin_other_users_could_replace_is_refused_before_it_is_loaded() {
    use std::os::unix::fs::PermissionsExt;
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-plugin-perm-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let lib = dir.join("libprobe_source.so");
    std::fs::copy(target_dir().join("libprobe_source.so"), &lib).unwrap();
    let text = format!(
        "Pipeline(name: \"perm\", stages: [Stage(name: \"s\", plugin: {:?})])",
        lib.display().to_string()
    );
    let file = dir.join("p.ron");
    std::fs::write(&file, text).unwrap();
    let check = || pliant(&prefix, &["check", file.to_str().unwrap()]);
    let set = |p: &std::path::Path, mode: u32| {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap()
    };
    set(&dir, 0o755);
    set(&lib, 0o755);
    assert_success(&check());
    set(&lib, 0o777);
    let err = String::from_utf8_lossy(&check().stderr).into_owned();
    assert!(
        err.contains("refused to load: the library")
            && err.contains("can be written by other users (mode 777)")
            && err.contains("chmod go-w"),
        "{err}"
    );
    set(&lib, 0o755);
    set(&dir, 0o777);
    let err = String::from_utf8_lossy(&check().stderr).into_owned();
    assert!(err.contains("refused to load: its folder"), "{err}");
    set(&dir, 0o755);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn shared_memory_is_owner_only_and_another_users_file_under_the_prefix_is_refused() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let prefix = IpcPrefix::new();
    // Any tool makes a node: iceoryx2 creates its node counter, world-writable; pliant makes
    // it owner-only while it runs (and removes it when its node, the last, ends).
    let mut echo = std::process::Command::new(pliant_tests::pliant_bin())
        .args(["echo", "a.b", "-n", "1", "--timeout", "3"])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let files = loop {
        let files = shm_files(&prefix.0);
        if files.iter().any(|f| f.ends_with(".global_mgmt")) || t0.elapsed().as_secs() > 5 {
            break files;
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert!(
        files.iter().any(|f| f.ends_with(".global_mgmt")),
        "{files:?}"
    );
    // Made owner-only just after the node is made: wait (up to 5 s) for that, not a fixed time.
    let mode_of =
        |f: &str| std::fs::metadata(format!("/dev/shm/{f}")).map_or(0, |m| m.mode() & 0o777);
    let t0 = Instant::now();
    while shm_files(&prefix.0).iter().any(|f| mode_of(f) & 0o077 != 0) && t0.elapsed().as_secs() < 5
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    for f in &shm_files(&prefix.0) {
        let mode = mode_of(f);
        assert_eq!(mode & 0o077, 0, "{f}: {mode:o}");
    }
    assert!(!echo.wait().unwrap().success());
    // A file of another user under the prefix: refused, said so. (Needs root to chown.)
    let planted = format!("/dev/shm/{}planted.global_mgmt", prefix.0);
    std::fs::write(&planted, [0u8; 16]).unwrap();
    std::fs::set_permissions(&planted, std::fs::Permissions::from_mode(0o666)).unwrap();
    if std::os::unix::fs::chown(&planted, Some(65534), Some(65534)).is_ok() {
        let out = pliant(
            &prefix,
            &["send", "target", "0.3", "0", "-0.2", "--timeout", "0.2"],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains("belongs to another user (uid 65534)"),
            "{err}"
        );
    }
    std::fs::remove_file(&planted).ok();
    for f in shm_files(&prefix.0) {
        std::fs::remove_file(format!("/dev/shm/{f}")).ok();
    }
}

#[test]
fn sweep_runs_a_grid_of_sixteen_and_writes_the_table_and_the_plot() {
    let prefix = IpcPrefix::new();
    let name = format!("test_sweep_{}", prefix.0);
    let out = pliant(
        &prefix,
        &[
            "sweep",
            "--scenario",
            "tests/scenarios/unreachable.ron",
            "--var",
            "rate_hz=100,250,1000,4000",
            "--var",
            "speed=0.10,0.17,0.24,0.25",
            "--name",
            &name,
        ],
    );
    assert_success(&out);
    let dir = workspace_root().join("runs").join(&name);
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(&header[..3], ["rate_hz", "speed", "status"]);
    assert!(
        header.contains(&"peak_force_n") && header.contains(&"targets_reached"),
        "{header:?}"
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 16);
    assert!(rows.iter().all(|r| r.contains(",ok,")), "{csv}");
    assert!(rows[15].starts_with("4000,0.25,ok"), "{csv}");
    assert!(
        std::fs::read_to_string(dir.join("sweep.md"))
            .unwrap()
            .contains("| 250 | 0.17 | ok |")
    );
    assert!(std::fs::metadata(dir.join("sweep.svg")).unwrap().len() > 1000);
    // A speed above the ceiling fails its runs, each named with the reason; the sweep says so.
    let bad = pliant(
        &prefix,
        &[
            "sweep",
            "--scenario",
            "tests/scenarios/unreachable.ron",
            "--var",
            "speed=0.3",
            "--name",
            &name,
        ],
    );
    assert!(!bad.status.success());
    // A folder of its own: the first sweep's table stays.
    assert_eq!(
        std::fs::read_to_string(dir.join("sweep.csv"))
            .unwrap()
            .lines()
            .count(),
        17,
        "the second sweep replaced the first one's table"
    );
    let second = workspace_root().join("runs").join(format!("{name}-2"));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains(&format!("this one writes to runs/{name}-2")),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let csv = std::fs::read_to_string(second.join("sweep.csv")).unwrap();
    std::fs::remove_dir_all(&second).ok();
    assert!(csv.contains("above its ceiling"), "{csv}");
    // The failed point shows no figures: not those of the first sweep's run in its folder.
    assert!(
        !csv.lines().next().unwrap().contains("peak_force_n"),
        "a failed point carries an earlier run's figures: {csv}"
    );
    std::fs::remove_dir_all(dir).ok();
    // Bad grids and rates are refused before anything runs; a huge grid is refused by its
    // size, before it is built.
    let thousand = format!(
        "k={}",
        (0..1000)
            .map(|k| k.to_string())
            .collect::<Vec<_>>()
            .join(",")
    );
    let huge = [
        "sweep", "--var", &thousand, "--var", &thousand, "--var", &thousand,
    ];
    for args in [
        huge.to_vec(),
        vec!["sweep", "--var", "=1,2"],
        vec!["sweep", "--var", "rate_hz"],
        vec!["sweep", "--var", "speed="],
        vec!["sweep", "--var", "speed=0.1", "--name", "../elsewhere"],
        vec!["run", "--var", "rate_hz=fast"],
        vec!["run", "--var", "rate_hz=0"],
    ] {
        let out = pliant(&prefix, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.starts_with("error:"),
            "{args:?}: {err}"
        );
    }
}

#[test]
fn a_port_no_running_pipeline_has_is_refused_once_every_group_has_announced_not_at_the_timeout() {
    let prefix = IpcPrefix::new();
    let path = write_pipeline(&prefix, REALTIME);
    let mut run = spawn_run(&prefix, &path);
    // Running: its port is found.
    let found = pliant(
        &prefix,
        &["echo", "relay.output", "-n", "1", "--timeout", "30"],
    );
    assert_success(&found);
    for args in [
        vec!["echo", "relay.nosuch", "-n", "1", "--timeout", "60"],
        vec!["send", "bias", "--timeout", "60"],
    ] {
        let t0 = Instant::now();
        let out = pliant(&prefix, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}: {err}");
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "{args:?} waited for its 60 s timeout: {err}"
        );
        assert!(
            err.contains("relay.output") || err.contains("DeviceCommand"),
            "{args:?}: {err}"
        );
    }
    terminate(&run);
    run.wait().unwrap();
}

#[test]
fn a_variable_the_file_does_not_use_is_refused_and_check_validates_with_given_values() {
    let prefix = IpcPrefix::new();
    for args in [
        vec!["run", "--var", "b_max=40"],
        vec!["check", "--var", "b_max=40"],
        vec!["sweep", "--var", "b_max=40,80"],
    ] {
        let out = pliant(&prefix, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}: {err}");
        assert!(
            err.contains("no `${b_max}` in pipeline.ron uses it")
                && err.contains("`${scenario}`, `${speed}`, `${run_name}`"),
            "{args:?}: {err}"
        );
    }
    // `check --var` checks what `run --var` would run.
    let fine = pliant(&prefix, &["check", "--var", "speed=0.1"]);
    assert_success(&fine);
    let fast = pliant(&prefix, &["check", "--var", "speed=0.3"]);
    let err = String::from_utf8_lossy(&fast.stderr);
    assert!(
        !fast.status.success() && err.contains("above its ceiling"),
        "{err}"
    );
    // A `${NAME}` with no value, located.
    let path = write_pipeline(
        &prefix,
        &REALTIME.replace("config: (gain: 3.0)", "config: (gain: \"${gain}\")"),
    );
    let out = pliant(&prefix, &["check", path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("`${gain}` has no value")
            && err.contains(&format!("{}:", path.display())),
        "{err}"
    );
}

#[test]
fn a_second_run_of_the_same_name_writes_a_folder_of_its_own() {
    let prefix = IpcPrefix::new();
    let name = format!("test_twice_{}", prefix.0);
    let runs = workspace_root().join("runs");
    let run = || {
        pliant(
            &prefix,
            &["run", "--ticks", "50", "--var", &format!("run_name={name}")],
        )
    };
    let first = run();
    assert_success(&first);
    let log = runs.join(&name).join("log.csv");
    let before = std::fs::read(&log).unwrap();
    let second = run();
    assert_success(&second);
    let said = String::from_utf8_lossy(&second.stderr);
    assert!(
        said.contains(&format!("this one writes to runs/{name}-2")),
        "{said}"
    );
    assert!(runs.join(format!("{name}-2")).join("log.csv").exists());
    assert_eq!(
        std::fs::read(&log).unwrap(),
        before,
        "the first run's log was rewritten"
    );
    std::fs::remove_dir_all(runs.join(&name)).ok();
    std::fs::remove_dir_all(runs.join(format!("{name}-2"))).ok();
}

#[test]
fn bench_stage_times_one_stage_on_recorded_inputs_and_counts_its_allocations() {
    let prefix = IpcPrefix::new();
    let dir = std::env::temp_dir().join(format!("pliant-bench-stage-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    // A chain whose middle stage allocates 3 blocks a step, recorded.
    let file = dir.join("alloc.ron");
    std::fs::write(
        &file,
        r#"Pipeline(
    name: "bench_stage",
    rate_hz: 1000.0,
    stages: [
        Stage(name: "source", plugin: "probe_source"),
        Stage(name: "alloc", plugin: "fault_stage", config: (fault: AllocateEveryStep(3)), inputs: {"input": "source.sample"}),
        Stage(name: "relay", plugin: "probe_relay", inputs: {"input": "alloc.output"}),
    ],
)"#,
    )
    .unwrap();
    let rec = dir.join("rec.mcap");
    assert_success(&pliant(
        &prefix,
        &[
            "run",
            file.to_str().unwrap(),
            "--ticks",
            "2000",
            "--record",
            rec.to_str().unwrap(),
        ],
    ));
    let rec = rec.to_str().unwrap();
    let alloc = pliant(&prefix, &["bench-stage", "alloc", rec, "--rounds", "2"]);
    assert_success(&alloc);
    let said = String::from_utf8_lossy(&alloc.stdout);
    assert!(
        said.contains("fed 2000 recorded ticks")
            && said.contains("4000 steps, 0 returned an error"),
        "{said}"
    );
    assert!(
        said.contains("allocations: 12000 in 4000 steps (3.000 a step)"),
        "{said}"
    );
    let relay = pliant(&prefix, &["bench-stage", "relay", rec]);
    let said = String::from_utf8_lossy(&relay.stdout);
    assert!(
        said.contains("allocations: 0 in 6000 steps") && said.contains("p50 "),
        "{said}"
    );
    // A stage the file does not have, or whose producer the recording lacks.
    let none = pliant(&prefix, &["bench-stage", "nosuch", rec]);
    assert!(
        !none.status.success()
            && String::from_utf8_lossy(&none.stderr)
                .contains("has no stage `nosuch` (its stages: source, alloc, relay)"),
        "{}",
        String::from_utf8_lossy(&none.stderr)
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn help_names_every_command_in_its_first_line() {
    let prefix = IpcPrefix::new();
    let out = pliant(&prefix, &["--help"]);
    let help = String::from_utf8_lossy(&out.stdout).into_owned();
    let first = help.lines().next().unwrap();
    let commands: Vec<&str> = help
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .collect();
    assert!(commands.len() >= 10, "{help}");
    for c in commands {
        assert!(first.contains(c), "`{c}` is missing from: {first}");
    }
}

/// The texts of an SVG plotters wrote.
fn svg_texts(path: &std::path::Path) -> Vec<String> {
    let svg = std::fs::read_to_string(path).unwrap();
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            Some(
                t.split_once('>')?
                    .1
                    .split_once("</text>")?
                    .0
                    .trim()
                    .to_string(),
            )
        })
        .collect()
}

#[test]
fn the_run_logs_plots_label_their_axes_and_mark_start_targets_and_obstacles() {
    let prefix = IpcPrefix::new();
    let run_name = format!("plots_{}", std::process::id());
    let out = pliant(
        &prefix,
        &[
            "run",
            "--scenario",
            "detour_1",
            "--var",
            &format!("run_name={run_name}"),
            "--quiet",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = workspace_root().join("runs").join(&run_name);
    let path = svg_texts(&dir.join("path.svg"));
    // The x–y view and the x–z view.
    for (label, n) in [("x [m]", 2), ("y [m]", 1), ("z [m]", 1)] {
        assert_eq!(
            path.iter().filter(|t| *t == label).count(),
            n,
            "path.svg: `{label}` in {path:?}"
        );
    }
    for label in [
        "measured (FK of the joints)",
        "reference (safety stage)",
        "start",
        "target",
        "obstacle",
    ] {
        // Both views carry each label.
        assert_eq!(
            path.iter().filter(|t| *t == label).count(),
            2,
            "path.svg: `{label}` in {path:?}"
        );
    }
    for (file, y) in [
        ("xyz.svg", "wrist position [m]"),
        ("force.svg", "force [N]"),
    ] {
        let texts = svg_texts(&dir.join(file));
        assert!(
            texts.iter().any(|t| t == "time [s]") && texts.iter().any(|t| t == y),
            "{file}: {texts:?}"
        );
    }
    for file in ["path.svg", "xyz.svg", "force.svg"] {
        let texts = svg_texts(&dir.join(file));
        assert!(
            !texts
                .iter()
                .any(|t| t.starts_with("-0") && t.chars().skip(1).all(|c| c == '0' || c == '.')),
            "{file} has a negative zero: {texts:?}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
