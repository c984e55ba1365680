//! Live stage swap: `pliant swap` from another process and `pliant run --watch`, on running
//! real-time pipelines, with real plugins, over real shared memory.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use pliant_tests::{
    IpcPrefix, echoed_numbers, echoed_seq, kill, pliant, pliant_bin, workspace_root,
};

/// Real-time tests share the machine's two CPUs: one at a time.
static REAL_TIME: Mutex<()> = Mutex::new(());

fn real_time_slot() -> std::sync::MutexGuard<'static, ()> {
    REAL_TIME.lock().unwrap_or_else(|p| p.into_inner())
}

/// A chain `source → scale → sink` of probe stages at 200 Hz; `scale` is swappable.
fn chain(gain: f64, sink_input: &str) -> String {
    format!(
        r#"Pipeline(
    name: "swap_chain_{pid}",
    clock: RealTime,
    rate_hz: 200.0,
    stages: [
        Stage(name: "source", plugin: "probe_source", config: (signal: Counter)),
        Stage(name: "scale", plugin: "probe_relay", config: (gain: {gain:?}), swappable: true,
              inputs: {{"input": "source.sample"}}),
        Stage(name: "sink", plugin: "probe_relay", inputs: {{"input": "{sink_input}"}}),
    ],
)
"#,
        pid = std::process::id()
    )
}

struct Running {
    child: Option<Child>,
    dir: PathBuf,
    file: PathBuf,
    err: PathBuf,
}

impl Running {
    fn start(prefix: &IpcPrefix, text: &str, args: &[&str]) -> Running {
        let dir = std::env::temp_dir().join(format!("pliant-swap-{}", prefix.0));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("pipeline.ron");
        std::fs::write(&file, text).unwrap();
        let err = dir.join("stderr.txt");
        let child = Command::new(pliant_bin())
            .arg("run")
            .arg(&file)
            .args(args)
            .current_dir(workspace_root())
            .env("PLIANT_IPC_PREFIX", &prefix.0)
            .stdout(std::fs::File::create(dir.join("stdout.txt")).unwrap())
            .stderr(std::fs::File::create(&err).unwrap())
            .spawn()
            .unwrap();
        Running {
            child: Some(child),
            dir,
            file,
            err,
        }
    }

    fn stderr(&self) -> String {
        std::fs::read_to_string(&self.err).unwrap_or_default()
    }

