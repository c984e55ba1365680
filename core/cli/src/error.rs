//! How a command ends: [`Done`] or [`CliError`], and the one mapping of both to what is
//! printed and to the exit code.
//!
//! | outcome | printed | exit |
//! |---|---|---|
//! | [`Done::Said`] | its text on stdout | 0 |
//! | [`Done::Told`] | its text on stderr (a tool whose stdout is data, e.g. `record`) | 0 |
//! | [`Done::Differ`] | its text on stdout (`diff`: the recordings differ) | 1 |
//! | [`CliError::Config`] | the located diagnostics as they are | 1 |
//! | [`CliError::Failed`] | `error: ` and the message on stderr | 1 |
//! | [`CliError::Recording`] | `error: ` and the message on stderr | 2 |
//! | a command line clap refuses (an unknown option, a value its parser refuses) | clap's message | 2 |

use std::process::ExitCode;

use pliant_runtime::diag::Diagnostics;

/// A command that ended as it should.
#[derive(Debug, PartialEq, Eq)]
pub enum Done {
    /// What it has to say, for stdout (may be empty).
    Said(String),
    /// What it has to say, for stderr: the command's stdout carries data or nothing.
    Told(String),
    /// `pliant diff`: the comparison, for stdout, and the inputs differ.
    Differ(String),
}

/// Why a command failed.
#[derive(Debug)]
pub enum CliError {
    /// A pipeline file that does not check: its diagnostics, located (file, line, column,
    /// what to write instead).
    Config(Diagnostics),
    /// What went wrong and what to do about it.
    Failed(String),
    /// A recording that is damaged or cannot be read (exit 2, as `diff` says "cannot compare").
    Recording(String),
}

impl From<Diagnostics> for CliError {
    fn from(d: Diagnostics) -> CliError {
        CliError::Config(d)
    }
}

impl From<crate::recording::RecordingError> for CliError {
    /// A damaged or unreadable recording: exit 2.
    fn from(e: crate::recording::RecordingError) -> CliError {
        CliError::Recording(e.to_string())
    }
}

impl From<String> for CliError {
    fn from(message: String) -> CliError {
        CliError::Failed(message)
    }
}

impl From<&str> for CliError {
    fn from(message: &str) -> CliError {
        CliError::Failed(message.to_string())
    }
}

impl From<pliant_runtime::transport::TransportError> for CliError {
    fn from(e: pliant_runtime::transport::TransportError) -> CliError {
        CliError::Failed(e.to_string())
    }
}

impl From<std::io::Error> for CliError {
    fn from(e: std::io::Error) -> CliError {
        CliError::Failed(e.to_string())
    }
}

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CliError::Config(d) => write!(f, "{d}"),
            CliError::Failed(m) | CliError::Recording(m) => write!(f, "error: {m}"),
        }
    }
}

impl CliError {
    /// The process's exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::Config(_) | CliError::Failed(_) => 1,
            CliError::Recording(_) => 2,
        }
    }

    /// The same error about group `group` (a group process's own failure).
    pub fn in_group(self, group: &str) -> CliError {
        match self {
            CliError::Failed(m) => CliError::Failed(format!("group `{group}`: {m}")),
            other => other,
        }
    }
}

/// Prints the outcome where it belongs and gives the exit code (the table above).
pub fn finish(outcome: Result<Done, CliError>) -> ExitCode {
    let say = |text: &str, stderr: bool| {
        if text.is_empty() {
            return;
        }
        let nl = if text.ends_with('\n') { "" } else { "\n" };
        if stderr {
            eprint!("{text}{nl}");
        } else {
            print!("{text}{nl}");
        }
    };
    match outcome {
        Ok(Done::Said(text)) => {
            say(&text, false);
            ExitCode::SUCCESS
        }
        Ok(Done::Told(text)) => {
            say(&text, true);
            ExitCode::SUCCESS
        }
        Ok(Done::Differ(text)) => {
            say(&text, false);
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("{e}");
            ExitCode::from(e.exit_code())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_outcome_has_its_exit_code_and_a_message_is_said_once_with_error() {
        assert_eq!(CliError::Failed("x".into()).exit_code(), 1);
        assert_eq!(CliError::Config(Diagnostics::default()).exit_code(), 1);
        assert_eq!(CliError::Recording("x".into()).exit_code(), 2);
        assert_eq!(
            CliError::Failed("no pipeline runs".into()).to_string(),
            "error: no pipeline runs"
        );
        // A located diagnostic says `error` itself: never twice.
        let d = Diagnostics(vec![pliant_runtime::diag::Diagnostic {
            message: "unknown field".into(),
            location: None,
            help: None,
        }]);
        assert!(!CliError::Config(d).to_string().starts_with("error: error"));
        assert_eq!(
            CliError::Failed("bad".into()).in_group("b").to_string(),
            "error: group `b`: bad"
        );
    }
}
