//! A scenario's obstacles as footprints at a given time, and its cameras as
//! detector configurations: the bridge from `protocol::obstacles` (plain
//! data every process can read) to this crate's geometry.
//!
//! Static obstacles are prepared once; moving ones are re-prepared each
//! tick at their place on their path. The detector process, the in-process
//! reference and the clearance metric all go through [`Scene`], so they see
//! the same obstacles at the same tick.

use glam::DVec2;
use protocol::obstacles::{Fov, ObstacleSpec, SensingSpec, Shape};
use protocol::rng::Rng;
use protocol::scenario::Scenario;
use protocol::wire::{MAX_CIRCLES, ObstacleCircle, Obstacles};

use crate::detector::{Detection, Detector, DetectorConfig, SensorNoise};
use crate::footprint::{Footprint, FootprintError, PreparedFootprint};
use crate::fov::{FieldOfView, Pose};

/// The footprint of an obstacle at its own (time-zero) position.
pub fn footprint(spec: &ObstacleSpec) -> Footprint {
    match &spec.shape {
        Shape::Box {
            center_m,
            size_m,
            rotation_rad,
        } => Footprint::Box {
            center: DVec2::from_array(*center_m),
            size: DVec2::from_array(*size_m),
            rotation_rad: *rotation_rad,
        },
        Shape::Polygon { vertices_m } => {
            Footprint::Polygon(vertices_m.iter().map(|v| DVec2::from_array(*v)).collect())
        }
        Shape::Circle { center_m, radius_m } => Footprint::Circle {
            center: DVec2::from_array(*center_m),
            radius_m: *radius_m,
        },
    }
}

/// A scenario's obstacles, ready for detection at any tick.
#[derive(Debug)]
pub struct Scene {
    specs: Vec<ObstacleSpec>,
    base: Vec<Footprint>,
    prepared: Vec<PreparedFootprint>,
    dt_s: f64,
}

/// An obstacle whose footprint is unusable (e.g. a self-intersecting polygon).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("obstacles[{index}]: {error}")]
pub struct SceneError {
    pub index: usize,
    pub error: FootprintError,
}

impl Scene {
    pub fn new(s: &Scenario) -> Result<Self, SceneError> {
        let base: Vec<Footprint> = s.obstacles.iter().map(footprint).collect();
        let prepared = base
            .iter()
            .enumerate()
            .map(|(index, f)| f.prepare().map_err(|error| SceneError { index, error }))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            specs: s.obstacles.clone(),
            base,
            prepared,
            dt_s: s.dt_s,
        })
    }

    pub fn is_empty(&self) -> bool {
        self.specs.is_empty()
    }

    /// The footprints as of the last [`Self::at_tick`].
    pub fn prepared(&self) -> &[PreparedFootprint] {
        &self.prepared
    }

    /// Move the moving obstacles to where they are at `tick`.
    pub fn at_tick(&mut self, tick: u64) -> &[PreparedFootprint] {
        let t_s = tick as f64 * self.dt_s;
        for (i, spec) in self.specs.iter().enumerate() {
            if !spec.is_static() {
                let off = DVec2::from_array(spec.offset_at(t_s));
                // Translation keeps a valid footprint valid.
                if let Ok(p) = self.base[i].translated(off).prepare() {
                    self.prepared[i] = p;
                }
            }
        }
        &self.prepared
    }
}

/// The detector configuration of one robot.
pub fn detector_config(sensing: &SensingSpec) -> DetectorConfig {
    DetectorConfig {
        fov: match sensing.fov {
            Fov::Disc { range_m } => FieldOfView::Disc { range_m },
            Fov::Sector {
                range_m,
                half_angle_rad,
            } => FieldOfView::Sector {
                range_m,
                half_angle_rad,
            },
        },
        robot_radius_m: sensing.robot_radius_m,
        robot_diameter_m: sensing.robot_diameter_m,
        group: true,
    }
}

