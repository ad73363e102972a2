//! A run's identity as a spawned process receives it: the environment
//! variables the orchestrator sets for every agent process, the built-in
//! `formica agent` and a user's own program (`agents[].program`) alike.
//!
//! They are the whole contract a user's agent needs to join a swarm: which
//! run and agent it is, where the scenario and the run directory are, and
//! where iceoryx2 keeps the run's files. The Python package
//! (`python/formica/services.py`) and `formica_node::run_agent` read the same
//! names; a test holds the README to them.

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
/// iceoryx2's root directory for formica's runs (`/tmp/formica-<uid>/iceoryx2/`).
pub const IPC_ROOT: &str = "FORMICA_IPC_ROOT";
/// The run's iceoryx2 file prefix (`fm_<run>_`).
pub const IPC_PREFIX: &str = "FORMICA_IPC_PREFIX";

/// Every variable, in the order the README lists them.
pub const ALL: [&str; 7] = [
    RUN_ID, AGENT_ID, SCENARIO, RUN_DIR, CHAOS, IPC_ROOT, IPC_PREFIX,
];
