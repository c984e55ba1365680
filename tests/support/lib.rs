//! Helpers shared by the integration tests: where the build put `pliant` and the plugins,
//! and per-test iceoryx2 prefixes that clean up after themselves.

pub mod netft;
pub mod pipelines;
pub mod processes;
pub mod thesis;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};

/// The cargo target directory of this build (`target/debug` or `target/release`).
pub fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().expect("exe dir");
    if dir.file_name().is_some_and(|n| n == "deps") {
        dir.parent().expect("target dir").to_path_buf()
    } else {
        dir.to_path_buf()
    }
}

/// The `pliant` binary of this build. Build it first: `cargo build --workspace`.
pub fn pliant_bin() -> PathBuf {
    let p = target_dir().join("pliant");
    assert!(
        p.exists(),
        "{} is missing: run `cargo build --workspace` before `cargo test --workspace`",
        p.display()
    );
    p
}

/// The workspace root (the tests' working directory).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A unique iceoryx2 prefix for one test; removes its shared-memory files when dropped.
pub struct IpcPrefix(pub String);

impl IpcPrefix {
    /// Options for an in-process run under this prefix: no signal handlers (the test harness
    /// owns the process) and no event lines.
    pub fn run_options(&self) -> pliant_runtime::scheduler::RunOptions {
        let mut options = pliant_runtime::scheduler::RunOptions::new();
        options.prefix = self.0.clone();
        options.handle_signals = false;
        options.report_events = false;
        options
    }

    /// A fresh prefix, unique per process and call.
    pub fn new() -> IpcPrefix {
        static N: AtomicU32 = AtomicU32::new(0);
        IpcPrefix(format!(
            "pliant_test_{}_{}_",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ))
    }
}

impl Default for IpcPrefix {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for IpcPrefix {
    fn drop(&mut self) {
        pliant_runtime::transport::remove_files_with_prefix(&self.0);
    }
}

/// Files in /dev/shm whose names start with `prefix`.
pub fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// What iceoryx2 holds under `prefix` on this machine: its files in /dev/shm, and its files
/// and folders under /tmp/iceoryx2 (nodes, services). Empty once every process of the prefix
/// has ended cleanly.
pub fn ipc_leftovers(prefix: &str) -> Vec<String> {
    fn walk(dir: &Path, prefix: &str, found: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = e.path();
            if e.file_name().to_string_lossy().starts_with(prefix) {
                found.push(path.display().to_string());
            } else if path.is_dir() {
                walk(&path, prefix, found);
            }
        }
    }
    let mut found = Vec::new();
    walk(Path::new("/dev/shm"), prefix, &mut found);
    walk(Path::new("/tmp/iceoryx2"), prefix, &mut found);
    found
}

/// Runs `bin` with `args` from the workspace root under the test's iceoryx2 prefix and waits
/// for it; the caller checks the status (see [`assert_success`]).
pub fn run_in_root(bin: &Path, prefix: &IpcPrefix, args: &[&str]) -> Output {
    Command::new(bin)
        .args(args)
        .current_dir(workspace_root())
        .env("PLIANT_IPC_PREFIX", &prefix.0)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", bin.display()))
}

/// `pliant ARGS` from the workspace root under the test's prefix ([`run_in_root`]).
pub fn pliant(prefix: &IpcPrefix, args: &[&str]) -> Output {
    run_in_root(&pliant_bin(), prefix, args)
}

/// Panics with the command's stderr unless it exited successfully.
pub fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// One value `pliant echo --json` printed.
#[derive(Debug, Clone)]
pub struct Echoed {
    /// The tick of the frame it was read from.
    pub tick: u64,
    /// Ticks since it was written (0: fresh); `None`: never written.
    pub age_ticks: Option<u64>,
    /// The message, as the recorder encodes it (`null` for a type outside the catalog).
    pub value: serde_json::Value,
}

impl Echoed {
    /// Written this tick.
    pub fn is_fresh(&self) -> bool {
        self.age_ticks == Some(0)
    }

    /// Written before this tick (or never).
    pub fn is_stale(&self) -> bool {
        self.age_ticks != Some(0)
    }

