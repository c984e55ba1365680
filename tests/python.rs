//! Python stages through the `python` plugin (lang/python: CPython embedded with PyO3, built by
//! `cargo build --workspace`): the thesis detour rule written in Python reproduces the Rust
//! rule's detour scenarios to the bit; a setting the class refuses is located in the pipeline
//! file; a missing module or class is named; an exception in `step` is reported with the
//! stage's name and the line of the user's code, and the arm holds.

use std::path::PathBuf;

use pliant_tests::pipelines::{
    in_main, pliant_with, temp_dir, thesis_with_detour, thesis_with_gain, thesis_with_sink,
};
use pliant_tests::{IpcPrefix, assert_success, python_package, target_dir, workspace_root};

/// The folder of the `python` plugin (next to `pliant`), asserted built.
fn plugins() -> PathBuf {
    let dir = target_dir();
    assert!(
        dir.join("libpython.so").exists(),
        "the python plugin is not built: `cargo build --workspace` builds it (lang/python; it needs a Python 3 with its shared library, which .ci/run installs)"
    );
    dir
}

fn run(
    file: &std::path::Path,
    scenario: &str,
    run_name: &str,
    more: &[&str],
) -> std::process::Output {
    let prefix = IpcPrefix::new();
    let var = format!("run_name={run_name}");
    let mut args = vec![
        "run",
        file.to_str().unwrap(),
        "--scenario",
        scenario,
        "--var",
        &var,
    ];
    args.extend_from_slice(more);
    pliant_with(&plugins(), &prefix, &args)
}

fn summary(run_name: &str) -> String {
    let dir = workspace_root().join("runs").join(run_name);
    let text = std::fs::read_to_string(dir.join("summary.txt")).unwrap_or_default();
    std::fs::remove_dir_all(dir).ok();
    text
}

const DETOUR: &str =
    r#"(module: "examples/python/detour_thesis.py", class: "DetourThesis", gain: 400.0)"#;

