//! Faults on purpose: the `--chaos` language, the `[[chaos]]` tables, and
//! the schedule they resolve to.
//!
//! Process faults (the orchestrator carries them out):
//! - `kill agent 2 at 10s`, `kill sense at 20s`, `kill plant at 25s`;
//! - `stop agent 1 at 15s for 2s` (SIGSTOP, then SIGCONT);
//! - `random 0.5/s seed 7 agents` — kills at Poisson times; optionally
//!   `agents 1,2,5`, `from 5s`, `until 50s`, and `count 50` for exactly 50
//!   kills at uniform times in the window (the rate is then ignored). The
//!   same seed gives the same times and targets.
//!
//! Sensor faults (the agent applies them to what it receives, in PX4's
//! vocabulary): `noise agent 1 0.05m at 10s for 5s`, `dropout agent 1 0.3 at
//! 10s for 5s`, `stuck agent 2 at 10s for 3s`, `delay agent 1 0.2s at 10s
//! for 5s`.
//!
//! Host faults (a run across hosts, `formica run --hosts`): `kill host b at
//! 20s` (its daemon kills the run's processes there and exits, as a host
//! that lost power), `partition host b at 10s for 2s` (the gateways drop
//! every sample to and from it).
//!
//! Several faults are separated by `;`. Times are simulated seconds (in
//! realtime, seconds since the start). `at` may be left out by `formica
//! chaos`, which means now. In lockstep a process fault lands on
//! [`fault_tick`] of its time, which the plant holds until it is carried
//! out ([`ChaosPlan::hold_ticks`]): the same plan gives the same run.
//! Every number is bounded (`crate::limits`): times at most a day, σ at
//! most 100 m, delays at most 60 s, rates at most 1000/s, at most 100 000
//! random kills.

use serde::Deserialize;

use crate::limits;
use crate::rng::Rng;
use crate::role::Role;

/// A sensor fault on what one agent receives.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum SensorFault {
    /// Gaussian noise of this σ on every relative position and velocity.
    Noise { sigma_m: f64 },
    /// Each measurement is lost with this probability.
    Dropout { probability: f64 },
    /// The values freeze at their last good reading.
    Stuck,
    /// Readings arrive this late.
    Delay { delay_s: f64 },
}

/// One fault.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum FaultKind {
    Kill,
    /// SIGSTOP for `for_s`, then SIGCONT.
    Stop {
        for_s: f64,
    },
    Sensor {
        fault: SensorFault,
        for_s: f64,
    },
}

impl FaultKind {
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::Kill => "kill",
            FaultKind::Stop { .. } => "stop",
            FaultKind::Sensor { fault, .. } => match fault {
                SensorFault::Noise { .. } => "noise",
                SensorFault::Dropout { .. } => "dropout",
                SensorFault::Stuck => "stuck",
                SensorFault::Delay { .. } => "delay",
            },
        }
    }
}

/// A scheduled fault: `at_s` `None` means as soon as possible.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Fault {
    pub target: Role,
    pub kind: FaultKind,
    pub at_s: Option<f64>,
}

/// A random fault process, expanded by [`Random::expand`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Random {
    pub rate_per_s: f64,
    pub seed: u64,
    /// Agent ids; empty means every agent.
    pub agents: Vec<usize>,
    pub from_s: f64,
    pub until_s: Option<f64>,
    /// Exactly this many kills, at uniform random times in the window (a
    /// Poisson process conditioned on its count), instead of a rate.
    pub count: Option<usize>,
}

