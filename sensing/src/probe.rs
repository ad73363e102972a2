//! `formica sense probe CASE.json`: one detection step on a case written as
//! JSON, printed as JSON, so a scenario's geometry can be checked by hand.
//!
//! Input (SI units, radians, world frame):
//!
//! ```json
//! {
//!   "robot": {"position": [0, 0], "heading_rad": 0, "radius_m": 0.16},
//!   "fov": {"shape": "sector", "range_m": 2.2, "half_angle_rad": 0.6},
//!   "obstacles": [
//!     {"box": {"center": [1, 0], "size": [0.36, 0.36], "rotation_rad": 0}},
//!     {"polygon": [[2, 1], [3, 1], [2.5, 2]]},
//!     {"circle": {"center": [-1, 0], "radius_m": 0.2}}
//!   ],
//!   "robot_diameter_m": 0.32
//! }
//! ```
//!
//! `fov.shape` is `"disc"` (no `half_angle_rad`) or `"sector"`;
//! `box.rotation_rad` may be omitted (0). Unknown fields are errors.
//!
//! Output: `{"visible": [{"obstacle", "area_m2", "centroid", "radius_m",
//! "vertices", "pieces"}], "circles": [{"center", "radius_m", "members"}]}`,
//! world frame, lengths rounded to the nanometre and areas to 1e-12 m².
//! `vertices` lists the vertices of all pieces of the visible region in
//! order; `pieces` gives them per piece (more than one only when a
//! non-convex obstacle is cut by the view). `members` are obstacle indices.
//!
//! Every error is one line naming the field, e.g.
//! `obstacles[2].box.size: expected two positive numbers, got [0, 1]`.
//! Type and structure errors are located by walking the parsed JSON, since
//! serde's own messages give only a line and column.

use crate::detector::{Detector, DetectorConfig};
use crate::footprint::{Footprint, FootprintError, PreparedFootprint};
use crate::fov::{FieldOfView, Pose};
use glam::DVec2;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use std::f64::consts::PI;

/// Why a case cannot be probed. `Display` is one line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProbeError {
    /// The text is not JSON.
    #[error("invalid JSON at line {line} column {column}: {message}")]
    Syntax {
        line: usize,
        column: usize,
        message: String,
    },
    /// A field is missing, unknown, of the wrong type or out of range.
    #[error("{path}: {message}")]
    Field { path: String, message: String },
}

impl ProbeError {
    /// The path of the offending field, e.g. `obstacles[2].box.size`.
    pub fn path(&self) -> Option<&str> {
        match self {
            Self::Field { path, .. } => Some(path),
            Self::Syntax { .. } => None,
        }
    }
}

