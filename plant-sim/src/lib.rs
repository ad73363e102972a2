//! Plant models and their analysis: transfer functions → exact discrete
//! state space, and the negative-imaginary (NI) certificate of a loop.
//!
//! Data flow: a [`tf::TransferFunction`] (parsed, or a named model from
//! [`models`]) is realised in [`ss`] and discretised by exact zero-order
//! hold for stepping; [`ni`] answers the questions the paper answers by eye
//! on a Nyquist plot — is `P` (S)NI, where does `Im P(jω)` change sign, which
//! constant gains are stable, continuous and at `dt` — from polynomial roots
//! ([`poly`]) instead of frequency grids; [`report`] gathers one loop's
//! answers for people and for JSON; [`node`] is the plant's tick (what
//! drives each robot: its answer, a held one, or a brake).
//!
//! Everything here is pure: no IPC, no clock. Time enters only as `dt`. The
//! `formica plant` process around the [`world`] is `formica_node::plant`.

pub mod models;
pub mod ni;
pub mod node;
pub mod poly;
pub mod proximity;
pub mod record;
pub mod report;
pub mod ss;
pub mod tf;
pub mod world;