impl Random {
    /// Kill times and targets over `[from_s, min(until_s, duration_s))`.
    pub fn expand(&self, n_agents: usize, duration_s: f64) -> Vec<Fault> {
        let pool: Vec<usize> = if self.agents.is_empty() {
            (0..n_agents).collect()
        } else {
            self.agents.clone()
        };
        let end = self.until_s.unwrap_or(duration_s).min(duration_s);
        let mut rng = Rng::stream(self.seed, 0xc4a0_5000);
        let mut out = Vec::new();
        let mut t = self.from_s;
        if pool.is_empty() || end <= self.from_s {
            return out;
        }
        if let Some(count) = self.count {
            let mut times: Vec<f64> = (0..count).map(|_| rng.uniform(self.from_s, end)).collect();
            times.sort_by(f64::total_cmp);
            return times
                .into_iter()
                .map(|at| Fault {
                    target: Role::Agent(pool[rng.below(pool.len())]),
                    kind: FaultKind::Kill,
                    at_s: Some(at),
                })
                .collect();
        }
        if self.rate_per_s <= 0.0 {
            return out;
        }
        loop {
            t += rng.exponential(self.rate_per_s);
            if t >= end || out.len() >= limits::MAX_RANDOM_FAULTS {
                return out;
            }
            out.push(Fault {
                target: Role::Agent(pool[rng.below(pool.len())]),
                kind: FaultKind::Kill,
                at_s: Some(t),
            });
        }
    }
}

/// A fault on a whole host of a run across hosts.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum HostFaultKind {
    Kill,
    /// Every sample to and from the host is dropped for `for_s`.
    Partition {
        for_s: f64,
    },
}

/// A host fault; the host by its name in the run's `--hosts` file
/// (checked against it when the run starts).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct HostFault {
    pub host: String,
    pub kind: HostFaultKind,
    pub at_s: Option<f64>,
}

/// Everything one spec or table list asks for.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ChaosPlan {
    pub faults: Vec<Fault>,
    pub random: Vec<Random>,
    pub hosts: Vec<HostFault>,
}

impl ChaosPlan {
    /// Every fault with its time, random ones expanded, in time order
    /// (stable: equal times keep the order given).
    pub fn schedule(&self, n_agents: usize, duration_s: f64) -> Vec<Fault> {
        let mut all: Vec<Fault> = self.faults.clone();
        for r in &self.random {
            all.extend(r.expand(n_agents, duration_s));
        }
        all.sort_by(|a, b| a.at_s.unwrap_or(0.0).total_cmp(&b.at_s.unwrap_or(0.0)));
        all
    }

    /// Lockstep: the ticks a process fault (kill, stop) of the schedule is
    /// due on, sorted and distinct. The plant holds each until the
    /// orchestrator has carried the fault out; both ends compute the ticks
    /// with [`fault_tick`] from the same plan.
    pub fn hold_ticks(&self, n_agents: usize, duration_s: f64, dt_s: f64) -> Vec<u64> {
        let mut ticks: Vec<u64> = self
            .schedule(n_agents, duration_s)
            .iter()
            .filter(|f| !matches!(f.kind, FaultKind::Sensor { .. }))
            .map(|f| fault_tick(f.at_s.unwrap_or(0.0), dt_s))
            .chain(
                self.hosts
                    .iter()
                    .map(|f| fault_tick(f.at_s.unwrap_or(0.0), dt_s)),
            )
            .collect();
        ticks.sort_unstable();
        ticks.dedup();
        ticks
    }

    pub fn extend(&mut self, other: ChaosPlan) {
        self.faults.extend(other.faults);
        self.random.extend(other.random);
        self.hosts.extend(other.hosts);
    }

    /// The host faults in time order.
    pub fn host_schedule(&self) -> Vec<HostFault> {
        let mut all = self.hosts.clone();
        all.sort_by(|a, b| a.at_s.unwrap_or(0.0).total_cmp(&b.at_s.unwrap_or(0.0)));
        all
    }

    /// The sensor faults on agent `id`, in time order.
    pub fn sensor_faults(&self, id: usize) -> Vec<(f64, f64, SensorFault)> {
        self.faults
            .iter()
            .filter_map(|f| match (f.target, f.kind) {
                (Role::Agent(a), FaultKind::Sensor { fault, for_s }) if a == id => {
                    Some((f.at_s.unwrap_or(0.0), for_s, fault))
                }
                _ => None,
            })
            .collect()
    }
}

/// The first tick at or after simulated time `at_s` (a fault "at 1s" with
/// `dt_s = 0.01` lands on tick 100: before the plant publishes it).
/// Rounding slack of 1e-9 ticks, so `0.3 / 0.1` is tick 3, not 4.
pub fn fault_tick(at_s: f64, dt_s: f64) -> u64 {
    (at_s / dt_s - 1e-9).ceil().max(0.0) as u64
}

