//! The fault matrix: every fault of the hostile test injected into a running pipeline, with
//! what happens, how many periods until the arm holds, and whether it recovers without a jump.
//! Each row's behaviour is asserted; the table is written to `target/fault-matrix.md`, and with
//! `PLIANT_BLESS=1` to `docs/results/fault-matrix.md` (the published copy).

use std::cell::RefCell;
use std::rc::Rc;
use std::time::{Duration, Instant};

use pliant_arm::scenario::Scenario;
use pliant_runtime::frame::FrameLayout;
use pliant_runtime::scheduler::{self, TickObserver};
use pliant_sdk::{Probe, SafetyEvent, SafetyMode, TargetRefusal};
use pliant_tests::processes::{
    echo, group_pid, grouped_pipeline, is_alive, joints, start_in_standby, start_realtime, stop,
    wait_for, write,
};
use pliant_tests::thesis::{Trace, assert_no_jump, run};
use pliant_tests::{IpcPrefix, echoed_mode, kill, pliant, workspace_root};

/// One line of the matrix.
struct Row {
    fault: String,
    injected: String,
    happens: String,
    hold: String,
    recovery: String,
}

fn row(fault: &str, injected: &str, happens: &str, hold: String, recovery: &str) -> Row {
    Row {
        fault: fault.into(),
        injected: injected.into(),
        happens: happens.into(),
        hold,
        recovery: recovery.into(),
    }
}

/// The first tick index at or after `t_s` [s] of pipeline time.
fn tick_at(t: &Trace, t_s: f64) -> usize {
    t.modes
        .iter()
        .position(|m| m.header.stamp_ns as f64 * 1e-9 >= t_s - 1e-9)
        .expect("the run reaches that time")
}

fn sensor_faults(rows: &mut Vec<Row>) {
    let path = "scenarios/sensor_faults.ron";
    let (t, _) = run(path, |s| s);
    assert_no_jump(&t);
    let scenario = Scenario::load(&workspace_root().join(path).to_string_lossy()).unwrap();
    for f in &scenario.faults {
        let onset = tick_at(&t, f.start_s);
        let hold = (onset..t.modes.len())
            .find(|&k| t.modes[k].mode == SafetyMode::FAULT)
            .expect("the fault is held");
        let clear = (hold..t.modes.len())
            .find(|&k| t.modes[k].mode != SafetyMode::FAULT)
            .expect("the hold ends");
        assert!(
            t.reference[hold..clear].windows(2).all(|w| w[0] == w[1]),
            "{:?}: the reference moved during the hold",
            f.kind
        );
        let healthy = tick_at(&t, f.start_s + f.duration_s);
        let name = match format!("{:?}", f.kind).as_str() {
            "Dropout" => "sensor stale (no samples)",
            "NotANumber" => "sensor NaN",
            "Saturation" => "sensor saturated",
            "Stuck" => "sensor stuck (same sample repeated)",
            other => panic!("a fault kind the matrix does not know: {other}"),
        };
        rows.push(row(
            name,
            &format!(
                "`{path}`: {:?} for {} s while the arm moves",
                f.kind, f.duration_s
            ),
            "safety: FAULT event, the reference stops where it is (category-2 stop, power kept); a target arriving now is refused (IN_FAULT)",
            format!("{} periods", hold - onset),
            &format!(
                "standby {} ms after the sensor is healthy again (recover_s 0.2 s); no joint step above its speed limit",
                clear.saturating_sub(healthy)
            ),
        ));
    }
}

fn bad_targets(rows: &mut Vec<Row>) {
    let path = "tests/scenarios/unreachable.ron";
    let (t, _) = run(path, |s| s);
    let scenario = Scenario::load(&workspace_root().join(path).to_string_lossy()).unwrap();
    for target in &scenario.targets {
        let sent = tick_at(&t, target.at_s);
        let decided = (sent..t.modes.len())
            .find(|&k| {
                t.modes[k].event == SafetyEvent::TARGET_REJECTED
                    && t.modes[k].event_seq as u64 == t.modes[k].header.seq
            })
            .expect("the target is refused");
        let refusal = t.modes[decided].refusal;
        let moved = (0..3)
            .map(|k| (t.reference[decided][k] - t.reference[sent][k]).abs())
            .fold(0.0, f64::max);
        assert!(moved < 1e-6, "the reference moved {moved} m");
        let fault = match refusal {
            TargetRefusal::OUT_OF_REACH => "unreachable target",
            TargetRefusal::JOINT_LIMIT => "target outside the joint limits",
            TargetRefusal::PATH_LEAVES_WORKSPACE => {
                "target whose straight path leaves the workspace"
            }
            other => panic!("unexpected refusal {other:?}"),
        };
        let p = target.position;
        rows.push(row(
            fault,
            &format!("`{path}`: target ({}, {}, {}) m at {} s", p[0], p[1], p[2], target.at_s),
            &format!("safety: TARGET_REJECTED with reason `{refusal:?}`, the reason printed; the arm stays in standby, never enters motion"),
            format!("{} periods (refused before any motion)", decided - sent),
            "nothing to recover: the arm never moved",
        ));
    }
    assert!(t.modes.iter().all(|m| m.mode != SafetyMode::MOTION));
}