    /// Ctrl-C, then the summary it printed.
    fn stop(mut self) -> String {
        let mut child = self.child.take().unwrap();
        kill(child.id() as i32, 2);
        let status = child.wait().unwrap();
        assert!(status.success(), "{}", self.stderr());
        std::fs::read_to_string(self.dir.join("stdout.txt")).unwrap()
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

fn echo(prefix: &IpcPrefix, port: &str) -> String {
    let out = pliant(
        prefix,
        &[
            "echo",
            port,
            "-n",
            "1",
            "--every-ms",
            "0",
            "--timeout",
            "5",
            "--json",
        ],
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The gain `scale` applies now: its output over its tick (the source counts ticks), from a
/// fresh value.
fn gain_now(prefix: &IpcPrefix) -> f64 {
    let line = echo(prefix, "scale.output");
    assert!(
        pliant_tests::echoed_fresh(&line),
        "scale.output is not fresh: {line}"
    );
    echoed_numbers(&line, "value")[0] / echoed_seq(&line) as f64
}

fn wait_until(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn swap(prefix: &IpcPrefix, args: &[&str]) -> (bool, String) {
    let mut all = vec!["swap"];
    all.extend_from_slice(args);
    let out = pliant(prefix, &all);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn pliant_swap_replaces_a_stage_live_and_refuses_what_does_not_fit() {
    let _slot = real_time_slot();
    let prefix = IpcPrefix::new();
    let run = Running::start(&prefix, &chain(1.0, "scale.output"), &[]);
    wait_until("the chain to run", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "scale.output"))
    });
    assert_eq!(gain_now(&prefix), 1.0);

    let (ok, said) = swap(
        &prefix,
        &["scale", "probe_relay", "--config", "(gain: 3.0)"],
    );
    assert!(ok, "{said}");
    assert!(
        said.contains("swapped stage `scale` of pipeline `swap_chain_")
            && said.contains("probe_relay → probe_relay at tick"),
        "{said}"
    );
    assert_eq!(gain_now(&prefix), 3.0, "echo shows the new stage's outputs");

    // Other ports: refused with the difference, the running stage untouched.
    let (ok, said) = swap(&prefix, &["scale", "probe_source"]);
    assert!(!ok);
    assert!(
        said.contains("plugin probe_source does not have the ports of probe_relay")
            && said.contains("input `input` (Probe) is missing"),
        "{said}"
    );
    // A plugin that cannot start, a config it rejects, a plugin that is not there.
    let (ok, said) = swap(
        &prefix,
        &["scale", "fault_stage", "--config", "(fault: FailStart)"],
    );
    assert!(
        !ok && said.contains("plugin fault_stage failed to start: told to fail in start"),
        "{said}"
    );
    let (ok, said) = swap(
        &prefix,
        &["scale", "probe_relay", "--config", "(gian: 2.0)"],
    );
    assert!(
        !ok && said.contains("rejected the config at line 1, column 2"),
        "{said}"
    );
    let (ok, said) = swap(&prefix, &["scale", "no_such_plugin"]);
    assert!(
        !ok && said.contains("no plugin named `no_such_plugin`"),
        "{said}"
    );
    // Only where the file allows it.
    let (ok, said) = swap(&prefix, &["sink", "probe_relay"]);
    assert!(
        !ok && said.contains("stage `sink` is not swappable: add `swappable: true`"),
        "{said}"
    );
    let (ok, said) = swap(&prefix, &["nowhere", "probe_relay"]);
    assert!(
        !ok && said.contains("has no stage `nowhere`; its stages: source, scale, sink"),
        "{said}"
    );
    assert_eq!(
        gain_now(&prefix),
        3.0,
        "every refused swap left the stage running"
    );
    // A plugin that panics on its first step: the swap happened and failed, and says so.
    let (ok, said) = swap(
        &prefix,
        &[
            "scale",
            "fault_stage",
            "--config",
            "(fault: PanicAtTick(0))",
        ],
    );
    assert!(
        !ok && said.contains("panicked on its first step (tick ")
            && said.contains("swap it back with `pliant swap scale probe_relay`"),
        "{said}"
    );
    let (ok, said) = swap(
        &prefix,
        &["scale", "probe_relay", "--config", "(gain: 3.0)"],
    );
    assert!(ok, "{said}");
    assert_eq!(gain_now(&prefix), 3.0, "swapped back");
    // `pliant top` keeps a row per plugin that ran in the stage too.
    let top = pliant(&prefix, &["top", "--once"]);
    let top = String::from_utf8_lossy(&top.stdout).into_owned();
    assert!(
        top.lines()
            .any(|l| l.contains("scale") && l.contains("fault_stage") && l.contains("until tick")),
        "{top}"
    );

    let summary = run.stop();
    assert!(
        summary.contains("stage `scale` swapped: plugin probe_relay → probe_relay (pliant swap)"),
        "{summary}"
    );
    // A row per plugin that ran in the stage, each with its own steps.
    let rows: Vec<&str> = summary
        .lines()
        .filter(|l| l.starts_with("scale "))
        .collect();
    assert!(rows.len() >= 3, "{summary}");
    assert!(
        rows.iter().any(|r| r.contains("fault_stage")
            && r.contains("panicked at tick")
            && r.contains("until tick")),
        "{summary}"
    );
    assert!(
        rows.last().unwrap().contains("probe_relay")
            && !rows.last().unwrap().contains("until tick"),
        "{summary}"
    );
    let scale = rows[0];
    assert!(
        scale.contains(" 0 "),
        "no step failed across the swaps: {scale}"
    );
}

#[test]
fn run_watch_swaps_an_edited_stage_and_ignores_broken_or_structural_edits() {
    let _slot = real_time_slot();
    let prefix = IpcPrefix::new();
    let run = Running::start(&prefix, &chain(1.0, "scale.output"), &["--watch"]);
    wait_until("the chain to run", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "scale.output"))
    });
    let edit = |text: &str| std::fs::write(&run.file, text).unwrap();

