//! Exit codes, documented in the README:
//! 0 success; 1 the run failed (a process died, I/O); 2 bad input (a
//! scenario, a flag, an argument); 3 a loop is unstable (`check`, or `run`
//! without `--force`); 4 the run flew to its end but failed its task (a
//! contact, an overlap, the goal or a lap not done, a fault unrecovered).

use std::process::ExitCode;

pub const FAILED: u8 = 1;
pub const BAD_INPUT: u8 = 2;
pub const UNSTABLE: u8 = 3;
pub const TASK_FAILED: u8 = 4;

/// An error that carries its exit code.
#[derive(Debug, thiserror::Error)]
#[error("{message}")]
pub struct Coded {
    pub code: u8,
    pub message: String,
}

pub fn bad_input(message: impl Into<String>) -> anyhow::Error {
    Coded {
        code: BAD_INPUT,
        message: message.into(),
    }
    .into()
}

pub fn unstable(message: impl Into<String>) -> anyhow::Error {
    Coded {
        code: UNSTABLE,
        message: message.into(),
    }
    .into()
}

pub fn task_failed(message: impl Into<String>) -> anyhow::Error {
    Coded {
        code: TASK_FAILED,
        message: message.into(),
    }
    .into()
}

/// Print an error as one line and map it to its exit code.
pub fn report(e: &anyhow::Error) -> ExitCode {
    let code = e.downcast_ref::<Coded>().map_or(FAILED, |c| c.code);
    let mut line = format!("{e}");
    // Context chains read as one line: "outer: inner".
    for cause in e.chain().skip(1) {
        line.push_str(": ");
        line.push_str(&cause.to_string());
    }
    eprintln!("error: {}", line.replace('\n', " "));
    ExitCode::from(code)
}
