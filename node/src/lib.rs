//! formica's runtime: how samples travel between the processes, and the
//! processes themselves.
//!
//! - [`services`]: run-scoped service names and one builder per service, so
//!   both ends agree on limits and QoS; [`signals`]: termination requests;
//!   [`clock`]: CLOCK_MONOTONIC stamps; [`latency`]: each process's latency
//!   histograms and their checkpoints; [`log`]: logging set-up; [`exit`]:
//!   the exit codes every formica process shares; [`bell`]: the futex
//!   doorbells the plant wakes Rust agents with, and their ready set;
//! - [`identity`]: the environment variables a spawned agent finds its run
//!   in, and [`run_agent`]: a user's own Rust agent program joins that run;
//! - [`agent`], [`plant`], [`sense`]: the `formica agent`, `formica plant` and
//!   `formica sense` processes. Each is transport only: it opens its ports,
//!   waits, and hands samples to the pure code of `agents`, `plant-sim` and
//!   `sensing`, which know nothing of IPC.
pub mod agent;
pub mod bell;
pub mod clock;
pub mod exit;
pub mod identity;
pub mod latency;
pub mod log;
pub mod plain;
pub mod plant;
pub mod run_dir;
pub mod sense;
pub mod services;
pub mod signals;

use std::process::ExitCode;

use agents::{AgentContext, Controller};
use protocol::scenario::Scenario;

/// A user's agent program: join the run `formica run` started this process
/// in (its identity is in the environment, see [`identity`]) as the agent
/// the scenario's `agents[].program` names, and fly the law `make` builds
/// until the run stops it, with the safety filter under its command
/// ([`agents::controller::Guarded`]). Supervision, chaos, slot resume,
/// latency and recording treat it as they treat the built-in agent, which
/// is this very loop flying [`agents::NiController`].
///
/// ```no_run
/// use agents::glam::DVec2;
/// use agents::{Command, Controller, Observation};
///
/// struct Hold;
/// impl Controller for Hold {
///     fn step(&mut self, _obs: &Observation) -> Command {
///         Command::velocity(DVec2::ZERO, 0.0)
///     }
/// }
///
/// fn main() -> std::process::ExitCode {
///     formica_node::run_agent(|_ctx| Hold)
/// }
/// ```
pub fn run_agent<C: Controller>(make: impl FnOnce(AgentContext<'_>) -> C) -> ExitCode {
    services::quiet_iceoryx2();
    signals::install();
    log::init(0);
    let joined = (|| {
        let who = identity::Identity::from_env().map_err(exit::bad_input)?;
        // The run directory's copy, checked whole by `formica run`.
        let scenario = Scenario::load_as_run(&who.scenario)
            .map_err(|e| exit::bad_input(format!("{}: {e}", identity::SCENARIO)))?;
        if who.agent_id >= scenario.n_agents() {
            return Err(exit::bad_input(format!(
                "{}={}: no such agent (the scenario has {})",
                identity::AGENT_ID,
                who.agent_id,
                scenario.n_agents()
            )));
        }
        let law = make(AgentContext {
            scenario: &scenario,
            id: who.agent_id,
        });
        // The safety layer goes under every law, the user's too.
        let law = agents::controller::Guarded::new(law, &scenario, who.agent_id);
        let cfg = agent::AgentConfig {
            run_id: who.run_id,
            id: who.agent_id,
            chaos: who.chaos,
            fixture: None,
            out_dir: who.run_dir.map(run_dir::RunDir::new),
            scenario: scenario.clone(),
        };
        agent::run(cfg, law)
    })();
    match joined {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => exit::report(&e),
    }
}