    edit(&chain(5.0, "scale.output"));
    wait_until("the edit to be swapped in", Duration::from_secs(10), || {
        gain_now(&prefix) == 5.0
    });
    wait_until("the swap to be reported", Duration::from_secs(5), || {
        run.stderr()
            .contains("stage `scale` swapped: plugin probe_relay → probe_relay (--watch)")
    });

    // A broken edit: located, reported, ignored.
    edit(&chain(7.0, "scale.output").replace("gain: 7.0", "gain: 7.0,,"));
    wait_until(
        "the broken edit to be reported",
        Duration::from_secs(10),
        || {
            run.stderr()
                .contains("changed but does not check; the edit is ignored")
        },
    );
    let err = run.stderr();
    assert!(
        err.contains(&format!("{}:", run.file.display())),
        "located: {err}"
    );
    // A rejected config: reported, ignored.
    edit(&chain(1.0, "scale.output").replace("gain: 1.0", "gian: 1.0"));
    wait_until(
        "the rejected config to be reported",
        Duration::from_secs(10),
        || run.stderr().matches("does not check").count() >= 2,
    );
    // A wiring edit: needs a restart, reported, ignored.
    edit(&chain(9.0, "source.sample"));
    wait_until(
        "the wiring edit to be reported",
        Duration::from_secs(10),
        || {
            run.stderr()
                .contains("changed `inputs` of stage `sink`: restart `pliant run`")
        },
    );
    assert_eq!(gain_now(&prefix), 5.0, "ignored edits change nothing");
    let summary = run.stop();
    assert!(summary.contains("(--watch)"), "{summary}");
}

/// Joint positions of `drive.joint_state`, one line per tick echo printed.
fn joint_trace(lines: &str) -> Vec<(u64, Vec<f64>)> {
    pliant_tests::echoed_values(lines)
        .iter()
        .map(|e| (e.tick, e.numbers("position")))
        .collect()
}

#[test]
fn swapping_the_detour_rule_while_the_arm_moves_makes_no_joint_jump() {
    let _slot = real_time_slot();
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let run = Running::start(
        &prefix,
        &text,
        &[
            "--var",
            "scenario=tests/scenarios/idle.ron",
            "--var",
            "run_name=swap_test",
        ],
    );
    wait_until("standby", Duration::from_secs(20), || {
        pliant_tests::echoed_mode(&echo(&prefix, "safety.mode"))
            == Some(pliant_sdk::SafetyMode::STANDBY)
    });
    // Record every tick of the joints while the arm drives to a target and the rule changes.
    let trace = Command::new(pliant_bin())
        .args([
            "echo",
            "drive.joint_state",
            "-n",
            "1500",
            "--every-ms",
            "0",
            "--json",
        ])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let sent = pliant(&prefix, &["send", "target", "0.3", "-0.2", "-0.2"]);
    assert!(sent.status.success());
    // Swapped while the arm drives to the target.
    wait_until("motion", Duration::from_secs(20), || {
        pliant_tests::echoed_mode(&echo(&prefix, "safety.mode"))
            == Some(pliant_sdk::SafetyMode::MOTION)
    });
    let (ok, said) = swap(&prefix, &["detour", "detour_slide"]);
    assert!(ok, "{said}");
    let out = trace.wait_with_output().unwrap();
    let trace = joint_trace(&String::from_utf8_lossy(&out.stdout));
    assert!(trace.len() > 1000, "echo saw {} ticks", trace.len());
    let moved: f64 = (0..4)
        .map(|i| (trace.last().unwrap().1[i] - trace[0].1[i]).abs())
        .sum();
    assert!(moved > 0.01, "the arm did not move ({moved} rad)");
    let limits = pliant_arm::JointLimits::default().max_speed;
    let dt = 1e-3;
    for w in trace.windows(2) {
        let ticks = (w[1].0 - w[0].0).max(1) as f64;
        for i in 0..4 {
            let dq = (w[1].1[i] - w[0].1[i]).abs();
            assert!(
                dq <= limits[i] * dt * ticks * 1.05 + 1e-9,
                "joint {i} jumped {dq} rad between ticks {} and {}",
                w[0].0,
                w[1].0
            );
        }
    }
    let summary = run.stop();
    assert!(
        summary.contains("stage `detour` swapped: plugin detour_thesis → detour_slide"),
        "{summary}"
    );
    // A row per plugin: the one swapped out (with the tick it left at), then the one running.
    let rows: Vec<&str> = summary
        .lines()
        .filter(|l| l.starts_with("detour "))
        .collect();
    assert_eq!(rows.len(), 2, "{summary}");
    assert!(
        rows[0].contains("detour_thesis") && rows[0].contains("until tick"),
        "{summary}"
    );
    assert!(rows[1].contains("detour_slide"), "{summary}");
    std::fs::remove_dir_all(workspace_root().join("runs/swap_test")).ok();
}

