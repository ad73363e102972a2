//! `DIR/run.mcap`: the whole run in one MCAP file (JSON messages, a JSON
//! schema per channel, LZ4-compressed chunks), which Foxglove opens as it
//! is and from which `formica report` rebuilds the report alone.
//!
//! While a run flies, each process keeps its own crash-safe journal — the
//! plant `trajectory.bin` (true states and the set point applied to each
//! robot with its loop latency, one unbuffered write per tick), the
//! detector `obstacles.bin` — because a journal a process appends to
//! survives that process being killed and restarted, which one shared MCAP
//! writer could not. (Latency histograms are checkpointed by each process
//! every second or so and at exit: a process killed on purpose leaves them
//! up to its last checkpoint.) When the run ends (normally, on Ctrl-C, or after a
//! failure) the orchestrator assembles `run.mcap` from them, the metrics and
//! the scenario, and closes it with its summary and index. A run whose
//! orchestrator was itself killed still has its journals: `formica report
//! DIR` assembles the MCAP first.
//!
//! Channels (log time = simulated time, tick × dt):
//! - `/world` — every robot's true state, per tick;
//! - `/agent/<i>/measurement` — what the plant sent agent i: its own
//!   velocity and yaw, relative positions of its leader and followers, its
//!   absolute position if it is a master, and the slot echo. Rebuilt from the
//!   recorded states by the plant's own function
//!   ([`plant_sim::world::World::measurement_of`]); sensor faults injected
//!   on purpose act inside the agent, after this (see `/faults`);
//! - `/agent/<i>/setpoint` — the velocity set point applied to robot i and
//!   what the agent was doing (mode, waypoint, lap, phase, tracked offset),
//!   with whether it was stale or braked, and this sample's loop and hop
//!   latency;
//! - `/agent/<i>/obstacles` — the virtual circles the detector published
//!   for robot i, in the robot's frame (scenarios with obstacles);
//! - `/modes` — each change of an agent's mode;
//! - `/faults` — every fault, on purpose or noticed, with its recovery;
//! - `/latency` — each process's latency histograms (ns buckets) and CPU;
//! - `/run/scenario` (the scenario file as given: `--clock` and
//!   `--duration` are in the metrics, not in it) and `/run/metrics`;
//! - `/scene` — a `foxglove.SceneUpdate` at 10 Hz for Foxglove's 3D panel
//!   (frame `world`): robots, headings, formation edges, obstacle outlines
//!   and each robot's virtual circles. A view of the channels above, so
//!   thinned to 10 Hz; the data channels hold every tick.

use crate::metrics::{FaultRecord, Metrics};
use formica_node::run_dir::RunDir;
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use formica_node::latency::LatencyFile;
use plant_sim::record::{Applied, FLAG_BRAKED, FLAG_NO_ECHO, FLAG_STALE, Frame, Recording};
use plant_sim::world::World;
use protocol::scenario::Scenario;
use protocol::wire::{
    Header, MAX_AGENTS, MEAS_HAS_ABSOLUTE, Mode, ObstacleCircle, RobotState, SENSOR_RING, Slot,
};
use sensing::record::ObstacleFrame;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

/// Everything a run left, as read back from its MCAP file.
#[derive(Debug, Clone)]
pub struct RunData {
    pub scenario_toml: String,
    pub scenario: Scenario,
    pub rec: Recording,
    /// Per published tick, each robot's circles (robot frame).
    pub obstacles: Vec<ObstacleFrame>,
    /// `None`: the run ended before it could write its metrics.
    pub metrics: Option<Metrics>,
    pub latency: Vec<LatencyFile>,
}

