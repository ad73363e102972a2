//! Obstacles and the robots' cameras, as a scenario gives them: the schema
//! (`[sensing]`, `[[obstacles]]`) and its validated form.
//!
//! Geometry itself (clipping, circles, clearance) lives in `sensing/`; this
//! module only says where each obstacle is at a given time, so the detector,
//! the in-process reference and the metrics all move obstacles identically.

use serde::Deserialize;

use crate::rng::Rng;

/// The schema as written.
pub mod raw {
    use super::*;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Sensing {
        /// `"disc"` or `"sector"`.
        pub fov: Option<String>,
        pub range_m: Option<f64>,
        pub half_angle_rad: Option<f64>,
        /// Radius of each robot's virtual circle (`r` in the constructions).
        pub robot_radius_m: Option<f64>,
        /// `d` of the grouping rule.
        pub robot_diameter_m: Option<f64>,
        /// Clearance the avoidance constructions keep on top of the circles.
        pub margin_m: Option<f64>,
        pub range_sigma_m: Option<f64>,
        pub dropout_probability: Option<f64>,
        pub latency_ticks: Option<usize>,
        /// Range of the all-round proximity ring (0: none).
        pub proximity_m: Option<f64>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Obstacle {
        #[serde(rename = "box")]
        pub box_: Option<BoxShape>,
        pub polygon_m: Option<Vec<[f64; 2]>>,
        pub circle: Option<CircleShape>,
        /// Place the obstacle's centre at a seeded random point of this
        /// rectangle `[[x_min, y_min], [x_max, y_max]]` (seed: the scenario's).
        pub place_in_m: Option<[[f64; 2]; 2]>,
        pub motion: Option<Motion>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct BoxShape {
        pub center_m: [f64; 2],
        pub size_m: [f64; 2],
        pub rotation_rad: Option<f64>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct CircleShape {
        pub center_m: [f64; 2],
        pub radius_m: f64,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Motion {
        /// Displacements from the obstacle's own position, visited in order
        /// from `[0, 0]`.
        pub waypoints_m: Vec<[f64; 2]>,
        pub speed_mps: f64,
        /// Go back to `[0, 0]` and round again (default: stop at the end).
        pub repeat: Option<bool>,
    }
}

/// Defaults of `[sensing]`.
pub mod defaults {
    /// The paper's camera range.
    pub const RANGE_M: f64 = 2.2;
    /// A depth camera's ±43.5° (87° horizontal field, e.g. RealSense D435).
    pub const HALF_ANGLE_RAD: f64 = 0.759;
    pub const MARGIN_M: f64 = 0.05;
    /// The all-round proximity ring's range: a safety sensor (sonar ring,
    /// 2-D safety scanner) that sees what a forward camera cannot, e.g. an
    /// obstacle walking at the robot from the side.
    pub const PROXIMITY_M: f64 = 1.5;
}

/// The field of view of every robot.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum Fov {
    Disc { range_m: f64 },
    Sector { range_m: f64, half_angle_rad: f64 },
}

impl Fov {
    pub fn range_m(&self) -> f64 {
        match *self {
            Fov::Disc { range_m } | Fov::Sector { range_m, .. } => range_m,
        }
    }
}

/// `[sensing]`, resolved.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SensingSpec {
    pub fov: Fov,
    pub robot_radius_m: f64,
    pub robot_diameter_m: f64,
    pub margin_m: f64,
    pub range_sigma_m: f64,
    pub dropout_probability: f64,
    pub latency_ticks: usize,
    /// All-round proximity ring range, within the camera's range (0: none).
    pub proximity_m: f64,
}

/// An obstacle's footprint at its own (time-zero) position, world frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Shape {
    Box {
        center_m: [f64; 2],
        size_m: [f64; 2],
        rotation_rad: f64,
    },
    /// Simple polygon, convex or not, either orientation.
    Polygon {
        vertices_m: Vec<[f64; 2]>,
    },
    Circle {
        center_m: [f64; 2],
        radius_m: f64,
    },
}

/// Where an obstacle moves: a polyline of displacements walked at a speed.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Motion {
    /// Starts with `[0, 0]`.
    pub points_m: Vec<[f64; 2]>,
    pub speed_mps: f64,
    pub repeat: bool,
}

