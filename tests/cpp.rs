//! C++ stages, built with the ordinary tools (make and a C++17 compiler) from the generated
//! header and pliant.hpp, loaded by the runtime like any plugin: the template passes its own
//! tests, the C++ port of the thesis's detour rule reproduces the Rust rule's detour scenarios
//! to the bit, a setting the C++ class refuses is located in pipeline.ron, and an exception in
//! `step` is reported by the stage's name while the arm holds.
//!
//! Needs `make` and `c++` (installed by .ci/run); without them each test says so and passes.

use std::path::PathBuf;
use std::process::Command;

use pliant_tests::pipelines::{pliant_with, temp_dir, thesis_with_detour, thesis_with_gain};
use pliant_tests::{IpcPrefix, assert_success, target_dir, workspace_root};

/// Builds example `name` (examples/cpp/NAME) into target/cpp/NAME with `make` and returns that
/// folder; `None` (said) when this machine has no make or C++ compiler.
fn build_example(name: &str, target: &str) -> Option<PathBuf> {
    // One make at a time: tests running in parallel build the same examples.
    static MAKE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one = MAKE.lock().unwrap_or_else(|p| p.into_inner());
    for tool in ["make", "c++"] {
        if Command::new(tool).arg("--version").output().is_err() {
            eprintln!("skipped: no `{tool}` on this machine (.ci/run installs it)");
            return None;
        }
    }
    let out = target_dir().join("cpp").join(name);
    let made = Command::new("make")
        .arg("-s")
        .arg(format!("OUT={}", out.display()))
        .arg(target)
        .current_dir(workspace_root().join("examples/cpp").join(name))
        .output()
        .expect("make runs");
    assert!(
        made.status.success(),
        "make {target} in examples/cpp/{name}: {}{}",
        String::from_utf8_lossy(&made.stdout),
        String::from_utf8_lossy(&made.stderr)
    );
    Some(out)
}

#[test]
fn the_cpp_template_passes_its_own_tests() {
    let Some(out) = build_example("wrench_gain", "test") else {
        return;
    };
    assert!(out.join("test_wrench_gain").exists());
}

