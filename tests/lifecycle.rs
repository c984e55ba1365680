//! The stage lifecycle: `start` in wiring order before the first tick, `stop` in reverse
//! order after the last — also after a failed start, a panic, or a signal.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pliant_runtime::scheduler::{self, RunError};
use pliant_tests::{IpcPrefix, kill, pliant_bin, workspace_root};

/// A scratch folder with a pipeline of three journaling `fault_stage`s in a chain; `faults`
/// gives each one's fault.
struct Chain {
    dir: PathBuf,
    file: PathBuf,
    journal: PathBuf,
}

impl Chain {
    fn new(prefix: &IpcPrefix, clock: &str, faults: [&str; 3]) -> Chain {
        let dir = std::env::temp_dir().join(format!("pliant-life-{}", prefix.0));
        std::fs::create_dir_all(&dir).unwrap();
        let journal = dir.join("journal.txt");
        let j = journal.display();
        let stage = |name: &str, fault: &str, input: &str| {
            format!(
                r#"Stage(name: "{name}", plugin: "fault_stage", config: (fault: {fault}, journal: Some("{j}"), name: "{name}"), inputs: {{"input": "{input}"}}),"#
            )
        };
        let text = format!(
            r#"Pipeline(
    name: "life_{}",
    clock: {clock},
    rate_hz: 200.0,
    stages: [
        Stage(name: "source", plugin: "probe_source"),
        {}
        {}
        {}
    ],
)"#,
            std::process::id(),
            stage("first", faults[0], "source.sample"),
            stage("second", faults[1], "first.output"),
            stage("third", faults[2], "second.output"),
        );
        let file = dir.join("pipeline.ron");
        std::fs::write(&file, text).unwrap();
        Chain { dir, file, journal }
    }

    /// The journal's lines: `start NAME SEQ` / `stop NAME SEQ`.
    fn journal(&self) -> Vec<String> {
        std::fs::read_to_string(&self.journal)
            .unwrap_or_default()
            .lines()
            .map(str::to_string)
            .collect()
    }

    fn run(&self, prefix: &IpcPrefix, ticks: u64) -> Result<scheduler::Summary, RunError> {
        let (plan, stages) =
            pliant_runtime::check(self.file.to_str().unwrap()).unwrap_or_else(|d| panic!("{d}"));
        let mut options = prefix.run_options();
        options.max_ticks = Some(ticks);
        scheduler::run(&plan, stages, options)
    }
}

