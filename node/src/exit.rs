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
/// A role process (plant, detector, agent) found the disk full: the
/// orchestrator stops the run at once instead of restarting it (a restart
/// cannot write either). Internal: `formica run` then exits 1.
pub const NO_SPACE: u8 = 28;

/// Whether `e` was caused by a full disk (ENOSPC) anywhere in its chain.
pub fn is_no_space(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.raw_os_error() == Some(libc::ENOSPC))
    })
}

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
    // Not eprintln!: a closed stderr must not turn an error into a panic.
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "error: {}", line(e));
    ExitCode::from(code)
}

/// An error as the one line the user reads.
fn line(e: &anyhow::Error) -> String {
    let mut line = format!("{e}");
    // Context chains read as one line: "outer: inner".
    for cause in e.chain().skip(1) {
        line.push_str(": ");
        line.push_str(&cause.to_string());
    }
    // An iceoryx2 error name alone tells a user nothing: say what to do.
    if let Some(h) = crate::services::hint(&line)
        && !line.contains(h)
    {
        line.push_str(": ");
        line.push_str(h);
    }
    line.replace('\n', " ")
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_iceoryx2_error_name_comes_with_what_to_do() {
        let e = anyhow::anyhow!("InsufficientResources").context("agent 3: open its node");
        let l = super::line(&e);
        assert!(
            l.starts_with("agent 3: open its node: InsufficientResources: "),
            "{l}"
        );
        assert!(l.contains("ulimit -n") && l.contains("retry"), "{l}");
        let plain = anyhow::anyhow!("scenario.toml:3:1: dt_s: must be positive");
        assert_eq!(
            super::line(&plain),
            "scenario.toml:3:1: dt_s: must be positive"
        );
    }
}
