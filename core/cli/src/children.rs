//! The self-invocation contract: every way `pliant` starts itself, each child's arguments
//! defined once. The parent builds a child's command line with `args()`; the child parses it
//! with the same clap definitions as a user's (the hidden flags below are part of them), and
//! the tests at the end parse every `args()` back and compare.
//!
//! | child | started by | what it is |
//! |---|---|---|
//! | [`RunProcess`] with a group | the supervisor (`pliant run`, `pliant bench`) | one process group of a multi-process run |
//! | [`RunProcess`] | `pliant sweep` | one point of the grid |
//! | [`RecorderProcess`] | `pliant run --record`, `pliant replay --out`, `pliant bench --recorder` | the recorder, in a process of its own |
//! | [`ObserverProcess`] | `pliant bench --observer` | `pliant echo` reading every frame |
//!
//! (`pliant-bridge`, another program, is started by `bridge.rs` with its own arguments.)
//! A child says why it failed on stderr as any command does ([`crate::error`]); its exit code
//! tells the parent whether it did.

use std::time::Duration;

use crate::args::RunVars;

/// The options a parent gives `pliant run` that a user does not (hidden from `--help`).
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct GroupFlags {
    /// Run only this process group (what the supervisor starts each child with).
    #[arg(long, hide = true)]
    pub group: Option<String>,
    /// A group process of a recorded run: wait for the recorder (set by the supervisor).
    #[arg(long, hide = true)]
    pub with_recorder: bool,
    #[command(flatten)]
    pub bench: BenchFlags,
}

/// What `pliant bench` gives each group process of a multi-process pipeline.
#[derive(clap::Args, Clone, Debug, Default, PartialEq)]
pub struct BenchFlags {
    /// Record latency from the tick origin to the end of this stage.
    #[arg(long, hide = true)]
    pub latency_to: Option<String>,
    /// Write the group's measurements into this folder (`GROUP.json`, `GROUP.latency.hdr`).
    #[arg(long, hide = true)]
    pub report_dir: Option<String>,
    /// Override the tick rate [Hz] and use the real-time clock.
    #[arg(long, hide = true)]
    pub rate_override: Option<f64>,
    /// Override the wait strategy.
    #[arg(long, hide = true)]
    pub wait_override: Option<String>,
}

/// `pliant run FILE …`: a group process (with [`GroupFlags::group`]) or a sweep's run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunProcess {
    /// The pipeline file, as the parent was given it.
    pub file: String,
    /// Its variables (the parent's, and the run folder's `run_name`).
    pub vars: RunVars,
    /// `--ticks`.
    pub ticks: Option<u64>,
    /// `--quiet`.
    pub quiet: bool,
    /// `--watch`.
    pub watch: bool,
    /// The hidden options.
    pub flags: GroupFlags,
}

impl RunProcess {
    /// The command line after the program's name.
    pub fn args(&self) -> Vec<String> {
        let mut a = vec!["run".to_string(), self.file.clone()];
        let mut opt = |name: &str, value: Option<String>| {
            if let Some(v) = value {
                a.extend([name.to_string(), v]);
            }
        };
        opt("--group", self.flags.group.clone());
        opt("--ticks", self.ticks.map(|t| t.to_string()));
        let b = &self.flags.bench;
        opt("--latency-to", b.latency_to.clone());
        opt("--report-dir", b.report_dir.clone());
        opt("--rate-override", b.rate_override.map(|r| r.to_string()));
        opt("--wait-override", b.wait_override.clone());
        a.extend(self.vars.args());
        for (on, flag) in [
            (self.quiet, "--quiet"),
            (self.watch, "--watch"),
            (self.flags.with_recorder, "--with-recorder"),
        ] {
            if on {
                a.push(flag.to_string());
            }
        }
        a
    }

    /// The same process for group `group`.
    pub fn for_group(&self, group: &str) -> RunProcess {
        let mut p = self.clone();
        p.flags.group = Some(group.to_string());
        p
    }
}

/// `pliant record …` started by another command: for a run's file (`--file`, following the
/// run), or for a pipeline by name (`--pipeline`).
#[derive(Clone, Debug, PartialEq)]
pub struct RecorderProcess {
    /// The MCAP file.
    pub out: String,
    /// The pipeline file and its variables (metadata, and its groups are waited for).
    pub file: Option<String>,
    /// The variables of `file`.
    pub vars: Vec<(String, String)>,
    /// The pipeline by name.
    pub pipeline: Option<String>,
    /// How long it waits for the pipeline.
    pub timeout: Duration,
    /// Started by `pliant run --record`: a Ctrl-C lets the run's last frames in.
    pub follow_run: bool,
    /// The file's stages run in one process (`pliant replay`).
    pub one_process: bool,
    /// How it writes messages.
    pub encoding: crate::commands::record::Encoding,
}

impl Default for RecorderProcess {
    /// `recording.mcap`, nothing else set, waiting `record`'s own 10 s.
    fn default() -> RecorderProcess {
        RecorderProcess {
            out: "recording.mcap".into(),
            file: None,
            vars: Vec::new(),
            pipeline: None,
            timeout: Duration::from_secs(10),
            follow_run: false,
            one_process: false,
            encoding: crate::commands::record::Encoding::Json,
        }
    }
}