/// What one robot senses obstacles with: its depth camera (circles grouped
/// by the paper's rule, what the formation planner plans round) and an
/// all-round proximity ring of short range (`sensing.proximity_m`; circles
/// never grouped, what the safety filter keeps clear of: a grouped circle
/// of two obstacles can cover the robot itself).
#[derive(Debug)]
pub struct RobotSensors {
    camera: Detector,
    proximity: Option<Detector>,
}

impl RobotSensors {
    /// Rejected circles so far, over both sensors.
    pub fn rejected(&self) -> u64 {
        self.camera.stats().rejected + self.proximity.as_ref().map_or(0, |d| d.stats().rejected)
    }

    /// Sense the footprints from `pose` into the wire sample `out` (circles
    /// in the robot frame; the header is the caller's).
    pub fn sense(&mut self, pose: Pose, footprints: &[PreparedFootprint], out: &mut Obstacles) {
        let camera = self.camera.detect(pose, footprints);
        match self.proximity.as_mut() {
            None => to_wire(&[&camera], pose, out),
            Some(ring) => {
                let ring = ring.detect(pose, footprints);
                to_wire(&[&camera, &ring], pose, out)
            }
        }
    }
}

/// One robot's sensors per robot, seeded per robot when noise is on.
pub fn detectors(s: &Scenario) -> Result<Vec<RobotSensors>, crate::detector::DetectorError> {
    let config = detector_config(&s.sensing);
    let noise = SensorNoise {
        range_sigma_m: s.sensing.range_sigma_m,
        dropout_probability: s.sensing.dropout_probability,
        latency_ticks: s.sensing.latency_ticks,
    };
    let noisy = noise != SensorNoise::default();
    let ring = s.sensing.proximity_m > 0.0;
    let build = |config: DetectorConfig, stream: u64| {
        let d = Detector::new(config)?;
        if noisy {
            d.with_noise(noise, Rng::stream(s.seed, stream))
        } else {
            Ok(d)
        }
    };
    (0..s.n_agents())
        .map(|i| {
            Ok(RobotSensors {
                // Streams 1000 + i and 3000 + i: apart from the streams chaos
                // and placement use.
                camera: build(config, 1000 + i as u64)?,
                proximity: if ring {
                    Some(build(
                        DetectorConfig {
                            fov: FieldOfView::Disc {
                                range_m: s.sensing.proximity_m,
                            },
                            // Every visible region its own circle.
                            group: false,
                            ..config
                        },
                        3000 + i as u64,
                    )?)
                } else {
                    None
                },
            })
        })
        .collect()
}

