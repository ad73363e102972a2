//! Logs through `tracing`, to stderr. `RUST_LOG` (the `tracing` filter
//! syntax, e.g. `RUST_LOG=formica=debug`) wins when set; otherwise the
//! command line's verbosity picks the level: `-q` errors only, default
//! warnings, `-v` info (restarts, faults, files written), `-vv` debug
//! (every spawn, barrier and cleanup), `-vvv` trace. The orchestrator hands
//! its filter to the processes it spawns through `RUST_LOG`, so one `-v`
//! reaches the whole swarm.

use tracing_subscriber::EnvFilter;

/// The filter for a verbosity (−1 quiet … 3): formica's crates at that
/// level, everything else (iceoryx2 among them) at warnings at most.
pub fn filter_for(verbosity: i8) -> String {
    let level = match verbosity {
        i8::MIN..=-1 => "error",
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let others = if verbosity < 0 { "error" } else { "warn" };
    format!(
        "{others},formica={level},formica_protocol={level},formica_plant_sim={level},formica_agents={level},formica_sensing={level}"
    )
}

/// Install the subscriber; returns the filter in force (for children).
pub fn init(verbosity: i8) -> String {
    let spec = std::env::var("RUST_LOG")
        .ok()
        .filter(|s| !s.trim().is_empty())
        .unwrap_or_else(|| filter_for(verbosity));
    let (filter, spec) = match EnvFilter::try_new(&spec) {
        Ok(f) => (f, spec),
        Err(e) => {
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "warning: RUST_LOG={spec:?} is not a tracing filter ({e}); ignoring it"
            );
            // Children get the filter in force, so the warning is said once.
            let fallback = filter_for(verbosity);
            (EnvFilter::new(&fallback), fallback)
        }
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Its report of a failed write is an eprintln!, which panics on a
        // closed stderr (`formica -vv run … 2>&1 | head -2`): a lost log
        // line must not stop a swarm.
        .log_internal_errors(false)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
    spec
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn verbosity_moves_formica_only_and_every_filter_parses() {
        for v in [-1, 0, 1, 2, 3] {
            let f = filter_for(v);
            assert!(EnvFilter::try_new(&f).is_ok(), "{f}");
        }
        assert!(filter_for(1).contains("formica=info") && filter_for(1).starts_with("warn,"));
        assert!(filter_for(-1).starts_with("error,") && filter_for(-1).contains("formica=error"));
        assert!(filter_for(2).contains("formica_agents=debug"));
    }
}
