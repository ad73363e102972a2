//! The master's progress watch: a planner that has stopped getting the
//! formation anywhere is set aside for a plain way out.
//!
//! The avoidance planner decides one event at a time from what the camera
//! shows. Among several obstacles, or with the sector camera turning with
//! the robot, two of its decisions can take turns: the master steps one way
//! round an obstacle, a second one comes into view, it steps back, and so on
//! until the run ends (generated seed 7046: 60 s within 0.1 m of one point).
//! Or it heads for a point behind an obstacle and the safety filter lets it
//! crawl along the barrier at a few cm/s (seed 9100). No obstacle is touched,
//! but the goal is never reached.
//!
//! The watch notices that the distance to the waypoint has not shrunk by
//! [`PROGRESS_M`] in [`STALL_S`] of simulated time and calls an escape:
//! the master heads straight for its waypoint and its safety filter slides
//! it round whatever is in the way ([`crate::safety::SafetyFilter::sliding`]:
//! it turns its heading one way until it is free, so it follows the walls
//! in its way on one hand, as a bug algorithm does), with the formation in
//! single file behind it. The escape ends once the master is [`ESCAPE_M`]
//! nearer than where it stalled; the planner then takes over again, afresh.
//!
//! An escape that itself stalls turns the other way, and each such turn
//! is given twice as long as the last. Going round a wide obstacle takes the
//! master away from its waypoint for a while; with a fixed budget it gave up
//! each way before it came round the end and swung between the two for the
//! rest of the run (independent seed 251: a circle joined to an L, 1.8 m
//! wide). Doubling makes the sweep an iterative deepening: some attempt is
//! long enough to come round on the side that is open.
//!
//! Pure: time is the observation's simulated time, passed in.

/// Progress smaller than this does not count (m).
pub const PROGRESS_M: f64 = 0.25;
/// Simulated time without progress that calls an escape (s).
pub const STALL_S: f64 = 5.0;
/// How much nearer the escape must bring the master (m).
pub const ESCAPE_M: f64 = 1.0;
/// Nearer than this to its waypoint, the master is arriving, not stalled:
/// the reference gain slows it down there (m).
pub const ARRIVING_M: f64 = 1.0;
/// The first escape attempt's budget (s). Following a wall to a gap makes
/// little progress at first: with the stall time alone, the queue
/// scenario's master (0.15 m/s) turned back 0.2 m short of the gap it was
/// sliding to.
pub const FIRST_ATTEMPT_S: f64 = 2.0 * STALL_S;
/// Longest budget an escape attempt is given (s): the doubling stops here.
pub const LONGEST_ATTEMPT_S: f64 = 80.0;

/// What the watch says for this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Let the planner plan.
    Plan,
    /// Head straight for the waypoint, sliding round what is in the way.
    /// `turn_back` is true on the one tick an attempt is given up: slide
    /// the other way from now on.
    Escape { turn_back: bool },
}

/// An escape under way.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Escape {
    /// The distance to the waypoint that ends it.
    until_m: f64,
    /// How long the current attempt may go without progress.
    budget_s: f64,
}

/// The watch's memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProgressWatch {
    /// The waypoint watched and the nearest the master has come to it.
    waypoint: Option<u32>,
    best_m: f64,
    /// When `best_m` last improved by [`PROGRESS_M`].
    since_s: f64,
    escape: Option<Escape>,
}

