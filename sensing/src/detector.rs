//! The per-robot detection step, called once per tick by the detector
//! process: pose + obstacle footprints → visible regions → virtual circles
//! → grouped circles, all in the world frame.
//!
//! A [`Detector`] holds one robot's configuration and every buffer the step
//! needs. Once the numbers of visible obstacles, pieces and groups have been
//! seen once, a tick does not allocate, with or without sensor noise: the
//! latency ring buffer swaps lists in and out rather than copying, and every
//! list keeps its elements' allocations when cleared.
//!
//! Sensor realism is off by default. With [`Detector::with_noise`], each
//! published circle's centre is moved along its bearing from the robot by a
//! seeded Gaussian range error, circles are dropped with a fixed
//! probability, and results are delayed by a fixed number of ticks. Whatever
//! the noise does, a circle that is non-finite, has radius ≤ 0, or lies
//! beyond range + its radius is rejected and counted, never published.

use crate::circles::{Circle, CircleList, GroupedCircle, Grouper};
use crate::footprint::PreparedFootprint;
use crate::fov::{ClipRegion, FieldOfView, FovError, Pose};
use crate::region::{RegionClipper, VisibleRegion};
use protocol::rng::Rng;

/// Longest supported latency: the ring buffer holds this many ticks + 1.
pub const MAX_LATENCY_TICKS: usize = 64;

/// One robot's sensing parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    pub fov: FieldOfView,
    /// Radius of the robot's own virtual circle.
    pub robot_radius_m: f64,
    /// `d` of the grouping rule: the diameter of the robot's circumscribed
    /// circle.
    pub robot_diameter_m: f64,
    /// Group circles by the paper's rule (a camera for the planner); off,
    /// every visible region is its own circle (the proximity ring, for the
    /// safety filter).
    pub group: bool,
}

/// Optional sensor realism.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorNoise {
    /// Standard deviation of the range error of each circle centre.
    pub range_sigma_m: f64,
    /// Probability that a circle is missing from a tick's output.
    pub dropout_probability: f64,
    /// Ticks between a measurement and its publication.
    pub latency_ticks: usize,
}

/// Why a detector cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectorError {
    #[error("fov.{field}: {0}", field = .0.field())]
    Fov(#[from] FovError),
    #[error("robot_radius_m must be a positive finite number, got {0}")]
    RobotRadius(f64),
    #[error("robot_diameter_m must be a non-negative finite number, got {0}")]
    RobotDiameter(f64),
    #[error("range_sigma_m must be a non-negative finite number, got {0}")]
    RangeSigma(f64),
    #[error("dropout_probability must be in [0, 1], got {0}")]
    Dropout(f64),
    #[error("latency_ticks must be at most {MAX_LATENCY_TICKS}, got {0}")]
    Latency(usize),
}

impl DetectorConfig {
    pub fn validate(&self) -> Result<(), DetectorError> {
        self.fov.validate()?;
        if !(self.robot_radius_m.is_finite() && self.robot_radius_m > 0.0) {
            return Err(DetectorError::RobotRadius(self.robot_radius_m));
        }
        if !(self.robot_diameter_m.is_finite() && self.robot_diameter_m >= 0.0) {
            return Err(DetectorError::RobotDiameter(self.robot_diameter_m));
        }
        Ok(())
    }
}

impl SensorNoise {
    pub fn validate(&self) -> Result<(), DetectorError> {
        if !(self.range_sigma_m.is_finite() && self.range_sigma_m >= 0.0) {
            return Err(DetectorError::RangeSigma(self.range_sigma_m));
        }
        if !(0.0..=1.0).contains(&self.dropout_probability) {
            return Err(DetectorError::Dropout(self.dropout_probability));
        }
        if self.latency_ticks > MAX_LATENCY_TICKS {
            return Err(DetectorError::Latency(self.latency_ticks));
        }
        Ok(())
    }
}

/// Counters since the detector was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DetectorStats {
    /// Calls to [`Detector::detect`].
    pub ticks: u64,
    /// Circles published (after latency).
    pub published: u64,
    /// Circles discarded as invalid (non-finite, radius ≤ 0, beyond range).
    pub rejected: u64,
    /// Circles removed by simulated dropout.
    pub dropped: u64,
    /// Ticks whose pose was non-finite (nothing measured).
    pub invalid_poses: u64,
}