/// A three-stage probe chain whose middle stage misbehaves as `fault` says.
fn chain(prefix: &IpcPrefix, fault: &str) -> std::path::PathBuf {
    write(
        prefix,
        &format!("chain_{}.ron", fault.replace(['(', ')'], "_")),
        &format!(
            r#"Pipeline(
    name: "matrix_{}",
    clock: Simulated,
    stages: [
        Stage(name: "source", plugin: "probe_source"),
        Stage(name: "faulty", plugin: "fault_stage", config: (fault: {fault}), inputs: {{"input": "source.sample"}}),
        Stage(name: "sink", plugin: "probe_relay", inputs: {{"input": "faulty.output"}}),
    ],
)"#,
            std::process::id()
        ),
    )
}

/// The tick of the last value `faulty.output` carried, per tick.
struct LastWritten(Rc<RefCell<Vec<(u64, u64)>>>);

impl TickObserver for LastWritten {
    fn observe(&mut self, layout: &FrameLayout, frame: &[u8]) {
        let out: Probe = layout.find("faulty.output").unwrap().read(frame).unwrap();
        let mut seen = self.0.borrow_mut();
        let tick = seen.len() as u64 + 1; // ticks count from 1
        seen.push((tick, out.header.seq));
    }
}

/// Runs the chain for 100 ticks: per tick, how old `faulty.output` is (0 = written this tick).
fn ages(prefix: &IpcPrefix, fault: &str) -> (Vec<u64>, Vec<String>) {
    let file = chain(prefix, fault);
    let (plan, stages) = pliant_runtime::check(file.to_str().unwrap()).unwrap();
    let seen = Rc::new(RefCell::new(Vec::new()));
    let mut options = prefix.run_options();
    options.max_ticks = Some(100);
    options.observers.push(Box::new(LastWritten(seen.clone())));
    let summary = scheduler::run(&plan, stages, options).unwrap();
    let ages = seen
        .borrow()
        .iter()
        .map(|(tick, written)| tick - written)
        .collect();
    (ages, summary.events)
}

fn plugin_faults(rows: &mut Vec<Row>) {
    let prefix = IpcPrefix::new();
    let file = chain(&prefix, "PanicInCreate");
    let refused = pliant_runtime::check(file.to_str().unwrap())
        .err()
        .expect("refused")
        .to_string();
    assert!(
        refused.contains("stage `faulty` (plugin fault_stage) panicked in create"),
        "{refused}"
    );
    rows.push(row(
        "plugin panics in create",
        "`fault_stage` PanicInCreate",
        "`pliant check` and `run` refuse the pipeline, naming stage and plugin; nothing starts",
        "— (no tick runs)".into(),
        "fix the plugin; nothing moved",
    ));

    let file = chain(&prefix, "PanicInStart");
    let (plan, stages) = pliant_runtime::check(file.to_str().unwrap()).unwrap();
    let e = scheduler::run(&plan, stages, prefix.run_options())
        .err()
        .expect("refused")
        .to_string();
    assert!(
        e.contains("stage `faulty` (plugin fault_stage) panicked")
            && e.contains("stopped again: source"),
        "{e}"
    );
    rows.push(row("plugin panics in start", "`fault_stage` PanicInStart", "the run ends before its first tick, naming the stage; the stages already started are stopped again in reverse order", "— (no tick runs)".into(), "fix the plugin; nothing moved"));

    let (a, events) = ages(&prefix, "PanicAtTick(50)");
    assert!(a[..49].iter().all(|&x| x == 0), "{a:?}");
    assert!(
        a[49..].iter().enumerate().all(|(k, &x)| x == k as u64 + 1),
        "{a:?}"
    );
    assert!(events.iter().any(|e| e.contains("panicked")), "{events:?}");
    rows.push(row("plugin panics in step", "`fault_stage` PanicAtTick(50)", "the stage is never stepped again; its outputs are stale from that tick on (the age grows by one a tick), the event names it; downstream, the safety stage treats a stale input as a fault", format!("{} periods until its output is stale; in the force loop the safety stage then holds as for a stale sensor (the first row)", a[49] - 1), "only by a restart of its group (restart policy) or a live swap"));

    let (a, events) = ages(&prefix, "ErrorAtTick(50)");
    assert_eq!(a.iter().filter(|&&x| x != 0).count(), 1, "{a:?}");
    assert_eq!(a[49], 1);
    assert!(
        events.iter().any(|e| e.contains("told to fail")),
        "{events:?}"
    );
    rows.push(row("plugin returns an error in step", "`fault_stage` ErrorAtTick(50)", "that tick's outputs are withdrawn (stale, the previous values kept), the event names the stage and the error", "0 periods (withdrawn in the same tick)".into(), "the next tick is fresh again: recovers by itself, nothing jumps"));
}