/// Why a fault spec cannot be read: the offending word and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("chaos spec {spec:?}: {message}")]
pub struct ChaosError {
    pub spec: String,
    pub message: String,
}

/// A time: `at` and `for` become wall-clock `Duration`s and `Instant`s in
/// the orchestrator, so they are bounded like every time
/// ([`limits::MAX_TIME_S`]).
fn seconds(word: &str) -> Result<f64, String> {
    let v: f64 = word
        .strip_suffix('s')
        .unwrap_or(word)
        .parse()
        .map_err(|_| format!("{word:?} is not a time like 1.5s"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("{word:?}: a time must be finite and ≥ 0"));
    }
    if v > limits::MAX_TIME_S {
        return Err(format!(
            "{word:?}: at most {} s (one day)",
            limits::MAX_TIME_S
        ));
    }
    Ok(v)
}

fn metres(word: &str) -> Option<f64> {
    let v: f64 = word.strip_suffix('m').unwrap_or(word).parse().ok()?;
    (v.is_finite() && v >= 0.0).then_some(v)
}

/// Parse a `;`-separated list of faults. `n_agents` bounds the agent ids.
pub fn parse(spec: &str, n_agents: usize) -> Result<ChaosPlan, ChaosError> {
    let mut plan = ChaosPlan::default();
    for one in spec.split(';').map(str::trim).filter(|s| !s.is_empty()) {
        let e = |m: String| ChaosError {
            spec: one.to_string(),
            message: m,
        };
        let w: Vec<&str> = one.split_whitespace().collect();
        let mut i = 0;
        let next = |i: &mut usize, what: &str| -> Result<&str, ChaosError> {
            let v = w
                .get(*i)
                .copied()
                .ok_or_else(|| e(format!("expected {what} after {:?}", w[..*i].join(" "))))?;
            *i += 1;
            Ok(v)
        };
        let verb = next(&mut i, "a fault")?;
        if verb == "random" {
            let rate_word = next(&mut i, "a rate like 0.5/s")?;
            let rate_per_s = rate_word
                .strip_suffix("/s")
                .and_then(|r| r.parse::<f64>().ok())
                .filter(|r| r.is_finite() && *r > 0.0)
                .ok_or_else(|| {
                    e(format!(
                        "rate {rate_word:?}: write a positive rate like 0.5/s"
                    ))
                })?;
            if rate_per_s > limits::MAX_FAULT_RATE_PER_S {
                return Err(e(format!(
                    "rate {rate_word:?}: at most {}/s",
                    limits::MAX_FAULT_RATE_PER_S
                )));
            }
            let mut r = Random {
                rate_per_s,
                seed: 0,
                agents: Vec::new(),
                from_s: 0.0,
                until_s: None,
                count: None,
            };
            let mut has_targets = false;
            while i < w.len() {
                match next(&mut i, "a word")? {
                    "seed" => {
                        let v = next(&mut i, "a seed")?;
                        r.seed = v
                            .parse()
                            .map_err(|_| e(format!("seed {v:?}: not an integer")))?;
                    }
                    "agents" => {
                        has_targets = true;
                        if let Some(list) = w
                            .get(i)
                            .filter(|v| v.chars().next().is_some_and(|c| c.is_ascii_digit()))
                        {
                            i += 1;
                            for id in list.split(',') {
                                let a: usize =
                                    id.parse().map_err(|_| e(format!("agent id {id:?}")))?;
                                if a >= n_agents {
                                    return Err(e(format!(
                                        "agent {a} does not exist (ids 0..{n_agents})"
                                    )));
                                }
                                r.agents.push(a);
                            }
                        }
                    }
                    "from" => {
                        let v = next(&mut i, "a time")?;
                        r.from_s = seconds(v).map_err(|m| e(format!("from: {m}")))?;
                    }
                    "until" => {
                        let v = next(&mut i, "a time")?;
                        r.until_s = Some(seconds(v).map_err(|m| e(format!("until: {m}")))?);
                    }
                    "count" => {
                        let v = next(&mut i, "a number of kills")?;
                        let count: usize = v
                            .parse()
                            .map_err(|_| e(format!("count {v:?}: not a whole number")))?;
                        if count > limits::MAX_RANDOM_FAULTS {
                            return Err(e(format!(
                                "count {count}: at most {}",
                                limits::MAX_RANDOM_FAULTS
                            )));
                        }
                        r.count = Some(count);
                    }
                    other => {
                        return Err(e(format!(
                            "unexpected {other:?}: use seed N, agents [ids], from Ts, until Ts, count N"
                        )));
                    }
                }
            }
            if !has_targets {
                return Err(e("name the targets: `agents` or `agents 1,2`".into()));
            }
            if let Some(until) = r.until_s
                && until <= r.from_s
            {
                return Err(e(format!(
                    "from {}s is not before until {until}s: the window is empty",
                    r.from_s
                )));
            }
            plan.random.push(r);
            continue;
        }
        if verb == "partition" || w.get(i) == Some(&"host") {
            plan.hosts.push(host_fault(verb, &w, i).map_err(e)?);
            continue;
        }
        let target = match next(&mut i, "a target")? {
            "agent" => {
                let v = next(&mut i, "an agent id")?;
                let a: usize = v.parse().map_err(|_| e(format!("agent id {v:?}")))?;
                if a >= n_agents {
                    return Err(e(format!("agent {a} does not exist (ids 0..{n_agents})")));
                }
                Role::Agent(a)
            }
            "sense" | "detector" => Role::Sense,
            "plant" => Role::Plant,
            other => {
                return Err(e(format!(
                    "target {other:?}: use agent N, sense, plant or host NAME"
                )));
            }
        };
        // The fault's own argument, if it has one.
        let sensor = match verb {
            "kill" | "stop" => None,
            "noise" => {
                let v = next(&mut i, "a σ like 0.05m")?;
                let sigma_m = metres(v).ok_or_else(|| e(format!("σ {v:?}")))?;
                // σ near f64::MAX overflows the controller to NaN.
                if sigma_m > limits::MAX_NOISE_M {
                    return Err(e(format!("σ {v:?}: at most {} m", limits::MAX_NOISE_M)));
                }
                Some(SensorFault::Noise { sigma_m })
            }
            "dropout" => {
                let v = next(&mut i, "a probability like 0.3")?;
                let p: f64 = v.parse().map_err(|_| e(format!("probability {v:?}")))?;
                if !(0.0..=1.0).contains(&p) {
                    return Err(e(format!("probability {p} is not in [0, 1]")));
                }
                Some(SensorFault::Dropout { probability: p })
            }
            "stuck" => Some(SensorFault::Stuck),
            "delay" => {
                let v = next(&mut i, "a delay like 0.2s")?;
                let delay_s = seconds(v).map_err(|m| e(format!("delay: {m}")))?;
                // The agent keeps every reading of the delay's span.
                if delay_s > limits::MAX_DELAY_S {
                    return Err(e(format!("delay {v:?}: at most {} s", limits::MAX_DELAY_S)));
                }
                Some(SensorFault::Delay { delay_s })
            }
            other => {
                return Err(e(format!(
                    "unknown fault {other:?}: use kill, stop, noise, dropout, stuck, delay or random"
                )));
            }
        };
        let mut at_s = None;
        let mut for_s = None;
        while i < w.len() {
            match next(&mut i, "a word")? {
                "at" => {
                    let v = next(&mut i, "a time")?;
                    at_s = Some(seconds(v).map_err(|m| e(format!("at: {m}")))?);
                }
                "for" => {
                    let v = next(&mut i, "a duration")?;
                    let d = seconds(v).map_err(|m| e(format!("for: {m}")))?;
                    if d <= 0.0 {
                        return Err(e(format!("for: duration {v:?} must be positive")));
                    }
                    for_s = Some(d);
                }
                other => return Err(e(format!("unexpected {other:?}: use at Ts, for Ts"))),
            }
        }
        let kind = match (verb, sensor) {
            ("kill", _) => {
                if for_s.is_some() {
                    return Err(e("a kill has no duration (the process is restarted)".into()));
                }
                FaultKind::Kill
            }
            ("stop", _) => FaultKind::Stop {
                for_s: for_s.ok_or_else(|| e("a stop needs `for Ts`".into()))?,
            },
            (_, Some(fault)) => {
                if !matches!(target, Role::Agent(_)) {
                    return Err(e(
                        "sensor faults hit an agent's measurements: use agent N".into()
                    ));
                }
                FaultKind::Sensor {
                    fault,
                    for_s: for_s.ok_or_else(|| e("a sensor fault needs `for Ts`".into()))?,
                }
            }
            _ => unreachable!("verbs are matched above"),
        };
        plan.faults.push(Fault { target, kind, at_s });
    }
    Ok(plan)
}