#[test]
fn a_fifo_or_a_device_at_the_watched_path_blocks_nothing_and_is_said() {
    let _slot = real_time_slot();
    let prefix = IpcPrefix::new();
    let run = Running::start(&prefix, &chain(1.0, "scale.output"), &["--watch"]);
    wait_until("the chain to run", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "scale.output"))
    });
    // The watched file becomes a FIFO nobody writes, then a link to /dev/zero.
    std::fs::remove_file(&run.file).unwrap();
    assert!(
        Command::new("mkfifo")
            .arg(&run.file)
            .status()
            .unwrap()
            .success()
    );
    wait_until("the FIFO to be reported", Duration::from_secs(10), || {
        run.stderr().contains("cannot be read: it is a FIFO")
    });
    // The swap service still answers.
    let (ok, said) = swap(
        &prefix,
        &["scale", "probe_relay", "--config", "(gain: 2.0)"],
    );
    assert!(ok, "{said}");
    std::fs::remove_file(&run.file).unwrap();
    std::os::unix::fs::symlink("/dev/zero", &run.file).unwrap();
    wait_until("the device to be reported", Duration::from_secs(10), || {
        run.stderr().contains("cannot be read: it is a device")
    });
    assert_eq!(gain_now(&prefix), 2.0);
    // Ctrl-C ends the run at once, with its summary.
    let t0 = std::time::Instant::now();
    let summary = run.stop();
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "waited for the grace period"
    );
    assert!(summary.contains("scale"), "{summary}");
}

/// `dir/librebuilt_probe.so` replaced by build `version` of the fixture, as `cargo build`
/// replaces a library: a new file renamed over the old one.
fn build_into(dir: &std::path::Path, version: u32) -> PathBuf {
    let from = pliant_tests::target_dir().join(format!(
        "{}test_rebuilt_v{version}{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    let to = dir.join(format!(
        "{}rebuilt_probe{}",
        std::env::consts::DLL_PREFIX,
        std::env::consts::DLL_SUFFIX
    ));
    let tmp = dir.join("next.so.tmp");
    std::fs::copy(&from, &tmp).unwrap();
    std::fs::rename(&tmp, &to).unwrap();
    to
}

/// The first value `scale` puts out now (the fixture's build constant).
fn build_now(prefix: &IpcPrefix) -> f64 {
    echoed_numbers(&echo(prefix, "scale.output"), "value")[0]
}

