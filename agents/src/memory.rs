//! What an agent remembers of the obstacles its camera saw: circles kept in
//! its own odometry frame, so that an obstacle that has left a sector
//! camera's view (still beside the robot) is still avoided.
//!
//! - **Where the robot is.** A master measures its absolute position; a slave
//!   only relative ones, so it dead-reckons from its own measured velocity
//!   (the frame is its own; only differences matter, and the memory is
//!   short-lived, so the drift of the integration does not).
//! - **Fusion.** A new detection that contains a remembered circle replaces
//!   it; one inside a remembered circle (a partial view of a known obstacle)
//!   refreshes it; one wholly in view, of about the same size as a remembered
//!   one nearby, is the same obstacle moved: it replaces it and updates its
//!   velocity estimate (a view cut by the camera's edge never moves one). Anything else is a new entry. The union stays conservative:
//!   every part ever seen is covered until it is dropped.
//! - **Dropping.** An entry is dropped once it is out of reach (farther than
//!   the camera range beyond its radius), or once it has been in plain view
//!   for several frames with nothing detected there (a moving obstacle that
//!   walked away, not a dropped frame).
//! - **Velocity** of a moving obstacle: successive centres of same-sized
//!   detections, smoothed; below a dead band it is taken as standing still
//!   (noise and a growing partial view move a centre too).
//!
//! Fixed capacity, allocation-free per tick, pure (time arrives as `t_s`).

use glam::DVec2;
use protocol::obstacles::Fov;
use protocol::wire::{ObstacleCircle, SENSOR_RING};

/// Obstacles remembered at once (the farthest is forgotten first).
pub const MAX_REMEMBERED: usize = 32;
/// Frames in plain view with no detection before an entry is dropped.
const MISSES_TO_DROP: u32 = 3;
/// Speeds below this are noise, not motion (m/s).
const STILL_MPS: f64 = 0.03;
/// Weight of a new velocity sample in the smoothed estimate.
const VELOCITY_GAIN: f64 = 0.2;
/// Faster than any obstacle walks: a centre that jumps more is another view.
const MAX_OBSTACLE_MPS: f64 = 1.5;
/// Views this close in centre and radius are merged into one circle.
const MERGE_M: f64 = 0.03;
/// A moving obstacle unseen is extrapolated at most this long (s).
const EXTRAPOLATE_S: f64 = 2.0;

/// The smallest circle enclosing two circles.
fn enclosing(a: DVec2, ra: f64, b: DVec2, rb: f64) -> (DVec2, f64) {
    let d = (b - a).length();
    if d + rb <= ra {
        return (a, ra);
    }
    if d + ra <= rb {
        return (b, rb);
    }
    let r = 0.5 * (d + ra + rb);
    let u = (b - a) / d;
    (a + u * (r - ra), r)
}

/// One remembered obstacle circle, odometry frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Remembered {
    pub center_m: DVec2,
    pub radius_m: f64,
    pub velocity_mps: DVec2,
    /// When it was last matched by a detection.
    pub seen_s: f64,
    misses: u32,
    /// The last whole view's centre and time: velocity is measured between
    /// whole views only (a view cut by an edge moves its centre too).
    track: Option<(DVec2, f64)>,
}

impl Remembered {
    /// Its centre at `t_s`, moved on by its velocity since last seen.
    pub fn center_at(&self, t_s: f64) -> DVec2 {
        self.center_m + self.velocity_mps * (t_s - self.seen_s).clamp(0.0, EXTRAPOLATE_S)
    }
}

/// The obstacle memory of one agent.
#[derive(Debug, Clone, PartialEq)]
pub struct ObstacleMemory {
    fov: Fov,
    /// Range of the all-round proximity ring (0: none).
    ring_m: f64,
    entries: [Option<Remembered>; MAX_REMEMBERED],
    /// Odometry: own position estimate and when it was last advanced.
    position_m: DVec2,
    last_t_s: Option<f64>,
    /// Recent poses (tick, position, yaw) to place a frame taken a few ticks ago.
    poses: [(u64, DVec2, f64); 8],
    /// Header tick of the last camera frame fused (a frame is fused once).
    last_frame_tick: Option<u64>,
}