fn load_faults(rows: &mut Vec<Row>) {
    let prefix = IpcPrefix::new();
    for (file, fault, what) in [
        (
            "wrong_abi",
            "plugin of another ABI version",
            "refused by name before anything in it is called: \"built against an older pliant SDK (stage ABI version 1) … rebuild\"",
        ),
        (
            "unknown_plugin",
            "missing plugin",
            "refused, located at its `plugin:` field, with the names that exist (from file names, nothing loaded)",
        ),
    ] {
        let path = format!("tests/golden/config/{file}.ron");
        let out = pliant(&prefix, &["check", &path]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(" --> "), "{err}");
        rows.push(row(
            fault,
            &format!("`{path}`"),
            &format!("`pliant check` and `run`: {what}"),
            "— (no tick runs)".into(),
            "fix the file or rebuild the plugin",
        ));
    }
}

fn bad_injections(rows: &mut Vec<Row>) {
    // Sent from another process through `pliant send` to a running real-time thesis pipeline.
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let (child, file, run_name) = start_in_standby(&prefix, "matrix_inject", &text);
    let before = joints(&echo(&prefix, "drive.joint_state"));
    let fast = pliant(
        &prefix,
        &["send", "target", "0.3", "-0.15", "-0.2", "--speed", "1e9"],
    );
    let err = String::from_utf8_lossy(&fast.stderr).into_owned();
    assert!(
        !fast.status.success() && err.contains("speed above ceiling"),
        "{err}"
    );
    let wrong = pliant(
        &prefix,
        &[
            "send",
            "target",
            "0.3",
            "-0.15",
            "-0.2",
            "--port",
            "ik.command",
        ],
    );
    let err2 = String::from_utf8_lossy(&wrong.stderr).into_owned();
    assert!(!wrong.status.success(), "{err2}");
    let after = joints(&echo(&prefix, "drive.joint_state"));
    assert!(
        before.iter().zip(&after).all(|(a, b)| (a - b).abs() < 1e-3),
        "{before:?} → {after:?}"
    );
    stop(prefix, child, &file, &run_name);
    rows.push(row(
        "target above the speed ceiling",
        "`pliant send target … --speed 1e9`",
        "safety: TARGET_REJECTED (SPEED_ABOVE_CEILING); `send` prints the reason and exits 1",
        "0 periods (refused in the tick it arrives)".into(),
        "nothing to recover: the arm never moved",
    ));
    rows.push(row("value into a port not declared injectable", "`pliant send … --port ik.command`", "refused: only ports a stage lists in `injectable` take values, never a joint command, reference or joint state (`pliant check` refuses declaring them); a raw client's value into another port is dropped with an event (tests/runtime.rs)", "— (never enters the loop)".into(), "nothing to recover: the arm never moved"));
}

/// Polls until the safety stage is in the fault hold; how long that took.
fn time_to_fault(prefix: &IpcPrefix) -> Duration {
    let t0 = Instant::now();
    wait_for("the fault hold", Duration::from_secs(5), || {
        echoed_mode(&echo(prefix, "safety.mode")) == Some(SafetyMode::FAULT)
    });
    t0.elapsed()
}

