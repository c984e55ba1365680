//! The zenoh bridge as a child process (`pliant-bridge`, net/bridge): beside a run whose file
//! has a `bridge` (the robot's side), beside a remote group (`pliant run FILE --group NAME`),
//! and behind a tool's `--remote` (a mirror of the robot's pipeline under a prefix of the
//! tool's own, so `echo`, `send`, `record` and `top` work unchanged). The bridge is never in
//! the loop's process, and this module only starts, waits for and stops it.

use std::io::BufRead as _;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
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

/// A running `pliant-bridge`; stopped (SIGTERM, then SIGKILL after 3 s) when dropped. The
/// bridge of a run or a remote group is started again when it dies ([`Bridge::keep_alive`]).
pub struct Bridge {
    /// The process, until a watcher takes it.
    child: Option<Child>,
    /// The watcher that restarts it, and its stop flag.
    watcher: Option<(Arc<AtomicBool>, std::thread::JoinHandle<()>)>,
    /// A mirror's own iceoryx2 prefix, removed after it stops.
    prefix: Option<String>,
}

/// Restarts allowed to a bridge that dies during a run; the back-off doubles from 0.5 s.
const BRIDGE_RESTARTS: u32 = 5;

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
        let args = vec!["robot".to_string(), file.to_string()];
        let what = "the robot's bridge";
        let bridge = Bridge::start(Bridge::command(&args)?, None, what)?;
        Ok(Some(bridge.keep_alive(args, what)))
    }

    /// The side of remote group `group`, connected (and agreed on the pipeline) when this
    /// returns.
    pub fn for_remote_group(file: &str, group: &str) -> Result<Bridge, String> {
        let args = ["remote", file, "--group", group]
            .map(String::from)
            .to_vec();
        let what = format!("the bridge of remote group `{group}`");
        let bridge = Bridge::start(Bridge::command(&args)?, None, &what)?;
        Ok(bridge.keep_alive(args, &what))
    }

    /// A mirror of the pipeline at `args.remote` under a fresh prefix, which this process
    /// then uses (`PLIANT_IPC_PREFIX`). `None` without `--remote`.
    pub fn mirror(args: &RemoteArgs) -> Result<Option<Bridge>, String> {
        let Some(endpoint) = &args.remote else {
            return Ok(None);
        };
        let prefix = format!("pliant_remote_{}_", std::process::id());
        let mut command = vec!["mirror".to_string(), "--connect".into(), endpoint.clone()];
        if let Some(f) = &args.tls_from {
            command.extend(["--tls-from".to_string(), f.clone()]);
        }
        let mut c = Bridge::command(&command)?;
        c.env("PLIANT_IPC_PREFIX", &prefix);
        let bridge = Bridge::start(
            c,
            Some(prefix.clone()),
            &format!("the bridge to {endpoint}"),
        )?;
        // SAFETY: called from the main thread before the tool starts any thread of its own.
        unsafe { std::env::set_var("PLIANT_IPC_PREFIX", &prefix) };
        Ok(Some(bridge))
    }

    /// `pliant-bridge ARGS`, ending with this process.
    fn command(args: &[String]) -> Result<Command, String> {
        let mut c = Command::new(program()?);
        c.args(args).stdin(Stdio::null());
        // It ends with this process, even one killed with SIGKILL.
        crate::supervisor::die_with_supervisor(&mut c);
        Ok(c)
    }

    /// Hands the process to a watcher thread that starts `pliant-bridge ARGS` again when it
    /// dies (up to [`BRIDGE_RESTARTS`] times, doubling back-off): meanwhile the remote links
    /// are stale and the arm holds, as for any dead group; zenoh's clients reconnect by
    /// themselves.
    fn keep_alive(mut self, args: Vec<String>, what: &str) -> Bridge {
        let Some(mut child) = self.child.take() else {
            return self;
        };
        let what = what.to_string();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut restarts = 0;
            let mut backoff = Duration::from_millis(500);
            while !flag.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(50));
                let Ok(Some(status)) = child.try_wait() else {
                    continue;
                };
                if restarts == BRIDGE_RESTARTS {
                    eprintln!(
                        "{what} ended ({status}) after {restarts} restarts: not started again; its remote links stay stale"
                    );
                    while !flag.load(Ordering::Relaxed) {
                        std::thread::sleep(Duration::from_millis(50));
                    }
                    return;
                }
                eprintln!(
                    "{what} ended ({status}); starting it again in {:.1} s",
                    backoff.as_secs_f64()
                );
                let until = Instant::now() + backoff;
                while Instant::now() < until && !flag.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(20));
                }
                restarts += 1;
                backoff *= 2;
                match Bridge::command(&args)
                    .and_then(|mut c| c.stdout(Stdio::null()).spawn().map_err(|e| e.to_string()))
                {
                    Ok(c) => child = c,
                    Err(e) => eprintln!("cannot start {what} again: {e}"),
                }
            }
            crate::supervisor::signal(&child, libc::SIGTERM);
            crate::supervisor::wait_or_kill(&mut child, Instant::now() + Duration::from_secs(3));
        });
        self.watcher = Some((stop, thread));
        self
    }

    fn start(mut c: Command, prefix: Option<String>, what: &str) -> Result<Bridge, String> {
        c.stdout(Stdio::piped());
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
        let mut bridge = Bridge {
            child: Some(child),
            watcher: None,
            prefix,
        };
        let t0 = Instant::now();
        loop {
            if rx.recv_timeout(Duration::from_millis(20)).is_ok() {
                return Ok(bridge);
            }
            if let Some(Ok(Some(status))) = bridge.child.as_mut().map(|c| c.try_wait()) {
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
        if let Some((stop, thread)) = self.watcher.take() {
            stop.store(true, Ordering::Relaxed);
            let _ = thread.join();
        }
        if let Some(child) = &mut self.child {
            crate::supervisor::signal(child, libc::SIGTERM);
            crate::supervisor::wait_or_kill(child, Instant::now() + Duration::from_secs(3));
        }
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