fn rebuilt_chain(lib: &std::path::Path) -> String {
    chain(1.0, "scale.output").replace(
        r#"plugin: "probe_relay", config: (gain: 1.0), swappable: true"#,
        &format!(r#"plugin: "{}", swappable: true"#, lib.display()),
    )
}

#[test]
fn a_rebuilt_plugin_swapped_in_under_the_same_path_runs_its_new_code() {
    let _slot = real_time_slot();
    let prefix = IpcPrefix::new();
    let libs = std::env::temp_dir().join(format!("pliant-rebuilt-{}", prefix.0));
    std::fs::create_dir_all(&libs).unwrap();
    let lib = build_into(&libs, 1);
    let text = rebuilt_chain(&lib);
    assert!(text.contains("rebuilt_probe"), "{text}");
    let run = Running::start(&prefix, &text, &[]);
    wait_until("build 1 to run", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "scale.output"))
    });
    assert_eq!(build_now(&prefix), 1.0);
    // "cargo build" with the constant changed, then a swap under the same path.
    build_into(&libs, 2);
    let (ok, said) = swap(&prefix, &["scale", lib.to_str().unwrap()]);
    assert!(ok, "{said}");
    assert!(
        said.contains("loaded ") && said.contains("(xxh3 "),
        "{said}"
    );
    assert!(!said.contains("the same bytes"), "{said}");
    wait_until("build 2's output", Duration::from_secs(5), || {
        build_now(&prefix) == 2.0
    });
    // The same bytes again: said so.
    let (ok, said) = swap(&prefix, &["scale", lib.to_str().unwrap()]);
    assert!(
        ok && said.contains("the same bytes as the code it replaced"),
        "{said}"
    );
    let err = run.stderr();
    assert!(
        err.contains("rebuilt_probe: build 2 started"),
        "the new start() never ran: {err}"
    );
    run.stop();
    std::fs::remove_dir_all(&libs).ok();
}

#[test]
fn run_watch_swaps_in_a_rebuilt_library_of_a_swappable_stage() {
    let _slot = real_time_slot();
    let prefix = IpcPrefix::new();
    let libs = std::env::temp_dir().join(format!("pliant-rebuilt-watch-{}", prefix.0));
    std::fs::create_dir_all(&libs).unwrap();
    let lib = build_into(&libs, 1);
    let run = Running::start(&prefix, &rebuilt_chain(&lib), &["--watch"]);
    wait_until("build 1 to run", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "scale.output"))
    });
    assert_eq!(build_now(&prefix), 1.0);
    build_into(&libs, 2);
    wait_until(
        "the rebuilt library to be swapped in",
        Duration::from_secs(10),
        || build_now(&prefix) == 2.0,
    );
    let err = run.stderr();
    assert!(
        err.contains("was rebuilt") && err.contains("build 2 started"),
        "{err}"
    );
    let summary = run.stop();
    assert!(summary.contains("(--watch)"), "{summary}");
    std::fs::remove_dir_all(&libs).ok();
}

#[test]
fn run_watch_reports_an_edit_of_limits_or_robot_as_needing_a_restart_and_applies_nothing() {
    let _slot = real_time_slot();
    let prefix = IpcPrefix::new();
    let text = chain(1.0, "scale.output");
    let run = Running::start(&prefix, &text, &["--watch"]);
    wait_until("the chain to run", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "scale.output"))
    });
    // `limits:` together with a swappable stage's config: nothing of it is applied.
    let with_limits = chain(4.0, "scale.output").replace(
        "    rate_hz: 200.0,\n",
        "    rate_hz: 200.0,\n    limits: (cartesian_speed_m_s: 0.5),\n",
    );
    assert!(with_limits.contains("limits:"));
    std::fs::write(&run.file, &with_limits).unwrap();
    wait_until(
        "the limits edit to be reported",
        Duration::from_secs(10),
        || {
            run.stderr()
                .contains("changed `limits`: restart `pliant run`")
        },
    );
    assert_eq!(
        gain_now(&prefix),
        1.0,
        "the stage's config edit was not applied either"
    );
    // `robot:` alone.
    let with_robot = text.replace(
        "    rate_hz: 200.0,\n",
        "    rate_hz: 200.0,\n    robot: Some(\"robots/thesis_arm.ron\"),\n",
    );
    std::fs::write(&run.file, &with_robot).unwrap();
    wait_until(
        "the robot edit to be reported",
        Duration::from_secs(10),
        || {
            run.stderr()
                .contains("changed `robot`: restart `pliant run`")
        },
    );
    assert_eq!(gain_now(&prefix), 1.0);
    run.stop();
}
