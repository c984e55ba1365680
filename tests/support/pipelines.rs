//! Thesis pipelines with one stage replaced or added, for tests of stages in other languages
//! (C++, Python) and the runs they are compared by.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::{IpcPrefix, pliant_bin, workspace_root};

/// `pliant ARGS` from the workspace root with `plugins` searched first.
pub fn pliant_with(plugins: &Path, prefix: &IpcPrefix, args: &[&str]) -> std::process::Output {
    Command::new(pliant_bin())
        .args(args)
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .env("PLIANT_PLUGIN_DIR", plugins)
        .output()
        .expect("pliant runs")
}

/// The thesis pipeline with its detour stage's plugin and config replaced, in a file of its
/// own (the scenario and robot paths stay relative to the workspace root).
pub fn thesis_with_detour(dir: &Path, plugin: &str, config: &str) -> PathBuf {
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron")).unwrap();
    let from = r#"plugin: "detour_thesis", config: (gain: 400.0)"#;
    assert!(text.contains(from), "pipeline.ron's detour stage changed");
    let file = dir.join(format!("{plugin}.ron"));
    std::fs::write(
        &file,
        text.replace(from, &format!("plugin: \"{plugin}\", config: {config}")),
    )
    .unwrap();
    file
}

/// The thesis pipeline with stage `gain` (plugin `plugin`) between the frame rotation and
/// every stage that reads the base wrench.
pub fn thesis_with_gain(dir: &Path, plugin: &str, config: &str) -> PathBuf {
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron")).unwrap();
    assert!(
        text.matches("\"frame.wrench\"").count() >= 2,
        "pipeline.ron's wiring changed"
    );
    let text = text.replace("\"frame.wrench\"", "\"gain.wrench\"").replacen(
        "        Stage(name: \"detour\"",
        &format!("        Stage(name: \"gain\", plugin: \"{plugin}\", config: {config}, inputs: {{\"wrench\": \"frame.wrench\"}}),\n        Stage(name: \"detour\""),
        1,
    );
    let file = dir.join(format!("{plugin}-gain.ron"));
    std::fs::write(&file, &text).unwrap();
    file
}

/// The thesis pipeline with stage `gain` (plugin `plugin`) reading the base wrench, its output
/// read by no stage: a stage that the plan may run in a process of its own.
pub fn thesis_with_sink(dir: &Path, plugin: &str, config: &str) -> PathBuf {
    let text = std::fs::read_to_string(workspace_root().join("pipeline.ron")).unwrap();
    let text = text.replacen(
        "        Stage(name: \"detour\"",
        &format!("        Stage(name: \"gain\", plugin: \"{plugin}\", config: {config}, inputs: {{\"wrench\": \"frame.wrench\"}}),\n        Stage(name: \"detour\""),
        1,
    );
    let file = dir.join(format!("{plugin}-sink.ron"));
    std::fs::write(&file, &text).unwrap();
    file
}

/// A fresh folder for test `what`.
pub fn temp_dir(what: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pliant-stages-{what}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Rewrites pipeline `file` so that `stages` run in the loop's process, said explicitly
/// (`groups: [Group(name: "main", stages: [...])]`): what a stage that may stall (Python)
/// needs to sit inside the loop's tick.
pub fn in_main(file: &Path, stages: &[&str]) {
    let text = std::fs::read_to_string(file).unwrap();
    let list = stages
        .iter()
        .map(|s| format!("{s:?}"))
        .collect::<Vec<_>>()
        .join(", ");
    assert!(
        text.contains("\n    stages: ["),
        "the pipeline's layout changed"
    );
    let text = text.replacen(
        "\n    stages: [",
        &format!("\n    groups: [Group(name: \"main\", stages: [{list}])],\n    stages: ["),
        1,
    );
    std::fs::write(file, text).unwrap();
}
