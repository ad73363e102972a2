//! A run's identity as a spawned process receives it: the environment
//! variables the orchestrator sets for every agent process, the built-in
//! `formica agent` and a user's own program (`agents[].program`) alike.
//!
//! They are the whole contract a user's agent needs to join a swarm: which
//! run and agent it is, where the scenario and the run directory are, and
//! where iceoryx2 keeps the run's files. The Python package
//! (`python/formica/services.py`) and `formica_node::run_agent` read the same
//! names ([`Identity::from_env`] for the latter); a test holds the README
//! to them.

use std::path::PathBuf;

/// The run id: scopes every service name, `formica/<run>/…`.
pub const RUN_ID: &str = "FORMICA_RUN_ID";
/// This process's agent id, `0..N`.
pub const AGENT_ID: &str = "FORMICA_AGENT_ID";
/// Absolute path of the run's scenario file (the copy in the run directory).
pub const SCENARIO: &str = "FORMICA_SCENARIO";
/// Absolute path of the run directory.
pub const RUN_DIR: &str = "FORMICA_RUN_DIR";
/// The run's extra `--chaos` spec; unset when there is none.
pub const CHAOS: &str = "FORMICA_CHAOS";
/// iceoryx2's root directory for formica's runs (`/dev/shm/formica-<uid>/iceoryx2/`).
pub const IPC_ROOT: &str = "FORMICA_IPC_ROOT";
/// The run's iceoryx2 file prefix (`fm_<run>_`).
pub const IPC_PREFIX: &str = "FORMICA_IPC_PREFIX";

/// Every variable, in the order the README lists them.
pub const ALL: [&str; 7] = [
    RUN_ID, AGENT_ID, SCENARIO, RUN_DIR, CHAOS, IPC_ROOT, IPC_PREFIX,
];

/// What a started program is told about itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub run_id: String,
    pub agent_id: usize,
    pub scenario: PathBuf,
    pub run_dir: Option<PathBuf>,
    pub chaos: Option<String>,
}

impl Identity {
    /// Read the identity from the environment; the error names the
    /// variable and says what to do.
    pub fn from_env() -> Result<Self, String> {
        Self::from_lookup(|k| std::env::var(k).ok())
    }

    fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Self, String> {
        let need = |k: &str| {
            get(k).filter(|v| !v.is_empty()).ok_or_else(|| {
                format!("{k} is not set: this program is an agent `formica run` starts (scenario key agents[].program)")
            })
        };
        let id = need(AGENT_ID)?;
        let agent_id = id
            .parse()
            .map_err(|_| format!("{AGENT_ID}={id:?}: not an agent index"))?;
        Ok(Self {
            run_id: need(RUN_ID)?,
            agent_id,
            scenario: PathBuf::from(need(SCENARIO)?),
            run_dir: get(RUN_DIR).filter(|v| !v.is_empty()).map(PathBuf::from),
            chaos: get(CHAOS).filter(|v| !v.is_empty()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_or_bad_variable_is_named() {
        let e = Identity::from_lookup(|_| None).unwrap_err();
        assert!(e.starts_with("FORMICA_AGENT_ID is not set"), "{e}");
        let e = Identity::from_lookup(|k| (k == AGENT_ID).then(|| "two".into())).unwrap_err();
        assert!(e.contains("\"two\": not an agent index"), "{e}");
        let ok = Identity::from_lookup(|k| match k {
            AGENT_ID => Some("3".into()),
            RUN_ID => Some("r1".into()),
            SCENARIO => Some("/tmp/s.toml".into()),
            _ => None,
        })
        .unwrap();
        assert_eq!((ok.agent_id, ok.run_dir, ok.chaos), (3, None, None));
    }
}