impl Motion {
    /// Displacement from the obstacle's own position at time `t_s`.
    pub fn offset_at(&self, t_s: f64) -> [f64; 2] {
        let mut pts = self.points_m.clone();
        if self.repeat {
            pts.push([0.0, 0.0]);
        }
        let seg_len = |a: [f64; 2], b: [f64; 2]| (b[0] - a[0]).hypot(b[1] - a[1]);
        let total: f64 = pts.windows(2).map(|w| seg_len(w[0], w[1])).sum();
        if total <= 0.0 || self.speed_mps <= 0.0 || !t_s.is_finite() {
            return [0.0, 0.0];
        }
        let mut s = (t_s.max(0.0) * self.speed_mps).max(0.0);
        if self.repeat {
            s %= total;
        } else if s >= total {
            return *pts.last().expect("non-empty");
        }
        for w in pts.windows(2) {
            let l = seg_len(w[0], w[1]);
            if s <= l && l > 0.0 {
                let f = s / l;
                return [
                    w[0][0] + f * (w[1][0] - w[0][0]),
                    w[0][1] + f * (w[1][1] - w[0][1]),
                ];
            }
            s -= l;
        }
        *pts.last().expect("non-empty")
    }
}

/// One obstacle, resolved.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ObstacleSpec {
    pub shape: Shape,
    pub motion: Option<Motion>,
}

impl ObstacleSpec {
    /// Displacement of the footprint at time `t_s` (zero for a static one).
    pub fn offset_at(&self, t_s: f64) -> [f64; 2] {
        self.motion
            .as_ref()
            .map_or([0.0, 0.0], |m| m.offset_at(t_s))
    }

    pub fn is_static(&self) -> bool {
        self.motion.is_none()
    }
}

/// Why `[sensing]` or an obstacle is invalid: the field and the reason.
#[derive(Debug, Clone, PartialEq)]
pub struct SpecError {
    pub field: String,
    pub message: String,
}

fn err(field: impl Into<String>, message: impl Into<String>) -> SpecError {
    SpecError {
        field: field.into(),
        message: message.into(),
    }
}

fn positive(v: Option<f64>, field: &str, default: f64) -> Result<f64, SpecError> {
    match v {
        None => Ok(default),
        // Every such key is a length or smaller (an angle, a probability).
        Some(x) if x.is_finite() && x > crate::limits::MAX_COORD_M => Err(err(
            field,
            format!(
                "{}: at most 1e6 (limits::MAX_COORD_M)",
                crate::limits::show(x)
            ),
        )),
        Some(x) if x.is_finite() && x > 0.0 => Ok(x),
        Some(x) => Err(err(field, format!("must be a positive number, got {x}"))),
    }
}

fn non_negative(v: Option<f64>, field: &str, default: f64) -> Result<f64, SpecError> {
    match v {
        None => Ok(default),
        Some(x) if x.is_finite() && x > crate::limits::MAX_COORD_M => Err(err(
            field,
            format!(
                "{}: at most 1e6 (limits::MAX_COORD_M)",
                crate::limits::show(x)
            ),
        )),
        Some(x) if x.is_finite() && x >= 0.0 => Ok(x),
        Some(x) => Err(err(field, format!("must be ≥ 0, got {x}"))),
    }
}

/// Resolve `[sensing]`; `default_radius_m` is the largest robot radius.
pub fn resolve_sensing(
    raw: Option<&raw::Sensing>,
    default_radius_m: f64,
) -> Result<SensingSpec, SpecError> {
    let empty = raw::Sensing {
        fov: None,
        range_m: None,
        half_angle_rad: None,
        robot_radius_m: None,
        robot_diameter_m: None,
        margin_m: None,
        range_sigma_m: None,
        dropout_probability: None,
        latency_ticks: None,
        proximity_m: None,
    };
    let r = raw.unwrap_or(&empty);
    let range_m = positive(r.range_m, "sensing.range_m", defaults::RANGE_M)?;
    let fov = match r.fov.as_deref().unwrap_or("sector") {
        "disc" => {
            if r.half_angle_rad.is_some() {
                return Err(err(
                    "sensing.half_angle_rad",
                    "only a \"sector\" field of view has a half angle",
                ));
            }
            Fov::Disc { range_m }
        }
        "sector" => {
            let a = positive(
                r.half_angle_rad,
                "sensing.half_angle_rad",
                defaults::HALF_ANGLE_RAD,
            )?;
            if a > std::f64::consts::PI {
                return Err(err(
                    "sensing.half_angle_rad",
                    format!("must be at most π, got {a}"),
                ));
            }
            Fov::Sector {
                range_m,
                half_angle_rad: a,
            }
        }
        other => {
            return Err(err(
                "sensing.fov",
                format!("unknown field of view {other:?}: use \"disc\" or \"sector\""),
            ));
        }
    };
    let robot_radius_m = positive(r.robot_radius_m, "sensing.robot_radius_m", default_radius_m)?;
    let robot_diameter_m = positive(
        r.robot_diameter_m,
        "sensing.robot_diameter_m",
        2.0 * robot_radius_m,
    )?;
    let dropout_probability =
        non_negative(r.dropout_probability, "sensing.dropout_probability", 0.0)?;
    if dropout_probability > 1.0 {
        return Err(err(
            "sensing.dropout_probability",
            format!("must be in [0, 1], got {dropout_probability}"),
        ));
    }
    let latency_ticks = r.latency_ticks.unwrap_or(0);
    if latency_ticks > 64 {
        return Err(err(
            "sensing.latency_ticks",
            format!("at most 64, got {latency_ticks}"),
        ));
    }
    let proximity_m = non_negative(r.proximity_m, "sensing.proximity_m", defaults::PROXIMITY_M)?;
    if r.proximity_m.is_some() && proximity_m > range_m {
        return Err(err(
            "sensing.proximity_m",
            format!("must be at most sensing.range_m ({range_m}), got {proximity_m}"),
        ));
    }
    Ok(SensingSpec {
        fov,
        proximity_m: proximity_m.min(range_m),
        robot_radius_m,
        robot_diameter_m,
        margin_m: non_negative(r.margin_m, "sensing.margin_m", defaults::MARGIN_M)?,
        range_sigma_m: non_negative(r.range_sigma_m, "sensing.range_sigma_m", 0.0)?,
        dropout_probability,
        latency_ticks,
    })
}