/// Detections as the wire sample: circles in the robot frame, the camera's
/// first. If more are seen than a sample holds, the nearest are kept (that
/// case allocates). Invalid circles never reach here: the detector rejects
/// them.
pub fn to_wire(detections: &[&Detection<'_>], pose: Pose, out: &mut Obstacles) {
    let total: usize = detections.iter().map(|d| d.circles.len()).sum();
    // (sensor, circle): the camera is detection 0, the ring detection 1.
    let all = || {
        detections
            .iter()
            .enumerate()
            .flat_map(|(sensor, d)| d.circles.iter().map(move |g| (sensor as u32, g)))
    };
    let mut write = |n: usize, (sensor, g): (u32, &crate::circles::GroupedCircle)| {
        let local = g.circle.to_robot_frame(&pose);
        out.circles[n] = ObstacleCircle {
            center_m: local.center.to_array(),
            radius_m: local.radius_m,
            members: g.members.len() as u32,
            sensor,
        };
    };
    if total <= MAX_CIRCLES {
        all().enumerate().for_each(|(n, c)| write(n, c));
    } else {
        let mut order: Vec<(u32, &crate::circles::GroupedCircle)> = all().collect();
        order.sort_by(|a, b| {
            let da = a.1.circle.center.distance(pose.position);
            let db = b.1.circle.center.distance(pose.position);
            da.total_cmp(&db)
        });
        for (n, c) in order.into_iter().take(MAX_CIRCLES).enumerate() {
            write(n, c);
        }
    }
    out.len = total.min(MAX_CIRCLES) as u32;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc camera alone (the ring has its own test).
    fn scenario(extra: &str) -> Scenario {
        scenario_sensing(
            "fov = \"disc\"\nrange_m = 2.2\nrobot_radius_m = 0.32\nproximity_m = 0",
            extra,
        )
    }

    fn scenario_sensing(sensing: &str, extra: &str) -> Scenario {
        let text = format!(
            r#"
dt_s = 0.1
[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]
[goal]
position_m = [3.0, 0.0]
[sensing]
{sensing}
{extra}
"#
        );
        Scenario::parse("test.toml", &text).unwrap()
    }

    #[test]
    fn a_box_ahead_is_one_circle_in_the_robot_frame() {
        let s = scenario(
            r#"
[[obstacles]]
box = { center_m = [1.0, 0.0], size_m = [0.36, 0.36] }
"#,
        );
        let mut scene = Scene::new(&s).unwrap();
        let mut det = detectors(&s).unwrap();
        // Robot at (0, 1) heading −y (yaw −π/2): the box is straight ahead-right.
        let pose = Pose::new(DVec2::new(0.0, 1.0), -std::f64::consts::FRAC_PI_2);
        let mut w = Obstacles::default();
        det[0].sense(pose, scene.at_tick(0), &mut w);
        assert_eq!(w.len, 1);
        let c = w.circles[0];
        // World (1, 0) − (0, 1) = (1, −1); rotated by +π/2: (1, 1) in the robot frame.
        assert!((c.center_m[0] - 1.0).abs() < 1e-9 && (c.center_m[1] - 1.0).abs() < 1e-9);
        // Fully visible 36 cm square: 25.456 cm (CONVENTIONS.md).
        assert!((c.radius_m - 0.254_558).abs() < 1e-5, "{}", c.radius_m);
        assert!(w.is_valid());
    }

    #[test]
    fn a_sector_camera_robot_also_senses_all_round_within_its_ring() {
        let s = scenario_sensing(
            "fov = \"sector\"\nproximity_m = 1.0",
            r#"
[[obstacles]]
circle = { center_m = [0.0, 0.7], radius_m = 0.1 }
[[obstacles]]
circle = { center_m = [0.0, -1.8], radius_m = 0.1 }
"#,
        );
        let mut scene = Scene::new(&s).unwrap();
        let mut det = detectors(&s).unwrap();
        let mut w = Obstacles::default();
        // Heading +x: both circles are beside the robot, outside the sector;
        // the ring sees the near one only.
        det[0].sense(Pose::new(DVec2::ZERO, 0.0), scene.at_tick(0), &mut w);
        assert_eq!(w.len, 1);
        assert!(
            (w.circles[0].center_m[1] - 0.7).abs() < 1e-6,
            "{:?}",
            w.circles[0]
        );
        assert_eq!(w.circles[0].sensor, protocol::wire::SENSOR_RING);
    }

    #[test]
    fn a_moving_obstacle_moves_with_the_tick() {
        let s = scenario(
            r#"
[[obstacles]]
circle = { center_m = [1.0, 0.0], radius_m = 0.2 }
motion = { waypoints_m = [[0.0, 1.0]], speed_mps = 0.5 }
"#,
        );
        let mut scene = Scene::new(&s).unwrap();
        // 10 ticks of 0.1 s at 0.5 m/s: 0.5 m along +y.
        let c = scene.at_tick(10)[0].centroid();
        assert!((c - DVec2::new(1.0, 0.5)).length() < 1e-3, "{c}");
    }

    #[test]
    fn a_self_intersecting_polygon_is_refused_with_its_index() {
        let s = scenario(
            r#"
[[obstacles]]
circle = { center_m = [1.0, 0.0], radius_m = 0.2 }
[[obstacles]]
polygon_m = [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]
"#,
        );
        assert_eq!(Scene::new(&s).unwrap_err().index, 1);
    }
}