#[derive(Debug, Serialize, Deserialize)]
struct RobotMsg {
    id: usize,
    x_m: f64,
    y_m: f64,
    vx_mps: f64,
    vy_mps: f64,
    yaw_rad: f64,
    yaw_rate_radps: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct WorldMsg {
    tick: u64,
    t_s: f64,
    robots: Vec<RobotMsg>,
}

#[derive(Debug, Serialize, Deserialize)]
struct SlotMsg {
    tracked_offset_m: [f64; 2],
    mode: String,
    mode_code: u32,
    waypoint: u32,
    lap: u32,
    phase: u32,
    progress: u32,
    done: bool,
    valid: bool,
}

#[derive(Debug, Serialize, Deserialize)]
struct SetpointMsg {
    tick: u64,
    t_s: f64,
    agent: usize,
    vx_mps: f64,
    vy_mps: f64,
    yaw_rate_radps: f64,
    formation_offset_m: [f64; 2],
    slot: SlotMsg,
    stale: bool,
    braked: bool,
    /// This tick's answer: measurement published → set point received by
    /// the plant, and set point sent → received, ns; null when the set
    /// point applied was held (it was not this tick's answer).
    loop_ns: Option<u64>,
    hop_ns: Option<u64>,
    /// How far the safety filter moved the planner's velocity, m/s.
    #[serde(default)]
    filter_correction_mps: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct NeighbourMsg {
    agent: u32,
    rel_position_m: [f64; 2],
    rel_yaw_rad: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct NearbyMsg {
    agent: u32,
    rel_position_m: [f64; 2],
    rel_velocity_mps: [f64; 2],
    radius_m: f64,
}

#[derive(Debug, Serialize, Deserialize)]
struct MeasurementMsg {
    tick: u64,
    t_s: f64,
    agent: usize,
    velocity_mps: [f64; 2],
    yaw_rad: f64,
    yaw_rate_radps: f64,
    /// A master's own position; followers measure relative ones only.
    absolute_position_m: Option<[f64; 2]>,
    neighbours: Vec<NeighbourMsg>,
    /// Robots within sensing range, nearest first (what the safety filter sees).
    nearby: Vec<NearbyMsg>,
    /// The slot the plant echoed (none before it held a set point).
    echo: Option<SlotMsg>,
}

#[derive(Debug, Serialize, Deserialize)]
struct CircleMsg {
    center_m: [f64; 2],
    radius_m: f64,
    members: u32,
    /// "camera" or "ring" (the proximity ring).
    #[serde(default)]
    sensor: String,
}

#[derive(Debug, Serialize, Deserialize)]
struct ObstaclesMsg {
    tick: u64,
    t_s: f64,
    agent: usize,
    circles: Vec<CircleMsg>,
}

#[derive(Debug, Serialize, Deserialize)]
struct ModeMsg {
    tick: u64,
    t_s: f64,
    agent: usize,
    from: String,
    to: String,
}

#[derive(Debug, Serialize, Deserialize)]
struct ScenarioMsg {
    name: String,
    toml: String,
}

fn mode_name(code: u32) -> String {
    Mode::try_from(code).map_or_else(|_| format!("unknown-{code}"), |m| m.name().to_string())
}

fn slot_msg(s: &Slot) -> SlotMsg {
    SlotMsg {
        tracked_offset_m: s.tracked_offset_m,
        mode: mode_name(s.mode),
        mode_code: s.mode,
        waypoint: s.waypoint,
        lap: s.lap,
        phase: s.phase,
        progress: s.progress,
        done: s.done != 0,
        valid: s.valid != 0,
    }
}

fn slot_of(m: &SlotMsg) -> Slot {
    Slot {
        tracked_offset_m: m.tracked_offset_m,
        waypoint: m.waypoint,
        lap: m.lap,
        phase: m.phase,
        mode: m.mode_code,
        done: u32::from(m.done),
        valid: u32::from(m.valid),
        progress: m.progress,
        _pad: 0,
    }
}

// ---------------------------------------------------------------- schemas

fn num() -> Value {
    json!({"type": "number"})
}
fn int() -> Value {
    json!({"type": "integer", "minimum": 0})
}
fn vec2(what: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
           "description": what})
}
fn object(title: &str, props: Value) -> Value {
    let required: Vec<&String> = props.as_object().expect("properties").keys().collect();
    json!({"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
           "type": "object", "properties": props, "required": required})
}
fn slot_schema() -> Value {
    json!({"type": "object", "properties": {
        "tracked_offset_m": vec2("offset from the leader the agent tracks, m (world frame)"),
        "mode": {"type": "string"}, "mode_code": int(), "waypoint": int(), "lap": int(),
        "phase": int(), "progress": int(), "done": {"type": "boolean"},
        "valid": {"type": "boolean"}}})
}

/// (schema name, JSON schema) per kind of channel.
fn schemas() -> Vec<(&'static str, Value)> {
    let tick = || json!({"type": "integer", "minimum": 0, "description": "plant tick"});
    let t = || json!({"type": "number", "description": "simulated time, s"});
    vec![
        (
            "formica.World",
            object(
                "formica.World",
                json!({"tick": tick(), "t_s": t(), "robots": {"type": "array", "items":
                    object("formica.Robot", json!({"id": int(), "x_m": num(), "y_m": num(),
                        "vx_mps": num(), "vy_mps": num(), "yaw_rad": num(),
                        "yaw_rate_radps": num()}))}}),
            ),
        ),
        (
            "formica.Measurement",
            object(
                "formica.Measurement",
                json!({"tick": tick(), "t_s": t(), "agent": int(),
                    "velocity_mps": vec2("own velocity, m/s"), "yaw_rad": num(),
                    "yaw_rate_radps": num(),
                    "absolute_position_m": {"type": ["array", "null"], "items": {"type": "number"}},
                    "neighbours": {"type": "array", "items": {"type": "object", "properties": {
                        "agent": int(), "rel_position_m": vec2("neighbour minus own position, m"),
                        "rel_yaw_rad": num()}}},
                    "nearby": {"type": "array", "items": {"type": "object", "properties": {
                        "agent": int(), "rel_position_m": vec2("its minus own position, m"),
                        "rel_velocity_mps": vec2("its minus own velocity, m/s"),
                        "radius_m": num()}}},
                    "echo": {"anyOf": [slot_schema(), {"type": "null"}]}}),
            ),
        ),
        (
            "formica.Setpoint",
            object(
                "formica.Setpoint",
                json!({"tick": tick(), "t_s": t(), "agent": int(), "vx_mps": num(),
                    "vy_mps": num(), "yaw_rate_radps": num(),
                    "formation_offset_m": vec2("the scenario's offset from the leader, m"),
                    "slot": slot_schema(), "stale": {"type": "boolean"},
                    "braked": {"type": "boolean"},
                    "loop_ns": {"type": ["integer", "null"], "minimum": 1,
                        "description": "measurement published → this set point received, ns"},
                    "hop_ns": {"type": ["integer", "null"], "minimum": 1,
                        "description": "set point sent → received, ns"},
                    "filter_correction_mps": {"type": "number", "minimum": 0,
                        "description": "how far the safety filter moved the planner's velocity, m/s"}}),
            ),
        ),
        (
            "formica.Obstacles",
            object(
                "formica.Obstacles",
                json!({"tick": tick(), "t_s": t(), "agent": int(), "circles": {"type": "array",
                    "items": {"type": "object", "properties": {
                        "center_m": vec2("robot frame: x ahead, y left, m"),
                        "radius_m": num(), "members": int(),
                        "sensor": {"enum": ["camera", "ring"]}}}}}),
            ),
        ),
        (
            "formica.ModeChange",
            object(
                "formica.ModeChange",
                json!({"tick": tick(), "t_s": t(), "agent": int(),
                    "from": {"type": "string"}, "to": {"type": "string"}}),
            ),
        ),
        (
            "formica.Fault",
            object(
                "formica.Fault",
                json!({"target": {"type": "string"}, "kind": {"type": "string"},
                    "origin": {"type": "string"}, "at_s": num()}),
            ),
        ),
        (
            "formica.Latency",
            object(
                "formica.Latency",
                json!({"process": {"type": "string"}, "cpu_s": num(),
                    "links": {"type": "array", "description":
                        "per link: [name, [[value_ns, count], ...]] of every recorded bucket"}}),
            ),
        ),
        (
            "formica.Scenario",
            object(
                "formica.Scenario",
                json!({"name": {"type": "string"}, "toml": {"type": "string"}}),
            ),
        ),
        ("foxglove.SceneUpdate", scene_schema()),
        (
            "formica.Metrics",
            json!({"$schema": "https://json-schema.org/draft/2020-12/schema",
                   "title": "formica.Metrics", "type": "object",
                   "description": "metrics.json of the run (see the README)"}),
        ),
    ]
}

/// The JSON schema of `foxglove.SceneUpdate`, as far as formica uses it
/// (Foxglove knows the type by its name; this lets a validator check it).
fn scene_schema() -> Value {
    let xyz = json!({"type": "object", "required": ["x", "y", "z"],
        "properties": {"x": num(), "y": num(), "z": num()}});
    let pose = json!({"type": "object", "required": ["position", "orientation"], "properties": {
        "position": xyz, "orientation": {"type": "object", "required": ["x", "y", "z", "w"],
            "properties": {"x": num(), "y": num(), "z": num(), "w": num()}}}});
    let color = json!({"type": "object", "required": ["r", "g", "b", "a"],
        "properties": {"r": num(), "g": num(), "b": num(), "a": num()}});
    let time = json!({"type": "object", "required": ["sec", "nsec"],
        "properties": {"sec": int(), "nsec": int()}});
    let array = |props: Value| {
        let required: Vec<String> = props.as_object().expect("props").keys().cloned().collect();
        json!({"type": "array", "items": {"type": "object", "required": required, "properties": props}})
    };
    let entity = json!({"type": "object", "properties": {
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": time, "frame_locked": {"type": "boolean"},
        "metadata": {"type": "array"},
        "arrows": array(json!({"pose": pose, "shaft_length": num(), "shaft_diameter": num(),
            "head_length": num(), "head_diameter": num(), "color": color})),
        "cubes": {"type": "array"}, "spheres": {"type": "array"},
        "cylinders": array(json!({"pose": pose, "size": xyz, "bottom_scale": num(),
            "top_scale": num(), "color": color})),
        "lines": array(json!({"type": int(), "pose": pose, "thickness": num(),
            "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": xyz},
            "color": color, "colors": {"type": "array"}, "indices": {"type": "array"}})),
        "triangles": {"type": "array"},
        "texts": array(json!({"pose": pose, "billboard": {"type": "boolean"}, "font_size": num(),
            "scale_invariant": {"type": "boolean"}, "color": color, "text": {"type": "string"}})),
        "models": {"type": "array"}}});
    json!({"$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "foxglove.SceneUpdate", "type": "object", "required": ["deletions", "entities"],
        "properties": {"deletions": {"type": "array"}, "entities": {"type": "array", "items": entity}}})
}

