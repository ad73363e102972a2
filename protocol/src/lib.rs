//! The contract between formica's processes.
//!
//! - [`wire`]: the `#[repr(C)]` samples (world state, measurement, set point,
//!   agent state, obstacles) with their common header;
//! - [`services`]: run-scoped service names and one builder per service, so
//!   both ends agree on limits and QoS;
//! - [`scenario`]: the scenario schema every process reads its part of, and
//!   [`obstacles`]: its obstacles and cameras, and [`keys`]: the reference
//!   of every key a scenario file may hold;
//! - [`clock`]: CLOCK_MONOTONIC stamps for headers;
//! - [`chaos`]: faults on purpose, and [`rng`]: the seeded generator behind
//!   chaos, noise and placement.
//!
//! Every process crate depends on this one; it depends on nothing of ours.
pub mod chaos;
pub mod clock;
pub mod keys;
pub mod latency;
pub mod limits;
pub mod log;
pub mod obstacles;
pub mod rng;
pub mod scenario;
pub mod services;
pub mod signals;
pub mod wire;