fn process_faults(rows: &mut Vec<Row>) {
    let still = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3);
    // SIGKILL of the sensing group, restarted by its policy.
    let prefix = IpcPrefix::new();
    let (run, file, run_name) =
        start_realtime(&prefix, "OnFailure(max_restarts: 2, backoff_s: 0.3)");
    let before = joints(&echo(&prefix, "drive.joint_state"));
    kill(group_pid(&file, "sensing").unwrap(), 9);
    let took = time_to_fault(&prefix);
    let held = joints(&echo(&prefix, "drive.joint_state"));
    assert!(still(&before, &held));
    wait_for("standby after the restart", Duration::from_secs(20), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    let after = joints(&echo(&prefix, "drive.joint_state"));
    assert!(still(&held, &after));
    stop(prefix, run, &file, &run_name);
    rows.push(row("group process SIGKILL", "`kill -9` of the sensing group (real time, 1 kHz)", "its frames stop: the control group misses its deadline (3 periods) and ticks with a stale wrench, the safety stage holds (FAULT); the supervisor restarts the group by its policy", format!("link deadline 3 periods + max_stale_ticks 3; FAULT seen {} ms after the kill (polled with `pliant echo`, an upper bound)", took.as_millis()), "restarted, re-tared, standby again from the held pose; joints within 1 mm·rad of where they held"));

    // SIGSTOP of the control group: the drive keeps ticking and holds.
    let prefix = IpcPrefix::new();
    let (run, file, run_name) = start_realtime(&prefix, "Never");
    let pid = group_pid(&file, "control").unwrap();
    let before = joints(&echo(&prefix, "drive.joint_state"));
    kill(pid, 19);
    std::thread::sleep(Duration::from_millis(300));
    let a = echo(&prefix, "drive.joint_state");
    assert!(pliant_tests::echoed_fresh(&a) && still(&before, &joints(&a)));
    kill(pid, 18);
    wait_for("control again", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "safety.mode"))
    });
    let after = joints(&echo(&prefix, "drive.joint_state"));
    assert!(still(&before, &after));
    stop(prefix, run, &file, &run_name);
    rows.push(row("group process SIGSTOP (stall)", "`kill -STOP` of the control group for 0.3 s", "the actuation group misses its deadline (3 periods), ticks on with a stale command: the drive holds where it is and keeps publishing", "deadline 3 periods + the drive's max_stale_ticks 3; meanwhile the drive published fresh states and its joints stayed within 1 mrad".into(), "after SIGCONT the group is received again and the loop resumes from the held pose"));

    // A segfault inside the sensing group's process.
    let prefix = IpcPrefix::new();
    let text = grouped_pipeline(true, "Never")
        // After `targets`, so the group of `targets` stays the clock.
        .replacen("injectable: [\"target\"]),", "injectable: [\"target\"]),\n        Stage(name: \"probe\", plugin: \"probe_source\"),\n        Stage(name: \"crash\", plugin: \"fault_stage\", config: (fault: SegfaultAtTick(3000)), inputs: {\"input\": \"probe.sample\"}),", 1)
        .replace("stages: [\"sensor\", \"calibration\"", "stages: [\"probe\", \"crash\", \"sensor\", \"calibration\"");
    let (child, file, run_name) = start_in_standby(&prefix, "matrix_segv", &text);
    let before = joints(&echo(&prefix, "drive.joint_state"));
    let sensing = group_pid(&file, "sensing").unwrap();
    wait_for("the segfault", Duration::from_secs(10), || {
        !is_alive(sensing)
    });
    let took = time_to_fault(&prefix);
    let held = joints(&echo(&prefix, "drive.joint_state"));
    assert!(still(&before, &held));
    let log = stop(prefix, child, &file, &run_name);
    assert!(log.contains("crashed (segmentation fault)"), "{log}");
    rows.push(row("stage segfault (process dies)", "`fault_stage` SegfaultAtTick(3000) in the sensing group", "the group's process dies of SIGSEGV, the supervisor names it (\"crashed (segmentation fault)\"); as for SIGKILL, the safety stage holds on the stale wrench", format!("deadline 3 + max_stale_ticks 3 periods; FAULT seen {} ms after the process died (polled, an upper bound)", took.as_millis()), "with `restart: Never` the arm holds until the run is stopped; with OnFailure as for SIGKILL"));

    // SIGKILL of the supervisor: the groups stop on their own.
    let prefix = IpcPrefix::new();
    let (mut run, file, run_name) = start_realtime(&prefix, "Never");
    let groups: Vec<i32> = ["sensing", "control", "actuation"]
        .iter()
        .map(|g| group_pid(&file, g).unwrap())
        .collect();
    let t0 = Instant::now();
    run.kill_supervisor();
    while groups.iter().any(|&p| is_alive(p)) {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "groups outlived the supervisor"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let took = t0.elapsed();
    std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
    rows.push(row("supervisor SIGKILL", "`kill -9` of `pliant run` (the supervisor)", "every group gets SIGTERM from the kernel (PR_SET_PDEATHSIG), stops its stages (the drive holds) and exits; the next run reclaims the shared memory", format!("all groups ended {} ms after the kill", took.as_millis()), "a new `pliant run` starts clean"));
}