impl ObstacleMemory {
    pub fn new(fov: Fov, ring_m: f64) -> Self {
        Self {
            fov,
            ring_m: if ring_m.is_finite() {
                ring_m.max(0.0)
            } else {
                0.0
            },
            entries: [None; MAX_REMEMBERED],
            position_m: DVec2::ZERO,
            last_t_s: None,
            poses: [(u64::MAX, DVec2::ZERO, 0.0); 8],
            last_frame_tick: None,
        }
    }

    /// Own position in the memory's frame.
    pub fn position(&self) -> DVec2 {
        self.position_m
    }

    /// Advance the odometry to tick `tick` (`t_s`): the absolute position
    /// when measured, else the measured velocity integrated.
    pub fn locate(
        &mut self,
        tick: u64,
        t_s: f64,
        absolute: Option<DVec2>,
        velocity: DVec2,
        yaw: f64,
    ) {
        match absolute {
            Some(p) if p.is_finite() => self.position_m = p,
            _ => {
                let dt = self.last_t_s.map_or(0.0, |t| (t_s - t).clamp(0.0, 1.0));
                if velocity.is_finite() {
                    self.position_m += velocity * dt;
                }
            }
        }
        self.last_t_s = Some(t_s);
        self.poses[(tick % 8) as usize] = (tick, self.position_m, yaw);
    }

    fn pose_at(&self, tick: u64) -> Option<(DVec2, f64)> {
        let (t, p, yaw) = self.poses[(tick % 8) as usize];
        (t == tick).then_some((p, yaw))
    }

    /// Fuse one frame taken at tick `frame_tick` (circles in the robot frame
    /// of that tick; those `keep` refuses are not this memory's). A frame
    /// older than the pose history is placed at the current pose.
    pub fn fuse(
        &mut self,
        frame_tick: u64,
        t_s: f64,
        circles: &[ObstacleCircle],
        now_tick: u64,
        keep: impl Fn(&ObstacleCircle) -> bool,
    ) {
        if self.last_frame_tick == Some(frame_tick) {
            return;
        }
        self.last_frame_tick = Some(frame_tick);
        let (at, yaw) = self
            .pose_at(frame_tick)
            .or_else(|| self.pose_at(now_tick))
            .unwrap_or((self.position_m, 0.0));
        let rot = DVec2::from_angle(yaw);
        let mut matched = [false; MAX_REMEMBERED];
        for c in circles.iter().filter(|c| keep(c)) {
            let center = at + rot.rotate(DVec2::from_array(c.center_m));
            let radius = c.radius_m;
            if !(center.is_finite() && radius.is_finite() && radius > 0.0) {
                continue;
            }
            // Whole only in plain view of the sensor that saw it: a ring view
            // cut by the ring's edge lies in the camera's plain view when the
            // obstacle is ahead, and taken as whole it would "move" the
            // obstacle, with a phantom velocity, every time the cut shifts.
            let whole = if c.sensor == SENSOR_RING {
                in_ring(self.ring_m, at, center, radius)
            } else {
                in_camera_view(&self.fov, at, yaw, center, radius)
            };
            self.take(center, radius, whole, t_s, &mut matched);
        }
        // Entries in plain view that nothing matched: gone (after a few frames).
        for (e, m) in self.entries.iter_mut().zip(matched) {
            let Some(r) = e else { continue };
            if m {
                r.misses = 0;
            } else if in_plain_view(
                &self.fov,
                self.ring_m,
                at,
                yaw,
                r.center_at(t_s),
                r.radius_m,
            ) {
                r.misses += 1;
                if r.misses >= MISSES_TO_DROP {
                    *e = None;
                }
            }
        }
    }

