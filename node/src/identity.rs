//! Who a process is in its run, for a program the orchestrator starts from
//! a scenario's `program` key (a user's agent in Rust, Python or anything
//! else): the environment variables it is given. `formica run` sets them
//! for every agent it starts, built-in or not; [`Identity::from_env`] reads
//! them for [`crate::run_agent`].

use std::path::PathBuf;

/// The run's id (service names are `formica/<run>/…`).
pub const RUN_ID: &str = "FORMICA_RUN_ID";
/// Which agent this process is (0-based index into the scenario's agents).
pub const AGENT_ID: &str = "FORMICA_AGENT_ID";
/// The scenario file of the run (a validated copy in the run directory).
pub const SCENARIO: &str = "FORMICA_SCENARIO";
/// The run directory (latency histograms go to its `latency/`).
pub const RUN_DIR: &str = "FORMICA_RUN_DIR";
/// The run's extra chaos spec (`formica run --chaos`); unset when none.
pub const CHAOS: &str = "FORMICA_CHAOS";
/// iceoryx2's root directory for formica's runs (for non-Rust clients).
pub const IPC_ROOT: &str = "FORMICA_IPC_ROOT";
/// The run's iceoryx2 file prefix (for non-Rust clients).
pub const IPC_PREFIX: &str = "FORMICA_IPC_PREFIX";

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