impl ProgressWatch {
    /// One tick: `distance_m` to waypoint `waypoint` at time `t_s`;
    /// `moving` is false while the master holds still on purpose (done,
    /// turning in place, no position).
    pub fn update(&mut self, t_s: f64, waypoint: u32, distance_m: f64, moving: bool) -> Verdict {
        if self.waypoint != Some(waypoint) || !distance_m.is_finite() || !t_s.is_finite() {
            *self = Self {
                waypoint: Some(waypoint),
                best_m: distance_m,
                since_s: t_s,
                escape: None,
            };
        }
        if distance_m < self.best_m - PROGRESS_M || !moving || distance_m < ARRIVING_M {
            self.best_m = self.best_m.min(distance_m);
            self.since_s = t_s;
        }
        if let Some(e) = self.escape
            && (distance_m < e.until_m || !moving || distance_m < ARRIVING_M)
        {
            self.escape = None;
            self.since_s = t_s;
        }
        let budget_s = self.escape.map_or(STALL_S, |e| e.budget_s);
        let mut turn_back = false;
        if t_s - self.since_s > budget_s {
            self.since_s = t_s;
            self.escape = Some(match self.escape {
                // Stalled on the way out: the other way, for longer.
                Some(e) => {
                    turn_back = true;
                    Escape {
                        budget_s: (2.0 * e.budget_s).min(LONGEST_ATTEMPT_S),
                        ..e
                    }
                }
                None => Escape {
                    until_m: self.best_m - ESCAPE_M,
                    budget_s: FIRST_ATTEMPT_S,
                },
            });
        }
        match self.escape {
            Some(_) => Verdict::Escape { turn_back },
            None => Verdict::Plan,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fly the watch at 10 Hz over `distance(t)`.
    fn verdicts(seconds: f64, distance: impl Fn(f64) -> f64) -> Vec<(f64, Verdict)> {
        let mut w = ProgressWatch::default();
        (0..=(seconds * 10.0) as usize)
            .map(|k| {
                let t = k as f64 * 0.1;
                (t, w.update(t, 0, distance(t), true))
            })
            .collect()
    }

    #[test]
    fn steady_progress_never_escapes() {
        let v = verdicts(60.0, |t| 20.0 - 0.2 * t);
        assert!(v.iter().all(|(_, v)| *v == Verdict::Plan));
    }

    #[test]
    fn a_stall_escapes_after_the_stall_time_and_ends_once_nearer() {
        // Stuck at 6 m for 20 s, then closing at 0.2 m/s.
        let v = verdicts(40.0, |t| {
            if t < 20.0 {
                6.0
            } else {
                6.0 - 0.2 * (t - 20.0)
            }
        });
        let first = v.iter().find(|(_, v)| *v != Verdict::Plan).unwrap();
        assert!((first.0 - STALL_S).abs() < 0.15, "escaped at {}", first.0);
        assert_eq!(first.1, Verdict::Escape { turn_back: false });
        // Still stalled a stall time into the escape: the other way.
        let turned = v
            .iter()
            .find(|(_, v)| *v == Verdict::Escape { turn_back: true })
            .unwrap();
        assert!(
            (turned.0 - STALL_S - FIRST_ATTEMPT_S).abs() < 0.25,
            "turned at {}",
            turned.0
        );
        // Back to planning once 1 m nearer than the stall (at t = 25 s).
        let back = v
            .iter()
            .find(|(t, v)| *t > 20.0 && *v == Verdict::Plan)
            .unwrap();
        assert!((back.0 - 25.0).abs() < 0.15, "planning again at {}", back.0);
    }

    #[test]
    fn each_attempt_that_stalls_is_given_twice_as_long_up_to_the_longest() {
        let v = verdicts(400.0, |_| 6.0);
        let turns: Vec<f64> = v
            .iter()
            .filter(|(_, v)| *v == Verdict::Escape { turn_back: true })
            .map(|(t, _)| *t)
            .collect();
        // Escaped at the stall time, then each attempt twice the last.
        let gaps: Vec<f64> = std::iter::once(turns[0] - STALL_S)
            .chain(turns.windows(2).map(|w| w[1] - w[0]))
            .collect();
        let want = [FIRST_ATTEMPT_S, 20.0, 40.0, 80.0, 80.0];
        assert!(gaps.len() >= want.len(), "turns at {turns:?}");
        for (got, want) in gaps.iter().zip(want) {
            assert!((got - want).abs() < 0.25, "attempt gaps {gaps:?}");
        }
    }

    #[test]
    fn arriving_or_holding_still_is_not_a_stall() {
        let v = verdicts(60.0, |_| 0.5);
        assert!(v.iter().all(|(_, v)| *v == Verdict::Plan));
        let mut w = ProgressWatch::default();
        for k in 0..600 {
            assert_eq!(w.update(k as f64 * 0.1, 0, 5.0, false), Verdict::Plan);
        }
    }

    #[test]
    fn a_new_waypoint_starts_afresh() {
        let mut w = ProgressWatch::default();
        // Stalled on waypoint 0 for all but a tick of the stall time...
        let ticks = (STALL_S * 10.0) as usize - 1;
        for k in 0..ticks {
            w.update(k as f64 * 0.1, 0, 5.0, true);
        }
        // ...then waypoint 1 resets the clock: as long again is no stall.
        for k in ticks..2 * ticks {
            assert_eq!(w.update(k as f64 * 0.1, 1, 5.0, true), Verdict::Plan);
        }
    }
}
