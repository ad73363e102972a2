//! The contract between formica's processes: what they say to each other.
//!
//! - [`wire`]: the `#[repr(C)]` samples (world state, measurement, set point,
//!   agent state, obstacles) with their common header;
//! - [`scenario`]: the scenario schema every process reads its part of, and
//!   [`obstacles`]: its obstacles and cameras, and [`keys`]: the reference
//!   of every key a scenario file may hold; [`limits`]: the bounds on them;
//! - [`chaos`]: faults on purpose, and [`rng`]: the seeded generator behind
//!   chaos, noise and placement.
//!
//! Every crate of formica depends on this one; it depends on nothing of ours,
//! and on iceoryx2 only with the `ipc` feature (which marks the wire types
//! `ZeroCopySend`): the math crates build without any IPC. How the samples
//! travel (services, signals, latency books) is `formica_node`.
pub mod chaos;
pub mod hosts;
pub mod keys;
pub mod limits;
pub mod obstacles;
pub mod rng;
pub mod role;
pub mod scenario;
pub mod wire;
