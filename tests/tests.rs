//! formica's multi-process integration tests: one test binary, modules by
//! subject (ripgrep's layout). Every test uses its own run directory and run
//! id, cleans up on drop, and is guarded by a watchdog instead of a timing
//! assertion.

mod util;

mod bounds;
mod cli_check;
mod hardening;
mod multihost;
mod obstacles;
mod programs;
mod python;
mod readme;
mod recording;
mod report;
mod run;
mod rust_agent;
mod scenarios;
mod supervise;