/// Coordinates and lengths: finite and within ±`limits::MAX_COORD_M` (a
/// vertex at 1e308 overflows every distance to it, and the obstacle
/// vanishes from the detector without an error).
fn finite(p: &[f64], field: &str) -> Result<(), SpecError> {
    if crate::limits::coordinates_ok(p) {
        Ok(())
    } else {
        Err(err(
            field,
            "must be finite and within ±1e6 m (limits::MAX_COORD_M)",
        ))
    }
}

/// Resolve obstacle `index`; `seed` places the ones given `place_in_m`.
pub fn resolve_obstacle(
    o: &raw::Obstacle,
    index: usize,
    seed: u64,
) -> Result<ObstacleSpec, SpecError> {
    let f = |k: &str| format!("obstacles[{index}].{k}");
    let given = [o.box_.is_some(), o.polygon_m.is_some(), o.circle.is_some()];
    if given.iter().filter(|g| **g).count() != 1 {
        return Err(err(
            format!("obstacles[{index}]"),
            "give exactly one of box, polygon_m or circle",
        ));
    }
    let mut shape = if let Some(b) = &o.box_ {
        finite(&b.center_m, &f("box.center_m"))?;
        if !b.size_m.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(err(f("box.size_m"), "both sides must be positive"));
        }
        finite(&b.size_m, &f("box.size_m"))?;
        let rotation_rad = b.rotation_rad.unwrap_or(0.0);
        finite(&[rotation_rad], &f("box.rotation_rad"))?;
        Shape::Box {
            center_m: b.center_m,
            size_m: b.size_m,
            rotation_rad,
        }
    } else if let Some(c) = &o.circle {
        finite(&c.center_m, &f("circle.center_m"))?;
        if !(c.radius_m.is_finite() && c.radius_m > 0.0) {
            return Err(err(
                f("circle.radius_m"),
                format!("must be positive, got {}", c.radius_m),
            ));
        }
        finite(&[c.radius_m], &f("circle.radius_m"))?;
        Shape::Circle {
            center_m: c.center_m,
            radius_m: c.radius_m,
        }
    } else {
        let v = o.polygon_m.clone().expect("checked above");
        if v.len() < 3 {
            return Err(err(f("polygon_m"), "needs at least 3 vertices"));
        }
        if v.len() > crate::limits::MAX_POLYGON_VERTICES {
            return Err(err(
                f("polygon_m"),
                format!(
                    "{} vertices: at most {} (limits::MAX_POLYGON_VERTICES)",
                    v.len(),
                    crate::limits::MAX_POLYGON_VERTICES
                ),
            ));
        }
        for (k, p) in v.iter().enumerate() {
            finite(p, &f(&format!("polygon_m[{k}]")))?;
        }
        Shape::Polygon { vertices_m: v }
    };
    if let Some([lo, hi]) = o.place_in_m {
        finite(&[lo[0], lo[1], hi[0], hi[1]], &f("place_in_m"))?;
        if !(lo[0] <= hi[0] && lo[1] <= hi[1]) {
            return Err(err(
                f("place_in_m"),
                "give [[x_min, y_min], [x_max, y_max]]",
            ));
        }
        let mut rng = Rng::stream(seed, index as u64);
        let at = [
            lo[0] + rng.next_f64() * (hi[0] - lo[0]),
            lo[1] + rng.next_f64() * (hi[1] - lo[1]),
        ];
        shape = match shape {
            Shape::Box {
                size_m,
                rotation_rad,
                ..
            } => Shape::Box {
                center_m: at,
                size_m,
                rotation_rad,
            },
            Shape::Circle { radius_m, .. } => Shape::Circle {
                center_m: at,
                radius_m,
            },
            Shape::Polygon { .. } => {
                return Err(err(
                    f("place_in_m"),
                    "only a box or a circle can be placed at random",
                ));
            }
        };
    }
    let motion = match &o.motion {
        None => None,
        Some(m) => {
            if m.waypoints_m.is_empty() {
                return Err(err(f("motion.waypoints_m"), "needs at least one point"));
            }
            for (k, p) in m.waypoints_m.iter().enumerate() {
                finite(p, &f(&format!("motion.waypoints_m[{k}]")))?;
            }
            if !(m.speed_mps.is_finite() && m.speed_mps > 0.0) {
                return Err(err(
                    f("motion.speed_mps"),
                    format!("must be positive, got {}", m.speed_mps),
                ));
            }
            let mut points_m = vec![[0.0, 0.0]];
            points_m.extend_from_slice(&m.waypoints_m);
            Some(Motion {
                points_m,
                speed_mps: m.speed_mps,
                repeat: m.repeat.unwrap_or(false),
            })
        }
    };
    Ok(ObstacleSpec { shape, motion })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn motion_walks_the_polyline_at_its_speed() {
        let m = Motion {
            points_m: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
            speed_mps: 0.5,
            repeat: false,
        };
        assert_eq!(m.offset_at(0.0), [0.0, 0.0]);
        assert_eq!(m.offset_at(1.0), [0.5, 0.0]);
        assert_eq!(m.offset_at(3.0), [1.0, 0.5]);
        assert_eq!(m.offset_at(100.0), [1.0, 1.0]);
        let r = Motion {
            repeat: true,
            ..m.clone()
        };
        // Perimeter 1 + 1 + √2; one lap later it is back where it started.
        let lap = (2.0 + 2f64.sqrt()) / 0.5;
        let a = r.offset_at(1.0);
        let b = r.offset_at(1.0 + lap);
        assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
    }

    #[test]
    fn placement_is_seeded_and_inside() {
        let o = raw::Obstacle {
            box_: None,
            polygon_m: None,
            circle: Some(raw::CircleShape {
                center_m: [0.0, 0.0],
                radius_m: 0.2,
            }),
            place_in_m: Some([[1.0, 2.0], [1.5, 3.0]]),
            motion: None,
        };
        let a = resolve_obstacle(&o, 3, 7).unwrap();
        let b = resolve_obstacle(&o, 3, 7).unwrap();
        let c = resolve_obstacle(&o, 3, 8).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let Shape::Circle { center_m, .. } = a.shape else {
            panic!("a circle")
        };
        assert!((1.0..=1.5).contains(&center_m[0]) && (2.0..=3.0).contains(&center_m[1]));
    }

    #[test]
    fn bad_obstacles_name_the_field() {
        let o = raw::Obstacle {
            box_: Some(raw::BoxShape {
                center_m: [0.0, 0.0],
                size_m: [0.0, 1.0],
                rotation_rad: None,
            }),
            polygon_m: None,
            circle: None,
            place_in_m: None,
            motion: None,
        };
        assert_eq!(
            resolve_obstacle(&o, 2, 0).unwrap_err().field,
            "obstacles[2].box.size_m"
        );
        let two = raw::Obstacle {
            polygon_m: Some(vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
            ..o
        };
        assert!(
            resolve_obstacle(&two, 0, 0)
                .unwrap_err()
                .message
                .contains("exactly one")
        );
    }

    #[test]
    fn sensing_defaults_and_errors() {
        let s = resolve_sensing(None, 0.2).unwrap();
        assert_eq!(s.robot_diameter_m, 0.4);
        assert!(matches!(s.fov, Fov::Sector { range_m, .. } if range_m == 2.2));
        let bad = raw::Sensing {
            fov: Some("cone".into()),
            range_m: None,
            half_angle_rad: None,
            robot_radius_m: None,
            robot_diameter_m: None,
            margin_m: None,
            range_sigma_m: None,
            dropout_probability: None,
            latency_ticks: None,
            proximity_m: None,
        };
        assert_eq!(
            resolve_sensing(Some(&bad), 0.2).unwrap_err().field,
            "sensing.fov"
        );
    }
}