/// `kill host b at 20s`, `partition host b at 10s for 2s` (`w[i]` is the
/// word after the verb).
fn host_fault(verb: &str, w: &[&str], mut i: usize) -> Result<HostFault, String> {
    if w.get(i) != Some(&"host") {
        return Err("a partition cuts off a host: partition host NAME for Ts".into());
    }
    i += 1;
    let host = w
        .get(i)
        .ok_or("expected a host name after `host`")?
        .to_string();
    crate::hosts::check_name(&host)?;
    i += 1;
    let (mut at_s, mut for_s) = (None, None);
    while i < w.len() {
        let word = w[i];
        let v = w
            .get(i + 1)
            .ok_or(format!("expected a time after {word:?}"))?;
        match word {
            "at" => at_s = Some(seconds(v).map_err(|m| format!("at: {m}"))?),
            "for" => {
                let d = seconds(v).map_err(|m| format!("for: {m}"))?;
                if d <= 0.0 {
                    return Err(format!("for: duration {v:?} must be positive"));
                }
                for_s = Some(d);
            }
            other => return Err(format!("unexpected {other:?}: use at Ts, for Ts")),
        }
        i += 2;
    }
    let kind = match verb {
        "kill" if for_s.is_none() => HostFaultKind::Kill,
        "kill" => {
            return Err(
                "a host kill has no duration (start its `formica host` again to bring it back)"
                    .into(),
            );
        }
        "partition" => HostFaultKind::Partition {
            for_s: for_s.ok_or("a partition needs `for Ts`")?,
        },
        other => {
            return Err(format!(
                "{other:?} does not apply to a host: use kill host NAME or partition host NAME for Ts"
            ));
        }
    };
    Ok(HostFault { host, kind, at_s })
}

