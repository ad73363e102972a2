//! File descriptors a run needs, checked before anything is spawned.
//!
//! Every iceoryx2 port keeps descriptors open (its segments, its lock
//! files), and the plant holds ports for every agent: measured on this
//! machine, the plant uses about 31 + 15·N descriptors for N agents, an
//! agent ~40 and the orchestrator ~40, whatever N. Children inherit the
//! orchestrator's limit. With `ulimit -n 64` and 32 agents the plant ran
//! out mid-start, agents went silent, were killed as hung, and the run
//! never stopped; now the soft limit is raised up to the hard limit when
//! that is enough, and otherwise the run is refused with the number needed.

use anyhow::Result;

/// Descriptors one process of an N-agent run may need: the plant's measured
/// 31 + 15·N, with headroom (64 + 16·N).
pub fn needed(n_agents: usize) -> u64 {
    64 + 16 * n_agents as u64
}

/// What to do about a soft limit `soft` (hard limit `hard`) for `need`.
#[derive(Debug, PartialEq, Eq)]
pub enum Plan {
    Enough,
    Raise(u64),
    Refuse,
}

pub fn plan(soft: u64, hard: u64, need: u64) -> Plan {
    if soft >= need {
        Plan::Enough
    } else if hard >= need {
        Plan::Raise(need)
    } else {
        Plan::Refuse
    }
}

/// Make sure this process (and so every child) may open what an
/// `n_agents` run needs; bad input (exit 2) naming the number if not.
pub fn ensure(n_agents: usize) -> Result<()> {
    let need = needed(n_agents);
    // SAFETY: getrlimit and setrlimit only read and write the struct given.
    let mut lim: libc::rlimit = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
        return Ok(());
    }
    match plan(lim.rlim_cur, lim.rlim_max, need) {
        Plan::Enough => Ok(()),
        Plan::Raise(to) => {
            let raised = libc::rlimit {
                rlim_cur: to,
                rlim_max: lim.rlim_max,
            };
            // SAFETY: as above.
            if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
                tracing::info!(
                    "raised the descriptor limit from {} to {to} ({n_agents} agents need about {need})",
                    lim.rlim_cur
                );
                Ok(())
            } else {
                Err(refusal(n_agents, need, lim.rlim_cur))
            }
        }
        Plan::Refuse => Err(refusal(n_agents, need, lim.rlim_max)),
    }
}

fn refusal(n_agents: usize, need: u64, limit: u64) -> anyhow::Error {
    formica_node::exit::bad_input(format!(
        "{n_agents} agents need about {need} file descriptors per process (the plant holds ports for every agent) and the limit is {limit}: raise it (`ulimit -n {need}`, or the hard limit in /etc/security/limits.conf) or fly fewer agents"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_soft_limit_is_raised_up_to_the_hard_one_or_the_run_refused() {
        // ulimit -n 64 with 32 agents: 576 needed.
        assert_eq!(needed(32), 576);
        assert_eq!(plan(64, 4096, needed(32)), Plan::Raise(576));
        assert_eq!(plan(64, 64, needed(32)), Plan::Refuse);
        assert_eq!(plan(1024, 1024, needed(1024)), Plan::Refuse);
        assert_eq!(plan(20000, 20000, needed(1024)), Plan::Enough);
    }

    #[test]
    fn the_budget_covers_what_the_plant_was_measured_to_use() {
        // Measured: 91 descriptors with 4 agents, 271 with 16.
        assert!(needed(4) >= 91 && needed(16) >= 271);
    }
}
