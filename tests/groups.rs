//! Stages in separate processes: lockstep under the simulated clock, and a drive that holds
//! when another group dies, crashes or stalls.

use std::time::Duration;

use pliant_sdk::SafetyMode;
use pliant_tests::processes::{
    echo, group_pid, grouped_pipeline, joints, spawn, start_in_standby, start_realtime, stop,
    wait_for, write,
};
use pliant_tests::{IpcPrefix, echoed_mode, kill, pliant, shm_files, workspace_root};

/// The real-time tests run one at a time: on a 2-CPU machine, several multi-process pipelines
/// at 1 kHz at once starve each other into deadline misses (which is not what they test).
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn realtime_slot() -> std::sync::MutexGuard<'static, ()> {
    REALTIME.lock().unwrap_or_else(|p| p.into_inner())
}

#[test]
fn the_multi_process_run_gives_the_same_outputs_as_the_single_process_run() {
    let _slot = realtime_slot();
    let prefix = IpcPrefix::new();
    let multi = write(&prefix, "multi.ron", &grouped_pipeline(false, "Never"));
    let runs = |file: &str, name: &str| {
        let out = pliant(
            &prefix,
            &[
                "run",
                file,
                "--quiet",
                "--ticks",
                "3000",
                "--var",
                "scenario=scenarios/detour_1.ron",
                "--var",
                &format!("run_name={name}"),
            ],
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let dir = workspace_root().join("runs").join(name);
        let csv = std::fs::read_to_string(dir.join("log.csv")).unwrap();
        std::fs::remove_dir_all(dir).ok();
        (csv, String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let one = format!("test_lockstep_one_{}", prefix.0);
    let many = format!("test_lockstep_many_{}", prefix.0);
    let (single, _) = runs("pipeline.ron", &one);
    let (multiple, log) = runs(multi.to_str().unwrap(), &many);
    assert!(
        log.contains("group `sensing` (sensor, calibration, frame, admittance, detour): running"),
        "{log}"
    );
    assert!(log.contains("all 4 groups stopped"), "{log}");
    assert_eq!(
        single.lines().count(),
        3000 - 1 + 1,
        "the log covers every tick but the first"
    );
    assert!(
        single == multiple,
        "the multi-process run differs from the single-process run"
    );
    std::fs::remove_dir_all(multi.parent().unwrap()).ok();
    let p = prefix.0.clone();
    drop(prefix);
    assert!(shm_files(&p).is_empty());
}

#[test]
fn a_plugin_that_segfaults_in_its_own_process_is_reported_and_the_rest_keeps_running() {
    let _slot = realtime_slot();
    let prefix = IpcPrefix::new();
    let run = spawn(&prefix, &["run", "tests/pipelines/isolated_fault.ron"]);
    // Waited for by what the supervisor says, not by a stale port: on a loaded machine a port
    // also goes stale for a few ticks before the crash (deadline misses), and a run stopped then
    // never reached tick 500.
    wait_for("the crash", Duration::from_secs(20), || {
        run.said().contains("group `research` (flaky) crashed")
    });
    // `healthy`, fed by `source` around the crashed stage, keeps getting fresh values.
    wait_for(
        "fresh values past the crash",
        Duration::from_secs(5),
        || pliant_tests::echoed_fresh(&echo(&prefix, "healthy.output")),
    );
    let out = run.finish();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("group `research` (flaky) crashed (segmentation fault); its consumers hold on stale inputs; restarting in 0.20 s (restart 1 of 2)"), "{log}");
    assert!(log.contains("group `sink`: no frame from group `research` (flaky) within 3 periods (deadline missed)"), "{log}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("link research → sink:"), "{stdout}");
    let p = prefix.0.clone();
    drop(prefix);
    assert!(
        shm_files(&p).is_empty(),
        "left in /dev/shm after a crash: {:?}",
        shm_files(&p)
    );
}

#[test]
fn killing_the_sensing_group_holds_the_arm_and_a_restart_resumes_without_a_jump() {
    let _slot = realtime_slot();
    let prefix = IpcPrefix::new();
    let (run, file, run_name) =
        start_realtime(&prefix, "OnFailure(max_restarts: 2, backoff_s: 0.3)");
    let before = joints(&echo(&prefix, "drive.joint_state"));
    let pid = group_pid(&file, "sensing").expect("the sensing group runs");
    kill(pid, 9);
    // The safety machine holds (fault), the drive stays where it was.
    wait_for("the fault hold", Duration::from_secs(5), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::FAULT)
    });
    let held = joints(&echo(&prefix, "drive.joint_state"));
    for (a, b) in before.iter().zip(&held) {
        assert!(
            (a - b).abs() < 1e-3,
            "the arm moved while its sensing was dead: {before:?} → {held:?}"
        );
    }
    // Restarted, re-tared, recovered: back in standby, from the held pose.
    wait_for("standby after the restart", Duration::from_secs(20), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    let after = joints(&echo(&prefix, "drive.joint_state"));
    for (a, b) in held.iter().zip(&after) {
        assert!(
            (a - b).abs() < 1e-3,
            "the arm jumped after the restart: {held:?} → {after:?}"
        );
    }
    let log = stop(prefix, run, &file, &run_name);
    assert!(
        log.contains(
            "group `sensing` (sensor, calibration, frame, admittance, detour) was killed (SIGKILL)"
        ),
        "{log}"
    );
    assert!(
        log.contains(
            "group `sensing` (sensor, calibration, frame, admittance, detour): running again"
        ),
        "{log}"
    );
    assert!(log.contains("no frame from group `sensing`"), "{log}");
}

#[test]
fn a_stalled_group_is_detected_and_the_arm_holds_until_it_resumes() {
    let _slot = realtime_slot();
    let prefix = IpcPrefix::new();
    let (run, file, run_name) = start_realtime(&prefix, "Never");
    let pid = group_pid(&file, "control").expect("the control group runs");
    let before = joints(&echo(&prefix, "drive.joint_state"));
    kill(pid, 19); // SIGSTOP
    std::thread::sleep(Duration::from_millis(300));
    let a = echo(&prefix, "drive.joint_state");
    assert!(
        pliant_tests::echoed_fresh(&a),
        "the drive keeps publishing while control is stopped: {a}"
    );
    let held = joints(&a);
    for (x, y) in before.iter().zip(&held) {
        assert!(
            (x - y).abs() < 1e-3,
            "the arm moved while control was stalled"
        );
    }
    kill(pid, 18); // SIGCONT
    wait_for("control again", Duration::from_secs(10), || {
        pliant_tests::echoed_fresh(&echo(&prefix, "safety.mode"))
    });
    let log = stop(prefix, run, &file, &run_name);
    assert!(log.contains("group `actuation`: no frame from group `control` (safety, ik) within 3 periods (deadline missed)"), "{log}");
    assert!(
        log.contains("group `actuation` receives group `control` again"),
        "{log}"
    );
}

#[test]
fn one_process_per_stage_runs_the_thesis_pipeline_in_real_time() {
    let _slot = realtime_slot();
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime")
        // Ten processes on a shared 2-CPU VM see scheduler stalls of tens of ms; let the
        // safety machine bridge 50 stale ticks instead of 3 so it tests the wiring, not the VM.
        .replace(
            "config: (speed_m_s: 0.17)",
            "config: (speed_m_s: 0.17, max_stale_ticks: 50)",
        );
    let names = [
        "sensor",
        "calibration",
        "frame",
        "admittance",
        "detour",
        "safety",
        "ik",
        "drive",
        "log",
    ];
    let groups: Vec<String> = names
        .iter()
        .map(|n| format!("Group(name: \"g_{n}\", stages: [\"{n}\"])"))
        .collect();
    let text = text.replacen(
        "    stages: [",
        &format!("    groups: [{}],\n    stages: [", groups.join(", ")),
        1,
    );
    // Every stage's process ticks: the drive's joint state and the mode report are fresh.
    let (run, file, run_name) = start_in_standby(&prefix, "per_stage", &text);
    assert!(pliant_tests::echoed_fresh(&echo(
        &prefix,
        "drive.joint_state"
    )));
    // A target sent from another process crosses all ten: accepted by the safety stage. (A
    // stall of this shared VM can fault the loop — a stale wrench holds the arm, by design —
    // and a faulted machine ignores targets, so it is sent again after the hold clears.)
    let mut accepted = false;
    for _attempt in 0..5 {
        wait_for("standby", Duration::from_secs(20), || {
            echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
        });
        let sent = pliant(&prefix, &["send", "target", "0.3", "-0.2", "-0.2"]);
        let err = String::from_utf8_lossy(&sent.stderr).into_owned();
        if !sent.status.success()
            && (err.contains("rejected by `safety`: in fault")
                || err.contains("said nothing about it"))
        {
            continue; // refused in the fault hold (or lost to a stalled VM): send it again
        }
        assert!(sent.status.success(), "{err}");
        let said = String::from_utf8_lossy(&sent.stdout).into_owned();
        let id: String = said
            .split('#')
            .nth(1)
            .unwrap()
            .chars()
            .take_while(|c| c.is_ascii_digit())
            .collect();
        std::thread::sleep(Duration::from_millis(100));
        if pliant_tests::echoed(&echo(&prefix, "safety.mode"))
            .is_some_and(|e| e.value["target_id"].to_string() == id)
        {
            accepted = true;
            break;
        }
    }
    assert!(accepted, "no target was accepted across 10 processes");
    let log = stop(prefix, run, &file, &run_name);
    assert!(log.contains("group `g_drive` (drive): running"), "{log}");
    assert!(log.contains("all 10 groups stopped"), "{log}");
}
