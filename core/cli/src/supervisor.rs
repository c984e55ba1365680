//! The supervisor of a multi-process run: one child process per group (the same `pliant`
//! binary with `--group NAME`), restarted by its policy when it dies, all stopped cleanly on
//! SIGINT/SIGTERM.

use std::process::{Child, Command, ExitCode};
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

/// Starts every group, supervises them until they end or a signal arrives, and reports.
pub fn supervise(
    file: &str,
    plan: &Plan,
    var_args: &[String],
    ticks: Option<u64>,
    quiet: bool,
) -> ExitCode {
    supervise_with(file, plan, var_args, &[], ticks, quiet)
}

/// [`supervise`] with extra arguments for every child (the benchmark's overrides).
pub fn supervise_with(
    file: &str,
    plan: &Plan,
    var_args: &[String],
    extra_args: &[String],
    ticks: Option<u64>,
    quiet: bool,
) -> ExitCode {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: cannot find the pliant binary to start the groups: {e}");
            return ExitCode::FAILURE;
        }
    };
    let spawn = |name: &str| -> std::io::Result<Child> {
        let mut c = Command::new(&exe);
        c.args(["run", file, "--group", name])
            .args(var_args)
            .args(extra_args);
        if let Some(t) = ticks {
            c.args(["--ticks", &t.to_string()]);
        }
        if quiet {
            c.arg("--quiet");
        }
        c.spawn()
    };
    let mut groups: Vec<GroupProcess> = plan
        .groups
        .iter()
        .filter(|g| !g.stages.is_empty())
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
        .collect();
    for g in groups.iter_mut() {
        g.state = match spawn(&g.name) {
            Ok(c) => {
                eprintln!("group `{}` ({}): running, pid {}", g.name, g.stages, c.id());
                State::Running(c)
            }
            Err(e) => State::Failed(format!("could not start: {e}")),
        };
    }
    let mut first_done: Option<Instant> = None;
    loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        for g in groups.iter_mut() {
            match &mut g.state {
                State::Running(child) => {
                    let Ok(Some(status)) = child.try_wait() else {
                        continue;
                    };
                    if status.success() {
                        g.state = State::Done;
                        first_done.get_or_insert_with(Instant::now);
                        continue;
                    }
                    let how = describe(status);
                    let next = match g.policy {
                        RestartPolicy::OnFailure {
                            max_restarts,
                            backoff_s,
                        } if g.restarts < max_restarts => {
                            // Checked finite and bounded by `Plan::build`; doubled up to an hour.
                            let wait = Duration::from_secs_f64(
                                (backoff_s.max(0.0) * 2f64.powi(g.restarts.min(30) as i32))
                                    .min(3600.0),
                            );
                            eprintln!(
                                "group `{}` ({}) {how}; its consumers hold on stale inputs; restarting in {:.2} s (restart {} of {max_restarts})",
                                g.name,
                                g.stages,
                                wait.as_secs_f64(),
                                g.restarts + 1
                            );
                            State::Restarting {
                                at: Instant::now() + wait,
                            }
                        }
                        RestartPolicy::OnFailure { max_restarts, .. } => {
                            eprintln!(
                                "group `{}` ({}) {how}; failed: no restarts left ({max_restarts} used)",
                                g.name, g.stages
                            );
                            State::Failed(how)
                        }
                        RestartPolicy::Never => {
                            eprintln!(
                                "group `{}` ({}) {how}; failed: restart policy Never, its consumers hold on stale inputs",
                                g.name, g.stages
                            );
                            State::Failed(how)
                        }
                    };
                    g.state = next;
                }
                State::Restarting { at } if Instant::now() >= *at => {
                    g.restarts += 1;
                    g.state = match spawn(&g.name) {
                        Ok(c) => {
                            eprintln!(
                                "group `{}` ({}): running again, pid {}",
                                g.name,
                                g.stages,
                                c.id()
                            );
                            State::Running(c)
                        }
                        Err(e) => State::Failed(format!("could not restart: {e}")),
                    };
                }
                _ => {}
            }
        }
        let running = groups
            .iter()
            .filter(|g| matches!(g.state, State::Running(_) | State::Restarting { .. }))
            .count();
        if running == 0 {
            break;
        }
        // When one group ended normally (the run's end), the others follow within a moment;
        // stop any that do not.
        if first_done.is_some_and(|t| t.elapsed() > Duration::from_secs(3)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Stop what still runs: SIGTERM, then SIGKILL after 3 s.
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
    // Reclaim the shared memory of any group that was killed.
    if let Ok(ipc) = transport::IpcNode::new(
        &transport::prefix_from_env(),
        &format!("pliant-supervisor-{}", std::process::id()),
    ) {
        ipc.clean_up_dead_nodes();
    }
    transport::remove_if_unused(&transport::prefix_from_env());
    let failed: Vec<String> = groups
        .iter()
        .filter_map(|g| match &g.state {
            State::Failed(why) => Some(format!("`{}` ({why})", g.name)),
            _ => None,
        })
        .collect();
    if failed.is_empty() {
        eprintln!("all {} groups stopped", groups.len());
        ExitCode::SUCCESS
    } else {
        eprintln!("stopped; failed groups: {}", failed.join(", "));
        ExitCode::FAILURE
    }
}