/// A `[[chaos]]` table: the same faults as the spec language, one per table.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFault {
    /// The fault in the spec language, e.g. `"kill agent 2 at 10s"`.
    pub fault: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_faults_parse_and_are_held_for() {
        let p = parse("kill host b at 20s; partition host c-2 at 10s for 2s", 3).unwrap();
        assert_eq!(
            p.host_schedule(),
            vec![
                HostFault {
                    host: "c-2".into(),
                    kind: HostFaultKind::Partition { for_s: 2.0 },
                    at_s: Some(10.0)
                },
                HostFault {
                    host: "b".into(),
                    kind: HostFaultKind::Kill,
                    at_s: Some(20.0)
                },
            ]
        );
        assert!(p.faults.is_empty());
        assert_eq!(p.hold_ticks(3, 30.0, 0.01), vec![1000, 2000]);
        for (bad, want) in [
            ("partition host b at 1s", "needs `for Ts`"),
            ("kill host b for 2s", "no duration"),
            ("partition agent 1 for 2s", "cuts off a host"),
            ("stop host b for 2s", "does not apply to a host"),
            ("kill host B", "a-z"),
            ("kill host", "expected a host name"),
            ("kill host b at", "expected a time"),
        ] {
            let e = parse(bad, 3).unwrap_err().to_string();
            assert!(e.contains(want), "{bad}: {e}");
        }
    }

    #[test]
    fn the_issue_examples_parse() {
        let p = parse(
            "kill agent 2 at 10s; stop agent 1 at 15s for 2s; kill sense at 20s; kill plant at 25s; random 0.5/s seed 7 agents",
            4,
        )
        .unwrap();
        assert_eq!(p.faults.len(), 4);
        assert_eq!(
            p.faults[1],
            Fault {
                target: Role::Agent(1),
                kind: FaultKind::Stop { for_s: 2.0 },
                at_s: Some(15.0)
            }
        );
        assert_eq!(p.faults[2].target, Role::Sense);
        assert_eq!(p.random[0].seed, 7);
    }

    #[test]
    fn sensor_faults_parse() {
        let p = parse(
            "noise agent 1 0.05m at 10s for 5s; dropout agent 1 0.3 at 1s for 2s; stuck agent 0 at 3s for 1s; delay agent 1 0.2s at 0s for 9s",
            2,
        )
        .unwrap();
        let f = p.sensor_faults(1);
        assert_eq!(f.len(), 3);
        assert_eq!(f[0], (10.0, 5.0, SensorFault::Noise { sigma_m: 0.05 }));
        assert_eq!(p.sensor_faults(0)[0].2, SensorFault::Stuck);
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        for (spec, expect) in [
            ("kill agent 9 at 1s", "does not exist"),
            ("explode agent 1", "unknown fault"),
            ("stop agent 1 at 2s", "needs `for"),
            ("random fast seed 1 agents", "rate"),
            ("random 1/s seed 1", "targets"),
            ("noise plant 0.1m at 1s for 1s", "agent N"),
            ("kill agent 1 at soon", "time"),
            ("dropout agent 1 1.5 at 1s for 1s", "[0, 1]"),
            // Times become Durations: a huge one panicked the orchestrator.
            ("stop agent 1 at 0.5s for 1e300s", "one day"),
            ("kill agent 1 at 1e300s", "one day"),
            ("noise agent 1 1e308m at 1s for 1s", "at most 100 m"),
            ("delay agent 1 100s at 1s for 1s", "at most 60 s"),
            ("random 1e300/s seed 1 agents", "at most 1000/s"),
            (
                "random 1/s seed 1 agents count 99999999999",
                "at most 100000",
            ),
            (
                "random 1/s seed 1 agents from 10s until 5s",
                "not before until",
            ),
        ] {
            let err = parse(spec, 3).unwrap_err();
            assert!(err.to_string().contains(expect), "{spec}: {err}");
        }
    }

    #[test]
    fn faults_land_on_the_first_tick_at_their_time() {
        assert_eq!(fault_tick(1.0, 0.01), 100);
        assert_eq!(fault_tick(0.3, 0.1), 3);
        assert_eq!(fault_tick(0.0, 0.01), 0);
        assert_eq!(fault_tick(1.005, 0.01), 101);
        let p = parse(
            "kill agent 1 at 1s; stop agent 0 at 1s for 1s; noise agent 1 0.1m at 2s for 1s; kill plant at 0.5s",
            2,
        )
        .unwrap();
        // Sensor faults are the agent's own: no hold.
        assert_eq!(p.hold_ticks(2, 10.0, 0.01), vec![50, 100]);
    }

    #[test]
    fn random_faults_are_seeded_and_inside_the_window() {
        let r = Random {
            rate_per_s: 0.8,
            seed: 7,
            agents: vec![],
            from_s: 2.0,
            until_s: None,
            count: None,
        };
        let exact = Random {
            count: Some(50),
            ..r.clone()
        }
        .expand(10, 60.0);
        assert_eq!(exact.len(), 50);
        assert!(exact.iter().all(|f| (2.0..60.0).contains(&f.at_s.unwrap())));
        let a = r.expand(10, 60.0);
        let b = r.expand(10, 60.0);
        let c = Random {
            seed: 8,
            ..r.clone()
        }
        .expand(10, 60.0);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|f| (2.0..60.0).contains(&f.at_s.unwrap())));
        // 0.8/s over 58 s: about 46 kills; a Poisson count far from that
        // would mean the generator is wrong.
        assert!((25..70).contains(&a.len()), "{}", a.len());
        assert!(a.windows(2).all(|w| w[0].at_s <= w[1].at_s));
    }
}
