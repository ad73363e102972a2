//! An agent: the NI consensus formation controller of one robot.
//!
//! - [`controller`]: the control law (master tracking, slave consensus with
//!   next-position prediction, yaw consensus) — pure math, no IPC, no clock;
//! - [`formation`]: the time-varying formation schedule and its transitions;
//! - [`route`]: the master's waypoints, laps and goal;
//! - [`avoidance`]: obstacle avoidance by reshaping the formation (paper
//!   section VIII, generalised to N slaves) — pure geometry;
//! - [`progress`]: the master's watch for a planner that gets nowhere;
//! - [`faults`]: sensor faults on what the agent receives (chaos);
//! - [`node`]: the [`Controller`] trait every control law implements (the NI
//!   law and a user's alike) and the [`AgentNode`] that steps one: which
//!   samples count, one-tick-late peers, resume, leader loss, faults;
//!
//! No IPC here: the `formica agent` process that carries samples to and from
//! the controller is `formica_node::agent`.
pub mod avoidance;
pub mod controller;
pub mod faults;
pub mod formation;
pub mod memory;
pub mod node;
pub mod progress;
pub mod route;
pub mod safety;

pub use controller::{Command, NiController, Observation};
/// The vector type of [`Observation`] and [`Command`], for a user's law.
pub use glam;
pub use node::{AgentContext, AgentNode, Controller};
