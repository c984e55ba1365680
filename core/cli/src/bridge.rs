//! The zenoh bridge as a child process (`pliant-bridge`, net/bridge): beside a run whose file
//! has a `bridge` (the robot's side), beside a remote group (`pliant run FILE --group NAME`),
//! and behind a tool's `--remote` (a mirror of the robot's pipeline under a prefix of the
//! tool's own, so `echo`, `send`, `record` and `top` work unchanged). The bridge is never in
//! the loop's process, and this module only starts, waits for and stops it.

use std::io::BufRead as _;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `--remote` for the tools: the robot's bridge endpoint, and where this machine's TLS
/// certificates are.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RemoteArgs {
    /// Reach a pipeline on another machine through its zenoh bridge: `tcp/127.0.0.1:7447`
    /// (loopback, this user only) or `tls/HOST:PORT` (with `--tls-from`).
    #[arg(long, value_name = "ENDPOINT", global = true)]
    pub remote: Option<String>,
    /// A pipeline file whose `bridge.tls` names this machine's certificate, key and CA (for a
    /// `tls/…` endpoint).
    #[arg(long, value_name = "FILE", global = true)]
    pub tls_from: Option<String>,
}

/// A running `pliant-bridge`; stopped (SIGTERM, then SIGKILL after 3 s) when dropped.
pub struct Bridge {
    child: Child,
    /// A mirror's own iceoryx2 prefix, removed after it stops.
    prefix: Option<String>,
}

fn program() -> Result<std::path::PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find the pliant binary: {e}"))?;
    let path = exe.with_file_name("pliant-bridge");
    if path.is_file() {
        Ok(path)
    } else {
        Err(format!(
            "{} is not built: the zenoh bridge is a crate of its own so the loop's build never compiles zenoh; build it with `cargo build --release -p pliant-bridge` (or `cargo build --workspace`)",
            path.display()
        ))
    }
}

impl Bridge {
    /// The robot's side of `file`, when it has a `bridge`.
    pub fn for_run(
        file: &str,
        plan: &pliant_runtime::graph::Plan,
    ) -> Result<Option<Bridge>, String> {
        if plan.file.config.bridge.is_none() {
            return Ok(None);
        }
        let mut c = Command::new(program()?);
        c.args(["robot", file]);
        Bridge::start(c, None, "the robot's bridge").map(Some)
    }

    /// The side of remote group `group`, connected (and agreed on the pipeline) when this
    /// returns.
    pub fn for_remote_group(file: &str, group: &str) -> Result<Bridge, String> {
        let mut c = Command::new(program()?);
        c.args(["remote", file, "--group", group]);
        Bridge::start(c, None, &format!("the bridge of remote group `{group}`"))
    }

    /// A mirror of the pipeline at `args.remote` under a fresh prefix, which this process
    /// then uses (`PLIANT_IPC_PREFIX`). `None` without `--remote`.
    pub fn mirror(args: &RemoteArgs) -> Result<Option<Bridge>, String> {
        let Some(endpoint) = &args.remote else {
            return Ok(None);
        };
        let prefix = format!("pliant_remote_{}_", std::process::id());
        let mut c = Command::new(program()?);
        c.args(["mirror", "--connect", endpoint])
            .env("PLIANT_IPC_PREFIX", &prefix);
        if let Some(f) = &args.tls_from {
            c.args(["--tls-from", f]);
        }
        let bridge = Bridge::start(
            c,
            Some(prefix.clone()),
            &format!("the bridge to {endpoint}"),
        )?;
        // SAFETY: called from the main thread before the tool starts any thread of its own.
        unsafe { std::env::set_var("PLIANT_IPC_PREFIX", &prefix) };
        Ok(Some(bridge))
    }

    fn start(mut c: Command, prefix: Option<String>, what: &str) -> Result<Bridge, String> {
        c.stdout(Stdio::piped()).stdin(Stdio::null());
        // It ends with this process, even one killed with SIGKILL.
        crate::supervisor::die_with_supervisor(&mut c);
        let mut child = c.spawn().map_err(|e| format!("cannot start {what}: {e}"))?;
        let stdout = child.stdout.take().expect("piped");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if line.trim() == "ready" {
                    let _ = tx.send(());
                }
            }
        });
        let mut bridge = Bridge { child, prefix };
        let t0 = Instant::now();
        loop {
            if rx.recv_timeout(Duration::from_millis(20)).is_ok() {
                return Ok(bridge);
            }
            if let Ok(Some(status)) = bridge.child.try_wait() {
                return Err(format!(
                    "{what} ended before it was ready ({status}); its message is above"
                ));
            }
            if t0.elapsed() > Duration::from_secs(15) {
                return Err(format!("{what} was not ready within 15 s"));
            }
        }
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        crate::supervisor::signal(&self.child, libc::SIGTERM);
        crate::supervisor::wait_or_kill(&mut self.child, Instant::now() + Duration::from_secs(3));
        match &self.prefix {
            Some(p) => {
                pliant_runtime::transport::remove_files_with_prefix(p);
            }
            // The run's own prefix: what is left once nothing uses it (the run reclaimed the
            // rest while the bridge still held its ports).
            None => {
                pliant_runtime::transport::remove_if_unused(
                    &pliant_runtime::transport::prefix_from_env(),
                );
            }
        }
    }
}