    /// Fuse one detection; `whole` when it lies in plain view (so it is the
    /// whole obstacle, not a part cut by the view's edge: only such a
    /// detection may move a remembered obstacle).
    fn take(&mut self, center: DVec2, radius: f64, whole: bool, t_s: f64, matched: &mut [bool]) {
        const TOL: f64 = 1e-6;
        let at = |r: &Remembered| r.center_at(t_s);
        let fresh = |center_m, radius_m, old: Option<&Remembered>| Remembered {
            center_m,
            radius_m,
            velocity_mps: old.map_or(DVec2::ZERO, |o| o.velocity_mps),
            seen_s: t_s,
            misses: 0,
            track: old.and_then(|o| o.track),
        };
        // Which entry this view is of, and what it remembers now.
        let mut hit = None;
        for (k, e) in self.entries.iter_mut().enumerate() {
            let Some(r) = e else { continue };
            let d = (center - at(r)).length();
            if d + r.radius_m <= radius + TOL {
                // The new view contains the old: it stands for both.
                if hit.is_some() {
                    *e = None;
                } else {
                    *r = fresh(center, radius, Some(r));
                    hit = Some(k);
                }
            } else if hit.is_none() && d + radius <= r.radius_m + TOL {
                // A partial view of something known.
                r.center_m = at(r);
                r.seen_s = t_s;
                hit = Some(k);
            }
        }
        if hit.is_none() && whole {
            // About the size of one not yet matched this frame, overlapping
            // it: the same obstacle, moved.
            hit = (0..MAX_REMEMBERED)
                .filter(|&k| !matched[k])
                .filter_map(|k| self.entries[k].map(|r| (k, r)))
                .filter(|(_, r)| {
                    (radius - r.radius_m).abs() <= 0.02 + 0.1 * r.radius_m
                        && (center - at(r)).length() < r.radius_m + radius
                })
                .min_by(|a, b| {
                    let da = (center - at(&a.1)).length();
                    let db = (center - at(&b.1)).length();
                    da.total_cmp(&db).then(a.0.cmp(&b.0))
                })
                .map(|(k, r)| {
                    self.entries[k] = Some(fresh(center, radius, Some(&r)));
                    k
                });
        }
        if hit.is_none() {
            // A view shifted a little from one remembered (a partial view
            // sliding): one circle enclosing both, so nothing seen is lost.
            hit = (0..MAX_REMEMBERED).find(|&k| {
                self.entries[k].is_some_and(|r| {
                    (center - at(&r)).length() <= MERGE_M && (radius - r.radius_m).abs() <= MERGE_M
                })
            });
            if let Some(k) = hit {
                let r = self.entries[k].expect("found");
                let (c, rr) = enclosing(at(&r), r.radius_m, center, radius);
                self.entries[k] = Some(fresh(c, rr, Some(&r)));
            }
        }
        let k = hit.unwrap_or_else(|| {
            let k = self.free_slot(t_s);
            self.entries[k] = Some(fresh(center, radius, None));
            k
        });
        matched[k] = true;
        if whole && let Some(r) = self.entries[k].as_mut() {
            if let Some((c0, t0)) = r.track
                && t_s > t0
            {
                let sample = (center - c0) / (t_s - t0);
                // A jump no obstacle makes is another view, not motion.
                if sample.length() <= MAX_OBSTACLE_MPS {
                    r.velocity_mps += (sample - r.velocity_mps) * VELOCITY_GAIN;
                } else {
                    r.velocity_mps = DVec2::ZERO;
                }
            }
            r.track = Some((center, t_s));
        }
    }

    /// A free entry, or the farthest one's when full.
    fn free_slot(&self, t_s: f64) -> usize {
        if let Some(k) = self.entries.iter().position(Option::is_none) {
            return k;
        }
        let here = self.position_m;
        self.entries
            .iter()
            .enumerate()
            .max_by(|a, b| {
                let da = a.1.map_or(0.0, |r| (r.center_at(t_s) - here).length());
                let db = b.1.map_or(0.0, |r| (r.center_at(t_s) - here).length());
                da.total_cmp(&db).then(b.0.cmp(&a.0))
            })
            .map_or(0, |(k, _)| k)
    }

