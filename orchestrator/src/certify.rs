//! Certifying a scenario before it flies: every loop of every agent (x, y
//! and yaw), continuous and ZOH-discretised at the scenario's `dt`, and the
//! whole network's discretised closed loop.
//!
//! The network matrix couples each follower to its leader (`u_i = K_c(y_i −
//! y_l − …)`), so in a leader–follower tree it is block-triangular and its
//! spectrum is the union of the per-loop spectra; it is computed anyway, as
//! the independent check that the wiring did not create a loop the
//! per-agent certificate missed.

use std::collections::HashMap;

use nalgebra::DMatrix;
use plant_sim::report::LoopReport;
use plant_sim::ss::{DiscreteStateSpace, StateSpace};
use plant_sim::tf::TransferFunction;
use plant_sim::{models, ni};
use protocol::scenario::{Model, Scenario};
use serde::Serialize;

/// One loop of a scenario and its certificate: the same [`LoopReport`]
/// `formica check --tf` prints for a single plant, for this agent's axis.
#[derive(Debug, Clone, Serialize)]
pub struct LoopVerdict {
    pub agent: usize,
    pub axis: &'static str,
    /// The model's name, or `tf([num], [den])` for an inline one.
    pub model: String,
    #[serde(flatten)]
    pub report: LoopReport,
}

impl LoopVerdict {
    /// The continuous closed loop is stable.
    pub fn continuous_stable(&self) -> bool {
        self.report.closed_loop.stable
    }

    /// The loop discretised at the scenario's `dt` is stable; a plant that
    /// could not be discretised counts as unstable.
    pub fn discrete_stable(&self) -> bool {
        self.report.discrete.as_ref().is_some_and(|d| d.stable)
    }

    pub fn discrete_spectral_radius(&self) -> Option<f64> {
        self.report
            .discrete
            .as_ref()
            .and_then(|d| d.spectral_radius)
    }

    pub fn stable_gain_interval(&self) -> Option<[Option<f64>; 2]> {
        self.report.closed_loop.stable_gain_interval
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Verdict {
    pub stable: bool,
    pub summary: String,
    pub loops: Vec<LoopVerdict>,
    /// Spectral radius of the whole network's discretised closed loop.
    pub network_spectral_radius: Option<f64>,
    pub network_states: usize,
}

/// One loop of the network: agent, its leader, closed-loop matrix, and the
/// coupling to the leader's same axis.
type Block = (usize, Option<usize>, DMatrix<f64>, DMatrix<f64>);

/// One plant × constant-gain loop of a scenario (positive feedback
/// `u = K·y`), as `formica check SCENARIO` lists it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ScenarioLoop {
    pub agent: usize,
    pub axis: &'static str,
    pub model: Model,
    pub gain: f64,
}

/// Every loop of a scenario in the order `formica check` prints them: per
/// agent x, y and, when yaw is enabled, yaw; the master closes its loops
/// with the reference gains, a follower with its consensus gains. The HTML
/// report draws the same list, so the two can never disagree on which loops
/// exist.
pub(crate) fn scenario_loops(s: &Scenario) -> Vec<ScenarioLoop> {
    let mut loops = Vec::with_capacity(3 * s.n_agents());
    for (i, a) in s.agents.iter().enumerate() {
        let (kx, ky, kyaw) = if s.leader[i].is_none() {
            (s.k_r[0], s.k_r[1], s.yaw.k_r)
        } else {
            (a.k_c[0], a.k_c[1], s.yaw.k_c)
        };
        let mut push = |axis, model: &Model, gain| {
            loops.push(ScenarioLoop {
                agent: i,
                axis,
                model: model.clone(),
                gain,
            })
        };
        push("x", &a.model_x, kx);
        push("y", &a.model_y, ky);
        if s.yaw.enabled {
            push("yaw", &a.model_yaw, kyaw);
        }
    }
    loops
}

/// The certificate of one loop around `tf`, discretised by ZOH at `dt_s`.
pub(crate) fn loop_verdict(l: &ScenarioLoop, tf: &TransferFunction, dt_s: f64) -> LoopVerdict {
    let name = l.model.name().unwrap_or("custom");
    LoopVerdict {
        agent: l.agent,
        axis: l.axis,
        model: l.model.to_string(),
        report: plant_sim::report::loop_report(name, tf, l.gain, Some(dt_s)),
    }
}

/// A stable gain interval as `formica check` prints it: `(lo, hi)` to five
/// decimals, unbounded ends as `-inf` / `inf`, `none` without an interval.
pub(crate) fn interval_text(interval: Option<[Option<f64>; 2]>) -> String {
    interval.map_or("none".to_string(), |[lo, hi]| {
        let f = |x: Option<f64>, inf: &str| x.map_or(inf.to_string(), |x| format!("{x:.5}"));
        format!("({}, {})", f(lo, "-inf"), f(hi, "inf"))
    })
}

/// The plant's NI class as `formica check` prints it.
pub(crate) fn ni_class(v: &LoopVerdict) -> &'static str {
    if v.report.ni.sni {
        "SNI"
    } else if v.report.ni.ni {
        "NI"
    } else {
        "not NI"
    }
}