fn field_error(path: impl Into<String>, message: impl Into<String>) -> ProbeError {
    ProbeError::Field {
        path: path.into(),
        message: message.into(),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Case {
    robot: RobotIn,
    fov: FovIn,
    obstacles: Vec<ObstacleIn>,
    robot_diameter_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RobotIn {
    position: [f64; 2],
    heading_rad: f64,
    radius_m: f64,
}

#[derive(Debug, Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
enum FovIn {
    Disc { range_m: f64 },
    Sector { range_m: f64, half_angle_rad: f64 },
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
enum ObstacleIn {
    Box(BoxIn),
    Polygon(Vec<[f64; 2]>),
    Circle(CircleIn),
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxIn {
    center: [f64; 2],
    size: [f64; 2],
    #[serde(default)]
    rotation_rad: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CircleIn {
    center: [f64; 2],
    radius_m: f64,
}

#[derive(Debug, Serialize)]
struct Output {
    visible: Vec<VisibleOut>,
    circles: Vec<CircleOut>,
}

#[derive(Debug, Serialize)]
struct VisibleOut {
    obstacle: usize,
    area_m2: f64,
    centroid: [f64; 2],
    radius_m: f64,
    vertices: Vec<[f64; 2]>,
    pieces: Vec<Vec<[f64; 2]>>,
}

#[derive(Debug, Serialize)]
struct CircleOut {
    center: [f64; 2],
    radius_m: f64,
    members: Vec<usize>,
}

/// Runs one detection on the JSON case and returns the result as pretty
/// JSON (see the module docs for both formats).
pub fn probe(json: &str) -> Result<String, ProbeError> {
    let case = parse(json)?;
    let pose = Pose::new(DVec2::from(case.robot.position), case.robot.heading_rad);
    let config = check_case(&case)?;
    let footprints = case
        .obstacles
        .iter()
        .enumerate()
        .map(|(i, o)| prepare(i, o))
        .collect::<Result<Vec<PreparedFootprint>, ProbeError>>()?;
    let mut detector = Detector::new(config).map_err(|e| field_error("case", e.to_string()))?;
    let detection = detector.detect(pose, &footprints);
    let output = Output {
        visible: detection
            .regions
            .iter()
            .map(|r| VisibleOut {
                obstacle: r.obstacle,
                area_m2: round(r.area_m2, 1e12),
                centroid: point(r.centroid),
                radius_m: round(r.radius_m, 1e9),
                vertices: r.vertices().map(point).collect(),
                pieces: r
                    .pieces
                    .iter()
                    .map(|p| p.iter().copied().map(point).collect())
                    .collect(),
            })
            .collect(),
        circles: detection
            .circles
            .iter()
            .map(|g| CircleOut {
                center: point(g.circle.center),
                radius_m: round(g.circle.radius_m, 1e9),
                members: g.members.clone(),
            })
            .collect(),
    };
    serde_json::to_string_pretty(&output).map_err(|e| field_error("output", e.to_string()))
}

/// `x` rounded to `1/per_unit` (dividing by an exact power of ten prints
/// the short decimal); `+ 0.0` removes negative zero.
fn round(x: f64, per_unit: f64) -> f64 {
    (x * per_unit).round() / per_unit + 0.0
}

fn point(p: DVec2) -> [f64; 2] {
    [round(p.x, 1e9), round(p.y, 1e9)]
}

fn parse(json: &str) -> Result<Case, ProbeError> {
    let err = match serde_json::from_str::<Case>(json) {
        Ok(case) => return Ok(case),
        Err(err) => err,
    };
    if err.is_data()
        && let Ok(value) = serde_json::from_str::<Value>(json)
        && let Err(located) = check_schema(&value)
    {
        return Err(located);
    }
    let message = err.to_string();
    let message = match message.rfind(" at line ") {
        Some(k) => message[..k].to_string(),
        None => message,
    };
    if err.is_data() {
        Err(field_error(
            format!("line {} column {}", err.line(), err.column()),
            message,
        ))
    } else {
        Err(ProbeError::Syntax {
            line: err.line(),
            column: err.column(),
            message,
        })
    }
}

// ---------------------------------------------------------------------------
// Structure and types, with paths (only consulted when serde rejects a case).

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn object<'a>(
    v: &'a Value,
    path: &str,
    allowed: &[&str],
    required: &[&str],
) -> Result<&'a Map<String, Value>, ProbeError> {
    let shown = if path.is_empty() { "case" } else { path };
    let map = v
        .as_object()
        .ok_or_else(|| field_error(shown, format!("expected an object, got {}", kind(v))))?;
    for key in map.keys() {
        if !allowed.contains(&key.as_str()) {
            let list: Vec<String> = allowed.iter().map(|k| format!("`{k}`")).collect();
            return Err(field_error(
                join(path, key),
                format!("unknown field, expected one of {}", list.join(", ")),
            ));
        }
    }
    for key in required {
        if !map.contains_key(*key) {
            return Err(field_error(join(path, key), "missing field"));
        }
    }
    Ok(map)
}

fn number(v: &Value, path: &str) -> Result<f64, ProbeError> {
    v.as_f64()
        .ok_or_else(|| field_error(path, format!("expected a number, got {}", kind(v))))
}

fn vec2(v: &Value, path: &str) -> Result<(), ProbeError> {
    match v.as_array() {
        Some(a) if a.len() == 2 && a.iter().all(Value::is_number) => Ok(()),
        _ => Err(field_error(
            path,
            format!("expected two numbers [x, y], got {}", describe(v)),
        )),
    }
}

fn describe(v: &Value) -> String {
    match v {
        Value::Array(a) => format!("an array of {} element(s)", a.len()),
        _ => kind(v).to_string(),
    }
}

fn check_schema(v: &Value) -> Result<(), ProbeError> {
    let top = ["robot", "fov", "obstacles", "robot_diameter_m"];
    let root = object(v, "", &top, &top)?;
    let robot_fields = ["position", "heading_rad", "radius_m"];
    let robot = object(&root["robot"], "robot", &robot_fields, &robot_fields)?;
    vec2(&robot["position"], "robot.position")?;
    number(&robot["heading_rad"], "robot.heading_rad")?;
    number(&robot["radius_m"], "robot.radius_m")?;

    let fov = root["fov"].as_object().ok_or_else(|| {
        field_error(
            "fov",
            format!("expected an object, got {}", kind(&root["fov"])),
        )
    })?;
    match fov.get("shape").map(|s| s.as_str()) {
        None => {
            return Err(field_error(
                "fov.shape",
                "missing field, expected \"disc\" or \"sector\"",
            ));
        }
        Some(Some("disc")) => {
            object(&root["fov"], "fov", &["shape", "range_m"], &["range_m"])?;
        }
        Some(Some("sector")) => {
            let f = ["shape", "range_m", "half_angle_rad"];
            object(&root["fov"], "fov", &f, &f)?;
            number(&fov["half_angle_rad"], "fov.half_angle_rad")?;
        }
        Some(_) => {
            return Err(field_error(
                "fov.shape",
                format!("expected \"disc\" or \"sector\", got {}", fov["shape"]),
            ));
        }
    }
    number(&fov["range_m"], "fov.range_m")?;

    let obstacles = root["obstacles"].as_array().ok_or_else(|| {
        field_error(
            "obstacles",
            format!("expected an array, got {}", kind(&root["obstacles"])),
        )
    })?;
    for (i, o) in obstacles.iter().enumerate() {
        let path = format!("obstacles[{i}]");
        let map = o
            .as_object()
            .ok_or_else(|| field_error(&path, format!("expected an object, got {}", kind(o))))?;
        if map.len() != 1 {
            return Err(field_error(
                &path,
                format!(
                    "expected exactly one of `box`, `polygon`, `circle`, got {} fields",
                    map.len()
                ),
            ));
        }
        let (key, body) = map.iter().next().expect("one entry");
        let path = join(&path, key);
        match key.as_str() {
            "box" => {
                let b = object(
                    body,
                    &path,
                    &["center", "size", "rotation_rad"],
                    &["center", "size"],
                )?;
                vec2(&b["center"], &join(&path, "center"))?;
                vec2(&b["size"], &join(&path, "size"))?;
                if let Some(r) = b.get("rotation_rad") {
                    number(r, &join(&path, "rotation_rad"))?;
                }
            }
            "circle" => {
                let f = ["center", "radius_m"];
                let c = object(body, &path, &f, &f)?;
                vec2(&c["center"], &join(&path, "center"))?;
                number(&c["radius_m"], &join(&path, "radius_m"))?;
            }
            "polygon" => {
                let vs = body.as_array().ok_or_else(|| {
                    field_error(
                        &path,
                        format!("expected an array of [x, y] points, got {}", kind(body)),
                    )
                })?;
                for (k, p) in vs.iter().enumerate() {
                    vec2(p, &format!("{path}[{k}]"))?;
                }
            }
            other => {
                return Err(field_error(
                    format!("obstacles[{i}].{other}"),
                    "unknown obstacle kind, expected `box`, `polygon` or `circle`",
                ));
            }
        }
    }
    number(&root["robot_diameter_m"], "robot_diameter_m")?;
    Ok(())
}

// ---------------------------------------------------------------------------
// Values, with paths.

fn positive(x: f64, path: &str) -> Result<(), ProbeError> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(field_error(
            path,
            format!("expected a positive number, got {x}"),
        ))
    }
}

fn check_case(case: &Case) -> Result<DetectorConfig, ProbeError> {
    positive(case.robot.radius_m, "robot.radius_m")?;
    if !protocol::limits::coordinates_ok(&case.robot.position) {
        return Err(field_error(
            "robot.position",
            "coordinates must be finite and within ±1e6 m (limits::MAX_COORD_M)",
        ));
    }
    if !case.robot.heading_rad.is_finite() {
        return Err(field_error("robot.heading_rad", "expected a finite number"));
    }
    if !(case.robot_diameter_m.is_finite() && case.robot_diameter_m >= 0.0) {
        return Err(field_error(
            "robot_diameter_m",
            format!(
                "expected a non-negative number, got {}",
                case.robot_diameter_m
            ),
        ));
    }
    let fov = match case.fov {
        FovIn::Disc { range_m } => {
            positive(range_m, "fov.range_m")?;
            FieldOfView::Disc { range_m }
        }
        FovIn::Sector {
            range_m,
            half_angle_rad,
        } => {
            positive(range_m, "fov.range_m")?;
            if !(half_angle_rad > 0.0 && half_angle_rad <= PI) {
                return Err(field_error(
                    "fov.half_angle_rad",
                    format!("expected a number in (0, π], got {half_angle_rad}"),
                ));
            }
            FieldOfView::Sector {
                range_m,
                half_angle_rad,
            }
        }
    };
    Ok(DetectorConfig {
        fov,
        robot_radius_m: case.robot.radius_m,
        robot_diameter_m: case.robot_diameter_m,
        group: true,
    })
}

/// Bounds a scenario's obstacles have too: coordinates within
/// ±`MAX_COORD_M` (1e308 overflowed every distance and the obstacle went
/// unseen) and at most `MAX_POLYGON_VERTICES` vertices (the simplicity
/// check is quadratic: 200k vertices took minutes).
fn bounded(index: usize, obstacle: &ObstacleIn) -> Result<(), ProbeError> {
    use protocol::limits::{MAX_POLYGON_VERTICES, coordinates_ok};
    const RANGE: &str = "coordinates must be finite and within ±1e6 m (limits::MAX_COORD_M)";
    let base = format!("obstacles[{index}]");
    match obstacle {
        ObstacleIn::Box(b) => {
            for (k, v) in [("center", b.center), ("size", b.size)] {
                if !coordinates_ok(&v) {
                    return Err(field_error(format!("{base}.box.{k}"), RANGE));
                }
            }
        }
        ObstacleIn::Circle(c) => {
            if !coordinates_ok(&c.center) {
                return Err(field_error(format!("{base}.circle.center"), RANGE));
            }
            if !coordinates_ok(&[c.radius_m]) {
                return Err(field_error(format!("{base}.circle.radius_m"), RANGE));
            }
        }
        ObstacleIn::Polygon(vs) => {
            if vs.len() > MAX_POLYGON_VERTICES {
                return Err(field_error(
                    format!("{base}.polygon"),
                    format!("{} vertices: at most {MAX_POLYGON_VERTICES}", vs.len()),
                ));
            }
            if let Some(k) = vs.iter().position(|p| !coordinates_ok(p)) {
                return Err(field_error(format!("{base}.polygon[{k}]"), RANGE));
            }
        }
    }
    Ok(())
}

fn prepare(index: usize, obstacle: &ObstacleIn) -> Result<PreparedFootprint, ProbeError> {
    bounded(index, obstacle)?;
    let (kind, footprint) = match obstacle {
        ObstacleIn::Box(b) => (
            "box",
            Footprint::Box {
                center: DVec2::from(b.center),
                size: DVec2::from(b.size),
                rotation_rad: b.rotation_rad,
            },
        ),
        ObstacleIn::Circle(c) => (
            "circle",
            Footprint::Circle {
                center: DVec2::from(c.center),
                radius_m: c.radius_m,
            },
        ),
        ObstacleIn::Polygon(vs) => (
            "polygon",
            Footprint::Polygon(vs.iter().map(|p| DVec2::from(*p)).collect()),
        ),
    };
    footprint.prepare().map_err(|e| {
        let base = format!("obstacles[{index}].{kind}");
        let path = match (e.field(), e.vertex()) {
            (Some(field), _) => format!("{base}.{field}"),
            (None, Some(k)) => format!("{base}[{k}]"),
            (None, None) => base,
        };
        let message = match e {
            FootprintError::BadBoxSize { width, height } => {
                format!("expected two positive numbers, got [{width}, {height}]")
            }
            FootprintError::BadRadius { radius_m } => {
                format!("expected a positive number, got {radius_m}")
            }
            other => other.to_string(),
        };
        field_error(path, message)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn case(fov: &str, obstacles: &str) -> String {
        format!(
            r#"{{"robot": {{"position": [0, 0], "heading_rad": 0, "radius_m": 0.16}},
                "fov": {fov}, "obstacles": [{obstacles}], "robot_diameter_m": 0.32}}"#
        )
    }

    fn err(json: &str) -> String {
        probe(json).unwrap_err().to_string()
    }

    #[test]
    fn fully_visible_box() {
        let out = probe(&case(
            r#"{"shape": "disc", "range_m": 2.2}"#,
            r#"{"box": {"center": [1, 0], "size": [0.36, 0.36], "rotation_rad": 0}}"#,
        ))
        .unwrap();
        let v: Value = serde_json::from_str(&out).unwrap();
        let vis = &v["visible"][0];
        assert_eq!(vis["obstacle"], 0);
        assert_eq!(vis["radius_m"], 0.254558441);
        assert_eq!(vis["area_m2"], 0.1296);
        assert_eq!(vis["centroid"], serde_json::json!([1.0, 0.0]));
        assert_eq!(vis["vertices"].as_array().unwrap().len(), 4);
        assert_eq!(v["circles"][0]["members"], serde_json::json!([0]));
        assert_eq!(v["circles"][0]["radius_m"], 0.254558441);
    }

    #[test]
    fn box_half_outside_a_sector() {
        // Heading +x, half-angle π/4: the box straddles the upper edge y = x.
        let out = probe(&case(
            r#"{"shape": "sector", "range_m": 2.2, "half_angle_rad": 0.7853981633974483}"#,
            r#"{"box": {"center": [1, 1], "size": [0.36, 0.36]}}"#,
        ))
        .unwrap();
        let v: Value = serde_json::from_str(&out).unwrap();
        let vis = &v["visible"][0];
        assert!((vis["area_m2"].as_f64().unwrap() - 0.0648).abs() < 1e-12);
        assert_eq!(vis["vertices"].as_array().unwrap().len(), 3);
    }

    #[test]
    fn errors_name_the_field() {
        let disc = r#"{"shape": "disc", "range_m": 2.2}"#;
        assert_eq!(
            err(&case(
                disc,
                r#"{"box": {"center": [1, 0], "size": [0, 1]}}"#
            )),
            "obstacles[0].box.size: expected two positive numbers, got [0, 1]"
        );
        assert_eq!(
            err(&case(disc, r#"{"box": {"center": [1, 0], "size": [1]}}"#)),
            "obstacles[0].box.size: expected two numbers [x, y], got an array of 1 element(s)"
        );
        assert_eq!(
            err(&case(
                disc,
                r#"{"circle": {"center": [1, 0], "radius_m": "big"}}"#
            )),
            "obstacles[0].circle.radius_m: expected a number, got a string"
        );
        assert_eq!(
            err(&case(
                disc,
                r#"{"circle": {"center": [1, 0], "radius_m": 1, "colour": 2}}"#
            )),
            "obstacles[0].circle.colour: unknown field, expected one of `center`, `radius_m`"
        );
        assert_eq!(
            err(&case(disc, r#"{"box": {"center": [1, 0]}}"#)),
            "obstacles[0].box.size: missing field"
        );
        assert_eq!(
            err(&case(disc, r#"{"triangle": [1]}"#)),
            "obstacles[0].triangle: unknown obstacle kind, expected `box`, `polygon` or `circle`"
        );
        assert_eq!(
            err(&case(
                disc,
                r#"{"polygon": [[0, 0], [1, 1], [1, 0], [0, 1]]}"#
            )),
            "obstacles[0].polygon: edge 0->1 meets edge 2->3; a footprint must be a simple \
             polygon (no crossing, touching or doubling back)"
        );
        assert_eq!(
            err(&case(disc, r#"{"polygon": [[0, 0], [1, 1], "x"]}"#)),
            "obstacles[0].polygon[2]: expected two numbers [x, y], got a string"
        );
        assert_eq!(
            err(&case(r#"{"shape": "disc", "range_m": 0}"#, "")),
            "fov.range_m: expected a positive number, got 0"
        );
        assert_eq!(
            err(&case(r#"{"shape": "sector", "range_m": 2}"#, "")),
            "fov.half_angle_rad: missing field"
        );
        assert_eq!(
            err(&case(r#"{"shape": "cone", "range_m": 2}"#, "")),
            r#"fov.shape: expected "disc" or "sector", got "cone""#
        );
        assert_eq!(
            err(&case(
                r#"{"shape": "disc", "range_m": 2, "half_angle_rad": 1}"#,
                ""
            )),
            "fov.half_angle_rad: unknown field, expected one of `shape`, `range_m`"
        );
        assert_eq!(
            err(&case(
                r#"{"shape": "sector", "range_m": 2, "half_angle_rad": 4}"#,
                ""
            )),
            "fov.half_angle_rad: expected a number in (0, π], got 4"
        );
        assert_eq!(
            err(
                r#"{"robot": {"position": [0, 0], "heading_rad": 0, "radius_m": -1},
                "fov": {"shape": "disc", "range_m": 2}, "obstacles": [], "robot_diameter_m": 0.3}"#
            ),
            "robot.radius_m: expected a positive number, got -1"
        );
        assert_eq!(
            err(
                r#"{"robot": {"position": [0, 0], "heading_rad": 0, "radius_m": 1},
                "fov": {"shape": "disc", "range_m": 2}, "obstacles": []}"#
            ),
            "robot_diameter_m: missing field"
        );
        let syntax = err(r#"{"robot": "#);
        assert!(
            syntax.starts_with("invalid JSON at line 1 column"),
            "{syntax}"
        );
        for e in [syntax, err("[]")] {
            assert!(!e.contains('\n'), "{e}");
        }
        assert_eq!(err("[]"), "case: expected an object, got an array");
    }

    #[test]
    fn non_convex_pieces_are_listed() {
        let out = probe(
            r#"{"robot": {"position": [1.5, 5], "heading_rad": -1.5707963267948966, "radius_m": 0.16},
                "fov": {"shape": "disc", "range_m": 3},
                "obstacles": [{"polygon": [[0,0],[3,0],[3,3],[2,3],[2,1],[1,1],[1,3],[0,3]]}],
                "robot_diameter_m": 0.32}"#,
        )
        .unwrap();
        let v: Value = serde_json::from_str(&out).unwrap();
        assert_eq!(v["visible"][0]["pieces"].as_array().unwrap().len(), 2);
        assert_eq!(v["circles"].as_array().unwrap().len(), 1);
    }

    #[test]
    fn huge_inputs_are_refused_before_any_work() {
        let disc = r#"{"shape": "disc", "range_m": 2.0}"#;
        let ring: Vec<String> = (0..protocol::limits::MAX_POLYGON_VERTICES + 1)
            .map(|k| {
                let a = k as f64 * 1e-3;
                format!("[{}, {}]", 2.0 + a.cos(), a.sin())
            })
            .collect();
        let e = err(&case(
            disc,
            &format!(r#"{{"polygon": [{}]}}"#, ring.join(", ")),
        ));
        assert!(
            e.contains("obstacles[0].polygon") && e.contains("at most 1024"),
            "{e}"
        );
        let e = err(&case(
            disc,
            r#"{"circle": {"center": [1e308, 0], "radius_m": 1}}"#,
        ));
        assert!(
            e.contains("obstacles[0].circle.center") && e.contains("1e6"),
            "{e}"
        );
    }
}