#[test]
fn the_python_detour_rule_reproduces_the_rust_rules_detour_scenarios_to_the_bit() {
    let dir = temp_dir("py-detour");
    let python = thesis_with_detour(&dir, "python", DETOUR);
    // Inside the loop's tick, said explicitly (a Python stage runs apart by default).
    in_main(&python, &["detour"]);
    for scenario in ["detour_1", "detour_2", "detour_3"] {
        let mut recordings = Vec::new();
        for (lang, file) in [
            ("rust", workspace_root().join("pipeline.ron")),
            ("python", python.clone()),
        ] {
            let run_name = format!("py_test_{scenario}_{lang}_{}", std::process::id());
            let mcap = dir.join(format!("{scenario}-{lang}.mcap"));
            let out = run(
                &file,
                scenario,
                &run_name,
                &["--record", mcap.to_str().unwrap(), "--quiet"],
            );
            assert_success(&out);
            let said = summary(&run_name);
            assert!(said.contains("detour"), "{lang} {scenario}: {said}");
            recordings.push(mcap);
        }
        let diff = pliant_with(
            &plugins(),
            &IpcPrefix::new(),
            &[
                "diff",
                recordings[0].to_str().unwrap(),
                recordings[1].to_str().unwrap(),
            ],
        );
        let said = String::from_utf8_lossy(&diff.stdout);
        assert!(
            diff.status.success() && said.contains("byte-identical"),
            "{scenario}: {said}{}",
            String::from_utf8_lossy(&diff.stderr)
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn what_a_python_stage_refuses_or_lacks_is_said_located_and_by_name() {
    let dir = temp_dir("py-refused");
    let prefix = IpcPrefix::new();
    let check = |config: &str| {
        let file = thesis_with_detour(&dir, "python", config);
        in_main(&file, &["detour"]);
        let out = pliant_with(&plugins(), &prefix, &["check", file.to_str().unwrap()]);
        assert!(!out.status.success());
        (file, String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (file, err) = check(
        "(module: \"examples/python/detour_thesis.py\", class: \"DetourThesis\",\n              mass_kg: -1.0)",
    );
    let text = std::fs::read_to_string(&file).unwrap();
    let line = text
        .lines()
        .position(|l| l.trim_start().starts_with("mass_kg: -1.0"))
        .unwrap()
        + 1;
    assert!(err.contains("`mass_kg` = -1.0 is out of range"), "{err}");
    assert!(
        err.contains(&format!("{}:{line}:15", file.display())),
        "located: {err}"
    );
    assert!(err.contains("stage `detour` (plugin python)"), "{err}");
    let (_, err) = check(r#"(module: "examples/python/nowhere.py", class: "DetourThesis")"#);
    assert!(
        err.contains("the stage module examples/python/nowhere.py cannot be read"),
        "{err}"
    );
    let (_, err) = check(r#"(module: "examples/python/detour_thesis.py", class: "Detour")"#);
    assert!(
        err.contains("has no class `Detour`; its stage classes: DetourThesis"),
        "{err}"
    );
    let (_, err) = check(r#"(class: "DetourThesis")"#);
    assert!(err.contains("the python stage needs `module`"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

const GAIN: &str = r#"from pliant import Stage
from pliant.messages import Wrench


class Gain(Stage):
    inputs = {"wrench": Wrench}
    outputs = {"wrench": Wrench}

    def __init__(self, config, context):
        self.gain = float(config.get("gain", 1.0))
        self.fail_at = int(config.get("fail_at", 0))

    def step(self, tick, inputs, outputs):
        w = inputs.fresh("wrench")
        if self.fail_at and tick.seq >= self.fail_at:
            raise RuntimeError(f"asked to fail at tick {tick.seq}")
        if w is not None:
            for k in range(3):
                w.force[k] *= self.gain
            outputs.wrench = w
"#;

#[test]
fn an_exception_in_a_python_step_names_the_stage_and_the_line_and_the_arm_holds() {
    let dir = temp_dir("py-raise");
    let module = dir.join("gain.py");
    std::fs::write(&module, GAIN).unwrap();
    let file = thesis_with_gain(
        &dir,
        "python",
        &format!(
            "(module: {:?}, class: \"Gain\", gain: 1.0, fail_at: 3000)",
            module.display().to_string()
        ),
    );
    in_main(&file, &["gain"]);
    let run_name = format!("py_raise_{}", std::process::id());
    let out = run(&file, "detour_1", &run_name, &[]);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        said.contains("tick 3000: stage `gain` (plugin python)"),
        "{said}"
    );
    assert!(
        said.contains(&format!("File \"{}\", line 16, in step", module.display())),
        "{said}"
    );
    assert!(
        said.contains("RuntimeError: asked to fail at tick 3000"),
        "{said}"
    );
    let held = summary(&run_name);
    assert!(held.contains("fault"), "{held}");
    assert!(!held.contains("target reached"), "{held}");
    // The same stage without the failure carries the wrench: the target is reached.
    let file = thesis_with_gain(
        &dir,
        "python",
        &format!(
            "(module: {:?}, class: \"Gain\", gain: 1.0)",
            module.display().to_string()
        ),
    );
    in_main(&file, &["gain"]);
    let run_name = format!("py_gain_{}", std::process::id());
    assert_success(&run(&file, "detour_1", &run_name, &["--quiet"]));
    assert!(summary(&run_name).contains("target reached"));
    std::fs::remove_dir_all(&dir).ok();
}

/// `python3 -m pytest -q DIR` with pytest (from PyPI), the `pliant` package and DIR on the path.
fn pytest(dir: &std::path::Path) -> String {
    let pytest = python_package("python-pytest", "pytest==8.3.4", "pytest");
    let path = [
        pytest,
        workspace_root().join("core/sdk/python"),
        dir.to_path_buf(),
    ]
    .iter()
    .map(|p| p.display().to_string())
    .collect::<Vec<_>>()
    .join(":");
    let out = std::process::Command::new("python3")
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider"])
        .arg(dir)
        .env("PYTHONPATH", path)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("python3 runs");
    let said = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    said
}

#[test]
fn the_python_template_passes_its_own_tests_with_plain_pytest() {
    let dir = temp_dir("py-template");
    for f in ["wrench_gain.py", "test_wrench_gain.py"] {
        std::fs::copy(
            workspace_root().join("examples/python").join(f),
            dir.join(f),
        )
        .unwrap();
    }
    assert!(pytest(&dir).contains("2 passed"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_stage_from_new_stage_lang_python_passes_its_test_and_runs_in_the_loop() {
    let dir = temp_dir("py-new");
    let prefix = IpcPrefix::new();
    let out = pliant_with(
        &plugins(),
        &prefix,
        &[
            "new",
            "stage",
            "my_filter",
            "--lang",
            "python",
            "--out",
            dir.to_str().unwrap(),
        ],
    );
    assert_success(&out);
    let root = dir.join("my_filter");
    assert!(pytest(&root).contains("2 passed"));
    let module = root.join("my_filter.py");
    let file = thesis_with_gain(
        &dir,
        "python",
        &format!(
            "(module: {:?}, class: \"MyFilter\", gain: 1.0)",
            module.display().to_string()
        ),
    );
    in_main(&file, &["gain"]);
    let run_name = format!("py_new_{}", std::process::id());
    assert_success(&run(&file, "detour_1", &run_name, &["--quiet"]));
    assert!(summary(&run_name).contains("target reached"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn an_edited_python_module_is_swapped_in_live() {
    use pliant_tests::processes::{echo, start_in_standby, stop, wait_for};
    let dir = temp_dir("py-swap");
    let module = dir.join("gain.py");
    std::fs::write(&module, GAIN).unwrap();
    let with_gain = thesis_with_gain(
        &dir,
        "python",
        &format!(
            "(module: {:?}, class: \"Gain\", gain: 1.0), swappable: true",
            module.display().to_string()
        ),
    );
    in_main(&with_gain, &["gain"]);
    let text = std::fs::read_to_string(&with_gain)
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let prefix = IpcPrefix::new();
    let (run, file, run_name) = start_in_standby(&prefix, "py_swap", &text);
    let force_x =
        |prefix: &IpcPrefix| pliant_tests::echoed_numbers(&echo(prefix, "gain.wrench"), "force")[0];
    assert_ne!(force_x(&prefix), 0.125);
    // The edit: the class now publishes 0.125 N along x (below the admittance's dead band).
    std::fs::write(
        &module,
        GAIN.replace(
            "            outputs.wrench = w",
            "            w.force[0] = 0.125\n            outputs.wrench = w",
        ),
    )
    .unwrap();
    let out = pliant_tests::pliant(&prefix, &["swap", "gain", "python"]);
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    wait_for(
        "the edited module's output",
        std::time::Duration::from_secs(10),
        || force_x(&prefix) == 0.125,
    );
    stop(prefix, run, &file, &run_name);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn under_watch_an_edited_python_module_is_swapped_in_in_its_own_process() {
    use pliant_tests::processes::{echo, start_in_standby_with, stop, wait_for};
    let dir = temp_dir("py-watch");
    let module = dir.join("gain.py");
    std::fs::write(&module, GAIN).unwrap();
    // Placed by default: the stage runs in a process group of its own.
    let with_gain = thesis_with_sink(
        &dir,
        "python",
        &format!(
            "(module: {:?}, class: \"Gain\", gain: 1.0), swappable: true",
            module.display().to_string()
        ),
    );
    let text = std::fs::read_to_string(&with_gain)
        .unwrap()
        .replace("clock: Simulated", "clock: RealTime");
    let prefix = IpcPrefix::new();
    let (run, file, run_name) = start_in_standby_with(&prefix, "py_watch", &text, &["--watch"]);
    let force_x =
        |prefix: &IpcPrefix| pliant_tests::echoed_numbers(&echo(prefix, "gain.wrench"), "force")[0];
    wait_for(
        "the stage's first output",
        std::time::Duration::from_secs(10),
        || pliant_tests::echoed_fresh(&echo(&prefix, "gain.wrench")),
    );
    assert_ne!(force_x(&prefix), 0.125);
    // The edit, and nothing else: no `pliant swap`, the pipeline file untouched.
    std::fs::write(
        &module,
        GAIN.replace(
            "            outputs.wrench = w",
            "            w.force[0] = 0.125\n            outputs.wrench = w",
        ),
    )
    .unwrap();
    wait_for(
        "the edited module's output",
        std::time::Duration::from_secs(10),
        || force_x(&prefix) == 0.125,
    );
    // An edit that does not import is said, and the running class goes on.
    std::fs::write(&module, "this is not python(\n").unwrap();
    wait_for(
        "the broken edit to be said",
        std::time::Duration::from_secs(10),
        || run.said().contains("cannot be created from it"),
    );
    assert_eq!(force_x(&prefix), 0.125);
    let said = stop(prefix, run, &file, &run_name);
    let name = module.display().to_string();
    assert!(
        said.contains(&format!(
            "{name}, named in stage `gain`'s config, changed: creating the stage again from it and swapping it in"
        )),
        "{said}"
    );
    assert!(
        said.contains(&format!(
            "{name}, named in stage `gain`'s config, changed, but the stage cannot be created from it; the old stage keeps running"
        )) && said.contains("SyntaxError"),
        "{said}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

const MONITOR: &str = r#"from pliant import Stage
from pliant.messages import ModeReport, Probe


class Monitor(Stage):
    inputs = {"mode": ModeReport}
    outputs = {"seen": Probe}

    def __init__(self, config, context):
        self.contacts = 0

    def step(self, tick, inputs, outputs):
        m = inputs.fresh("mode")
        if m is not None:
            self.contacts = m.collisions
            outputs.seen = Probe(value=(float(self.contacts),) * 6)
"#;

#[test]
fn a_python_stage_runs_in_a_process_of_its_own_unless_the_file_keeps_it_in_the_loops() {
    let dir = temp_dir("py-apart");
    let module = dir.join("monitor.py");
    std::fs::write(&module, MONITOR).unwrap();
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron")).unwrap();
    let text = text.replacen(
        "        Stage(name: \"detour\"",
        &format!(
            "        Stage(name: \"monitor\", plugin: \"python\", config: (module: {:?}, class: \"Monitor\"), inputs: {{\"mode\": \"safety.mode\"}}),\n        Stage(name: \"detour\"",
            module.display().to_string()
        ),
        1,
    );
    let file = dir.join("monitored.ron");
    std::fs::write(&file, &text).unwrap();
    // Apart: the loop's process and the monitor's, the run as the thesis's.
    let run_name = format!("py_apart_{}", std::process::id());
    let out = run(&file, "detour_1", &run_name, &[]);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{said}");
    assert!(
        said.contains("group `monitor` (monitor): running, pid"),
        "{said}"
    );
    assert!(summary(&run_name).contains("target reached"));
    // In the middle of the loop's tick it cannot be apart: said how to keep it in.
    let dir2 = temp_dir("py-apart-cycle");
    let gain = dir2.join("gain.py");
    std::fs::write(&gain, GAIN).unwrap();
    let cycle = thesis_with_gain(
        &dir2,
        "python",
        &format!(
            "(module: {:?}, class: \"Gain\")",
            gain.display().to_string()
        ),
    );
    let out = pliant_with(
        &plugins(),
        &IpcPrefix::new(),
        &["check", cycle.to_str().unwrap()],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("stage `gain` runs in a process of its own by default"),
        "{err}"
    );
    assert!(
        err.contains(r#"groups: [Group(name: "main", stages: ["gain"])]"#),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&dir2).ok();
}