/// One tick's result, borrowed from the detector.
#[derive(Debug, Clone, Copy)]
pub struct Detection<'a> {
    /// The tick of this call (0 for the first).
    pub tick: u64,
    /// The tick `circles` were measured at: `tick − latency`, or `None`
    /// while the latency buffer fills.
    pub measured_tick: Option<u64>,
    /// The robot's own virtual circle.
    pub robot: Circle,
    /// Visible regions this tick (ground truth, never delayed or noisy),
    /// in obstacle order.
    pub regions: &'a [VisibleRegion],
    /// Published grouped circles, world frame; `members` are obstacle
    /// indices into the slice given to [`Detector::detect`].
    pub circles: &'a [GroupedCircle],
}

impl Detection<'_> {
    /// The published circles in the robot frame of `pose`.
    pub fn circles_in_robot_frame(&self, pose: Pose) -> impl Iterator<Item = Circle> + use<'_> {
        self.circles
            .iter()
            .map(move |g| g.circle.to_robot_frame(&pose))
    }
}

/// A circle in the frame of the robot at `pose` (centre relative to the
/// robot, rotated by −heading).
pub fn circle_in_robot_frame(circle: &Circle, pose: &Pose) -> Circle {
    circle.to_robot_frame(pose)
}

#[derive(Debug)]
struct NoiseState {
    params: SensorNoise,
    rng: Rng,
    /// `latency_ticks + 1` lists, slot `tick % len` written at `tick`.
    ring: Vec<CircleList>,
}

/// The per-robot detection step with its reusable buffers.
#[derive(Debug)]
pub struct Detector {
    config: DetectorConfig,
    clip: ClipRegion,
    clipper: RegionClipper,
    regions: Vec<VisibleRegion>,
    region_count: usize,
    raw: Vec<Circle>,
    grouper: Grouper,
    grouped: CircleList,
    checked: CircleList,
    noise: Option<NoiseState>,
    tick: u64,
    stats: DetectorStats,
}

impl Detector {
    pub fn new(config: DetectorConfig) -> Result<Self, DetectorError> {
        config.validate()?;
        Ok(Self {
            clip: ClipRegion::new(config.fov),
            config,
            clipper: RegionClipper::new(),
            regions: Vec::new(),
            region_count: 0,
            raw: Vec::new(),
            grouper: Grouper::default(),
            grouped: CircleList::default(),
            checked: CircleList::default(),
            noise: None,
            tick: 0,
            stats: DetectorStats::default(),
        })
    }

    /// Turns on sensor noise drawn from `rng` (use
    /// `Rng::stream(seed, robot_id)` so robots draw different numbers).
    pub fn with_noise(mut self, noise: SensorNoise, rng: Rng) -> Result<Self, DetectorError> {
        noise.validate()?;
        self.noise = Some(NoiseState {
            params: noise,
            rng,
            ring: (0..=noise.latency_ticks)
                .map(|_| CircleList::default())
                .collect(),
        });
        Ok(self)
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    pub fn stats(&self) -> DetectorStats {
        self.stats
    }

    /// One tick: what the robot at `pose` sees of `obstacles`.
    pub fn detect(&mut self, pose: Pose, obstacles: &[PreparedFootprint]) -> Detection<'_> {
        let tick = self.tick;
        self.tick += 1;
        self.stats.ticks += 1;
        self.region_count = 0;
        self.checked.clear();
        if pose.is_finite() {
            self.measure(&pose, obstacles);
        } else {
            self.stats.invalid_poses += 1;
        }
        let (circles, measured_tick) = match &mut self.noise {
            Some(state) if state.params.latency_ticks > 0 => {
                let len = state.ring.len() as u64;
                let write = (tick % len) as usize;
                std::mem::swap(&mut state.ring[write], &mut self.checked);
                let latency = state.params.latency_ticks as u64;
                if tick >= latency {
                    let read = ((tick - latency) % len) as usize;
                    (state.ring[read].as_slice(), Some(tick - latency))
                } else {
                    (&[][..], None)
                }
            }
            _ => (self.checked.as_slice(), Some(tick)),
        };
        self.stats.published += circles.len() as u64;
        Detection {
            tick,
            measured_tick,
            robot: Circle::new(pose.position, self.config.robot_radius_m),
            regions: &self.regions[..self.region_count],
            circles,
        }
    }

