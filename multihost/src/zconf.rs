//! Zenoh sessions as formica opens them, and the key expressions of a run.
//!
//! Every session binds only to the endpoints it is given (never every
//! interface), scouts neither by multicast nor by gossip, and has a short
//! lease, so that a lost host is noticed within about a second. A host's
//! daemon is a Zenoh router; its own gateways are its clients, and the home
//! gateway is a peer connected to every host's daemon: all of a run's
//! traffic to a host goes through that host's one endpoint.

use anyhow::{Context, Result};
use zenoh::{Config, Wait};

/// How a session takes part.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A host's daemon: listens, routes for its clients and peers.
    Router,
    /// The home gateway: connects to every host's daemon.
    Peer,
    /// A gateway on another host: connects to its daemon.
    Client,
}

/// Lease of a link in ms: a silent peer is gone after this (keep-alives go
/// 4 times per lease). A host that dies closes its connections and is seen
/// at once; the lease only bounds a host that goes silent (power, cable).
/// 1 s was too short on a loaded machine: a gateway starved of CPU for a
/// second lost its link and the ticks in flight with it.
pub const LEASE_MS: u64 = 3000;

pub fn open(mode: Mode, listen: &[String], connect: &[String]) -> Result<zenoh::Session> {
    let mut c = Config::default();
    let mut set = |k: &str, v: String| -> Result<()> {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    let list = |eps: &[String]| {
        let quoted: Vec<String> = eps.iter().map(|e| format!("{e:?}")).collect();
        format!("[{}]", quoted.join(","))
    };
    set(
        "mode",
        match mode {
            Mode::Router => "\"router\"",
            Mode::Peer => "\"peer\"",
            Mode::Client => "\"client\"",
        }
        .into(),
    )?;
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    set("listen/endpoints", list(listen))?;
    set("connect/endpoints", list(connect))?;
    // Start even if a host is not up yet, and keep trying to reach it: a
    // host that comes back is found again.
    set("connect/timeout_ms", "0".into())?;
    set("connect/exit_on_failure", "false".into())?;
    // Retry every 100 ms, at most every 500 ms: a host back from a restart
    // rejoins within about that.
    set(
        "connect/retry",
        "{period_init_ms: 100, period_max_ms: 500, period_increase_factor: 1.5}".into(),
    )?;
    set("transport/link/tx/lease", LEASE_MS.to_string())?;
    set("transport/link/tx/keep_alive", "4".into())?;
    // No admin space, no timestamps: nothing a run does not use.
    set("adminspace/enabled", "false".into())?;
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("open a Zenoh session (listen {listen:?}, connect {connect:?})"))
}

/// Key expressions. The run id is in every run-scoped key, so concurrent
/// runs through the same daemons never see each other's traffic.
pub mod key {
    /// Home → host `host`'s daemon: run set-up, starts, signals.
    pub fn control(host: &str) -> String {
        format!("formica/host/{host}/control")
    }
    /// Liveliness token of host `host`'s daemon.
    pub fn alive(host: &str) -> String {
        format!("formica/host/{host}/alive")
    }
    /// Liveliness token of a run's home gateway: a daemon ends its part of
    /// the run when it goes.
    pub fn home_alive(run: &str) -> String {
        format!("formica/run/{run}/home/alive")
    }
    /// Host → home: what became of its processes (JSON events).
    pub fn events(run: &str, host: &str) -> String {
        format!("formica/run/{run}/{host}/events")
    }
    /// Home → host: the tick's batch (measurements, obstacles).
    pub fn down(run: &str, host: &str) -> String {
        format!("formica/run/{run}/{host}/down")
    }
    /// Host → home: the tick's batch (set points, hellos).
    pub fn up(run: &str, host: &str) -> String {
        format!("formica/run/{run}/{host}/up")
    }
}