#[test]
fn the_cpp_detour_rule_reproduces_the_rust_rules_detour_scenarios_to_the_bit() {
    let Some(plugins) = build_example("detour_thesis", "all") else {
        return;
    };
    let dir = temp_dir("detour");
    let cpp = thesis_with_detour(&dir, "detour_thesis_cpp", "(gain: 400.0)");
    let prefix = IpcPrefix::new();
    for scenario in ["detour_1", "detour_2", "detour_3"] {
        let mut recordings = Vec::new();
        for (lang, file) in [
            ("rust", workspace_root().join("pipeline.ron")),
            ("cpp", cpp.clone()),
        ] {
            let run_name = format!("cpp_test_{scenario}_{lang}_{}", std::process::id());
            let mcap = dir.join(format!("{scenario}-{lang}.mcap"));
            let out = pliant_with(
                &plugins,
                &prefix,
                &[
                    "run",
                    file.to_str().unwrap(),
                    "--scenario",
                    scenario,
                    "--var",
                    &format!("run_name={run_name}"),
                    "--record",
                    mcap.to_str().unwrap(),
                    "--quiet",
                ],
            );
            assert_success(&out);
            let summary = std::fs::read_to_string(
                workspace_root()
                    .join("runs")
                    .join(&run_name)
                    .join("summary.txt"),
            )
            .unwrap();
            // The scenario detours: the rule is exercised, not idle.
            assert!(summary.contains("detour"), "{lang} {scenario}: {summary}");
            std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
            recordings.push(mcap);
        }
        let diff = pliant_with(
            &plugins,
            &prefix,
            &[
                "diff",
                recordings[0].to_str().unwrap(),
                recordings[1].to_str().unwrap(),
            ],
        );
        let said = String::from_utf8_lossy(&diff.stdout);
        assert!(
            diff.status.success() && said.contains("identical") && said.contains("byte-identical"),
            "{scenario}: {said}{}",
            String::from_utf8_lossy(&diff.stderr)
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_setting_the_cpp_stage_refuses_is_located_in_the_pipeline_file() {
    let Some(plugins) = build_example("detour_thesis", "all") else {
        return;
    };
    let dir = temp_dir("refused");
    let prefix = IpcPrefix::new();
    for (config, said) in [
        (
            "(gain: 400.0,\n              mass_kg: -1.0)",
            "`mass_kg` = -1.000000 is out of range",
        ),
        (
            "(gian: 400.0)",
            "unknown field `gian`; this stage takes: mass_kg",
        ),
    ] {
        let file = thesis_with_detour(&dir, "detour_thesis_cpp", config);
        let text = std::fs::read_to_string(&file).unwrap();
        let key = if config.contains("gian") {
            "gian"
        } else {
            "mass_kg"
        };
        let written = format!("{key}: ");
        let line = text
            .lines()
            .position(|l| {
                l.contains(&written) && l.contains("400.0") || l.trim_start().starts_with(&written)
            })
            .unwrap()
            + 1;
        let column = text.lines().nth(line - 1).unwrap().find(&written).unwrap() + 1;
        let out = pliant_with(&plugins, &prefix, &["check", file.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{err}");
        assert!(err.contains(said), "{err}");
        assert!(
            err.contains(&format!("{}:{line}:{column}", file.display())),
            "not located at {line}:{column}: {err}"
        );
        assert!(err.contains("detour"), "names the stage: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_exception_in_a_cpp_step_is_reported_by_name_and_the_arm_holds() {
    let Some(plugins) = build_example("wrench_gain", "all") else {
        return;
    };
    // The C++ gain between the frame rotation and everything that reads the base wrench; it
    // throws at tick 3000, in the middle of the approach to the target.
    let dir = temp_dir("throw");
    let file = thesis_with_gain(&dir, "wrench_gain_cpp", "(gain: 1.0, throw_at_tick: 3000)");
    let run_name = format!("cpp_throw_{}", std::process::id());
    let prefix = IpcPrefix::new();
    let out = pliant_with(
        &plugins,
        &prefix,
        &[
            "run",
            file.to_str().unwrap(),
            "--scenario",
            "detour_1",
            "--var",
            &format!("run_name={run_name}"),
        ],
    );
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        said.contains(
            "stage `gain` (plugin wrench_gain_cpp) threw: asked to throw at tick 3000; it is not stepped again"
        ),
        "{said}"
    );
    let summary = std::fs::read_to_string(
        workspace_root()
            .join("runs")
            .join(&run_name)
            .join("summary.txt"),
    )
    .unwrap();
    // The wrench stopped at tick 3000 (3 s at 1 kHz): the safety stage holds, the target is
    // not reached.
    assert!(summary.contains("fault"), "{summary}");
    assert!(!summary.contains("target reached"), "{summary}");
    std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_stage_from_new_stage_lang_cpp_builds_with_make_loads_and_runs() {
    let Some(_) = build_example("wrench_gain", "all") else {
        return;
    };
    let dir = temp_dir("new");
    let prefix = IpcPrefix::new();
    let out = pliant_with(
        &dir,
        &prefix,
        &[
            "new",
            "stage",
            "my_filter",
            "--lang",
            "cpp",
            "--out",
            dir.to_str().unwrap(),
        ],
    );
    assert_success(&out);
    let root = dir.join("my_filter");
    for target in ["test", "all"] {
        let made = Command::new("make")
            .args(["-s", target])
            .current_dir(&root)
            .output()
            .unwrap();
        assert!(
            made.status.success(),
            "make {target}: {}{}",
            String::from_utf8_lossy(&made.stdout),
            String::from_utf8_lossy(&made.stderr)
        );
        if target == "test" {
            assert!(String::from_utf8_lossy(&made.stdout).contains("my_filter: 4 tests passed"));
        }
    }
    let file = thesis_with_gain(&dir, "my_filter", "(gain: 1.0)");
    let run_name = format!("cpp_new_{}", std::process::id());
    let out = pliant_with(
        &root.join("build"),
        &prefix,
        &[
            "run",
            file.to_str().unwrap(),
            "--scenario",
            "detour_1",
            "--var",
            &format!("run_name={run_name}"),
            "--quiet",
        ],
    );
    assert_success(&out);
    let summary = std::fs::read_to_string(
        workspace_root()
            .join("runs")
            .join(&run_name)
            .join("summary.txt"),
    )
    .unwrap();
    assert!(summary.contains("target reached"), "{summary}");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("gain") && said.contains("my_filter"),
        "{said}"
    );
    std::fs::remove_dir_all(workspace_root().join("runs").join(&run_name)).ok();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_cpp_stage_is_swapped_in_live_like_a_rust_one() {
    let Some(plugins) = build_example("detour_thesis", "all") else {
        return;
    };
    let prefix = IpcPrefix::new();
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron"))
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let (run, file, run_name) =
        pliant_tests::processes::start_in_standby(&prefix, "cpp_swap", &text);
    let library = plugins.join("libdetour_thesis_cpp.so");
    let out = pliant_tests::pliant(&prefix, &["swap", "detour", library.to_str().unwrap()]);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{said}");
    assert!(said.contains("detour_thesis_cpp"), "{said}");
    // And back to the Rust rule.
    let back = pliant_tests::pliant(&prefix, &["swap", "detour", "detour_thesis"]);
    assert!(
        back.status.success(),
        "{}",
        String::from_utf8_lossy(&back.stderr)
    );
    let log = pliant_tests::processes::stop(prefix, run, &file, &run_name);
    assert!(
        log.contains("detour_thesis_cpp"),
        "the summary keeps the C++ rule's row: {log}"
    );
}