/// Scene updates per second of simulated time.
const SCENE_HZ: f64 = 10.0;

fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Value {
    let (s, c) = (yaw / 2.0).sin_cos();
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": s, "w": c}})
}

fn rgba(hex: &str, a: f64) -> Value {
    let h = |i: usize| u8::from_str_radix(&hex[i..i + 2], 16).map_or(0.5, |v| f64::from(v) / 255.0);
    json!({"r": h(1), "g": h(3), "b": h(5), "a": a})
}

fn line(kind: u32, points: Vec<Value>, color: Value, thickness: f64) -> Value {
    json!({"type": kind, "pose": pose(0.0, 0.0, 0.0, 0.0), "thickness": thickness,
        "scale_invariant": false, "points": points, "color": color, "colors": [], "indices": []})
}

/// The swarm at one frame as Foxglove draws it.
fn scene_update(
    s: &Scenario,
    f: &Frame,
    outlines: &[Vec<[f64; 2]>],
    circles: Option<&ObstacleFrame>,
) -> Value {
    const LINE_LOOP: u32 = 1;
    const LINE_LIST: u32 = 2;
    let t_ns = (f.tick as f64 * s.dt_s * 1e9).round() as u64;
    let stamp = json!({"sec": t_ns / 1_000_000_000, "nsec": t_ns % 1_000_000_000});
    let p3 = |p: [f64; 2], z: f64| json!({"x": p[0], "y": p[1], "z": z});
    let mut cylinders = Vec::new();
    let mut arrows = Vec::new();
    let mut texts = Vec::new();
    let mut edges = Vec::new();
    for (i, (st, a)) in f.states.iter().zip(&s.agents).enumerate() {
        let [x, y] = st.position_m;
        let color = if i == s.master { "#1f77b4" } else { "#2ca02c" };
        let d = 2.0 * a.radius_m;
        cylinders.push(
            json!({"pose": pose(x, y, 0.05, 0.0), "size": {"x": d, "y": d, "z": 0.1},
            "bottom_scale": 1.0, "top_scale": 1.0, "color": rgba(color, 0.6)}),
        );
        arrows.push(
            json!({"pose": pose(x, y, 0.11, st.yaw_rad), "shaft_length": a.radius_m,
            "shaft_diameter": 0.02, "head_length": 0.06, "head_diameter": 0.05,
            "color": rgba("#222222", 1.0)}),
        );
        texts.push(
            json!({"pose": pose(x, y, 0.3, 0.0), "billboard": true, "font_size": 14.0,
            "scale_invariant": true, "color": rgba("#222222", 1.0), "text": i.to_string()}),
        );
        if let Some(l) = s.leader[i] {
            edges.push(p3(f.states[l].position_m, 0.02));
            edges.push(p3(st.position_m, 0.02));
        }
    }
    let mut lines = vec![line(LINE_LIST, edges, rgba("#222222", 0.7), 0.01)];
    for ring in outlines {
        let pts = ring.iter().map(|p| p3(*p, 0.0)).collect();
        lines.push(line(LINE_LOOP, pts, rgba("#555555", 1.0), 0.02));
    }
    if let Some(o) = circles {
        for (st, cs) in f.states.iter().zip(&o.circles) {
            let (sn, c) = st.yaw_rad.sin_cos();
            for v in cs {
                let [x, y] = v.center_m;
                let w = [
                    st.position_m[0] + c * x - sn * y,
                    st.position_m[1] + sn * x + c * y,
                ];
                let d = 2.0 * v.radius_m;
                cylinders.push(json!({"pose": pose(w[0], w[1], 0.01, 0.0),
                    "size": {"x": d, "y": d, "z": 0.02}, "bottom_scale": 1.0, "top_scale": 1.0,
                    "color": rgba("#c0392b", 0.25)}));
            }
        }
    }
    let zero = json!({"sec": 0, "nsec": 0});
    json!({"deletions": [], "entities": [{"timestamp": stamp, "frame_id": "world", "id": "swarm",
        "lifetime": zero, "frame_locked": false, "metadata": [], "arrows": arrows, "cubes": [],
        "spheres": [], "cylinders": cylinders, "lines": lines, "triangles": [], "texts": texts,
        "models": []}]})
}

