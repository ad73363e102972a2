//! The master's route: waypoints in order within a tolerance, laps or a goal.

use glam::DVec2;

/// Progress of the master along its route. Pure state machine: advance it
/// with the current position and the tick's time.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteTracker {
    waypoints: Vec<DVec2>,
    tolerance_m: f64,
    laps: u32,
    closes_loop: bool,
    /// Index of the waypoint the master heads for.
    target: usize,
    /// Completed laps.
    lap: u32,
    /// Waypoints reached since the lap started.
    reached_in_lap: usize,
    /// Time the current lap started (the first arrival at waypoint 0).
    lap_started_s: Option<f64>,
    /// Durations of completed laps.
    lap_times_s: Vec<f64>,
    done: bool,
}

/// Where a route stands after an update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RouteStatus {
    pub target: DVec2,
    pub target_index: u32,
    pub lap: u32,
    pub done: bool,
}

impl RouteTracker {
    /// `closes_loop`: a path lap ends back at waypoint 0; a goal does not.
    pub fn new(waypoints: Vec<DVec2>, tolerance_m: f64, laps: u32, closes_loop: bool) -> Self {
        assert!(!waypoints.is_empty(), "a route needs a waypoint");
        Self {
            waypoints,
            tolerance_m,
            laps: laps.max(1),
            closes_loop,
            target: 0,
            lap: 0,
            reached_in_lap: 0,
            lap_started_s: None,
            lap_times_s: Vec::new(),
            done: false,
        }
    }

    /// Resume at a given waypoint index, lap and progress in the lap (slot
    /// recovery after a restart). The lap's time then counts from `t_s`:
    /// when it started is not part of the slot.
    pub fn resume(&mut self, target_index: u32, lap: u32, progress: u32, done: bool, t_s: f64) {
        self.target = (target_index as usize).min(self.waypoints.len() - 1);
        self.lap = lap;
        self.done = done;
        self.reached_in_lap = progress as usize;
        self.lap_started_s = (progress > 0).then_some(t_s);
    }

    /// Waypoints reached in the current lap.
    pub fn progress(&self) -> u32 {
        self.reached_in_lap as u32
    }

    /// Advance with the master's position at time `t_s`.
    pub fn update(&mut self, position: DVec2, t_s: f64) -> RouteStatus {
        let n = self.waypoints.len();
        // Several waypoints may be within tolerance at once; take them all.
        for _ in 0..n {
            if self.done || position.distance(self.waypoints[self.target]) >= self.tolerance_m {
                break;
            }
            if self.target == 0 {
                match self.lap_started_s {
                    None => self.lap_started_s = Some(t_s),
                    Some(start) if self.reached_in_lap >= n => {
                        self.lap_times_s.push(t_s - start);
                        self.lap += 1;
                        self.lap_started_s = Some(t_s);
                        self.reached_in_lap = 0;
                    }
                    Some(_) => {}
                }
            }
            self.reached_in_lap += 1;
            if !self.closes_loop {
                if self.target + 1 == n {
                    self.done = true;
                    self.lap = 1;
                    self.lap_times_s.push(t_s);
                    break;
                }
                self.target += 1;
            } else {
                if self.lap >= self.laps {
                    self.done = true;
                    break;
                }
                self.target = (self.target + 1) % n;
            }
        }
        self.status()
    }

    pub fn status(&self) -> RouteStatus {
        RouteStatus {
            target: self.waypoints[self.target],
            target_index: self.target as u32,
            lap: self.lap,
            done: self.done,
        }
    }

    pub fn lap_times_s(&self) -> &[f64] {
        &self.lap_times_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<DVec2> {
        vec![
            DVec2::new(0.0, 0.0),
            DVec2::new(1.0, 0.0),
            DVec2::new(1.0, 1.0),
            DVec2::new(0.0, 1.0),
        ]
    }

    #[test]
    fn a_lap_visits_every_waypoint_and_returns() {
        let mut r = RouteTracker::new(square(), 0.05, 1, true);
        let wps = square();
        let mut t = 0.0;
        // Start on waypoint 0, then visit 1, 2, 3 and 0 again.
        for p in [wps[0], wps[1], wps[2], wps[3]] {
            let s = r.update(p, t);
            assert!(!s.done);
            t += 1.0;
        }
        let s = r.update(wps[0], t);
        assert!(s.done);
        assert_eq!(s.lap, 1);
        assert_eq!(r.lap_times_s(), &[4.0]);
    }

    #[test]
    fn far_from_everything_nothing_advances() {
        let mut r = RouteTracker::new(square(), 0.05, 1, true);
        let s = r.update(DVec2::new(5.0, 5.0), 0.0);
        assert_eq!(s.target_index, 0);
        assert!(!s.done);
    }

    #[test]
    fn a_goal_is_done_on_arrival() {
        let mut r = RouteTracker::new(vec![DVec2::new(2.0, 0.0)], 0.1, 1, false);
        assert!(!r.update(DVec2::ZERO, 0.0).done);
        let s = r.update(DVec2::new(1.95, 0.0), 3.0);
        assert!(s.done);
        assert_eq!(r.lap_times_s(), &[3.0]);
    }

    #[test]
    fn resume_restores_target_lap_and_progress() {
        let mut r = RouteTracker::new(square(), 0.05, 2, true);
        r.resume(2, 1, 2, false, 10.0);
        let s = r.status();
        assert_eq!((s.target_index, s.lap, s.done), (2, 1, false));
        // The rest of the lap, then back at waypoint 0: the second lap is
        // done (a resumed tracker must not start counting the lap afresh).
        for (k, w) in square().iter().enumerate().skip(2) {
            r.update(*w, 10.0 + k as f64);
        }
        let s = r.update(square()[0], 20.0);
        assert!(s.done, "{s:?}");
        assert_eq!(s.lap, 2);
    }
}
