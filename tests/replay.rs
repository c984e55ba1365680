//! `pliant replay` and `pliant diff`: a simulated run replayed through the same pipeline is
//! the same run, bit for bit; replayed through another detour rule, the detour and the safety
//! stage are the first to differ.

use pliant_tests::{IpcPrefix, pliant, workspace_root};

struct Dir(std::path::PathBuf);
impl Drop for Dir {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

fn ok(out: &std::process::Output) -> String {
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{text}");
    text
}

#[test]
fn a_replayed_run_is_the_same_run_and_another_detour_rule_differs_first_at_detour_and_safety() {
    let prefix = IpcPrefix::new();
    let dir = Dir(std::env::temp_dir().join(format!("pliant-replay-{}", prefix.0)));
    std::fs::create_dir_all(&dir.0).unwrap();
    let at = |name: &str| dir.0.join(name).display().to_string();
    let run_name = format!("test_replay_{}", prefix.0);
    let rn = format!("run_name={run_name}");
    ok(&pliant(
        &prefix,
        &[
            "run",
            "--scenario",
            "detour_1",
            "--var",
            &rn,
            "--ticks",
            "3000",
            "--record",
            &at("a.mcap"),
        ],
    ));
    let replayed = ok(&pliant(
        &prefix,
        &["replay", &at("a.mcap"), "--out", &at("b.mcap")],
    ));
    assert!(
        replayed.contains("targets, sensor from the recording")
            && replayed.contains("ran 3000 ticks"),
        "{replayed}"
    );
    let same = pliant(&prefix, &["diff", &at("a.mcap"), &at("b.mcap")]);
    let said = ok(&same);
    assert!(
        said.contains("identical:") && said.contains("byte-identical (3000 frames)"),
        "{said}"
    );
    // The research use: the same recording through another detour rule.
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron")).unwrap();
    let thesis = "plugin: \"detour_thesis\", config: (gain: 400.0)";
    assert!(
        text.contains(thesis),
        "pipeline.ron changed: update this test"
    );
    let slide = dir.0.join("slide.ron");
    std::fs::write(
        &slide,
        text.replace(thesis, "plugin: \"detour_slide\", config: ()"),
    )
    .unwrap();
    ok(&pliant(
        &prefix,
        &[
            "replay",
            &at("a.mcap"),
            slide.to_str().unwrap(),
            "--out",
            &at("c.mcap"),
        ],
    ));
    let other = pliant(&prefix, &["diff", &at("a.mcap"), &at("c.mcap")]);
    assert_eq!(other.status.code(), Some(1), "different runs exit 1");
    let said = String::from_utf8_lossy(&other.stdout).into_owned();
    let first: Vec<&str> = said
        .lines()
        .skip(2)
        .take(2)
        .map(|l| l.split_whitespace().next().unwrap_or(""))
        .collect();
    assert_eq!(first, ["/detour/proposal", "/safety/mode"], "{said}");
    // The recorded sensor and targets are the same in both.
    assert!(
        !said.contains("/sensor/counts") && !said.contains("/targets/target"),
        "{said}"
    );
    for r in [run_name.clone(), format!("{run_name}-replay")] {
        std::fs::remove_dir_all(workspace_root().join("runs").join(r)).ok();
    }
}

#[test]
fn replay_and_diff_refuse_what_they_cannot_use_with_what_to_do() {
    let prefix = IpcPrefix::new();
    let not_mcap = pliant(&prefix, &["diff", "README.md", "pipeline.ron"]);
    assert_eq!(not_mcap.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&not_mcap.stderr).contains("README.md"));
    let dir = Dir(std::env::temp_dir().join(format!("pliant-replay-bad-{}", prefix.0)));
    std::fs::create_dir_all(&dir.0).unwrap();
    let rec = dir.0.join("r.mcap").display().to_string();
    let run_name = format!("test_replay_bad_{}", prefix.0);
    ok(&pliant(
        &prefix,
        &[
            "run",
            "--ticks",
            "50",
            "--var",
            &format!("run_name={run_name}"),
            "--record",
            &rec,
        ],
    ));
    let bad = pliant(&prefix, &["replay", &rec, "--replay", "sensor,nosuch"]);
    let said = String::from_utf8_lossy(&bad.stderr).into_owned();
    assert!(
        bad.status.code() == Some(1) && said.contains("`nosuch`") && said.contains("its stages:"),
        "{said}"
    );
    let fast = pliant(&prefix, &["replay", &rec, "--speed", "3"]);
    assert!(String::from_utf8_lossy(&fast.stderr).contains("write 0 (as fast as possible) or 1"));
    std::fs::remove_dir_all(workspace_root().join("runs").join(run_name)).ok();
}