    fn measure(&mut self, pose: &Pose, obstacles: &[PreparedFootprint]) {
        self.clip.place(pose);
        for (index, obstacle) in obstacles.iter().enumerate() {
            if self.region_count == self.regions.len() {
                self.regions.push(VisibleRegion::default());
            }
            let slot = &mut self.regions[self.region_count];
            if self.clipper.clip_into(index, obstacle, &self.clip, slot) {
                self.region_count += 1;
            }
        }
        let regions = &self.regions[..self.region_count];
        self.raw.clear();
        self.raw.extend(regions.iter().map(VisibleRegion::circle));
        // Ungrouped: no two circles are ever closer than −∞.
        let d = if self.config.group {
            self.config.robot_diameter_m
        } else {
            f64::NEG_INFINITY
        };
        self.grouper.group_into(&self.raw, d, &mut self.grouped);
        let range = self.config.fov.range_m();
        for group in self.grouped.as_slice() {
            let mut circle = group.circle;
            if let Some(state) = &mut self.noise {
                // Draw both numbers for every circle, so the stream does not
                // depend on which circles happen to be dropped.
                let z = state.rng.normal();
                let drop = state.rng.chance(state.params.dropout_probability);
                let offset = circle.center - pose.position;
                let distance = offset.length();
                let bearing = if distance > 0.0 {
                    offset / distance
                } else {
                    pose.heading()
                };
                circle.center =
                    pose.position + bearing * (distance + state.params.range_sigma_m * z);
                if drop {
                    self.stats.dropped += 1;
                    continue;
                }
            }
            let beyond = circle.center.distance(pose.position) > range + circle.radius_m;
            if !circle.is_valid() || beyond {
                self.stats.rejected += 1;
                continue;
            }
            self.checked
                .push(circle, group.members.iter().map(|&k| regions[k].obstacle));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::footprint::Footprint;
    use glam::DVec2;
    use proptest::prelude::*;
    use protocol::rng::Rng;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn v(x: f64, y: f64) -> DVec2 {
        DVec2::new(x, y)
    }

    fn config(fov: FieldOfView) -> DetectorConfig {
        DetectorConfig {
            fov,
            robot_radius_m: 0.16,
            robot_diameter_m: 0.32,
            group: true,
        }
    }

    fn boxes(centers: &[(f64, f64)]) -> Vec<PreparedFootprint> {
        centers
            .iter()
            .map(|&(x, y)| {
                Footprint::axis_box(v(x, y), v(0.36, 0.36))
                    .prepare()
                    .unwrap()
            })
            .collect()
    }

    #[test]
    fn validation() {
        let fov = FieldOfView::Disc { range_m: 2.2 };
        let mut bad = config(fov);
        bad.robot_radius_m = 0.0;
        assert_eq!(
            Detector::new(bad).unwrap_err(),
            DetectorError::RobotRadius(0.0)
        );
        let bad = config(FieldOfView::Disc { range_m: -1.0 });
        assert_eq!(
            Detector::new(bad).unwrap_err().to_string(),
            "fov.range_m: range_m must be a positive finite number, got -1"
        );
        let noise = SensorNoise {
            dropout_probability: 1.5,
            ..SensorNoise::default()
        };
        let err = Detector::new(config(fov))
            .unwrap()
            .with_noise(noise, Rng::new(1))
            .unwrap_err();
        assert_eq!(err, DetectorError::Dropout(1.5));
    }

    #[test]
    fn detects_groups_and_maps_members_to_obstacles() {
        let fov = FieldOfView::disc(2.2).unwrap();
        let mut det = Detector::new(config(fov)).unwrap();
        // 0: out of range; 1 and 2: centres 0.8 m apart < d + 2r = 0.829 m,
        // so grouped; 3: alone.
        let obstacles = boxes(&[(10.0, 0.0), (1.0, 0.5), (1.0, -0.3), (-1.5, 0.0)]);
        let pose = Pose::new(v(0.0, 0.0), 0.0);
        let d = det.detect(pose, &obstacles);
        assert_eq!(d.tick, 0);
        assert_eq!(d.regions.len(), 3);
        assert_eq!(
            d.regions.iter().map(|r| r.obstacle).collect::<Vec<_>>(),
            vec![1, 2, 3]
        );
        assert_eq!(d.circles.len(), 2);
        assert_eq!(d.circles[0].members, vec![1, 2]);
        assert_eq!(d.circles[1].members, vec![3]);
        let r = 0.18 * 2f64.sqrt();
        assert!((d.circles[1].circle.radius_m - r).abs() < 1e-12);
        // Two equal circles 0.8 apart: radius 0.4 + r.
        assert!((d.circles[0].circle.radius_m - (0.4 + r)).abs() < 1e-12);
        assert!((d.circles[0].circle.center - v(1.0, 0.1)).length() < 1e-12);
        let local: Vec<Circle> = d.circles_in_robot_frame(pose).collect();
        assert_eq!(local[0], d.circles[0].circle);
        assert_eq!(det.stats().published, 2);
    }

    #[test]
    fn robot_frame_helper() {
        let fov = FieldOfView::disc(2.2).unwrap();
        let mut det = Detector::new(config(fov)).unwrap();
        let obstacles = boxes(&[(0.0, 2.0)]);
        let pose = Pose::new(v(0.0, 1.0), FRAC_PI_2);
        let d = det.detect(pose, &obstacles);
        let local = circle_in_robot_frame(&d.circles[0].circle, &pose);
        assert!(
            (local.center - v(1.0, 0.0)).length() < 1e-12,
            "{}",
            local.center
        );
    }

    #[test]
    fn robot_inside_an_obstacle_circle_and_footprint() {
        let fov = FieldOfView::sector(2.2, 0.6).unwrap();
        let mut det = Detector::new(config(fov)).unwrap();
        let obstacles = vec![
            Footprint::axis_box(v(0.0, 0.0), v(1.0, 1.0))
                .prepare()
                .unwrap(),
        ];
        let pose = Pose::new(v(0.05, 0.0), 0.0);
        let d = det.detect(pose, &obstacles);
        assert_eq!(d.circles.len(), 1);
        let c = d.circles[0].circle;
        // The robot centre is inside the obstacle circle.
        assert!(c.center.distance(pose.position) < c.radius_m);
        assert!(obstacles[0].distance_to_circle(pose.position, 0.16) < 0.0);
    }

    #[test]
    fn non_finite_pose_publishes_nothing() {
        let mut det = Detector::new(config(FieldOfView::disc(2.2).unwrap())).unwrap();
        let obstacles = boxes(&[(1.0, 0.0)]);
        let d = det.detect(Pose::new(v(f64::NAN, 0.0), 0.0), &obstacles);
        assert!(d.circles.is_empty() && d.regions.is_empty());
        assert_eq!(det.stats().invalid_poses, 1);
    }

    #[test]
    fn latency_delays_by_whole_ticks() {
        let fov = FieldOfView::disc(2.2).unwrap();
        let noise = SensorNoise {
            latency_ticks: 2,
            ..SensorNoise::default()
        };
        let mut det = Detector::new(config(fov))
            .unwrap()
            .with_noise(noise, Rng::new(5))
            .unwrap();
        let obstacles = boxes(&[(1.0, 0.0)]);
        let mut seen = Vec::new();
        for t in 0..6 {
            let pose = Pose::new(v(0.1 * t as f64, 0.0), 0.0);
            let d = det.detect(pose, &obstacles);
            seen.push((d.measured_tick, d.circles.first().map(|g| g.circle.center)));
        }
        assert_eq!(seen[0], (None, None));
        assert_eq!(seen[1], (None, None));
        for (t, entry) in seen.iter().enumerate().skip(2) {
            assert_eq!(entry.0, Some(t as u64 - 2));
            // Zero sigma: the obstacle is where it is; the pose does not
            // matter for a world-frame circle.
            assert!((entry.1.unwrap() - v(1.0, 0.0)).length() < 1e-12);
        }
    }

    #[test]
    fn noise_is_seeded_and_dropout_counted() {
        let fov = FieldOfView::disc(2.2).unwrap();
        let noise = SensorNoise {
            range_sigma_m: 0.02,
            dropout_probability: 0.3,
            latency_ticks: 0,
        };
        let obstacles = boxes(&[(1.0, 0.0), (-1.0, 1.0), (0.0, -1.5)]);
        let run = |seed| {
            let mut det = Detector::new(config(fov))
                .unwrap()
                .with_noise(noise, Rng::new(seed))
                .unwrap();
            let mut out = Vec::new();
            for _ in 0..200 {
                let d = det.detect(Pose::default(), &obstacles);
                out.extend(d.circles.iter().map(|g| (g.members.clone(), g.circle)));
            }
            (out, det.stats())
        };
        let (a, stats_a) = run(9);
        let (b, _) = run(9);
        let (c, _) = run(10);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!(stats_a.published + stats_a.dropped + stats_a.rejected, 600);
        assert!(
            stats_a.dropped > 120 && stats_a.dropped < 240,
            "{}",
            stats_a.dropped
        );
        // The noise moves centres along the bearing only.
        for (members, circle) in &a {
            let truth = [v(1.0, 0.0), v(-1.0, 1.0), v(0.0, -1.5)][members[0]];
            assert!(truth.normalize().perp_dot(circle.center).abs() < 1e-12);
            assert!((circle.center.length() - truth.length()).abs() < 0.02 * 6.0);
        }
    }

    #[test]
    fn huge_noise_is_rejected_not_published() {
        let fov = FieldOfView::disc(2.2).unwrap();
        let noise = SensorNoise {
            range_sigma_m: 100.0,
            dropout_probability: 0.0,
            latency_ticks: 1,
        };
        let mut det = Detector::new(config(fov))
            .unwrap()
            .with_noise(noise, Rng::new(3))
            .unwrap();
        let obstacles = boxes(&[(2.0, 0.0)]);
        for _ in 0..100 {
            let d = det.detect(Pose::default(), &obstacles);
            for g in d.circles {
                assert!(g.circle.center.length() <= 2.2 + g.circle.radius_m);
            }
        }
        let s = det.stats();
        assert!(s.rejected > 80, "{s:?}");
        // The last measurement is still in the latency buffer.
        let accounted = s.rejected + s.published;
        assert!(accounted == 99 || accounted == 100, "{s:?}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn never_reports_beyond_range(
            xs in prop::collection::vec((-4.0f64..4.0, -4.0f64..4.0), 0..8),
            heading in -PI..PI,
            half_angle in 0.1f64..=PI,
            sigma in 0.0f64..0.3,
        ) {
            let fov = FieldOfView::sector(2.2, half_angle).unwrap();
            let noise = SensorNoise { range_sigma_m: sigma, dropout_probability: 0.1, latency_ticks: 0 };
            let mut det = Detector::new(config(fov)).unwrap().with_noise(noise, Rng::new(1)).unwrap();
            let obstacles = boxes(&xs);
            let pose = Pose::new(v(0.3, -0.2), heading);
            let d = det.detect(pose, &obstacles);
            for g in d.circles {
                prop_assert!(g.circle.is_valid());
                prop_assert!(g.circle.center.distance(pose.position) <= 2.2 + g.circle.radius_m);
                prop_assert!(g.members.windows(2).all(|w| w[0] < w[1]));
            }
            for r in d.regions {
                for p in r.vertices() {
                    prop_assert!(p.distance(pose.position) <= 2.2 + 1e-9);
                    let d = p - pose.position;
                    let u = pose.heading();
                    let angle = u.perp_dot(d).atan2(u.dot(d)).abs();
                    prop_assert!(d.length() < 1e-9 || angle <= half_angle + 1e-9);
                }
            }
        }
    }
}