/// The largest joint difference [rad].
fn moved(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Polls the safety mode for `span`: whether it was ever FAULT.
fn ever_fault(prefix: &IpcPrefix, span: Duration) -> bool {
    let t0 = Instant::now();
    let mut seen = false;
    while t0.elapsed() < span {
        seen |= echoed_mode(&echo(prefix, "safety.mode")) == Some(SafetyMode::FAULT);
    }
    seen
}

/// The count `what` in netft_sensor's closing line (`N records, N lost, …`).
fn netft_count(log: &str, what: &str) -> u64 {
    let line = log
        .lines()
        .find(|l| l.starts_with("netft_sensor: ") && l.contains(" lost, "))
        .unwrap_or_else(|| panic!("{log}"));
    line.split(", ")
        .find(|p| p.contains(what))
        .and_then(|p| p.split_whitespace().find_map(|w| w.parse().ok()))
        .unwrap_or_else(|| panic!("no `{what}` in {line}"))
}

fn netft_faults(rows: &mut Vec<Row>) {
    use pliant_tests::netft::{ScriptedSensor, Stream, free_port, netft_pipeline_200_hz};
    // A scripted sensor (first record `first`) and the Net F/T pipeline on it, in standby.
    let start = |name: &str, first: u32| {
        let prefix = IpcPrefix::new();
        let port = free_port();
        let sensor = ScriptedSensor::start(port, first);
        let (run, file, run_name) = start_in_standby(&prefix, name, &netft_pipeline_200_hz(port));
        (prefix, sensor, run, file, run_name)
    };
    // Extreme counts, then back to a plausible reading.
    let (prefix, sensor, run, file, run_name) = start("mx_netft_extreme", 1);
    let before = joints(&echo(&prefix, "drive.joint_state"));
    sensor.set(Stream::Extreme);
    let took = time_to_fault(&prefix);
    std::thread::sleep(Duration::from_millis(1000));
    let held = joints(&echo(&prefix, "drive.joint_state"));
    assert!(moved(&before, &held) < 1e-3, "{before:?} → {held:?}");
    sensor.set(Stream::Normal);
    wait_for("standby again", Duration::from_secs(10), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    let log = stop(prefix, run, &file, &run_name);
    assert!(netft_count(&log, "beyond the rated range") > 0, "{log}");
    rows.push(row("Net F/T counts at i32::MIN, status 0", "an RDT peer of the test's own (`tests/support/netft.rs`) at 1 kHz, the loop at 200 Hz, real time", "`netft_sensor` marks the wrench saturated (beyond the rated range, default ±130/130/400 N, ±10 N·m): safety FAULT, the reference stops; the arm does not move (< 1 mrad over 1 s)", format!("FAULT seen {} ms after the first such record (polled with `pliant echo`, an upper bound)", took.as_millis()), "standby again once the readings are in range"));
    drop(sensor);

    // A frozen sequence number: every record a repeat, dropped; the wrench goes stale.
    let (prefix, sensor, run, file, run_name) = start("mx_netft_frozen", 1);
    let before = joints(&echo(&prefix, "drive.joint_state"));
    sensor.set(Stream::Frozen);
    let took = time_to_fault(&prefix);
    let held = joints(&echo(&prefix, "drive.joint_state"));
    assert!(moved(&before, &held) < 1e-3);
    sensor.set(Stream::Normal);
    wait_for("standby again", Duration::from_secs(10), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    let log = stop(prefix, run, &file, &run_name);
    assert!(netft_count(&log, "out of order") > 0, "{log}");
    rows.push(row("Net F/T sequence frozen", "the peer repeats one RDT sequence number", "each repeat is out of order and dropped: no new record, the wrench goes stale, safety FAULT", format!("the staleness limit; FAULT seen {} ms after the sequence froze (polled, an upper bound)", took.as_millis()), "standby again when the sequence moves on"));
    drop(sensor);

    // Across the wrap of the 32-bit sequence, and one forged record 2³¹ ahead: no fault.
    let (prefix, sensor, run, file, run_name) = start("mx_netft_wrap", u32::MAX - 2000);
    let wrapped = ever_fault(&prefix, Duration::from_secs(5));
    sensor.set(Stream::ForgeOnce);
    let forged = ever_fault(&prefix, Duration::from_secs(1));
    let log = stop(prefix, run, &file, &run_name);
    assert!(
        !wrapped && !forged,
        "a fault across the wrap ({wrapped}) or at the forged record ({forged}): {log}"
    );
    // Across the wrap nothing is counted lost but what the small receive buffer drops when
    // the loop is late (5 records a tick; on a loaded machine a few percent); a wrong
    // subtraction would count ~4·10⁹.
    let lost = netft_count(&log, "lost");
    assert!(lost * 10 < netft_count(&log, "records"), "{log}");
    assert_eq!(
        netft_count(&log, "out of order") + netft_count(&log, "outliers"),
        1,
        "the forged record, dropped: {log}"
    );
    rows.push(row("Net F/T sequence wraps past 2³², one forged record", "the peer starts 2000 records before u32::MAX (1 kHz: wraps after 2 s), then sends one record numbered 2³¹ ahead", "sequence numbers compared modulo 2³²: the wrap loses nothing; the forged record is dropped as an outlier (counted), the stream goes on", format!("no hold: the mode stays STANDBY (polled for 6 s); {lost} records lost (the receive buffer's, when the loop is late)"), "nothing to recover"));
    drop(sensor);

    // A flood: 20 datagrams of garbage around every record.
    let (prefix, sensor, run, file, run_name) = start("mx_netft_flood", 1);
    let before = joints(&echo(&prefix, "drive.joint_state"));
    sensor.set(Stream::Flood);
    let faulted = ever_fault(&prefix, Duration::from_secs(2));
    let during = joints(&echo(&prefix, "drive.joint_state"));
    sensor.set(Stream::Normal);
    wait_for("standby after the flood", Duration::from_secs(10), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    let log = stop(prefix, run, &file, &run_name);
    assert!(
        moved(&before, &during) < 1e-3,
        "the flood moved the arm: {log}"
    );
    assert!(netft_count(&log, "malformed") > 1000, "{log}");
    rows.push(row("Net F/T flood of garbage datagrams", "20 datagrams of 0–63 random bytes around every record (~20 000/s) for 2 s", "every datagram is drained each tick; those that are not 36-byte records are counted as malformed and ignored, the newest record is used. The small receive buffer (4 KiB, so records never queue for seconds) fills with garbage and crowds records out: the wrench goes stale and safety holds", if faulted { "FAULT during the flood (stale wrench); the arm did not move (< 1 mrad)".into() } else { "no hold needed: records got through; the arm did not move (< 1 mrad)".into() }, "standby again when the flood ends"));
    drop(sensor);
}

#[test]
fn every_fault_holds_the_arm_and_the_matrix_says_how_fast() {
    std::env::set_current_dir(workspace_root()).unwrap();
    let mut rows = Vec::new();
    sensor_faults(&mut rows);
    bad_targets(&mut rows);
    plugin_faults(&mut rows);
    load_faults(&mut rows);
    bad_injections(&mut rows);
    netft_faults(&mut rows);
    process_faults(&mut rows);
    let mut md = String::from(
        "# Fault matrix\n\nGenerated by `tests/fault_matrix.rs` (`PLIANT_BLESS=1 cargo test --test fault_matrix` rewrites this file); every row is asserted by that test. Periods are of the 1 kHz loop. Simulated rows are exact and deterministic; real-time rows (processes) were measured on this 2-CPU machine and give the rule and an observed upper bound.\n\n| fault | injected by | what happens | until the arm holds | recovery |\n|---|---|---|---|---|\n",
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            r.fault, r.injected, r.happens, r.hold, r.recovery
        ));
    }
    let root = workspace_root();
    std::fs::write(root.join("target/fault-matrix.md"), &md).unwrap();
    if std::env::var_os("PLIANT_BLESS").is_some() {
        std::fs::create_dir_all(root.join("docs/results")).unwrap();
        std::fs::write(root.join("docs/results/fault-matrix.md"), &md).unwrap();
    }
    eprintln!("{md}");
}
