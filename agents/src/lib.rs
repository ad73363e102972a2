//! An agent: the NI consensus formation controller of one robot.
//!
//! - [`controller`]: the control law (master tracking, slave consensus with
//!   next-position prediction, yaw consensus) — pure math, no IPC, no clock;
//! - [`formation`]: the time-varying formation schedule and its transitions;
//! - [`route`]: the master's waypoints, laps and goal;
//! - [`avoidance`]: obstacle avoidance by reshaping the formation (paper
//!   section VIII, generalised to N slaves) — pure geometry;
//! - [`faults`]: sensor faults on what the agent receives (chaos);
//!
//! No IPC here: the `formica agent` process that carries samples to and from
//! the controller is `formica_node::agent`.
pub mod avoidance;
pub mod controller;
pub mod faults;
pub mod formation;
pub mod memory;
pub mod route;
pub mod safety;
