//! The orchestrator's library: everything `formica` does besides parsing
//! its command line (`main.rs`). Running a swarm ([`run`], [`spawn`],
//! [`supervise`]), judging it ([`metrics`], [`safety`], [`report`]), its
//! record ([`rundir`], [`recording`]), certification ([`certify`],
//! [`check`]), scenarios ([`validate`], [`generate`]), the in-process runner
//! ([`inprocess`]) and measurement ([`bench`]).

pub mod bench;
pub mod certify;
pub mod check;
pub use formica_node::exit;
pub mod fds;
pub mod generate;
pub mod hosts;
pub mod hygiene;
pub mod inprocess;
pub mod layout;
pub mod metrics;
pub mod recording;
pub mod report;
pub mod roles;
pub mod run;
pub mod rundir;
pub mod safety;
pub mod spawn;
pub mod supervise;
pub mod top;
pub mod validate;
