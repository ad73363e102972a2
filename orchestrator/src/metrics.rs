//! `metrics.json`: what a run did, computed from its recording alone, so a
//! multi-process run and the in-process run of the same scenario are judged
//! by the same code.

use plant_sim::record::Recording;
use protocol::scenario::{Route, Scenario};
use protocol::wire::Mode;
use serde::Serialize;
use sha2::{Digest, Sha256};

#[derive(Debug, Clone, Serialize)]
pub struct ErrorStats {
    pub max: f64,
    pub rms: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct AgentMetrics {
    pub id: usize,
    pub kind: &'static str,
    pub role: &'static str,
    pub leader: Option<usize>,
    pub restarts: u32,
    /// Slaves only: |y − y_leader − f| after `settle_s`.
    pub formation_error_m: Option<ErrorStats>,
    /// Distance travelled (m).
    pub distance_m: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Metrics {
    pub scenario: String,
    /// The run's id: its services are `formica/<run_id>/…`, its files `fm_<run_id>_…`.
    pub run_id: Option<String>,
    pub clock: &'static str,
    pub in_process: bool,
    pub ticks: u64,
    pub dt_s: f64,
    pub sim_s: f64,
    pub wall_s: f64,
    pub realtime_factor: f64,
    pub trajectory_sha256: String,
    pub agents: Vec<AgentMetrics>,
    /// Path routes: time the master finished its laps.
    pub lap_time_s: Option<f64>,
    /// Goal routes: time the master reached the goal.
    pub goal_time_s: Option<f64>,
    pub goal_reached: bool,
    /// Smallest gap between two robots' circles (negative: they overlapped).
    pub min_separation_m: Option<f64>,
    pub deadline_misses: u64,
    pub stale_setpoints: u64,
    pub rejected_samples: u64,
    /// Mode changes per agent: (tick, mode name).
    pub mode_changes: Vec<ModeChange>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModeChange {
    pub agent: usize,
    pub tick: u64,
    pub t_s: f64,
    pub mode: &'static str,
}

/// Counters that come from the processes, not the recording.
#[derive(Debug, Clone, Default)]
pub struct Counters {
    pub wall_s: f64,
    pub deadline_misses: u64,
    pub stale_setpoints: u64,
    pub rejected_samples: u64,
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

pub fn compute(
    s: &Scenario,
    rec: &Recording,
    clock: &'static str,
    in_process: bool,
    c: &Counters,
) -> Metrics {
    let n = s.n_agents();
    let settle_ticks = (s.settle_s / s.dt_s).round() as u64;
    let mut err_max = vec![0.0f64; n];
    let mut err_sq = vec![0.0f64; n];
    let mut err_count = vec![0u64; n];
    let mut distance = vec![0.0f64; n];
    let mut min_sep: Option<f64> = None;
    let mut done_tick: Option<u64> = None;
    let mut mode_changes = Vec::new();
    let mut last_mode: Vec<Option<u32>> = vec![None; n];

    for (fi, f) in rec.frames.iter().enumerate() {
        for i in 0..n {
            let p = f.states[i].position_m;
            if let Some(l) = s.leader[i]
                && f.tick >= settle_ticks
            {
                let q = f.states[l].position_m;
                let o = f.applied[i].offset_m;
                let e = ((p[0] - q[0] - o[0]).powi(2) + (p[1] - q[1] - o[1]).powi(2)).sqrt();
                err_max[i] = err_max[i].max(e);
                err_sq[i] += e * e;
                err_count[i] += 1;
            }
            if fi > 0 {
                let q = rec.frames[fi - 1].states[i].position_m;
                distance[i] += ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
            }
            let m = f.applied[i].mode;
            if last_mode[i] != Some(m) {
                if last_mode[i].is_some() || m != Mode::Formation as u32 {
                    mode_changes.push(ModeChange {
                        agent: i,
                        tick: f.tick,
                        t_s: f.tick as f64 * s.dt_s,
                        mode: Mode::try_from(m).map_or("unknown", Mode::name),
                    });
                }
                last_mode[i] = Some(m);
            }
        }
        if done_tick.is_none() && f.applied[s.master].mode == Mode::Done as u32 {
            done_tick = Some(f.tick);
        }
        let sep = min_separation(s, &f.states);
        min_sep = Some(min_sep.map_or(sep, |m: f64| m.min(sep)));
    }

    let agents = (0..n)
        .map(|i| {
            let a = &s.agents[i];
            AgentMetrics {
                id: i,
                kind: a.kind.name(),
                role: if i == s.master { "master" } else { "slave" },
                leader: s.leader[i],
                restarts: 0,
                formation_error_m: (s.leader[i].is_some() && err_count[i] > 0).then(|| {
                    ErrorStats {
                        max: err_max[i],
                        rms: (err_sq[i] / err_count[i] as f64).sqrt(),
                    }
                }),
                distance_m: distance[i],
            }
        })
        .collect();
    let done_s = done_tick.map(|t| t as f64 * s.dt_s);
    let ticks = rec.frames.len() as u64;
    let sim_s = ticks as f64 * s.dt_s;
    Metrics {
        scenario: s.name.clone(),
        run_id: None,
        clock,
        in_process,
        ticks,
        dt_s: s.dt_s,
        sim_s,
        wall_s: c.wall_s,
        realtime_factor: if c.wall_s > 0.0 {
            sim_s / c.wall_s
        } else {
            0.0
        },
        trajectory_sha256: sha256_hex(&rec.state_bytes()),
        agents,
        lap_time_s: matches!(s.route, Route::Path { .. })
            .then_some(done_s)
            .flatten(),
        goal_time_s: matches!(s.route, Route::Goal { .. })
            .then_some(done_s)
            .flatten(),
        goal_reached: done_s.is_some(),
        min_separation_m: min_sep,
        deadline_misses: c.deadline_misses,
        stale_setpoints: c.stale_setpoints,
        rejected_samples: c.rejected_samples,
        mode_changes,
    }
}

/// Smallest circle-to-circle gap among all robots of one tick. A uniform
/// grid keeps it near-linear for large swarms: only robots in neighbouring
/// cells can be closest once a first estimate bounds the search.
fn min_separation(s: &Scenario, states: &[protocol::wire::RobotState]) -> f64 {
    let n = states.len();
    if n < 2 {
        return f64::INFINITY;
    }
    let gap = |i: usize, j: usize| {
        let (p, q) = (states[i].position_m, states[j].position_m);
        ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
            - s.agents[i].radius_m
            - s.agents[j].radius_m
    };
    let brute = || {
        let mut best = f64::INFINITY;
        for i in 0..n {
            for j in i + 1..n {
                best = best.min(gap(i, j));
            }
        }
        best
    };
    if n <= 64 {
        return brute();
    }
    // Grid with cells of the largest diameter plus a margin: any pair closer
    // than `cell − 2·r_max` is in the same or an adjacent cell.
    let r_max = s.agents.iter().map(|a| a.radius_m).fold(0.0, f64::max);
    let cell = (4.0 * r_max).max(0.5);
    let mut cells: std::collections::HashMap<(i64, i64), Vec<usize>> =
        std::collections::HashMap::new();
    for (i, st) in states.iter().enumerate() {
        let key = (
            (st.position_m[0] / cell).floor() as i64,
            (st.position_m[1] / cell).floor() as i64,
        );
        cells.entry(key).or_default().push(i);
    }
    let mut best = f64::INFINITY;
    for (&(cx, cy), members) in &cells {
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(other) = cells.get(&(cx + dx, cy + dy)) {
                    for &i in members {
                        for &j in other {
                            if i < j {
                                best = best.min(gap(i, j));
                            }
                        }
                    }
                }
            }
        }
    }
    // Pairs in non-adjacent cells are at least `cell` apart, so a gap found
    // below `cell − 2·r_max` is the minimum; otherwise take the exact answer.
    if best < cell - 2.0 * r_max {
        best
    } else {
        brute()
    }
}
