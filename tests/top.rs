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
    // A recorder attached from outside takes every group.
    let rec = file.with_file_name("groups.mcap");
    let recorder = spawn(
        &prefix,
        &["record", "--out", rec.to_str().unwrap(), "--duration", "1"],
    );
    std::thread::sleep(Duration::from_millis(2500));
    let said = String::from_utf8_lossy(&recorder.finish().stderr).into_owned();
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
