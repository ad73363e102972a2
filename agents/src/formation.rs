//! Time-varying formation: which offset a slave holds, and how it moves from
//! one to the next.
//!
//! A phase takes effect when its trigger fires (the master starts heading for
//! a waypoint, or a time passes) and stays until another fires. Each change
//! moves the offset linearly from where it is to the new value over
//! `transition_s`: velocity = distance / time, the paper's eq. 15. (The
//! paper's "adaptive gain" formula is dimensionally meaningless and is not
//! used; see CONVENTIONS.md.)

use glam::DVec2;

/// When a phase fires: the scenario's own trigger.
pub use protocol::scenario::Trigger;

/// One agent's view of the formation schedule.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationSchedule {
    /// (trigger, this agent's offset) per phase; phase 0 is the initial one.
    phases: Vec<(Trigger, DVec2)>,
    transition_s: f64,
    active: usize,
    from: DVec2,
    to: DVec2,
    started_s: f64,
    last_waypoint: Option<u32>,
    /// Time triggers fire once each.
    time_fired: Vec<bool>,
}

impl FormationSchedule {
    pub fn new(phases: Vec<(Trigger, DVec2)>, transition_s: f64) -> Self {
        let initial = phases.first().map_or(DVec2::ZERO, |p| p.1);
        let phases_len = phases.len();
        Self {
            phases,
            transition_s,
            active: 0,
            from: initial,
            to: initial,
            started_s: f64::NEG_INFINITY,
            // A route starts by heading for waypoint 0: that is not "starting to
            // head for" it, so a phase at waypoint 0 waits for the return.
            last_waypoint: Some(0),
            time_fired: vec![false; phases_len],
        }
    }

    /// A fixed offset, never changing.
    pub fn fixed(offset: DVec2) -> Self {
        Self::new(vec![(Trigger::Time(0.0), offset)], 0.0)
    }

    pub fn active_phase(&self) -> usize {
        self.active
    }

    /// Resume in a phase with its offset already reached (slot recovery).
    pub fn resume(&mut self, phase: usize, offset: DVec2, waypoint: u32, t_s: f64) {
        for (k, (trigger, _)) in self.phases.iter().enumerate() {
            if let Trigger::Time(at) = *trigger {
                self.time_fired[k] = at <= t_s;
            }
        }
        self.active = phase.min(self.phases.len().saturating_sub(1));
        self.from = offset;
        self.to = self.phases.get(self.active).map_or(offset, |p| p.1);
        self.last_waypoint = Some(waypoint);
    }

    /// Offset in force at `t_s` with the master heading for `waypoint`.
    pub fn offset(&mut self, t_s: f64, waypoint: u32) -> DVec2 {
        let mut fired = None;
        for (k, (trigger, _)) in self.phases.iter().enumerate().skip(1) {
            let fires = match *trigger {
                Trigger::Waypoint(w) => self.last_waypoint != Some(waypoint) && waypoint == w,
                Trigger::Time(at) => !self.time_fired[k] && at <= t_s,
            };
            if fires {
                if let Trigger::Time(_) = trigger {
                    self.time_fired[k] = true;
                }
                fired = Some(k);
            }
        }
        self.last_waypoint = Some(waypoint);
        if let Some(k) = fired {
            let now = self.current(t_s);
            self.active = k;
            self.from = now;
            self.to = self.phases[k].1;
            self.started_s = t_s;
        }
        self.current(t_s)
    }

    fn current(&self, t_s: f64) -> DVec2 {
        if self.transition_s <= 0.0 {
            return self.to;
        }
        let a = ((t_s - self.started_s) / self.transition_s).clamp(0.0, 1.0);
        self.from + (self.to - self.from) * a
    }

    /// The offset the current transition will have reached at `t_s` (no new
    /// trigger is considered): the prediction a slave steers toward, whose
    /// rate is the paper's eq. 15 velocity `distance / time`.
    pub fn predicted(&self, t_s: f64) -> DVec2 {
        self.current(t_s)
    }

    /// Whether an offset change is still under way.
    pub fn in_transition(&self, t_s: f64) -> bool {
        self.transition_s > 0.0 && t_s - self.started_s < self.transition_s && self.from != self.to
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transition_is_linear_over_its_time() {
        let mut f = FormationSchedule::new(
            vec![
                (Trigger::Time(0.0), DVec2::new(1.0, 0.0)),
                (Trigger::Waypoint(1), DVec2::new(0.0, 2.0)),
            ],
            2.0,
        );
        assert_eq!(f.offset(0.0, 0), DVec2::new(1.0, 0.0));
        assert_eq!(f.offset(5.0, 1), DVec2::new(1.0, 0.0));
        let mid = f.offset(6.0, 1);
        assert!((mid - DVec2::new(0.5, 1.0)).length() < 1e-12);
        assert_eq!(f.offset(7.0, 1), DVec2::new(0.0, 2.0));
        assert_eq!(f.offset(100.0, 1), DVec2::new(0.0, 2.0));
    }

    #[test]
    fn waypoint_phase_refires_each_lap() {
        let mut f = FormationSchedule::new(
            vec![
                (Trigger::Time(0.0), DVec2::X),
                (Trigger::Waypoint(1), DVec2::Y),
                (Trigger::Waypoint(2), DVec2::NEG_X),
            ],
            0.0,
        );
        assert_eq!(f.offset(0.0, 1), DVec2::Y);
        assert_eq!(f.offset(1.0, 2), DVec2::NEG_X);
        assert_eq!(f.offset(2.0, 0), DVec2::NEG_X);
        assert_eq!(f.offset(3.0, 1), DVec2::Y);
    }

    #[test]
    fn a_phase_at_waypoint_0_waits_for_the_return() {
        let mut f = FormationSchedule::new(
            vec![
                (Trigger::Time(0.0), DVec2::X),
                (Trigger::Waypoint(0), DVec2::Y),
            ],
            0.0,
        );
        // The start heads for waypoint 0 without "starting to head for" it.
        assert_eq!(f.offset(0.0, 0), DVec2::X);
        assert_eq!(f.offset(1.0, 1), DVec2::X);
        assert_eq!(f.offset(2.0, 0), DVec2::Y);
    }

    #[test]
    fn time_phase_fires_once() {
        let mut f = FormationSchedule::new(
            vec![
                (Trigger::Time(0.0), DVec2::X),
                (Trigger::Time(3.0), DVec2::Y),
            ],
            1.0,
        );
        assert_eq!(f.offset(2.9, 0), DVec2::X);
        f.offset(3.0, 0);
        assert_eq!(f.active_phase(), 1);
        assert_eq!(f.offset(4.5, 0), DVec2::Y);
    }

    #[test]
    fn change_mid_transition_starts_from_where_it_is() {
        let mut f = FormationSchedule::new(
            vec![
                (Trigger::Time(0.0), DVec2::ZERO),
                (Trigger::Waypoint(1), DVec2::new(2.0, 0.0)),
                (Trigger::Waypoint(2), DVec2::ZERO),
            ],
            2.0,
        );
        f.offset(0.0, 1);
        let half = f.offset(1.0, 2); // fires phase 2 at (1, 0)
        assert!((half - DVec2::new(1.0, 0.0)).length() < 1e-12);
        let q = f.offset(2.0, 2);
        assert!((q - DVec2::new(0.5, 0.0)).length() < 1e-12);
    }
}
