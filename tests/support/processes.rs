//! Running pipelines in processes of their own: a supervised `pliant run`, its group
//! processes, and reading their ports with `pliant echo` (tests/groups.rs,
//! tests/fault_matrix.rs).

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use crate::{IpcPrefix, echoed_mode, echoed_numbers, kill, pliant, pliant_bin, workspace_root};
use pliant_sdk::SafetyMode;

/// The default pipeline with process groups (and optionally another clock and restart policy).
pub fn grouped_pipeline(realtime: bool, sensing_restart: &str) -> String {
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

pub fn write(prefix: &IpcPrefix, name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("pliant-groups-{}", prefix.0));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// A running `pliant run` that is stopped (SIGTERM, then SIGKILL) even when a test fails.
pub struct Supervised {
    child: Option<Child>,
    /// Where its stdout and stderr go: files, not pipes — ten processes printing events
    /// into a pipe nobody reads until the end would block on a full pipe.
    out: std::path::PathBuf,
    err: std::path::PathBuf,
}

impl Supervised {
    /// Stops the run with SIGTERM and returns what it printed.
    pub fn finish(self) -> std::process::Output {
        self.finish_within(Duration::ZERO)
    }

    /// What it has printed to stderr so far.
    pub fn said(&self) -> String {
        String::from_utf8_lossy(&std::fs::read(&self.err).unwrap_or_default()).into_owned()
    }

    /// Lets the process end on its own within `limit` (a command with a `--duration`, whose
    /// start-up on a loaded machine takes what it takes); SIGTERMs it after that, and returns
    /// what it printed.
    pub fn finish_within(mut self, limit: Duration) -> std::process::Output {
        let mut child = self.child.take().expect("running");
        let end = Instant::now() + limit;
        while Instant::now() < end && child.try_wait().unwrap().is_none() {
            std::thread::sleep(Duration::from_millis(20));
        }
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

impl Supervised {
    /// SIGKILLs the supervisor itself (its groups are left to notice) and reaps it.
    pub fn kill_supervisor(&mut self) {
        if let Some(mut child) = self.child.take() {
            kill(child.id() as i32, 9);
            let _ = child.wait();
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

pub fn spawn(prefix: &IpcPrefix, args: &[&str]) -> Supervised {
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
pub fn group_pid(file: &std::path::Path, group: &str) -> Option<i32> {
    let want = format!("{}\0--group\0{group}\0", file.display());
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: i32 = e.file_name().to_str()?.parse().ok()?;
        let cmd = std::fs::read(e.path().join("cmdline")).ok()?;
        String::from_utf8_lossy(&cmd).contains(&want).then_some(pid)
    })
}

/// One value of a port, via `pliant echo`.
pub fn echo(prefix: &IpcPrefix, port: &str) -> String {
    let out = pliant(
        prefix,
        &[
            "echo",
            port,
            "-n",
            "1",
            "--every-ms",
            "0",
            "--timeout",
            "3",
            "--json",
        ],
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

pub fn joints(line: &str) -> Vec<f64> {
    echoed_numbers(line, "position")
}

pub fn wait_for(what: &str, limit: Duration, mut f: impl FnMut() -> bool) {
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

/// Starts the grouped thesis pipeline in real time and waits until the arm is in standby.
pub fn start_realtime(
    prefix: &IpcPrefix,
    restart: &str,
) -> (Supervised, std::path::PathBuf, String) {
    start_in_standby(prefix, "rt", &grouped_pipeline(true, restart))
}

/// Writes pipeline `text` as `NAME.ron`, runs it on the idle scenario (run name
/// `test_NAME_PREFIX`) and waits until the arm is in standby.
pub fn start_in_standby(
    prefix: &IpcPrefix,
    name: &str,
    text: &str,
) -> (Supervised, std::path::PathBuf, String) {
    start_in_standby_with(prefix, name, text, &[])
}

/// [`start_in_standby`] with more arguments of `pliant run` (`--watch`).
pub fn start_in_standby_with(
    prefix: &IpcPrefix,
    name: &str,
    text: &str,
    more: &[&str],
) -> (Supervised, std::path::PathBuf, String) {
    let file = write(prefix, &format!("{name}.ron"), text);
    let run_name = format!("test_{name}_{}", prefix.0);
    let var = format!("run_name={run_name}");
    let mut args = vec![
        "run",
        file.to_str().unwrap(),
        "--var",
        "scenario=tests/scenarios/idle.ron",
        "--var",
        &var,
    ];
    args.extend_from_slice(more);
    let child = spawn(prefix, &args);
    wait_for("standby", Duration::from_secs(20), || {
        echoed_mode(&echo(prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
    });
    (child, file, run_name)
}

pub fn stop(
    prefix: IpcPrefix,
    child: Supervised,
    file: &std::path::Path,
    run_name: &str,
) -> String {
    stop_keeping(prefix, child, file, run_name, "").0
}

/// [`stop`], and the text of file `name` of the run's folder as the run left it, and what
/// iceoryx2 still held under the prefix once the run had ended ([`crate::ipc_leftovers`]:
/// empty when the run and its simulators ended cleanly; processes the test started itself
/// may still hold theirs).
pub fn stop_keeping(
    prefix: IpcPrefix,
    child: Supervised,
    file: &std::path::Path,
    run_name: &str,
    name: &str,
) -> (String, Option<String>, Vec<String>) {
    let out = child.finish();
    let kept = (!name.is_empty())
        .then(|| {
            std::fs::read_to_string(workspace_root().join("runs").join(run_name).join(name)).ok()
        })
        .flatten();
    std::fs::remove_dir_all(workspace_root().join("runs").join(run_name)).ok();
    std::fs::remove_dir_all(file.parent().unwrap()).ok();
    let leftovers = crate::ipc_leftovers(&prefix.0);
    drop(prefix);
    (
        String::from_utf8_lossy(&out.stderr).into_owned(),
        kept,
        leftovers,
    )
}

/// Whether process `pid` runs (a zombie has ended: only its entry in the process table is left).
pub fn is_alive(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        !s.rsplit(')')
            .next()
            .unwrap_or("")
            .trim_start()
            .starts_with('Z')
    })
}

/// `pliant send target X Y Z` into the running pipeline: asserts the safety stage accepted it,
/// then waits until it reports the target reached.
pub fn reach_target(prefix: &IpcPrefix, target: [&str; 3], limit: Duration) {
    let send = || {
        // A target that arrives in a fault hold (a stale reading on a loaded machine) is
        // refused, as the safety rules say; a user sends it again once the hold has cleared,
        // and so does this (a few times).
        for attempt in 1.. {
            let sent = crate::pliant(prefix, &["send", "target", target[0], target[1], target[2]]);
            let said = String::from_utf8_lossy(&sent.stdout).into_owned();
            let err = String::from_utf8_lossy(&sent.stderr).into_owned();
            if sent.status.success() && said.contains("accepted by `safety`") {
                return;
            }
            assert!(
                attempt < 4 && err.contains("rejected by `safety`: in fault"),
                "{said}{err}"
            );
            eprintln!(
                "target refused in a fault hold (attempt {attempt}); sending it again: {err}"
            );
            wait_for("standby again", Duration::from_secs(10), || {
                crate::echoed_mode(&echo(prefix, "safety.mode")) == Some(SafetyMode::STANDBY)
            });
        }
    };
    send();
    // A fault on the way (a stale reading on a loaded machine) holds the arm and, once it
    // clears, leaves it in standby with the target dropped, as the safety rules say: a user
    // sends the target again, and so does this.
    let mut sends = 1;
    wait_for("the target", limit, || {
        let line = echo(prefix, "safety.mode");
        let event = crate::echoed_event(&line);
        if event == Some(pliant_sdk::SafetyEvent::FAULT_CLEARED)
            && crate::echoed_mode(&line) == Some(SafetyMode::STANDBY)
            && sends < 5
        {
            sends += 1;
            send();
        }
        event == Some(pliant_sdk::SafetyEvent::TARGET_REACHED)
    });
}