// ---------------------------------------------------------------- writing

struct Out {
    w: mcap::Writer<BufWriter<std::fs::File>>,
    schema: BTreeMap<&'static str, u16>,
    seq: BTreeMap<u16, u32>,
    /// One message's JSON, reused (hundreds of thousands per run).
    buf: Vec<u8>,
}

impl Out {
    fn channel(&mut self, topic: &str, schema: &str) -> Result<u16> {
        let id = self.schema[schema];
        Ok(self.w.add_channel(id, topic, "json", &BTreeMap::new())?)
    }

    fn put(&mut self, channel: u16, time_s: f64, msg: &impl Serialize) -> Result<()> {
        let seq = self.seq.entry(channel).or_insert(0);
        *seq += 1;
        let ns = (time_s.max(0.0) * 1e9).round() as u64;
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).expect("messages serialise");
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: *seq,
                log_time: ns,
                publish_time: ns,
            },
            &self.buf,
        )?;
        Ok(())
    }
}

/// Assemble `DIR/run.mcap` from the run directory's journals, metrics and
/// scenario; returns what it wrote (what [`read`] gives back from the file,
/// exactly). Written to a temporary name and renamed, so a reader never
/// sees half a file.
pub fn write(dir: &Path) -> Result<RunData> {
    let scenario_toml = std::fs::read_to_string(RunDir::new(dir).scenario())
        .with_context(|| format!("{}: read scenario.toml", dir.display()))?;
    let scenario = Scenario::parse("scenario.toml", &scenario_toml)
        .map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let path = RunDir::new(dir).trajectory();
    let rec = Recording::read(&path).with_context(|| format!("read {}", path.display()))?;
    if rec.agents != scenario.n_agents() {
        bail!(
            "{}: records {} robots, the scenario has {}",
            path.display(),
            rec.agents,
            scenario.n_agents()
        );
    }
    let path = RunDir::new(dir).obstacles();
    let obstacles = if path.exists() {
        sensing::record::read(&path, scenario.n_agents())
            .with_context(|| format!("read {}", path.display()))?
    } else {
        Vec::new()
    };
    let path = RunDir::new(dir).metrics();
    let metrics: Option<Metrics> = match std::fs::read_to_string(&path) {
        Ok(text) => {
            Some(serde_json::from_str(&text).with_context(|| format!("parse {}", path.display()))?)
        }
        // A run interrupted before its metrics still keeps its samples.
        Err(_) => None,
    };
    let latency = latency_files(dir);
    let data = RunData {
        scenario_toml,
        scenario,
        rec,
        obstacles,
        metrics,
        latency,
    };
    let out = RunDir::new(dir).recording();
    let tmp = crate::rundir::part_path(&out);
    let _ = std::fs::remove_file(&tmp);
    if let Err(e) = encode(&data, &tmp, crate::rundir::Sharing::of_dir(dir)) {
        // Half a file helps no one, and on a full disk it holds the space.
        let _ = std::fs::remove_file(&tmp);
        return Err(match e.downcast::<std::io::Error>() {
            Ok(io) => crate::rundir::io_error(&tmp, io),
            Err(e) => match e.downcast::<mcap::McapError>() {
                Ok(mcap::McapError::Io(io)) => crate::rundir::io_error(&tmp, io),
                Ok(m) => anyhow::Error::new(m).context(format!("write {}", tmp.display())),
                Err(e) => e.context(format!("write {}", tmp.display())),
            },
        });
    }
    std::fs::rename(&tmp, &out).with_context(|| format!("rename to {}", out.display()))?;
    Ok(data)
}