impl RecorderProcess {
    /// What the recorder's last line on stderr begins with when it has written the file.
    pub const DONE: &'static str = "pliant record:";

    /// The command line after the program's name.
    pub fn args(&self) -> Vec<String> {
        let mut a = vec!["record".to_string(), "--out".to_string(), self.out.clone()];
        if let Some(f) = &self.file {
            a.extend(["--file".to_string(), f.clone()]);
        }
        if let Some(p) = &self.pipeline {
            a.extend(["--pipeline".to_string(), p.clone()]);
        }
        a.extend([
            "--timeout".to_string(),
            self.timeout.as_secs_f64().to_string(),
        ]);
        for (k, v) in &self.vars {
            a.extend(["--var".to_string(), format!("{k}={v}")]);
        }
        if self.follow_run {
            a.push("--follow-run".to_string());
        }
        if self.one_process {
            a.push("--one-process".to_string());
        }
        if self.encoding == crate::commands::record::Encoding::Ros2 {
            a.extend(["--encoding".to_string(), "ros2".to_string()]);
        }
        a
    }
}

/// `pliant echo PORT --every-ms 0`: a process reading every frame of a port, as an observer
/// of a benchmark.
#[derive(Clone, Debug, PartialEq)]
pub struct ObserverProcess {
    /// The port, `stage.port`.
    pub port: String,
    /// How long it waits for the pipeline and between frames.
    pub timeout: Duration,
}

impl ObserverProcess {
    /// The command line after the program's name.
    pub fn args(&self) -> Vec<String> {
        vec![
            "echo".to_string(),
            self.port.clone(),
            "--every-ms".to_string(),
            "0".to_string(),
            "--timeout".to_string(),
            self.timeout.as_secs_f64().to_string(),
        ]
    }
}

/// Why a child that failed did (its stderr's first line that says `error`), or `failed`.
pub fn why_it_failed(stderr: &str) -> &str {
    stderr
        .lines()
        .find(|l| l.starts_with("error"))
        .unwrap_or("failed")
}

/// A child's command, this very program.
pub fn command(args: &[String]) -> Result<std::process::Command, String> {
    let exe = std::env::current_exe().map_err(|e| {
        format!(
            "cannot find the pliant binary to start `pliant {}`: {e}",
            args[0]
        )
    })?;
    let mut c = std::process::Command::new(exe);
    c.args(args);
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commands::Command;
    use clap::Parser;

    fn parse(args: Vec<String>) -> Command {
        match crate::Cli::try_parse_from(std::iter::once("pliant".to_string()).chain(args)) {
            Ok(cli) => cli.command,
            Err(e) => panic!("a child's command line does not parse: {e}"),
        }
    }

    fn vars(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn a_group_process_parses_back_to_what_the_supervisor_meant() {
        let template = RunProcess {
            file: "tests/pipelines/groups.ron".into(),
            vars: RunVars {
                scenario: Some("detour_1".into()),
                ..RunVars::from_pairs(&vars(&[("run_name", "a b/2"), ("speed", "-0.1")]))
            },
            ticks: Some(20),
            quiet: true,
            watch: true,
            flags: GroupFlags {
                group: None,
                with_recorder: true,
                bench: BenchFlags {
                    latency_to: Some("drive".into()),
                    report_dir: Some("/tmp/x y".into()),
                    rate_override: Some(4000.0),
                    wait_override: Some("sleep-then-spin:200".into()),
                },
            },
        };
        let child = template.for_group("b");
        let Command::Run(parsed) = parse(child.args()) else {
            panic!("not a run")
        };
        assert_eq!(parsed.process(), child);
        // And the plain one: nothing hidden, nothing set.
        let plain = RunProcess {
            file: "pipeline.ron".into(),
            ..RunProcess::default()
        };
        let Command::Run(parsed) = parse(plain.args()) else {
            panic!("not a run")
        };
        assert_eq!(parsed.process(), plain);
    }

    #[test]
    fn a_recorder_parses_back_for_a_run_and_for_a_benchmark() {
        for child in [
            RecorderProcess {
                out: "runs/x/recording.mcap".into(),
                file: Some("pipeline.ron".into()),
                vars: vars(&[("scenario", "scenarios/detour_1.ron"), ("run_name", "x")]),
                follow_run: true,
                one_process: true,
                ..RecorderProcess::default()
            },
            RecorderProcess {
                out: "bench/results/r.mcap".into(),
                pipeline: Some("thesis".into()),
                timeout: Duration::from_secs(30),
                ..RecorderProcess::default()
            },
            RecorderProcess {
                out: "d1-ros2.mcap".into(),
                file: Some("pipeline.ron".into()),
                encoding: crate::commands::record::Encoding::Ros2,
                ..RecorderProcess::default()
            },
        ] {
            let Command::Record(parsed) = parse(child.args()) else {
                panic!("not a recorder")
            };
            assert_eq!(parsed.process(), child);
        }
    }

    #[test]
    fn an_observer_parses_back() {
        let child = ObserverProcess {
            port: "drive.joint_state".into(),
            timeout: Duration::from_secs(10),
        };
        let Command::Echo(parsed) = parse(child.args()) else {
            panic!("not an echo")
        };
        assert_eq!(parsed.port, child.port);
        assert_eq!(parsed.every_ms, 0);
        assert_eq!(parsed.timeout, child.timeout);
    }
}
