//! Stages in separate processes: lockstep under the simulated clock, and a drive that holds
//! when another group dies, crashes or stalls.

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use pliant_sdk::SafetyMode;
use pliant_tests::{
    IpcPrefix, echoed_mode, echoed_numbers, kill, pliant, pliant_bin, shm_files, workspace_root,
};

/// The real-time tests run one at a time: on a 2-CPU machine, several multi-process pipelines
/// at 1 kHz at once starve each other into deadline misses (which is not what they test).
static REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn realtime_slot() -> std::sync::MutexGuard<'static, ()> {
    REALTIME.lock().unwrap_or_else(|p| p.into_inner())
}

/// The default pipeline with process groups (and optionally another clock and restart policy).
fn grouped_pipeline(realtime: bool, sensing_restart: &str) -> String {
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron")).unwrap();
    let text = if realtime {
        text.replace("clock: Simulated", "clock: RealTime")
    } else {
        text
    };
    text.replacen(
        "    stages: [",
        &format!(
            "    groups: [\n        Group(name: \"sensing\", stages: [\"sensor\", \"calibration\", \"frame\", \"admittance\", \"detour\"], restart: {sensing_restart}),\n        Group(name: \"control\", stages: [\"safety\", \"ik\"]),\n        Group(name: \"actuation\", stages: [\"drive\", \"log\"]),\n    ],\n    stages: ["
        ),
        1,
    )
}

fn write(prefix: &IpcPrefix, name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("pliant-groups-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A running `pliant run` that is stopped (SIGTERM, then SIGKILL) even when a test fails.
struct Supervised {
    child: Option<Child>,
    /// Where its stdout and stderr go: files, not pipes — ten processes printing events
    /// into a pipe nobody reads until the end would block on a full pipe.
    out: std::path::PathBuf,
    err: std::path::PathBuf,
}

impl Supervised {
    /// Stops the run with SIGTERM and returns what it printed.
    fn finish(mut self) -> std::process::Output {
        let mut child = self.child.take().expect("running");
        kill(child.id() as i32, 15);
        let status = child.wait().unwrap();
        let read = |p: &std::path::Path| std::fs::read(p).unwrap_or_default();
        std::process::Output {
            status,
            stdout: read(&self.out),
            stderr: read(&self.err),
        }
    }
}

impl Drop for Supervised {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            kill(child.id() as i32, 15);
            let t0 = Instant::now();
            while child.try_wait().ok().flatten().is_none() {
                if t0.elapsed() > Duration::from_secs(5) {
                    let _ = child.kill();
                    let _ = child.wait();
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        std::fs::remove_file(&self.out).ok();
        std::fs::remove_file(&self.err).ok();
    }
}

fn spawn(prefix: &IpcPrefix, args: &[&str]) -> Supervised {
    let dir = std::env::temp_dir();
    let (out, err) = (
        dir.join(format!("pliant-{}.out", prefix.0)),
        dir.join(format!("pliant-{}.err", prefix.0)),
    );
    let child = Command::new(pliant_bin())
        .args(args)
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    Supervised {
        child: Some(child),
        out,
        err,
    }
}

/// The pid of the child running group `group` of pipeline file `file`.
fn group_pid(file: &std::path::Path, group: &str) -> Option<i32> {
    let want = format!("{}\0--group\0{group}\0", file.display());
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        String::from_utf8_lossy(&cmd).contains(&want).then_some(pid)
    })
}

/// One value of a port, via `pliant echo`.
fn echo(prefix: &IpcPrefix, port: &str) -> String {
    let out = pliant(
        prefix,
        &["echo", port, "-n", "1", "--every-ms", "0", "--timeout", "3"],
    );
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    LAST_ECHO.with(|l| {
        *l.borrow_mut() = format!("{port}: {text}{}", String::from_utf8_lossy(&out.stderr))
    });
    text
}

std::thread_local! {
    /// What the last `echo` printed, shown when a wait times out.
    static LAST_ECHO: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) };
}