    /// The numbers of array field `path` (`position`, `wrench.force`).
    pub fn numbers(&self, path: &str) -> Vec<f64> {
        let field = path
            .split('.')
            .try_fold(&self.value, |v, k| v.get(k))
            .unwrap_or_else(|| panic!("no `{path}` in {}", self.value));
        match field {
            serde_json::Value::Array(a) => {
                a.iter().map(|n| n.as_f64().unwrap_or(f64::NAN)).collect()
            }
            n => vec![n.as_f64().unwrap_or(f64::NAN)],
        }
    }

    /// The message header's tick (`header.seq`).
    pub fn seq(&self) -> u64 {
        self.value["header"]["seq"].as_u64().expect("a header")
    }

    /// A code field (`mode`, `event`) as its number.
    fn code(&self, field: &str) -> Option<u32> {
        self.value.get(field)?.as_u64().map(|c| c as u32)
    }
}

/// Every value in `pliant echo --json` output, in order (lines that are not a value, such as
/// a partial last line of a killed echo, are left out).
pub fn echoed_values(echo_output: &str) -> Vec<Echoed> {
    echo_output
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|mut v| {
            Some(Echoed {
                tick: v.get("tick")?.as_u64()?,
                age_ticks: v.get("age_ticks")?.as_u64(),
                value: v
                    .get_mut("value")
                    .map(serde_json::Value::take)
                    .unwrap_or_default(),
            })
        })
        .collect()
}

/// The last value in `pliant echo --json` output.
pub fn echoed(echo_output: &str) -> Option<Echoed> {
    echoed_values(echo_output).pop()
}

/// The safety mode in `pliant echo --json safety.mode` output (the last value printed).
pub fn echoed_mode(echo_output: &str) -> Option<pliant_sdk::SafetyMode> {
    echoed(echo_output)?
        .code("mode")
        .map(pliant_sdk::SafetyMode)
}

/// The last safety event in `pliant echo --json safety.mode` output.
pub fn echoed_event(echo_output: &str) -> Option<pliant_sdk::SafetyEvent> {
    echoed(echo_output)?
        .code("event")
        .map(pliant_sdk::SafetyEvent)
}

/// Sends signal `sig` to process `pid` (a process the test started).
pub fn kill(pid: i32, sig: i32) {
    unsafe extern "C" {
        fn kill(pid: i32, sig: i32) -> i32;
    }
    // SAFETY: signalling a process; no memory is involved.
    unsafe { kill(pid, sig) };
}

/// The numbers of array field `field` (`position`) in the last value that `pliant echo --json`
/// printed.
pub fn echoed_numbers(echo_output: &str, field: &str) -> Vec<f64> {
    echoed(echo_output)
        .unwrap_or_else(|| panic!("no value in {echo_output:?}"))
        .numbers(field)
}

/// The header's tick (`header.seq`) of the last value that `pliant echo --json` printed.
pub fn echoed_seq(echo_output: &str) -> u64 {
    echoed(echo_output).expect("a value").seq()
}

/// Whether the last value `pliant echo --json` printed was written in its tick.
pub fn echoed_fresh(echo_output: &str) -> bool {
    echoed(echo_output).is_some_and(|e| e.is_fresh())
}

/// The golden pipeline files (`tests/golden/config/*.ron`), sorted: the broken configs whose
/// errors are pinned, also the seeds of the config fuzzer.
pub fn golden_config_files() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(workspace_root().join("tests/golden/config"))
        .expect("tests/golden/config")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "ron"))
        .collect();
    files.sort();
    files
}

/// An independent implementation from PyPI for a test (the MCAP project's reader, python-can,
/// NetFT, `canopen`): `packages` (pinned requirements, separated by spaces) installed into
/// `target/<folder>` unless Python already imports `module` there.
pub fn python_package(folder: &str, packages: &str, module: &str) -> std::path::PathBuf {
    static ONCE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _once = ONCE.lock().unwrap_or_else(|p| p.into_inner());
    let dir = target_dir().join(folder);
    let has = |path: &std::path::Path| {
        std::process::Command::new("python3")
            .args(["-c", &format!("import {module}")])
            .env("PYTHONPATH", path)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !has(&dir) {
        let out = std::process::Command::new("python3")
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "--target",
            ])
            .arg(&dir)
            .args(packages.split_whitespace())
            .output()
            .expect("python3 with pip");
        assert!(
            out.status.success() && has(&dir),
            "cannot install {packages}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    dir
}
