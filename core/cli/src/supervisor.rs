//! The supervisor of a multi-process run: one child process per group (the same `pliant`
//! binary with `--group NAME`), restarted by its policy when it dies, all stopped cleanly on
//! SIGINT/SIGTERM.

/// `eprintln!` as one write: every group process and the supervisor share one stderr, and a
/// line written in pieces would interleave with theirs.
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let line = format!("{}\n", format_args!($($arg)*));
        let _ = std::io::stderr().write_all(line.as_bytes());
    }};
}

use std::process::{Child, Command};

use crate::children::RunProcess;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pliant_runtime::config::RestartPolicy;
use pliant_runtime::graph::Plan;
use pliant_runtime::transport;

enum State {
    Running(Child),
    Restarting { at: Instant },
    Failed(String),
    Done,
}

struct GroupProcess {
    name: String,
    stages: String,
    policy: RestartPolicy,
    restarts: u32,
    state: State,
}

fn describe(status: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with code {c}"),
        (None, Some(9)) => "was killed (SIGKILL)".into(),
        (None, Some(11)) => "crashed (segmentation fault)".into(),
        (None, Some(6)) => "aborted (SIGABRT)".into(),
        (None, Some(s)) => format!("was killed by signal {s}"),
        _ => "ended".into(),
    }
}

/// Sends `sig` to `child`.
pub fn signal(child: &Child, sig: i32) {
    // SAFETY: sending a signal to our own child.
    unsafe { libc::kill(child.id() as i32, sig) };
}

/// Waits for `child` to end; SIGKILLs it at `deadline`.
pub fn wait_or_kill(child: &mut Child, deadline: Instant) {
    while !matches!(child.try_wait(), Ok(Some(_))) {
        if Instant::now() > deadline {
            signal(child, libc::SIGKILL);
            let _ = child.wait();
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Starts every group (each `child.for_group(NAME)`), watches them (restarting by policy)
/// until the run ends or a signal arrives, stops what still runs, reclaims shared memory and
/// reports: Err names every group that failed and why.
pub fn supervise(plan: &Plan, child: &RunProcess) -> Result<(), String> {
    let stop = Arc::new(AtomicBool::new(false));
    // A second Ctrl-C ends the supervisor at once; its groups then get SIGTERM from the
    // kernel (die_with_supervisor) and stop on their own.
    if let Err(e) = pliant_runtime::os::stop_on_signals(&stop, 2 * pliant_runtime::os::stop_grace())
    {
        say!("warning: cannot handle SIGINT/SIGTERM: {e}");
    }
    let launcher = Launcher { child };
    let mut groups = group_processes(plan);
    for g in groups.iter_mut() {
        g.state = match launcher.spawn(&g.name) {
            Ok(c) => {
                say!("group `{}` ({}): running, pid {}", g.name, g.stages, c.id());
                State::Running(c)
            }
            Err(e) => State::Failed(format!("could not start: {e}")),
        };
    }
    // How the groups are, for `pliant top` (a supervisor without shared memory still runs).
    let ipc = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-supervisor-{}", std::process::id()),
    )
    .ok();
    let status = ipc.as_ref().and_then(|n| {
        n.status_publisher(&plan.file.config.name, transport::SUPERVISOR_STATUS)
            .ok()
    });
    watch(&mut groups, &launcher, &stop, status.as_ref());
    // Its own ports go before the shared memory is reclaimed.
    drop(status);
    drop(ipc);
    stop_all(&mut groups);
    reclaim_shared_memory();
    report(&groups)
}

/// How a group's child process is started: the same binary, `run FILE --group NAME`, with the
/// run's variables and options ([`RunProcess`]).
struct Launcher<'a> {
    child: &'a RunProcess,
}

impl Launcher<'_> {
    fn spawn(&self, group: &str) -> std::io::Result<Child> {
        let mut c = crate::children::command(&self.child.for_group(group).args())
            .map_err(std::io::Error::other)?;
        die_with_supervisor(&mut c);
        c.spawn()
    }
}

/// Makes a group process notice the supervisor's death — also a SIGKILL, which the supervisor
/// cannot forward: the kernel sends the child SIGTERM (PR_SET_PDEATHSIG, set between fork and
/// exec), so it stops its stages (the drive holds) and exits as on Ctrl-C. A supervisor that
/// died before the call is caught by comparing the parent's pid. The signal goes when the
/// thread that spawned the child ends; the supervisor spawns every group from its main thread.
pub fn die_with_supervisor(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    let supervisor = std::process::id() as libc::pid_t;
    // SAFETY: between fork and exec only async-signal-safe calls: prctl, getppid, _exit.
    unsafe {
        command.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            if libc::getppid() != supervisor {
                libc::_exit(1);
            }
            Ok(())
        });
    }
}

