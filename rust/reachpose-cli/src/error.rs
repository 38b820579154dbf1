//! The CLI's failures and their exit codes (INTERFACES.md section 3).

use thiserror::Error;

/// The exit code of bad input (a usage error included).
pub const BAD_INPUT: u8 = 2;
/// The exit code of an internal failure (a bug, a failed write to stdout).
pub const INTERNAL_FAILURE: u8 = 1;

/// Why a command did not answer. Every posture that was solved is an answer (exit 0),
/// whatever its status; these are the other outcomes.
#[derive(Debug, Error)]
pub enum CliError {
    /// The user's input is at fault: the message names the field, file or CSV line.
    #[error("{0}")]
    BadInput(String),
    /// Something went wrong that the input does not explain.
    #[error("internal failure: {0}")]
    Internal(String),
    /// Whoever reads stdout stopped reading (`reachpose ... | head`): nothing to report
    /// to them, and not every answer was delivered.
    #[error("stdout was closed")]
    OutputClosed,
}

impl CliError {
    pub fn bad_input(message: impl Into<String>) -> CliError {
        CliError::BadInput(message.into())
    }

    pub fn internal(message: impl Into<String>) -> CliError {
        CliError::Internal(message.into())
    }

    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::BadInput(_) => BAD_INPUT,
            CliError::Internal(_) | CliError::OutputClosed => INTERNAL_FAILURE,
        }
    }

    /// Writing to stdout failed.
    pub fn stdout_write(error: &std::io::Error) -> CliError {
        if error.kind() == std::io::ErrorKind::BrokenPipe {
            CliError::OutputClosed
        } else {
            CliError::internal(format!("cannot write to stdout: {error}"))
        }
    }

    /// The one line printed on stderr: scripts read the first line only, so any line
    /// breaks inside a wrapped message (a parser's, say) are folded into spaces.
    pub fn one_line(&self) -> String {
        format!("error: {}", single_line(&self.to_string()))
    }
}

/// Writes `line` to stderr, ignoring a failure: with stderr gone (a closed pipe) there is
/// no one left to tell, and `eprintln!` would panic (inside the panic hook: an abort).
pub fn report(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// `text` with its line breaks (and the blanks around them) folded into single spaces.
pub fn single_line(text: &str) -> String {
    text.lines()
        .map(str::trim)
        .filter(|line| !line.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

pub type CliResult<T> = Result<T, CliError>;
