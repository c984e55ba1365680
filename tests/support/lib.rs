//! Helpers shared by the integration tests: where the build put `pliant` and the plugins,
//! and per-test iceoryx2 prefixes that clean up after themselves.

use std::path::PathBuf;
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