    /// Forget what is out of reach: farther than the camera range beyond
    /// its radius.
    pub fn forget_far(&mut self, t_s: f64) {
        let here = self.position_m;
        let reach = self.fov.range_m();
        for e in self.entries.iter_mut() {
            if let Some(r) = e
                && (r.center_at(t_s) - here).length() - r.radius_m > reach
            {
                *e = None;
            }
        }
    }

    /// Everything remembered, with the velocity the planner and the filter
    /// should assume (a dead band: slow drift is standing still).
    pub fn iter(&self) -> impl Iterator<Item = &Remembered> {
        self.entries.iter().flatten()
    }

    /// The velocity to plan with for an entry.
    pub fn velocity_of(r: &Remembered) -> DVec2 {
        if r.velocity_mps.length() < STILL_MPS {
            DVec2::ZERO
        } else {
            r.velocity_mps
        }
    }
}

/// Whether a circle lies wholly inside the camera's field of view or the
/// proximity ring (`ring_m`) from (`at`, `yaw`), with some room: if so the
/// robot must see it when it is there.
fn in_plain_view(fov: &Fov, ring_m: f64, at: DVec2, yaw: f64, center: DVec2, radius: f64) -> bool {
    in_ring(ring_m, at, center, radius) || in_camera_view(fov, at, yaw, center, radius)
}

/// Whether a circle lies wholly inside the proximity ring, with some room.
fn in_ring(ring_m: f64, at: DVec2, center: DVec2, radius: f64) -> bool {
    (center - at).length() + radius < 0.95 * ring_m
}