pub fn certify(s: &Scenario) -> Verdict {
    let mut loops = Vec::new();
    let mut problems = Vec::new();
    // Per-model discretisations are shared: a swarm has few distinct models.
    let mut cache: HashMap<String, Option<DiscreteStateSpace>> = HashMap::new();
    let mut reports: HashMap<(String, u64), LoopVerdict> = HashMap::new();
    let mut blocks: Vec<Block> = Vec::new();
    for l in scenario_loops(s) {
        let (i, axis, k) = (l.agent, l.axis, l.gain);
        let Ok(tf) = models::resolve(&l.model) else {
            problems.push(format!("agent {i} {axis}: unusable model {}", l.model));
            continue;
        };
        let dss = cache
            .entry(l.model.to_string())
            .or_insert_with(|| StateSpace::controllable(&tf).discretize_zoh(s.dt_s).ok())
            .clone();
        // A swarm has few distinct (plant, gain) pairs: certify each once.
        let key = (l.model.to_string(), k.to_bits());
        let mut v = reports
            .entry(key)
            .or_insert_with(|| loop_verdict(&l, &tf, s.dt_s))
            .clone();
        (v.agent, v.axis) = (i, axis);
        if !v.continuous_stable() || !v.discrete_stable() {
            problems.push(format!(
                "agent {i} {axis} ({}, K = {k}) is unstable{}",
                l.model,
                v.discrete_spectral_radius()
                    .map_or(String::new(), |r| format!(
                        " (discrete spectral radius {r:.6})"
                    ))
            ));
        }
        if let Some(d) = &dss
            && let Some(acl) = ni::discrete_closed_loop_matrix(d, k)
        {
            // Coupling to the leader's same axis: −K·Bd·C_leader.
            let coupling = d.bd() * d.c() * (-k);
            blocks.push((i, s.leader[i], acl, coupling));
        }
        loops.push(v);
    }
    let (network_spectral_radius, network_states) = network_radius(s, &blocks);
    if let Some(r) = network_spectral_radius
        && r >= 1.0
    {
        problems.push(format!(
            "the network's discrete closed loop has spectral radius {r:.6} ≥ 1"
        ));
    }
    let stable = problems.is_empty();
    Verdict {
        stable,
        summary: if stable {
            "every loop is stable".into()
        } else {
            problems.join("; ")
        },
        loops,
        network_spectral_radius,
        network_states,
    }
}