fn joints(line: &str) -> Vec<f64> {
    echoed_numbers(line, "position")
}

fn wait_for(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(
            t0.elapsed() < limit,
            "timed out waiting for {what}; last echo: {}",
            LAST_ECHO.with(|l| l.borrow().clone())
        );
        std::thread::sleep(Duration::from_millis(20));
    }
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
    // `healthy` keeps getting fresh values; `after`, downstream of the crashed stage, goes stale.
    wait_for("the crash", Duration::from_secs(15), || {
        echo(&prefix, "after.output").contains("[stale")
    });
    let healthy = echo(&prefix, "healthy.output");
    assert!(healthy.contains("[fresh]"), "{healthy}");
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

/// Starts the grouped thesis pipeline in real time and waits until the arm is in standby.
fn start_realtime(prefix: &IpcPrefix, restart: &str) -> (Supervised, std::path::PathBuf, String) {
    let file = write(prefix, "rt.ron", &grouped_pipeline(true, restart));
    let run_name = format!("test_rt_{}", prefix.0);
    let child = spawn(
        prefix,
        &[
            "run",
            file.to_str().unwrap(),
            "--var",
            "scenario=tests/scenarios/idle.ron",
            "--var",
            &format!("run_name={run_name}"),
        ],
    );
    wait_for("standby", Duration::from_secs(20), || {
        echoed_mode(&echo(prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    (child, file, run_name)
}

fn stop(prefix: IpcPrefix, child: Supervised, file: &std::path::Path, run_name: &str) -> String {
    let out = child.finish();
    std::fs::remove_dir_all(workspace_root().join("runs").join(run_name)).ok();
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
    let p = prefix.0.clone();
    drop(prefix);
    assert!(
        shm_files(&p).is_empty(),
        "left in /dev/shm: {:?}",
        shm_files(&p)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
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
        a.contains("[fresh]"),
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
        echo(&prefix, "safety.mode").contains("[fresh]")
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
    let file = write(&prefix, "per_stage.ron", &text);
    let run_name = format!("test_per_stage_{}", prefix.0);
    let run = spawn(
        &prefix,
        &[
            "run",
            file.to_str().unwrap(),
            "--var",
            "scenario=tests/scenarios/idle.ron",
            "--var",
            &format!("run_name={run_name}"),
        ],
    );
    // Every stage's process ticks: the drive's joint state and the mode report are fresh.
    wait_for("standby", Duration::from_secs(20), || {
        echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    assert!(echo(&prefix, "drive.joint_state").contains("[fresh]"));
    // A target sent from another process crosses all ten: accepted by the safety stage. (A
    // stall of this shared VM can fault the loop — a stale wrench holds the arm, by design —
    // and a faulted machine ignores targets, so it is sent again after the hold clears.)
    let mut accepted = false;
    for _attempt in 0..5 {
        wait_for("standby", Duration::from_secs(20), || {
            echoed_mode(&echo(&prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
        });
        let sent = pliant(&prefix, &["send", "target", "0.3", "-0.2", "-0.2"]);
        assert!(
            sent.status.success(),
            "{}",
            String::from_utf8_lossy(&sent.stderr)
        );
        let said = String::from_utf8_lossy(&sent.stdout).into_owned();
        let id: String = said
            .split('#')
            .nth(1)
            .unwrap()
            .chars()
            .take_while(|c| c.is_ascii_digit())
            .collect();
        std::thread::sleep(Duration::from_millis(100));
        if echo(&prefix, "safety.mode").contains(&format!("target_id: {id},")) {
            accepted = true;
            break;
        }
    }
    assert!(accepted, "no target was accepted across 10 processes");
    let log = stop(prefix, run, &file, &run_name);
    assert!(log.contains("group `g_drive` (drive): running"), "{log}");
    assert!(log.contains("all 10 groups stopped"), "{log}");
}