impl Drop for Chain {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

fn names(lines: &[String]) -> Vec<String> {
    lines
        .iter()
        .map(|l| l.rsplit_once(' ').map_or(l.clone(), |(a, _)| a.to_string()))
        .collect()
}

#[test]
fn stages_start_in_wiring_order_and_stop_in_reverse_after_the_last_tick() {
    let prefix = IpcPrefix::new();
    let chain = Chain::new(&prefix, "Simulated", ["None", "None", "None"]);
    let summary = chain.run(&prefix, 25).unwrap();
    assert_eq!(summary.ticks, 25);
    assert_eq!(
        chain.journal(),
        [
            "start first 0",
            "start second 0",
            "start third 0",
            "stop third 25",
            "stop second 25",
            "stop first 25"
        ],
        "start sees the tick to come (0), stop the last tick that ran"
    );
    // `pliant check` creates stages but never starts them.
    let check = Command::new(pliant_bin())
        .args(["check", chain.file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(check.status.success());
    assert_eq!(
        chain.journal().len(),
        6,
        "check must not start or stop stages"
    );
}

#[test]
fn a_failed_start_stops_the_stages_already_started_and_names_the_stage() {
    let prefix = IpcPrefix::new();
    let chain = Chain::new(&prefix, "Simulated", ["None", "FailStart", "None"]);
    let err = chain.run(&prefix, 10).unwrap_err();
    match &err {
        RunError::StartFailed { stage, stopped, .. } => {
            assert_eq!(stage, "second");
            assert_eq!(stopped, &["first", "source"], "in reverse order");
        }
        other => panic!("expected StartFailed, got {other:?}"),
    }
    let err = err.to_string();
    assert!(
        err.contains("stage `second` (plugin fault_stage) failed to start: told to fail in start"),
        "{err}"
    );
    assert!(err.contains("stopped again: first, source"), "{err}");
    assert_eq!(
        names(&chain.journal()),
        ["start first", "stop first"],
        "the stage after the failed one is never started; the one before is stopped"
    );
}

#[test]
fn a_panic_in_start_or_stop_is_caught_and_reported_by_name() {
    let prefix = IpcPrefix::new();
    let chain = Chain::new(&prefix, "Simulated", ["None", "PanicInStart", "None"]);
    let err = chain.run(&prefix, 10).unwrap_err().to_string();
    assert!(
        err.contains("stage `second` (plugin fault_stage) panicked at")
            && err.contains("told to panic in start")
            && err.contains("in start"),
        "{err}"
    );
    assert_eq!(names(&chain.journal()), ["start first", "stop first"]);
    drop(chain);

    let prefix = IpcPrefix::new();
    let chain = Chain::new(&prefix, "Simulated", ["None", "PanicInStop", "FailStop"]);
    let summary = chain.run(&prefix, 5).unwrap();
    assert!(
        summary.events.iter().any(|e| e
            .contains("stage `second` (plugin fault_stage) panicked at")
            && e.contains("in stop")),
        "{:?}",
        summary.events
    );
    assert!(
        summary.events.iter().any(|e| e
            .contains("stage `third` (plugin fault_stage) failed to stop: told to fail in stop")),
        "{:?}",
        summary.events
    );
    assert_eq!(
        names(&chain.journal()),
        [
            "start first",
            "start second",
            "start third",
            "stop third",
            "stop second",
            "stop first"
        ],
        "a failing stop does not keep the others from stopping"
    );
}

fn wait_until(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn spawn_run(prefix: &IpcPrefix, file: &Path) -> std::process::Child {
    Command::new(pliant_bin())
        .args(["run", file.to_str().unwrap(), "--quiet"])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn sigint_and_sigterm_stop_every_started_stage_of_a_real_time_run() {
    for sig in [2, 15] {
        let prefix = IpcPrefix::new();
        let chain = Chain::new(&prefix, "RealTime", ["None", "None", "None"]);
        let child = spawn_run(&prefix, &chain.file);
        wait_until("the stages to start", Duration::from_secs(20), || {
            chain.journal().len() >= 3
        });
        std::thread::sleep(Duration::from_millis(100));
        kill(child.id() as i32, sig);
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(
            names(&chain.journal()),
            [
                "start first",
                "start second",
                "start third",
                "stop third",
                "stop second",
                "stop first"
            ],
            "signal {sig}"
        );
    }
}

#[test]
fn pliant_run_exits_non_zero_naming_the_stage_whose_start_failed() {
    let prefix = IpcPrefix::new();
    let chain = Chain::new(&prefix, "Simulated", ["None", "None", "FailStart"]);
    let out = spawn_run(&prefix, &chain.file).wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("stage `third` (plugin fault_stage) failed to start"),
        "{stderr}"
    );
    assert_eq!(
        names(&chain.journal()),
        ["start first", "start second", "stop second", "stop first"]
    );
}

#[test]
fn a_group_process_that_ends_stops_its_stages() {
    let prefix = IpcPrefix::new();
    let chain = Chain::new(&prefix, "Simulated", ["None", "None", "None"]);
    // Put `third` in a process of its own.
    let text = std::fs::read_to_string(&chain.file).unwrap().replace(
        "    ],\n)",
        "    ],\n    groups: [Group(name: \"tail\", stages: [\"third\"])],\n    duration_s: Some(0.1),\n)",
    );
    std::fs::write(&chain.file, text).unwrap();
    let out = spawn_run(&prefix, &chain.file).wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The two processes write one journal in whatever interleaving; within each process
    // the order is the rule: started in wiring order, stopped in reverse.
    let journal = names(&chain.journal());
    let of = |stages: &[&str]| -> Vec<String> {
        journal
            .iter()
            .filter(|l| stages.iter().any(|s| l.ends_with(&format!(" {s}"))))
            .cloned()
            .collect()
    };
    assert_eq!(
        of(&["first", "second"]),
        ["start first", "start second", "stop second", "stop first"],
        "main: {journal:?}"
    );
    assert_eq!(
        of(&["third"]),
        ["start third", "stop third"],
        "tail: {journal:?}"
    );
    assert_eq!(journal.len(), 6, "{journal:?}");
}