/// Every process's latency file, in a stable order (by file name).
fn latency_files(dir: &Path) -> Vec<LatencyFile> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(RunDir::new(dir).latency_dir())
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| formica_node::latency::is_latency_file(p))
        .collect();
    paths.sort();
    paths
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .filter_map(|t| serde_json::from_str(&t).ok())
        .collect()
}

fn encode(d: &RunData, path: &Path, sharing: crate::rundir::Sharing) -> Result<()> {
    let s = &d.scenario;
    let n = s.n_agents();
    let file = crate::rundir::create_new(path, sharing)?;
    let opts = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Lz4))
        .profile("")
        .library(format!("formica {}", env!("CARGO_PKG_VERSION")));
    let mut out = Out {
        w: mcap::Writer::with_options(BufWriter::with_capacity(1 << 20, file), opts)?,
        schema: BTreeMap::new(),
        seq: BTreeMap::new(),
        buf: Vec::with_capacity(4096),
    };
    for (name, schema) in schemas() {
        let bytes = serde_json::to_vec(&schema).expect("schemas serialise");
        let id = out.w.add_schema(name, "jsonschema", &bytes)?;
        out.schema.insert(name, id);
    }
    let mut meta = BTreeMap::new();
    meta.insert("scenario".to_string(), s.name.clone());
    meta.insert("agents".to_string(), n.to_string());
    meta.insert("dt_s".to_string(), format!("{}", s.dt_s));
    if let Some(m) = &d.metrics {
        if let Some(id) = &m.run_id {
            meta.insert("run_id".to_string(), id.clone());
        }
        meta.insert("clock".to_string(), m.clock.name().to_string());
    }
    out.w.write_metadata(&mcap::records::Metadata {
        name: "formica.run".into(),
        metadata: meta,
    })?;

    let scenario_ch = out.channel("/run/scenario", "formica.Scenario")?;
    let world_ch = out.channel("/world", "formica.World")?;
    let mut meas_ch = Vec::with_capacity(n);
    let mut sp_ch = Vec::with_capacity(n);
    let mut obs_ch = Vec::with_capacity(n);
    for i in 0..n {
        meas_ch.push(out.channel(&format!("/agent/{i}/measurement"), "formica.Measurement")?);
        sp_ch.push(out.channel(&format!("/agent/{i}/setpoint"), "formica.Setpoint")?);
        if !d.obstacles.is_empty() {
            obs_ch.push(out.channel(&format!("/agent/{i}/obstacles"), "formica.Obstacles")?);
        }
    }
    let modes_ch = out.channel("/modes", "formica.ModeChange")?;
    let faults_ch = out.channel("/faults", "formica.Fault")?;
    let latency_ch = out.channel("/latency", "formica.Latency")?;
    let metrics_ch = out.channel("/run/metrics", "formica.Metrics")?;
    let scene_ch = out.channel("/scene", "foxglove.SceneUpdate")?;
    let scene_every = ((1.0 / SCENE_HZ / s.dt_s).round() as u64).max(1);
    let mut footprints = sensing::scene::Scene::new(s).context("the scenario's obstacles")?;

    out.put(
        scenario_ch,
        0.0,
        &ScenarioMsg {
            name: s.name.clone(),
            toml: d.scenario_toml.clone(),
        },
    )?;
    let world = World::new(s).context("the scenario's world")?;
    let mut grid = world.proximity();
    let mut faults: Vec<&FaultRecord> = d.metrics.iter().flat_map(|m| &m.faults).collect();
    let at_s = |f: &FaultRecord| f.at_s;
    faults.sort_by(|a, b| at_s(a).total_cmp(&at_s(b)));
    let mut next_fault = 0;
    let mut next_obstacles = 0;
    let mut prev: Option<&Frame> = None;
    for f in &d.rec.frames {
        let t_s = f.tick as f64 * s.dt_s;
        while next_fault < faults.len() && at_s(faults[next_fault]) <= t_s {
            let v = faults[next_fault];
            out.put(faults_ch, at_s(v), v)?;
            next_fault += 1;
        }
        let robots = f
            .states
            .iter()
            .enumerate()
            .map(|(id, r)| RobotMsg {
                id,
                x_m: r.position_m[0],
                y_m: r.position_m[1],
                vx_mps: r.velocity_mps[0],
                vy_mps: r.velocity_mps[1],
                yaw_rad: r.yaw_rad,
                yaw_rate_radps: r.yaw_rate_radps,
            })
            .collect();
        out.put(
            world_ch,
            t_s,
            &WorldMsg {
                tick: f.tick,
                t_s,
                robots,
            },
        )?;
        grid.rebuild(&f.states);
        for i in 0..n {
            let m = world.measurement_of(&f.states, &mut grid, i, Header::default());
            let a = &f.applied[i];
            let echo = (a.flags & FLAG_NO_ECHO == 0)
                .then(|| prev.map(|p| slot_msg(&p.applied[i].slot)))
                .flatten();
            let msg = MeasurementMsg {
                tick: f.tick,
                t_s,
                agent: i,
                velocity_mps: m.velocity_mps,
                yaw_rad: m.yaw_rad,
                yaw_rate_radps: m.yaw_rate_radps,
                absolute_position_m: (m.flags & MEAS_HAS_ABSOLUTE != 0)
                    .then_some(m.absolute_position_m),
                neighbours: m.neighbours[..m.neighbours_len as usize]
                    .iter()
                    .map(|nb| NeighbourMsg {
                        agent: nb.agent,
                        rel_position_m: nb.rel_position_m,
                        rel_yaw_rad: nb.rel_yaw_rad,
                    })
                    .collect(),
                nearby: m
                    .nearby()
                    .iter()
                    .map(|nb| NearbyMsg {
                        agent: nb.agent,
                        rel_position_m: nb.rel_position_m,
                        rel_velocity_mps: nb.rel_velocity_mps,
                        radius_m: nb.radius_m,
                    })
                    .collect(),
                echo,
            };
            out.put(meas_ch[i], t_s, &msg)?;
            let msg = SetpointMsg {
                tick: f.tick,
                t_s,
                agent: i,
                vx_mps: a.command[0],
                vy_mps: a.command[1],
                yaw_rate_radps: a.command[2],
                formation_offset_m: a.offset_m,
                slot: slot_msg(&a.slot),
                stale: a.flags & FLAG_STALE != 0,
                braked: a.flags & FLAG_BRAKED != 0,
                loop_ns: a.loop_ns,
                hop_ns: a.hop_ns,
                filter_correction_mps: a.filter_correction_mps,
            };
            out.put(sp_ch[i], t_s, &msg)?;
            if let Some(p) = prev
                && p.applied[i].slot.mode != a.slot.mode
            {
                let msg = ModeMsg {
                    tick: f.tick,
                    t_s,
                    agent: i,
                    from: mode_name(p.applied[i].slot.mode),
                    to: mode_name(a.slot.mode),
                };
                out.put(modes_ch, t_s, &msg)?;
            }
        }
        if f.tick.is_multiple_of(scene_every)
            || std::ptr::eq(f, d.rec.frames.last().expect("a frame"))
        {
            let outlines: Vec<Vec<[f64; 2]>> = footprints
                .at_tick(f.tick)
                .iter()
                .map(|p| p.ring().iter().map(|v| v.to_array()).collect())
                .collect();
            let circles = d
                .obstacles
                .binary_search_by_key(&f.tick, |o| o.tick)
                .ok()
                .map(|k| &d.obstacles[k]);
            out.put(scene_ch, t_s, &scene_update(s, f, &outlines, circles))?;
        }
        // The camera frame of tick k is published during tick k.
        while next_obstacles < d.obstacles.len() && d.obstacles[next_obstacles].tick <= f.tick {
            put_obstacles(&mut out, &obs_ch, &d.obstacles[next_obstacles], s.dt_s)?;
            next_obstacles += 1;
        }
        prev = Some(f);
    }
    let end_s = d.rec.frames.last().map_or(0.0, |f| f.tick as f64 * s.dt_s);
    for v in &faults[next_fault..] {
        out.put(faults_ch, at_s(v), v)?;
    }
    for o in &d.obstacles[next_obstacles..] {
        // Frames past the last recorded tick (the detector ran ahead).
        put_obstacles(&mut out, &obs_ch, o, s.dt_s)?;
    }
    for l in &d.latency {
        out.put(latency_ch, end_s, l)?;
    }
    if let Some(m) = &d.metrics {
        out.put(metrics_ch, end_s, m)?;
    }
    out.w.finish()?;
    let mut inner = out.w.into_inner();
    use std::io::Write;
    inner.flush()?;
    inner.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok(())
}

