//! A stop always ends a run in bounded time, and no process outlives its supervisor: a stage
//! that never returns is ended by a second signal or by the grace period after the first;
//! group processes whose supervisor is SIGKILLed stop on their own.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use pliant_tests::processes::is_alive;
use pliant_tests::{IpcPrefix, kill, pliant_bin, shm_files, workspace_root};

/// A real-time pipeline file in a scratch folder: a probe source and, after it, `second`.
fn pipeline(prefix: &IpcPrefix, name: &str, second: &str, groups: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pliant-stop-{}-{name}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let text = format!(
        r#"Pipeline(
    name: "{name}_{}",
    clock: RealTime,
    rate_hz: 200.0,
    stages: [
        Stage(name: "source", plugin: "probe_source"),
        Stage(name: "second", plugin: {second}, inputs: {{"input": "source.sample"}}),
    ],
    groups: [{groups}],
)"#,
        std::process::id()
    );
    let file = dir.join("pipeline.ron");
    std::fs::write(&file, text).unwrap();
    file
}

/// The second stage: `fault_stage` hanging from tick 20 on, saying so in a journal beside
/// the pipeline file first.
fn hanging_stage(prefix: &IpcPrefix, name: &str) -> (String, PathBuf) {
    let journal = std::env::temp_dir()
        .join(format!("pliant-stop-{}-{name}", prefix.0))
        .join("journal.txt");
    (
        format!(
            r#""fault_stage", config: (fault: HangAtTick(20), journal: Some("{}"), name: "second")"#,
            journal.display()
        ),
        journal,
    )
}

/// Waits (up to 20 s, a loaded machine's start included) until the journal says the step hangs.
fn wait_for_the_hang(journal: &PathBuf) {
    let t0 = Instant::now();
    while !std::fs::read_to_string(journal).is_ok_and(|j| j.contains("hang second 20")) {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the stage never reached tick 20"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn start(prefix: &IpcPrefix, file: &PathBuf, grace_s: Option<&str>) -> Child {
    let mut c = Command::new(pliant_bin());
    c.args(["run", file.to_str().unwrap()])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    if let Some(g) = grace_s {
        c.env("PLIANT_STOP_GRACE_S", g);
    }
    c.spawn().unwrap()
}

/// Waits up to `limit` for the child to end; its exit code (or None if it still runs).
fn ended_within(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if let Some(status) = child.try_wait().unwrap() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// The pids whose parent is `parent`.
fn children_of(parent: i32) -> Vec<i32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // Fields after the command's closing parenthesis: state, ppid, …
        let rest: Vec<&str> = stat
            .rsplit(')')
            .next()
            .unwrap_or("")
            .split_whitespace()
            .collect();
        if rest.get(1).and_then(|p| p.parse::<i32>().ok()) == Some(parent) {
            out.push(pid);
        }
    }
    out
}

#[test]
fn a_stage_that_never_returns_is_ended_by_a_second_signal() {
    let prefix = IpcPrefix::new();
    let (second, journal) = hanging_stage(&prefix, "hang2");
    let file = pipeline(&prefix, "hang2", &second, "");
    let mut run = start(&prefix, &file, None);
    wait_for_the_hang(&journal);
    kill(run.id() as i32, libc_sigint());
    assert!(
        ended_within(&mut run, Duration::from_millis(500)).is_none(),
        "the stage still hangs"
    );
    kill(run.id() as i32, libc_sigint());
    let status =
        ended_within(&mut run, Duration::from_secs(5)).expect("a second Ctrl-C ends the run");
    assert_eq!(status.code(), Some(130));
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
}

#[test]
fn two_stop_signals_a_few_milliseconds_apart_are_one_stop_with_its_summary() {
    // As a wrapper that forwards the signal it got (and the terminal's own) delivers them.
    let prefix = IpcPrefix::new();
    let file = pipeline(&prefix, "twice", r#""probe_relay""#, "");
    let mut c = Command::new(pliant_bin());
    c.args(["run", file.to_str().unwrap()])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let run = c.spawn().unwrap();
    let t0 = Instant::now();
    while shm_files(&prefix.0).is_empty() && t0.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(500));
    kill(run.id() as i32, 15);
    std::thread::sleep(Duration::from_millis(3));
    kill(run.id() as i32, 15);
    let out = run.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        said.contains("stage") && said.contains("steps"),
        "no summary: {said}"
    );
    assert!(
        shm_files(&prefix.0).is_empty(),
        "{:?}",
        shm_files(&prefix.0)
    );
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
}

#[test]
fn a_stage_that_never_returns_is_ended_by_the_grace_period_after_one_signal() {
    let prefix = IpcPrefix::new();
    let (second, journal) = hanging_stage(&prefix, "hang1");
    let file = pipeline(&prefix, "hang1", &second, "");
    let mut run = start(&prefix, &file, Some("1.0"));
    wait_for_the_hang(&journal);
    let t0 = Instant::now();
    kill(run.id() as i32, libc_sigterm());
    let status =
        ended_within(&mut run, Duration::from_secs(10)).expect("the grace period ends the run");
    assert!(
        t0.elapsed() >= Duration::from_millis(900),
        "not before the grace period"
    );
    assert_eq!(status.code(), Some(130));
    let mut err = String::new();
    std::io::Read::read_to_string(run.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(
        err.contains("still running 1 s after the stop signal"),
        "{err}"
    );
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
}

#[test]
fn group_processes_stop_when_their_supervisor_is_killed() {
    let prefix = IpcPrefix::new();
    let groups = r#"Group(name: "a", stages: ["source"]), Group(name: "b", stages: ["second"])"#;
    let file = pipeline(&prefix, "orphans", r#""probe_relay""#, groups);
    let mut supervisor = start(&prefix, &file, None);
    let t0 = Instant::now();
    let children = loop {
        let c = children_of(supervisor.id() as i32);
        if c.len() == 2 {
            break c;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "the groups never started: {c:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_millis(500));
    kill(supervisor.id() as i32, 9);
    supervisor.wait().unwrap();
    let t0 = Instant::now();
    while children.iter().any(|&c| is_alive(c)) {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "group processes outlived their supervisor: {children:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // What the killed supervisor left in shared memory the next run reclaims.
    let next = Command::new(pliant_bin())
        .args(["run", file.to_str().unwrap(), "--ticks", "20", "--quiet"])
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .output()
        .unwrap();
    assert!(
        next.status.success(),
        "{}",
        String::from_utf8_lossy(&next.stderr)
    );
    assert_eq!(
        pliant_tests::ipc_leftovers(&prefix.0),
        Vec::<String>::new(),
        "the next run's end reclaims everything the killed run left"
    );
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
}

fn libc_sigint() -> i32 {
    2
}

fn libc_sigterm() -> i32 {
    15
}
