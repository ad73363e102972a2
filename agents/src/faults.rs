//! Sensor faults on what an agent receives — the relative position to its
//! leader and the leader's broadcast velocity — in PX4's vocabulary:
//! `noise`, `dropout`, `stuck`, `delay` (see `protocol::chaos`).
//!
//! A dropped reading is replaced by the last good one (the agent keeps
//! answering, as a real estimator holds its last fix; a missing answer would
//! only stall a lockstep plant for its deadline). Seeded: the same scenario
//! gives the same faulty readings. Pure: time arrives as the tick's `t_s`.

use std::collections::VecDeque;

use glam::DVec2;
use protocol::chaos::SensorFault;
use protocol::rng::Rng;

use crate::controller::Observation;

/// What a fault may change: the relative readings.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Reading {
    t_s: f64,
    leader_rel: Option<(DVec2, f64)>,
    leader_velocity_mps: DVec2,
}

/// The sensor faults of one agent over the run.
#[derive(Debug, Clone)]
pub struct SensorFaults {
    /// (start, end, fault), simulated seconds.
    windows: Vec<(f64, f64, SensorFault)>,
    rng: Rng,
    last_good: Option<Reading>,
    stuck_at: Option<Reading>,
    history: VecDeque<Reading>,
    longest_delay_s: f64,
}

impl SensorFaults {
    /// `faults`: (at, for, fault) as `ChaosPlan::sensor_faults` gives them.
    pub fn new(faults: &[(f64, f64, SensorFault)], seed: u64, agent: usize) -> Self {
        let longest_delay_s = faults
            .iter()
            .filter_map(|(_, _, f)| match f {
                SensorFault::Delay { delay_s } => Some(*delay_s),
                _ => None,
            })
            .fold(0.0, f64::max);
        Self {
            windows: faults.iter().map(|&(at, d, f)| (at, at + d, f)).collect(),
            rng: Rng::stream(seed, 2000 + agent as u64),
            last_good: None,
            stuck_at: None,
            history: VecDeque::new(),
            longest_delay_s,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    /// Apply the faults active at `obs.t_s` to `obs`, in place.
    pub fn apply(&mut self, obs: &mut Observation) {
        if self.windows.is_empty() {
            return;
        }
        let t = obs.t_s;
        let now = Reading {
            t_s: t,
            leader_rel: obs.leader_rel,
            leader_velocity_mps: obs.leader.velocity_mps,
        };
        if self.longest_delay_s > 0.0 {
            self.history.push_back(now);
            while self
                .history
                .front()
                .is_some_and(|r| r.t_s < t - self.longest_delay_s - 1e-9)
            {
                self.history.pop_front();
            }
        }
        let mut out = now;
        let mut stuck = false;
        for &(start, end, fault) in &self.windows {
            if !(start <= t && t < end) {
                continue;
            }
            match fault {
                SensorFault::Delay { delay_s } => {
                    // The newest reading at least `delay_s` old.
                    if let Some(r) = self
                        .history
                        .iter()
                        .rev()
                        .find(|r| r.t_s <= t - delay_s + 1e-9)
                    {
                        out = Reading { t_s: t, ..*r };
                    } else if let Some(first) = self.history.front() {
                        out = Reading { t_s: t, ..*first };
                    }
                }
                SensorFault::Stuck => {
                    stuck = true;
                    let frozen = *self.stuck_at.get_or_insert(out);
                    out = Reading { t_s: t, ..frozen };
                }
                SensorFault::Dropout { probability } => {
                    if self.rng.chance(probability)
                        && let Some(g) = self.last_good
                    {
                        out = Reading { t_s: t, ..g };
                    }
                }
                SensorFault::Noise { sigma_m } => {
                    let mut n = || DVec2::new(self.rng.normal(), self.rng.normal()) * sigma_m;
                    if let Some((rel, yaw)) = out.leader_rel {
                        out.leader_rel = Some((rel + n(), yaw));
                    }
                    out.leader_velocity_mps += n();
                }
            }
        }
        if !stuck {
            self.stuck_at = None;
        }
        self.last_good = Some(out);
        obs.leader_rel = out.leader_rel;
        obs.leader.velocity_mps = out.leader_velocity_mps;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::LeaderView;
    use protocol::wire::Obstacles;

    fn obs(t_s: f64, x: f64) -> Observation {
        Observation {
            t_s,
            yaw_rad: 0.0,
            absolute_position_m: None,
            leader_rel: Some((DVec2::new(x, 0.0), 0.0)),
            leader: LeaderView {
                velocity_mps: DVec2::new(x, 0.0),
                ..LeaderView::default()
            },
            obstacles: Obstacles::default(),
            ..Default::default()
        }
    }

    fn run(f: &mut SensorFaults, ticks: usize) -> Vec<f64> {
        (0..ticks)
            .map(|k| {
                let mut o = obs(k as f64 * 0.1, k as f64);
                f.apply(&mut o);
                o.leader_rel.unwrap().0.x
            })
            .collect()
    }

    #[test]
    fn outside_its_window_a_fault_does_nothing() {
        let mut f = SensorFaults::new(&[(5.0, 1.0, SensorFault::Stuck)], 1, 0);
        let xs = run(&mut f, 40);
        for (k, x) in xs.iter().enumerate() {
            let t = k as f64 * 0.1;
            if !(4.999..6.0).contains(&t) {
                assert_eq!(*x, k as f64, "tick {k}");
            }
        }
    }

    #[test]
    fn stuck_freezes_then_releases() {
        let mut f = SensorFaults::new(&[(1.0, 0.5, SensorFault::Stuck)], 1, 0);
        let xs = run(&mut f, 20);
        assert_eq!(&xs[10..15], &[10.0; 5]);
        assert_eq!(xs[16], 16.0);
    }

    #[test]
    fn delay_gives_the_reading_of_delay_ago() {
        let mut f = SensorFaults::new(&[(1.0, 1.0, SensorFault::Delay { delay_s: 0.3 })], 1, 0);
        let xs = run(&mut f, 30);
        assert_eq!(xs[15], 12.0);
        assert_eq!(xs[25], 25.0);
    }

    #[test]
    fn dropout_holds_the_last_good_reading_and_is_seeded() {
        let faults = [(0.0, 10.0, SensorFault::Dropout { probability: 0.5 })];
        let a = run(&mut SensorFaults::new(&faults, 3, 1), 100);
        let b = run(&mut SensorFaults::new(&faults, 3, 1), 100);
        assert_eq!(a, b);
        let held = a
            .iter()
            .enumerate()
            .filter(|(k, x)| **x != *k as f64)
            .count();
        assert!((20..80).contains(&held), "{held} of 100 held");
        // A held reading is always an earlier one.
        assert!(a.iter().enumerate().all(|(k, x)| *x <= k as f64));
    }

    #[test]
    fn noise_has_the_asked_spread() {
        let mut f = SensorFaults::new(&[(0.0, 1e9, SensorFault::Noise { sigma_m: 0.1 })], 9, 0);
        let errs: Vec<f64> = (0..4000)
            .map(|k| {
                let mut o = obs(k as f64 * 0.1, 0.0);
                f.apply(&mut o);
                o.leader_rel.unwrap().0.x
            })
            .collect();
        let var = errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64;
        assert!((var.sqrt() - 0.1).abs() < 0.01, "σ {}", var.sqrt());
    }
}