fn put_obstacles(out: &mut Out, channels: &[u16], o: &ObstacleFrame, dt_s: f64) -> Result<()> {
    let t_s = o.tick as f64 * dt_s;
    for (agent, (circles, &ch)) in o.circles.iter().zip(channels).enumerate() {
        let msg = ObstaclesMsg {
            tick: o.tick,
            t_s,
            agent,
            circles: circles
                .iter()
                .map(|c| CircleMsg {
                    center_m: c.center_m,
                    radius_m: c.radius_m,
                    members: c.members,
                    sensor: if c.sensor == SENSOR_RING {
                        "ring"
                    } else {
                        "camera"
                    }
                    .to_string(),
                })
                .collect(),
        };
        out.put(ch, t_s, &msg)?;
    }
    Ok(())
}

// ---------------------------------------------------------------- reading

/// Read a run back from its MCAP file alone.
pub fn read(path: &Path) -> Result<RunData> {
    let bytes = std::fs::read(path).with_context(|| format!("read {}", path.display()))?;
    decode(&bytes).with_context(|| format!("{}", path.display()))
}

fn agent_of(topic: &str) -> Option<(usize, &str)> {
    let rest = topic.strip_prefix("/agent/")?;
    let (i, what) = rest.split_once('/')?;
    Some((i.parse().ok()?, what))
}