/// Whether a circle lies wholly inside the camera's field of view, with
/// some room.
fn in_camera_view(fov: &Fov, at: DVec2, yaw: f64, center: DVec2, radius: f64) -> bool {
    let d = center - at;
    let dist = d.length();
    match *fov {
        Fov::Disc { range_m } => dist + radius < 0.9 * range_m,
        Fov::Sector {
            range_m,
            half_angle_rad,
        } => {
            if dist + radius >= 0.9 * range_m || dist <= radius {
                return false;
            }
            let bearing = DVec2::from_angle(-yaw).rotate(d);
            let off = bearing.y.atan2(bearing.x).abs();
            let half_width = (radius / dist).asin();
            off + half_width < 0.9 * half_angle_rad
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(x: f64, y: f64, r: f64) -> ObstacleCircle {
        ObstacleCircle {
            center_m: [x, y],
            radius_m: r,
            members: 1,
            sensor: 0,
        }
    }

    fn sector() -> Fov {
        Fov::Sector {
            range_m: 2.2,
            half_angle_rad: 0.759,
        }
    }

    #[test]
    fn an_obstacle_that_left_a_sector_view_is_still_remembered_in_place() {
        let mut m = ObstacleMemory::new(sector(), 0.0);
        let v = DVec2::new(0.5, 0.0);
        m.locate(0, 0.0, None, v, 0.0);
        m.fuse(0, 0.0, &[circle(1.5, 0.5, 0.25)], 0, |_| true);
        // Drive on 2 s: the camera sees it while it is ahead, in the sector,
        // then it is beside and behind, out of view.
        for k in 1..=200u64 {
            let t = k as f64 * 0.01;
            m.locate(k, t, None, v, 0.0);
            let rel = DVec2::new(1.5 - 0.5 * t, 0.5);
            let frame = [circle(rel.x, rel.y, 0.25)];
            let visible = rel.x > 0.0 && rel.y.atan2(rel.x) < 0.759;
            m.fuse(k, t, if visible { &frame } else { &[] }, k, |_| true);
            m.forget_far(t);
        }
        let r: Vec<_> = m.iter().collect();
        assert_eq!(r.len(), 1);
        let rel = r[0].center_m - m.position();
        assert!((rel - DVec2::new(0.5, 0.5)).length() < 1e-9, "{rel}");
        // Far behind: forgotten.
        for k in 201..=800u64 {
            let t = k as f64 * 0.01;
            m.locate(k, t, None, v, 0.0);
            m.forget_far(t);
        }
        assert_eq!(m.iter().count(), 0);
    }

    #[test]
    fn a_growing_view_replaces_and_a_partial_one_keeps() {
        let mut m = ObstacleMemory::new(sector(), 0.0);
        m.locate(0, 0.0, Some(DVec2::ZERO), DVec2::ZERO, 0.0);
        m.fuse(0, 0.0, &[circle(1.0, 0.0, 0.1)], 0, |_| true);
        m.locate(1, 0.01, Some(DVec2::ZERO), DVec2::ZERO, 0.0);
        m.fuse(1, 0.01, &[circle(1.05, 0.0, 0.2)], 1, |_| true);
        let r: Vec<_> = m.iter().copied().collect();
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].radius_m, 0.2);
        m.locate(2, 0.02, Some(DVec2::ZERO), DVec2::ZERO, 0.0);
        m.fuse(2, 0.02, &[circle(1.0, 0.0, 0.05)], 2, |_| true);
        let r: Vec<_> = m.iter().copied().collect();
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].radius_m, 0.2);
    }

    #[test]
    fn a_walking_obstacle_is_tracked_with_its_velocity() {
        let mut m = ObstacleMemory::new(Fov::Disc { range_m: 2.2 }, 0.0);
        for k in 0..100u64 {
            let t = k as f64 * 0.01;
            m.locate(k, t, Some(DVec2::ZERO), DVec2::ZERO, 0.0);
            m.fuse(k, t, &[circle(1.5 - 0.3 * t, 0.0, 0.2)], k, |_| true);
        }
        let r: Vec<_> = m.iter().copied().collect();
        assert_eq!(r.len(), 1, "{r:?}");
        let v = ObstacleMemory::velocity_of(&r[0]);
        assert!((v - DVec2::new(-0.3, 0.0)).length() < 0.02, "{v}");
    }

    #[test]
    fn a_ring_view_cut_by_the_ring_edge_never_moves_an_obstacle() {
        // Ahead in the camera's plain view, the ring's view of a big
        // obstacle's near part slides as the robot drives up to it: parts
        // of one standing obstacle, not motion.
        let mut m = ObstacleMemory::new(Fov::Disc { range_m: 2.2 }, 1.5);
        for k in 0..100u64 {
            let t = k as f64 * 0.01;
            m.locate(k, t, Some(DVec2::new(0.3 * t, 0.0)), DVec2::ZERO, 0.0);
            let cut = ObstacleCircle {
                sensor: SENSOR_RING,
                ..circle(1.35, 0.0, 0.12)
            };
            m.fuse(k, t, &[cut], k, |_| true);
        }
        assert!(
            m.iter()
                .all(|r| ObstacleMemory::velocity_of(r) == DVec2::ZERO)
        );
    }

    #[test]
    fn one_dropped_frame_keeps_and_an_emptied_view_forgets() {
        let mut m = ObstacleMemory::new(Fov::Disc { range_m: 2.2 }, 0.0);
        m.locate(0, 0.0, Some(DVec2::ZERO), DVec2::ZERO, 0.0);
        m.fuse(0, 0.0, &[circle(1.0, 0.0, 0.2)], 0, |_| true);
        m.locate(1, 0.01, Some(DVec2::ZERO), DVec2::ZERO, 0.0);
        m.fuse(1, 0.01, &[], 1, |_| true);
        assert_eq!(m.iter().count(), 1);
        for k in 2..5u64 {
            m.locate(k, k as f64 * 0.01, Some(DVec2::ZERO), DVec2::ZERO, 0.0);
            m.fuse(k, k as f64 * 0.01, &[], k, |_| true);
        }
        assert_eq!(m.iter().count(), 0);
    }
}