/// Assemble the network matrix (per agent, per axis block; a follower's
/// block row has its leader's same-axis coupling) and its spectral radius.
/// Skipped (None) above 1200 states, where the eigen-solve would dominate
/// and the block-triangular structure already gives the answer.
fn network_radius(s: &Scenario, blocks: &[Block]) -> (Option<f64>, usize) {
    let total: usize = blocks.iter().map(|b| b.2.nrows()).sum();
    if total == 0 || total > 1200 {
        return (None, total);
    }
    // Offsets of each (agent, axis-order) block.
    let mut offsets = Vec::with_capacity(blocks.len());
    let mut at = 0;
    for b in blocks {
        offsets.push(at);
        at += b.2.nrows();
    }
    let axes_per_agent = if s.yaw.enabled { 3 } else { 2 };
    let mut m = DMatrix::<f64>::zeros(total, total);
    for (bi, (agent, leader, acl, coupling)) in blocks.iter().enumerate() {
        let o = offsets[bi];
        m.view_mut((o, o), acl.shape()).copy_from(acl);
        if let Some(l) = leader {
            let axis = bi % axes_per_agent;
            let lb = l * axes_per_agent + axis;
            if lb < blocks.len() && blocks[lb].0 == *l && blocks[lb].2.nrows() == coupling.ncols() {
                let lo = offsets[lb];
                m.view_mut((o, lo), coupling.shape()).copy_from(coupling);
            }
        }
        let _ = agent;
    }
    // Bounded Schur sweeps (nalgebra's unbounded solve spun for minutes on
    // a generated scenario of four identical UAVs following one master). A
    // follower couples only to its leader, so the matrix is block
    // triangular in tree order and its eigenvalues are its diagonal
    // blocks': when the whole solve does not converge, they give the
    // spectral radius exactly.
    let rho = plant_sim::poly::spectral_radius(&m).or_else(|| {
        blocks
            .iter()
            .map(|b| plant_sim::poly::spectral_radius(&b.2))
            .try_fold(0.0, |acc: f64, r| r.map(|r| acc.max(r)))
    });
    (rho, total)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Generated seed 11 (four identical UAVs following one master) made
    /// nalgebra's unbounded Schur iteration spin for minutes inside
    /// `formica check` and every `formica run` of it.
    #[test]
    fn a_network_of_identical_followers_certifies() {
        let g = crate::generate::generate(11).expect("seed 11 draws");
        let v = certify(&g.scenario);
        let r = v
            .network_spectral_radius
            .expect("the network's spectral radius");
        assert!(r.is_finite() && r < 1.0, "{r}");
        assert!(v.stable, "{}", v.summary);
    }

    /// A user's own plant is certified as a named one is: an inline
    /// transfer function that the gains destabilise makes the verdict
    /// unstable (so `run` refuses it without `--force`), and one that is
    /// not a realisable plant is refused with the field named.
    #[test]
    fn an_inline_plant_is_certified_like_a_named_one() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-test1.toml");
        let text = std::fs::read_to_string(&path).unwrap();
        let with = |m: &str| {
            let t = text.replacen(
                "kind = \"ugv\"",
                &format!("kind = \"ugv\"\nmodel = {{ x = {m} }}"),
                1,
            );
            Scenario::parse("t.toml", &t).unwrap()
        };
        let ok = with("{ num = [0.05], den = [1.0, 0.5, 0.0] }");
        let v = certify(&ok);
        assert!(v.stable, "{}", v.summary);
        assert_eq!(v.loops[0].model, "tf([0.05], [1.0, 0.5, 0.0])");
        assert_eq!(v.loops[0].report.plant, "custom");
        // Positive feedback with a negative gain on an unstable pole: no gain
        // of that sign stabilises 1/(s − 2).
        let bad = with("{ num = [1.0], den = [1.0, -2.0] }");
        assert!(!certify(&bad).stable);
        let improper = with("{ num = [1.0, 0.0, 0.0], den = [1.0, 1.0] }");
        let e = crate::validate::validate_models(&improper, std::path::Path::new("t.toml"))
            .unwrap_err();
        assert!(
            e.starts_with("t.toml: agents[0].model.x: inline transfer function: improper"),
            "{e}"
        );
    }
}
