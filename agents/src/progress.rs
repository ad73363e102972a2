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
//! is given twice as far as the last. Going round a wide obstacle takes the
//! master away from its waypoint for a while; with a fixed budget it gave up
//! each way before it came round the end and swung between the two for the
//! rest of the run (independent seed 251: a circle joined to an L, 1.8 m
//! wide). Doubling makes the sweep an iterative deepening: some attempt is
//! long enough to come round on the side that is open.
//!
//! An attempt is measured in ground covered, not in time: [`FIRST_ATTEMPT_M`]
//! of travel without progress, then twice that, and so on. In seconds, a
//! slow master was cut short: at 0.2 m/s a 10 s attempt is 2 m, and the same
//! seed 251's master gave up 1–2 m short of coming round a wall of three
//! obstacles on either side, and reached the goal out of time. A master
//! pressed still covers no ground: for it the attempt's budget is time, as
//! before ([`FIRST_ATTEMPT_S`], doubling), counted from when it last moved
//! [`PROGRESS_M`].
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
/// The first escape attempt's budget: ground covered without progress (m).
/// Following a wall to a gap makes little progress at first: with the
/// stall time alone, the queue scenario's master (0.15 m/s) turned back
/// 0.2 m short of the gap it was sliding to. 3 m is the 10 s it was given
/// then, at the default top speed of 0.3 m/s.
pub const FIRST_ATTEMPT_M: f64 = 3.0;
/// Longest budget an escape attempt is given (m): the doubling stops here.
pub const LONGEST_ATTEMPT_M: f64 = 24.0;
/// The first attempt's budget for a master pressed still (s): time, as
/// there is no ground covered to count. A slide out of a funnel starts
/// slowly: in 5 s the master of seed 251 had not moved 0.25 m.
pub const FIRST_ATTEMPT_S: f64 = 2.0 * STALL_S;
/// Longest time budget (s).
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
    /// How far the current attempt may go without progress (m).
    budget_m: f64,
    /// Ground covered since the attempt began or last made progress (m).
    travel_m: f64,
    /// How long the current attempt may go without moving (s).
    budget_s: f64,
}

/// The watch's memory.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProgressWatch {
    /// The waypoint watched and the nearest the master has come to it.
    waypoint: Option<u32>,
    best_m: f64,
    /// When `best_m` last improved by [`PROGRESS_M`] (or an escape ended):
    /// the planner's stall clock, not read during an escape.
    since_s: f64,
    escape: Option<Escape>,
    /// Where the master was last tick (for the ground covered).
    last: Option<[f64; 2]>,
    /// Where and when the master last moved [`PROGRESS_M`] from (or made
    /// progress, or began an attempt).
    still: ([f64; 2], f64),
}