fn decode(bytes: &[u8]) -> Result<RunData> {
    let mut scenario_toml = None;
    let mut metrics = None;
    let mut latency = Vec::new();
    let mut worlds: Vec<WorldMsg> = Vec::new();
    let mut setpoints: BTreeMap<(u64, usize), SetpointMsg> = BTreeMap::new();
    let mut echoed: BTreeMap<(u64, usize), bool> = BTreeMap::new();
    let mut obstacles: BTreeMap<u64, Vec<Vec<ObstacleCircle>>> = BTreeMap::new();
    let mut max_agent = 0;
    for m in mcap::MessageStream::new(bytes)? {
        let m = m?;
        let topic = m.channel.topic.as_str();
        let bad = |e: serde_json::Error| anyhow::anyhow!("{topic}: message {}: {e}", m.sequence);
        match topic {
            "/run/scenario" => {
                let s: ScenarioMsg = serde_json::from_slice(&m.data).map_err(bad)?;
                scenario_toml = Some(s.toml);
            }
            "/run/metrics" => metrics = Some(serde_json::from_slice(&m.data).map_err(bad)?),
            "/latency" => latency.push(serde_json::from_slice(&m.data).map_err(bad)?),
            "/world" => worlds.push(serde_json::from_slice(&m.data).map_err(bad)?),
            _ => match agent_of(topic) {
                Some((i, "setpoint")) => {
                    let sp: SetpointMsg = serde_json::from_slice(&m.data).map_err(bad)?;
                    setpoints.insert((sp.tick, i), sp);
                }
                Some((i, "measurement")) => {
                    let me: MeasurementMsg = serde_json::from_slice(&m.data).map_err(bad)?;
                    echoed.insert((me.tick, i), me.echo.is_some());
                }
                Some((i, "obstacles")) => {
                    let o: ObstaclesMsg = serde_json::from_slice(&m.data).map_err(bad)?;
                    // Checked against the scenario's robots below.
                    max_agent = max_agent.max(i);
                    if i >= MAX_AGENTS {
                        bail!("{topic}: no such agent (at most {MAX_AGENTS})");
                    }
                    let frame = obstacles.entry(o.tick).or_default();
                    if frame.len() <= i {
                        frame.resize(i + 1, Vec::new());
                    }
                    frame[i] = o
                        .circles
                        .iter()
                        .map(|c| ObstacleCircle {
                            center_m: c.center_m,
                            radius_m: c.radius_m,
                            members: c.members,
                            sensor: u32::from(c.sensor == "ring"),
                        })
                        .collect();
                }
                // Modes and faults are views of the above and of metrics.
                _ => {}
            },
        }
    }
    let scenario_toml = scenario_toml.context("no /run/scenario message: not a formica run")?;
    let scenario = Scenario::parse("run.mcap /run/scenario", &scenario_toml)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = scenario.n_agents();
    if !obstacles.is_empty() && max_agent >= n {
        bail!("/agent/{max_agent}/obstacles: the scenario has {n} robots");
    }
    let mut frames = Vec::with_capacity(worlds.len());
    for w in worlds {
        if w.robots.len() != n {
            bail!(
                "/world tick {}: {} robots, the scenario has {n}",
                w.tick,
                w.robots.len()
            );
        }
        let states = w
            .robots
            .iter()
            .map(|r| RobotState {
                position_m: [r.x_m, r.y_m],
                velocity_mps: [r.vx_mps, r.vy_mps],
                yaw_rad: r.yaw_rad,
                yaw_rate_radps: r.yaw_rate_radps,
            })
            .collect();
        let applied = (0..n)
            .map(|i| {
                let sp = setpoints.remove(&(w.tick, i)).with_context(|| {
                    format!("/agent/{i}/setpoint: no message for tick {}", w.tick)
                })?;
                let mut flags = 0;
                if sp.stale {
                    flags |= FLAG_STALE;
                }
                if sp.braked {
                    flags |= FLAG_BRAKED;
                }
                if !echoed.get(&(w.tick, i)).copied().unwrap_or(false) {
                    flags |= FLAG_NO_ECHO;
                }
                Ok(Applied {
                    command: [sp.vx_mps, sp.vy_mps, sp.yaw_rate_radps],
                    offset_m: sp.formation_offset_m,
                    slot: slot_of(&sp.slot),
                    flags,
                    loop_ns: sp.loop_ns,
                    hop_ns: sp.hop_ns,
                    filter_correction_mps: sp.filter_correction_mps,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        frames.push(Frame {
            tick: w.tick,
            states,
            applied,
        });
    }
    Ok(RunData {
        rec: Recording {
            agents: n,
            dt_s: scenario.dt_s,
            frames,
        },
        obstacles: obstacles
            .into_iter()
            .map(|(tick, mut circles)| {
                circles.resize(n, Vec::new());
                ObstacleFrame { tick, circles }
            })
            .collect(),
        scenario_toml,
        scenario,
        metrics,
        latency,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use plant_sim::record::Recorder;
    use sensing::record::ObstacleRecorder;

    const SCENARIO: &str = r#"
name = "round-trip"
dt_s = 0.1
duration_s = 1.0
edges = [[0, 1]]
[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]
[[agents]]
id = 1
kind = "uav"
start_m = [-1.0, -1.0]
offset_m = [-1.0, -1.0]
[path]
waypoints_m = [[0.0, 0.0], [4.0, 0.0]]
[[obstacles]]
circle = { center_m = [3.0, -2.5], radius_m = 0.3 }
"#;

    /// Journals as a run leaves them, with values that do not survive a
    /// careless text encoding (thirds, tiny numbers), every flag, a slot
    /// that changes mode, and a camera frame past the last tick.
    fn journals(dir: &Path) {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("scenario.toml"), SCENARIO).unwrap();
        let mut rec = Recorder::create(&dir.join("trajectory.bin"), 2, 0.1).unwrap();
        let mut obs = ObstacleRecorder::open(&dir.join("obstacles.bin"), 2).unwrap();
        for k in 0..5u64 {
            let x = k as f64 / 3.0;
            let states = [
                RobotState {
                    position_m: [x, 1e-300],
                    velocity_mps: [0.1, -0.2],
                    yaw_rad: 0.7,
                    yaw_rate_radps: -1e-17,
                },
                RobotState {
                    position_m: [x - 1.0, -1.0],
                    ..Default::default()
                },
            ];
            let applied: Vec<Applied> = (0..2)
                .map(|i| Applied {
                    command: [x, 0.0, -x],
                    offset_m: [-1.0, -1.0],
                    slot: Slot {
                        tracked_offset_m: [-1.0 + x, -1.0],
                        mode: if k >= 3 { Mode::AvoidSlave as u32 } else { 0 },
                        waypoint: 1,
                        lap: i,
                        phase: 2,
                        progress: k as u32,
                        done: u32::from(k == 4),
                        valid: 1,
                        _pad: 0,
                    },
                    flags: match k {
                        0 => FLAG_NO_ECHO,
                        2 => FLAG_STALE,
                        3 => FLAG_STALE | FLAG_BRAKED,
                        _ => 0,
                    },
                    loop_ns: (k != 2 && k != 3).then_some(1 + 1000 * k),
                    hop_ns: (k == 4).then_some(u32::MAX as u64),
                    filter_correction_mps: if k == 3 { 1.0 / 3.0 } else { 0.0 },
                })
                .collect();
            rec.write(k, &states, &applied).unwrap();
        }
        rec.finish().unwrap();
        for k in 0..6u64 {
            obs.begin(k);
            let mut o = protocol::wire::Obstacles {
                len: (k % 2) as u32,
                ..Default::default()
            };
            o.circles[0] = ObstacleCircle {
                center_m: [1.0 / 7.0, -0.3],
                radius_m: 0.25,
                members: 2,
                sensor: SENSOR_RING,
            };
            obs.push(&o);
            obs.push(&protocol::wire::Obstacles::default());
            obs.end().unwrap();
        }
        let s = Scenario::parse("t", SCENARIO).unwrap();
        let rec = Recording::read(&dir.join("trajectory.bin")).unwrap();
        use crate::metrics::{Counters, Incident, Origin};
        let counters = Counters {
            faults: vec![FaultRecord::new(
                protocol::role::Role::Agent(1),
                Incident::Kill,
                Origin::Scheduled,
                0.2,
            )],
            ..Counters::default()
        };
        let mut m = crate::metrics::compute(&s, &rec, s.clock, false, false, &counters);
        m.run_id = Some("rtest".into());
        let json = serde_json::to_string(&m).unwrap();
        std::fs::write(dir.join("metrics.json"), json).unwrap();
    }

    #[test]
    fn a_run_comes_back_from_its_mcap_exactly() {
        let dir = std::env::temp_dir().join(format!("fm-mcap-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        journals(&dir);
        let written = write(&dir).unwrap();
        let back = read(&RunDir::new(&dir).recording()).unwrap();
        assert_eq!(
            back.rec, written.rec,
            "what write returns is what the file holds"
        );
        let rec = Recording::read(&dir.join("trajectory.bin")).unwrap();
        assert_eq!(back.rec, rec, "every state, set point, slot and flag");
        let obstacles = sensing::record::read(&dir.join("obstacles.bin"), 2).unwrap();
        assert_eq!(back.obstacles, obstacles, "every camera frame");
        assert_eq!(back.scenario_toml, SCENARIO);
        let m = back.metrics.expect("metrics");
        assert_eq!(m.faults[0].target, protocol::role::Role::Agent(1));
        assert_eq!(m.run_id.as_deref(), Some("rtest"));
        assert_eq!(
            serde_json::to_value(&m).unwrap(),
            serde_json::from_str::<Value>(
                &std::fs::read_to_string(dir.join("metrics.json")).unwrap()
            )
            .unwrap(),
            "the metrics come back as they were written"
        );
        assert!(!dir.join("run.mcap.part").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_scene_update_draws_every_robot_edge_outline_and_virtual_circle() {
        let s = Scenario::parse("t", SCENARIO).unwrap();
        let f = Frame {
            tick: 3,
            states: vec![
                RobotState {
                    position_m: [1.0, 2.0],
                    yaw_rad: std::f64::consts::FRAC_PI_2,
                    ..Default::default()
                },
                RobotState::default(),
            ],
            applied: vec![Applied::default(); 2],
        };
        let circle = ObstacleCircle {
            center_m: [1.0, 0.0],
            radius_m: 0.2,
            members: 1,
            sensor: 0,
        };
        let o = ObstacleFrame {
            tick: 3,
            circles: vec![vec![circle], vec![]],
        };
        let v = scene_update(
            &s,
            &f,
            &[vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]],
            Some(&o),
        );
        let e = &v["entities"][0];
        assert_eq!(e["frame_id"], "world");
        assert_eq!(e["timestamp"]["nsec"], 300_000_000);
        // Two robots and one virtual circle: ahead of a robot facing +y
        // is +y in the world.
        let cyl = e["cylinders"].as_array().unwrap();
        assert_eq!(cyl.len(), 3);
        let c = &cyl[2]["pose"]["position"];
        assert!((c["x"].as_f64().unwrap() - 1.0).abs() < 1e-12);
        assert!((c["y"].as_f64().unwrap() - 3.0).abs() < 1e-12);
        assert_eq!(e["arrows"].as_array().unwrap().len(), 2);
        // The edge 0 → 1 (two points) and the outline (three).
        assert_eq!(e["lines"][0]["points"].as_array().unwrap().len(), 2);
        assert_eq!(e["lines"][1]["points"].as_array().unwrap().len(), 3);
    }

    #[test]
    fn a_file_that_is_not_a_run_is_refused_with_its_name() {
        let dir = std::env::temp_dir().join(format!("fm-mcap-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        std::fs::write(&path, b"not an mcap file").unwrap();
        let err = format!("{:#}", read(&path).unwrap_err());
        assert!(err.contains("run.mcap"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
