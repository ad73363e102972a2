//! formica's runtime: how samples travel between the processes, and the
//! processes themselves.
//!
//! - [`services`]: run-scoped service names and one builder per service, so
//!   both ends agree on limits and QoS; [`signals`]: termination requests;
//!   [`clock`]: CLOCK_MONOTONIC stamps; [`latency`]: each process's latency
//!   histograms and their checkpoints; [`log`]: logging set-up;
//!   [`identity`]: the environment variables a spawned agent finds its run in;
//! - [`agent`], [`plant`], [`sense`]: the `formica agent`, `formica plant` and
//!   `formica sense` processes. Each is transport only: it opens its ports,
//!   waits, and hands samples to the pure code of `agents`, `plant-sim` and
//!   `sensing`, which know nothing of IPC.
pub mod agent;
pub mod clock;
pub mod identity;
pub mod latency;
pub mod log;
pub mod plant;
pub mod sense;
pub mod services;
pub mod signals;
