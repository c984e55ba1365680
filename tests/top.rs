//! `pliant top --once --json` on a running multi-process pipeline: every group and stage, the
//! supervisor's states, the safety stage's mode; and a recording of that pipeline holds every
//! group.

use std::time::Duration;

use pliant_tests::processes::{grouped_pipeline, spawn, start_in_standby, stop};
use pliant_tests::{IpcPrefix, pliant};

#[test]
fn top_once_json_lists_every_group_and_stage_of_a_multi_process_pipeline_and_record_takes_them_all()
{
    let prefix = IpcPrefix::new();
    let (run, file, run_name) = start_in_standby(&prefix, "top", &grouped_pipeline(true, "Never"));
    let out = pliant(&prefix, &["top", "--once", "--json"]);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    assert_eq!(v["pipeline"], "thesis");
    let groups = v["groups"].as_array().unwrap();
    let mut names: Vec<&str> = groups
        .iter()
        .map(|g| g["group"].as_str().unwrap())
        .collect();
    names.sort();
    assert_eq!(names, ["actuation", "control", "main", "sensing"], "{text}");
    let mut stages = Vec::new();
    for g in groups {
        assert_eq!(g["state"], "running", "{g}");
        let st = &g["status"];
        assert!(st["tick"].as_u64().unwrap() > 0, "{g}");
        for s in st["stages"].as_array().unwrap() {
            assert!(
                s["steps"].as_u64().unwrap() > 0 && s["p99_us"].as_f64().unwrap() > 0.0,
                "{s}"
            );
            stages.push(s["name"].as_str().unwrap().to_string());
        }
    }
    stages.sort();
    assert_eq!(
        stages,
        [
            "admittance",
            "calibration",
            "detour",
            "drive",
            "frame",
            "ik",
            "log",
            "safety",
            "sensor",
            "targets"
        ]
    );
    // The mode as the safety stage reports it (a loaded 2-CPU machine may show a hold).
    let mode = v["safety"]["mode"].as_str().unwrap_or_default();
    assert!(pliant_sdk::SafetyMode::by_name(mode).is_some(), "{text}");
    assert!(v["safety"]["tick"].as_u64().unwrap() > 0, "{text}");
    // The plain text view says the same.
    let plain = pliant(&prefix, &["top", "--once"]);
    let plain = String::from_utf8_lossy(&plain.stdout).into_owned();
    assert!(
        plain.contains("group `sensing`: running") && plain.contains("safety (safety.mode)"),
        "{plain}"
    );
    // The named values of the stages beside the safety stage.
    assert!(
        plain.contains("values of `safety`: distance_to_target_m: ")
            && plain.contains("contact_force_n: "),
        "{plain}"
    );
    // A recorder attached from outside takes every group.
    let rec = file.with_file_name("groups.mcap");
    let recorder = spawn(
        &prefix,
        &["record", "--out", rec.to_str().unwrap(), "--duration", "1"],
    );
    let said = String::from_utf8_lossy(&recorder.finish_within(Duration::from_secs(30)).stderr)
        .into_owned();
    // (A group that runs behind its producer skips ticks, on a loaded machine: absent ticks
    // are said per group, not asserted away.)
    assert!(
        said.contains("4 groups") && said.contains("recorded for 1 s"),
        "{said}"
    );
    for g in ["sensing", "control", "actuation", "main"] {
        assert!(said.contains(&format!("{g}: ticks ")), "{g}: {said}");
    }
    stop(prefix, run, &file, &run_name);
}

/// Runs `pliant top` in a 140×40 pseudo-terminal for `secs`, then presses `q`; what it drew
/// (escape sequences and all) and its exit status.
const IN_A_TERMINAL: &str = r#"
import os, pty, sys, time, struct, fcntl, termios, select
pid, fd = pty.fork()
if pid == 0:
    os.execv(sys.argv[1], [sys.argv[1], 'top'])
fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack('HHHH', 40, 140, 0, 0))
out = b''
end = time.time() + float(sys.argv[2])
while time.time() < end:
    r, _, _ = select.select([fd], [], [], 0.05)
    if r:
        try:
            out += os.read(fd, 65536)
        except OSError:
            break
os.write(fd, b'q')
t = time.time() + 5
status = None
while time.time() < t:
    try:
        r, _, _ = select.select([fd], [], [], 0.05)
        if r:
            out += os.read(fd, 65536)
    except OSError:
        pass
    p, s = os.waitpid(pid, os.WNOHANG)
    if p:
        status = s
        break
sys.stdout.buffer.write(out)
print('\nEXIT', status)
"#;

#[test]
fn the_live_view_draws_the_stages_and_quits_on_q() {
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(pliant_tests::workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let (run, file, run_name) = start_in_standby(&prefix, "top_live", &text);
    let out = std::process::Command::new("python3")
        .args(["-c", IN_A_TERMINAL])
        .arg(pliant_tests::pliant_bin())
        .arg("2.0")
        .current_dir(pliant_tests::workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .output()
        .expect("python3");
    let screen = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(screen.contains("EXIT 0"), "`q` did not end it: {screen}");
    // (The terminal moves its cursor between words: single words are looked for.)
    for word in [
        "pliant",
        "quit",
        "thesis",
        "main",
        "sim_ft_sensor",
        "detour_thesis",
        "p99",
        "STANDBY",
        "running",
    ] {
        assert!(screen.contains(word), "`{word}` not drawn: {screen}");
    }
    stop(prefix, run, &file, &run_name);
}