impl ProgressWatch {
    /// One tick: at `position` (world, m), `distance_m` from waypoint
    /// `waypoint` at time `t_s`; `moving` is false while the master holds
    /// still on purpose (done, turning in place, no position).
    pub fn update(
        &mut self,
        t_s: f64,
        waypoint: u32,
        position: [f64; 2],
        distance_m: f64,
        moving: bool,
    ) -> Verdict {
        let finite =
            distance_m.is_finite() && t_s.is_finite() && position.iter().all(|x| x.is_finite());
        if self.waypoint != Some(waypoint) || !finite {
            *self = Self {
                waypoint: Some(waypoint),
                best_m: distance_m,
                since_s: t_s,
                escape: None,
                last: None,
                still: (position, t_s),
            };
        }
        let step = self.last.map_or(0.0, |l| dist(l, position));
        self.last = Some(position);
        if dist(self.still.0, position) >= PROGRESS_M || !moving {
            self.still = (position, t_s);
        }
        let progress = distance_m < self.best_m - PROGRESS_M || !moving || distance_m < ARRIVING_M;
        if progress {
            self.best_m = self.best_m.min(distance_m);
            self.since_s = t_s;
            self.still = (position, t_s);
        }
        if let Some(e) = self.escape
            && (distance_m < e.until_m || !moving || distance_m < ARRIVING_M)
        {
            self.escape = None;
            self.since_s = t_s;
        }
        let mut turn_back = false;
        match &mut self.escape {
            None => {
                if t_s - self.since_s > STALL_S {
                    self.still = (position, t_s);
                    self.escape = Some(Escape {
                        until_m: self.best_m - ESCAPE_M,
                        budget_m: FIRST_ATTEMPT_M,
                        travel_m: 0.0,
                        budget_s: FIRST_ATTEMPT_S,
                    });
                }
            }
            Some(e) => {
                e.travel_m = if progress { 0.0 } else { e.travel_m + step };
                let pressed = t_s - self.still.1 > e.budget_s;
                if e.travel_m > e.budget_m || pressed {
                    // Stalled on the way out: the other way, for longer.
                    turn_back = true;
                    e.budget_m = (2.0 * e.budget_m).min(LONGEST_ATTEMPT_M);
                    e.budget_s = (2.0 * e.budget_s).min(LONGEST_ATTEMPT_S);
                    e.travel_m = 0.0;
                    self.still = (position, t_s);
                }
            }
        }
        match self.escape {
            Some(_) => Verdict::Escape { turn_back },
            None => Verdict::Plan,
        }
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Fly the watch at 10 Hz over `distance(t)`, the master going round a
    /// 2 m circle at `speed_mps` (sliding along something, say).
    fn verdicts_at(
        seconds: f64,
        speed_mps: f64,
        distance: impl Fn(f64) -> f64,
    ) -> Vec<(f64, Verdict)> {
        let mut w = ProgressWatch::default();
        (0..=(seconds * 10.0) as usize)
            .map(|k| {
                let t = k as f64 * 0.1;
                let a = speed_mps * t / 2.0;
                let at = [2.0 * a.cos(), 2.0 * a.sin()];
                (t, w.update(t, 0, at, distance(t), true))
            })
            .collect()
    }

    /// The same at the default top speed, 0.3 m/s.
    fn verdicts(seconds: f64, distance: impl Fn(f64) -> f64) -> Vec<(f64, Verdict)> {
        verdicts_at(seconds, 0.3, distance)
    }

    fn turns(v: &[(f64, Verdict)]) -> Vec<f64> {
        v.iter()
            .filter(|(_, v)| *v == Verdict::Escape { turn_back: true })
            .map(|(t, _)| *t)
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
            (turned.0 - STALL_S - FIRST_ATTEMPT_M / 0.3).abs() < 0.25,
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
        let turns = turns(&v);
        // Escaped at the stall time, then each attempt twice the last: at
        // 0.3 m/s, 3 m is 10 s, and 24 m (the longest) 80 s.
        let gaps: Vec<f64> = std::iter::once(turns[0] - STALL_S)
            .chain(turns.windows(2).map(|w| w[1] - w[0]))
            .collect();
        let want = [10.0, 20.0, 40.0, 80.0, 80.0];
        assert!(gaps.len() >= want.len(), "turns at {turns:?}");
        for (got, want) in gaps.iter().zip(want) {
            assert!((got - want).abs() < 0.25, "attempt gaps {gaps:?}");
        }
    }

    #[test]
    fn a_slow_master_is_given_the_same_ground_not_the_same_time() {
        // At 0.1 m/s the first attempt's 3 m take 30 s.
        let turns = turns(&verdicts_at(60.0, 0.1, |_| 6.0));
        assert!(
            (turns[0] - STALL_S - 30.0).abs() < 0.25,
            "turned back at {turns:?}"
        );
    }

    #[test]
    fn a_master_pressed_still_is_given_time_not_ground() {
        // Not moving at all: no ground is covered, so each way is given
        // the time budget, doubling.
        let turns = turns(&verdicts_at(200.0, 0.0, |_| 6.0));
        let gaps: Vec<f64> = std::iter::once(turns[0] - STALL_S)
            .chain(turns.windows(2).map(|w| w[1] - w[0]))
            .collect();
        let want = [FIRST_ATTEMPT_S, 20.0, 40.0, 80.0];
        assert!(gaps.len() >= want.len(), "turned back at {turns:?}");
        for (got, want) in gaps.iter().zip(want) {
            assert!((got - want).abs() < 0.25, "turned back at {turns:?}");
        }
    }

    #[test]
    fn arriving_or_holding_still_is_not_a_stall() {
        let v = verdicts(60.0, |_| 0.5);
        assert!(v.iter().all(|(_, v)| *v == Verdict::Plan));
        let mut w = ProgressWatch::default();
        for k in 0..600 {
            assert_eq!(
                w.update(k as f64 * 0.1, 0, [0.0, 0.0], 5.0, false),
                Verdict::Plan
            );
        }
    }

    #[test]
    fn a_new_waypoint_starts_afresh() {
        let mut w = ProgressWatch::default();
        // Stalled on waypoint 0 for all but a tick of the stall time...
        let ticks = (STALL_S * 10.0) as usize - 1;
        for k in 0..ticks {
            w.update(k as f64 * 0.1, 0, [0.0, 0.0], 5.0, true);
        }
        // ...then waypoint 1 resets the clock: as long again is no stall.
        for k in ticks..2 * ticks {
            assert_eq!(
                w.update(k as f64 * 0.1, 1, [0.0, 0.0], 5.0, true),
                Verdict::Plan
            );
        }
    }
}