/// One entry per group of this machine that has stages, not started yet (a remote group runs
/// elsewhere: `pliant run FILE --group NAME` there).
fn group_processes(plan: &Plan) -> Vec<GroupProcess> {
    plan.groups
        .iter()
        .filter(|g| !g.stages.is_empty() && g.remote.is_none())
        .map(|g| GroupProcess {
            name: g.name.clone(),
            stages: g
                .stages
                .iter()
                .map(|&k| plan.stages[k].name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            policy: g.restart,
            restarts: 0,
            state: State::Done,
        })
        .collect()
}

/// Polls the groups until none runs, one ended normally more than 3 s ago (the run's end:
/// the others follow within a moment), or a signal arrives.
fn watch(
    groups: &mut [GroupProcess],
    launcher: &Launcher,
    stop: &AtomicBool,
    status: Option<&transport::StatusPublisher>,
) {
    let mut first_done: Option<Instant> = None;
    let mut said: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) {
        if let Some(p) = status
            && said.is_none_or(|t| t.elapsed() > Duration::from_millis(250))
        {
            said = Some(Instant::now());
            p.send(&group_states(groups));
        }
        for g in groups.iter_mut() {
            if g.poll(launcher) {
                first_done.get_or_insert_with(Instant::now);
            }
        }
        let running = groups
            .iter()
            .filter(|g| matches!(g.state, State::Running(_) | State::Restarting { .. }))
            .count();
        if running == 0 || first_done.is_some_and(|t| t.elapsed() > Duration::from_secs(3)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Each group's state for `pliant top`: RON `[(name, state, restarts)]`, the state one of
/// `running`, `restarting`, `failed: …`, `done`.
fn group_states(groups: &[GroupProcess]) -> String {
    let states: Vec<(String, String, u32)> = groups
        .iter()
        .map(|g| {
            let state = match &g.state {
                State::Running(_) => "running".to_string(),
                State::Restarting { .. } => "restarting".to_string(),
                State::Failed(why) => format!("failed: {why}"),
                State::Done => "done".to_string(),
            };
            (g.name.clone(), state, g.restarts)
        })
        .collect();
    ron::ser::to_string(&states).expect("plain data serializes")
}

impl GroupProcess {
    /// Looks at the group once: a child that ended is done, or restarted by policy (after its
    /// back-off), or failed. Returns true when it ended normally just now.
    fn poll(&mut self, launcher: &Launcher) -> bool {
        match &mut self.state {
            State::Running(child) => {
                let Ok(Some(status)) = child.try_wait() else {
                    return false;
                };
                if status.success() {
                    self.state = State::Done;
                    return true;
                }
                self.state = self.after_failure(&describe(status));
            }
            State::Restarting { at } if Instant::now() >= *at => {
                self.restarts += 1;
                self.state = match launcher.spawn(&self.name) {
                    Ok(c) => {
                        say!(
                            "group `{}` ({}): running again, pid {}",
                            self.name,
                            self.stages,
                            c.id()
                        );
                        State::Running(c)
                    }
                    Err(e) => State::Failed(format!("could not restart: {e}")),
                };
            }
            _ => {}
        }
        false
    }

    /// What the policy says after the child ended `how`: restart after a back-off, or fail.
    fn after_failure(&self, how: &str) -> State {
        match self.policy {
            RestartPolicy::OnFailure {
                max_restarts,
                backoff_s,
            } if self.restarts < max_restarts => {
                // Checked finite and bounded by `Plan::build`; doubled up to an hour.
                let wait = Duration::from_secs_f64(
                    (backoff_s.max(0.0) * 2f64.powi(self.restarts.min(30) as i32)).min(3600.0),
                );
                say!(
                    "group `{}` ({}) {how}; its consumers hold on stale inputs; restarting in {:.2} s (restart {} of {max_restarts})",
                    self.name,
                    self.stages,
                    wait.as_secs_f64(),
                    self.restarts + 1
                );
                State::Restarting {
                    at: Instant::now() + wait,
                }
            }
            RestartPolicy::OnFailure { max_restarts, .. } => {
                say!(
                    "group `{}` ({}) {how}; failed: no restarts left ({max_restarts} used)",
                    self.name,
                    self.stages
                );
                State::Failed(how.to_string())
            }
            RestartPolicy::Never => {
                say!(
                    "group `{}` ({}) {how}; failed: restart policy Never, its consumers hold on stale inputs",
                    self.name,
                    self.stages
                );
                State::Failed(how.to_string())
            }
        }
    }
}

/// Stops what still runs: SIGTERM, then SIGKILL after 3 s.
fn stop_all(groups: &mut [GroupProcess]) {
    for g in groups.iter_mut() {
        if let State::Running(c) = &g.state {
            signal(c, libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(3);
    for g in groups.iter_mut() {
        if let State::Running(c) = &mut g.state {
            wait_or_kill(c, deadline);
            g.state = State::Done;
        }
    }
}

/// Reclaims the shared memory of any group that was killed, and iceoryx2's own files when
/// nothing uses the prefix any more.
fn reclaim_shared_memory() {
    if let Ok(ipc) = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-supervisor-{}", std::process::id()),
    ) {
        ipc.clean_up_dead_nodes();
    }
    transport::remove_if_unused(&transport::prefix_from_env());
}

/// The run's outcome: success unless a group failed (each named with why).
fn report(groups: &[GroupProcess]) -> Result<(), String> {
    let failed: Vec<String> = groups
        .iter()
        .filter_map(|g| match &g.state {
            State::Failed(why) => Some(format!("`{}` ({why})", g.name)),
            _ => None,
        })
        .collect();
    if failed.is_empty() {
        say!("all {} groups stopped", groups.len());
        Ok(())
    } else {
        Err(format!("stopped; failed groups: {}", failed.join(", ")))
    }
}
