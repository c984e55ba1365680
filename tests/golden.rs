//! Golden tests: every class of broken pipeline file, next to the exact message
//! `pliant check` prints for it. Regenerate with `PLIANT_BLESS=1 cargo test --test golden`
//! and review the diff.

use std::process::Command;

use pliant_tests::{pliant_bin, target_dir, workspace_root};

#[test]
fn broken_configs_give_located_actionable_errors() {
    let root = workspace_root();
    let bless = std::env::var_os("PLIANT_BLESS").is_some();
    let cases = pliant_tests::golden_config_files();
    assert!(
        cases.len() >= 15,
        "expected the whole set of broken configs, found {}",
        cases.len()
    );
    let mut failures = Vec::new();
    for case in &cases {
        let rel = case
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let out = Command::new(pliant_bin())
            .args(["check", &rel])
            .current_dir(&root)
            .env_remove("PLIANT_PLUGIN_DIR")
            .output()
            .unwrap();
        assert!(
            !out.status.success(),
            "{rel}: `pliant check` accepted a broken config"
        );
        assert!(
            out.status.code() == Some(1),
            "{rel}: `pliant check` did not exit cleanly with 1 (panic?): {:?}",
            out.status
        );
        let text = String::from_utf8_lossy(&out.stderr)
            .replace(&target_dir().display().to_string(), "$TARGET_DIR");
        let expected_path = case.with_extension("expected");
        if bless {
            std::fs::write(&expected_path, &text).unwrap();
            continue;
        }
        let expected = std::fs::read_to_string(&expected_path).unwrap_or_default();
        if expected != text {
            failures.push(format!("--- {rel}\nexpected:\n{expected}\nactual:\n{text}"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} golden mismatches (PLIANT_BLESS=1 to regenerate):\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn the_default_pipeline_checks_clean() {
    let out = Command::new(pliant_bin())
        .args(["check", "pipeline.ron"])
        .current_dir(workspace_root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("ok: pipeline"));
}

#[test]
fn every_shipped_pipeline_checks_clean() {
    // The benchmark and test pipelines must stay valid as the stages change.
    let root = workspace_root();
    let mut files: Vec<_> = ["bench", "tests/pipelines"]
        .iter()
        .flat_map(|d| {
            std::fs::read_dir(root.join(d))
                .unwrap()
                .flatten()
                .map(|e| e.path())
        })
        .filter(|p| p.extension().is_some_and(|e| e == "ron"))
        .collect();
    files.sort();
    assert!(files.len() >= 6, "{files:?}");
    for f in files {
        let rel = f
            .strip_prefix(&root)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let out = Command::new(pliant_bin())
            .args(["check", &rel])
            .current_dir(&root)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{rel}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
