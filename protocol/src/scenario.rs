//! The scenario schema: what a formation run is made of, as the user writes it
//! in TOML, and the validated form every process reads its part of.
//!
//! Loading is two steps. [`raw`] mirrors the file (serde, `deny_unknown_fields`,
//! spans on the values a later check may need to point at); [`Scenario::parse`]
//! then resolves defaults, expands a `[swarm]` generator and validates the
//! whole (graph, gains, geometry). Every error names the file, line, column
//! and field, so nothing is spawned for a bad file.

use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use crate::limits;
use crate::obstacles::{ObstacleSpec, SensingSpec};

/// Default prediction horizon marker: `horizon_s = "auto"` means 1/|K_c| per axis.
pub const AUTO: &str = "auto";

/// A scenario the file could not give: where and what.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError {
    pub file: String,
    pub line: usize,
    pub column: usize,
    pub field: String,
    pub message: String,
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.field.is_empty() {
            write!(
                f,
                "{}:{}:{}: {}",
                self.file, self.line, self.column, self.message
            )
        } else {
            write!(
                f,
                "{}:{}:{}: {}: {}",
                self.file, self.line, self.column, self.field, self.message
            )
        }
    }
}

impl std::error::Error for ScenarioError {}

/// The clock a run steps on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Clock {
    /// Tick k+1 only when every live agent answered tick k (or a deadline passed).
    Lockstep,
    /// Tick on the wall clock every `dt_s`.
    Realtime,
}

impl Clock {
    pub fn name(self) -> &'static str {
        match self {
            Clock::Lockstep => "lockstep",
            Clock::Realtime => "realtime",
        }
    }
}

impl std::str::FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "lockstep" => Ok(Clock::Lockstep),
            "realtime" => Ok(Clock::Realtime),
            other => Err(format!(
                "unknown clock {other:?}: use \"lockstep\" or \"realtime\""
            )),
        }
    }
}

/// Vehicle kind: picks the default plant models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Ugv,
    Uav,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Ugv => "ugv",
            Kind::Uav => "uav",
        }
    }
}

/// The file as written. Public so the README's key reference can be checked
/// against it.
pub mod raw {
    use super::*;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct File {
        pub name: Option<Spanned<String>>,
        pub description: Option<String>,
        pub dt_s: Option<Spanned<f64>>,
        pub duration_s: Option<Spanned<f64>>,
        pub clock: Option<Clock>,
        pub settle_s: Option<Spanned<f64>>,
        pub seed: Option<u64>,
        pub timing: Option<Timing>,
        #[serde(default)]
        pub agents: Vec<Spanned<Agent>>,
        pub edges: Option<Spanned<Vec<Spanned<[i64; 2]>>>>,
        pub swarm: Option<Spanned<Swarm>>,
        pub gains: Option<Gains>,
        pub yaw: Option<Yaw>,
        pub path: Option<Spanned<PathSpec>>,
        pub goal: Option<Spanned<Goal>>,
        pub formation: Option<Formation>,
        pub sensing: Option<Spanned<crate::obstacles::raw::Sensing>>,
        #[serde(default)]
        pub obstacles: Vec<Spanned<crate::obstacles::raw::Obstacle>>,
        pub supervision: Option<Spanned<Supervision>>,
        pub programs: Option<Programs>,
        #[serde(default)]
        pub chaos: Vec<Spanned<crate::chaos::RawFault>>,
    }

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Programs {
        pub plant: Option<Vec<String>>,
        pub sense: Option<Vec<String>>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Supervision {
        pub agents: Option<Policy>,
        pub sense: Option<Policy>,
        pub plant: Option<Policy>,
        pub hang_timeout_ms: Option<f64>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Policy {
        pub restart: Option<String>,
        pub max_restarts: Option<u32>,
        pub window_s: Option<f64>,
        pub backoff_ms: Option<f64>,
        pub backoff_max_ms: Option<f64>,
        pub min_uptime_s: Option<f64>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Timing {
        pub deadline_ms: Option<Spanned<f64>>,
        pub hold_s: Option<Spanned<f64>>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Agent {
        pub id: i64,
        pub kind: Kind,
        pub model: Option<Models>,
        pub start_m: [f64; 2],
        pub start_yaw_rad: Option<f64>,
        pub max_speed_mps: Option<Spanned<f64>>,
        pub radius_m: Option<Spanned<f64>>,
        pub offset_m: Option<[f64; 2]>,
        pub k_c: Option<Spanned<[f64; 2]>>,
        pub program: Option<Vec<String>>,
    }

    /// A model as written: a name, or a transfer function with no other keys.
    #[derive(Debug, Deserialize)]
    #[serde(
        untagged,
        expecting = "a model name or an inline transfer function { num = [...], den = [...] }"
    )]
    pub enum Model {
        Named(String),
        Tf(Tf),
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Tf {
        pub num: Vec<f64>,
        pub den: Vec<f64>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Models {
        pub x: Option<super::Model>,
        pub y: Option<super::Model>,
        pub yaw: Option<super::Model>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Swarm {
        pub count: usize,
        pub shape: String,
        pub spacing_m: Option<f64>,
        pub kind: Option<Kind>,
        pub start_m: Option<[f64; 2]>,
        pub max_speed_mps: Option<f64>,
        pub radius_m: Option<f64>,
        pub columns: Option<usize>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Gains {
        pub k_r: Option<Spanned<[f64; 2]>>,
        pub k_c: Option<Spanned<[f64; 2]>>,
        pub horizon_s: Option<Spanned<toml::Value>>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Yaw {
        pub enabled: Option<bool>,
        pub k_r: Option<Spanned<f64>>,
        pub k_c: Option<Spanned<f64>>,
        pub turn_threshold_rad: Option<Spanned<f64>>,
        pub stop_to_turn: Option<bool>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct PathSpec {
        pub waypoints_m: Vec<[f64; 2]>,
        pub tolerance_m: Option<f64>,
        pub laps: Option<u32>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Goal {
        pub position_m: [f64; 2],
        pub tolerance_m: Option<f64>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Formation {
        pub transition_s: Option<Spanned<f64>>,
        pub tolerance_m: Option<Spanned<f64>>,
        #[serde(default)]
        pub phases: Vec<Spanned<Phase>>,
    }

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    pub struct Phase {
        pub at_waypoint: Option<u32>,
        pub at_s: Option<f64>,
        pub offsets_m: BTreeMap<String, [f64; 2]>,
    }
}

/// The plant model of one axis: a name from plant-sim's library
/// (`"ugv-x"`, …) or the user's own transfer function, written inline as
/// `{ num = [...], den = [...] }` (coefficients of descending powers of s).
/// Both are certified the same way before a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(untagged, from = "raw::Model")]
pub enum Model {
    Named(String),
    Tf { num: Vec<f64>, den: Vec<f64> },
}

impl From<raw::Model> for Model {
    fn from(m: raw::Model) -> Self {
        match m {
            raw::Model::Named(name) => Model::Named(name),
            raw::Model::Tf(raw::Tf { num, den }) => Model::Tf { num, den },
        }
    }
}

impl std::fmt::Display for Model {
    /// The name, or `tf([num], [den])`: the label reports and certificates use.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Model::Named(name) => f.write_str(name),
            Model::Tf { num, den } => write!(f, "tf({num:?}, {den:?})"),
        }
    }
}

impl Model {
    /// The library name, for a named model.
    pub fn name(&self) -> Option<&str> {
        match self {
            Model::Named(name) => Some(name),
            Model::Tf { .. } => None,
        }
    }
}

impl From<&str> for Model {
    fn from(name: &str) -> Self {
        Model::Named(name.to_string())
    }
}

/// One robot, resolved.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AgentSpec {
    pub id: usize,
    pub kind: Kind,
    pub model_x: Model,
    pub model_y: Model,
    pub model_yaw: Model,
    pub start_m: [f64; 2],
    pub start_yaw_rad: f64,
    pub max_speed_mps: f64,
    pub radius_m: f64,
    /// Consensus gain (x, y); negative.
    pub k_c: [f64; 2],
    /// Prediction horizon (x, y) in s.
    pub horizon_s: [f64; 2],
    /// The user's own agent program (argv) to spawn instead of
    /// `formica agent`, as written (the orchestrator resolves it).
    pub program: Option<Vec<String>>,
}

/// Where the master goes.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum Route {
    /// Waypoints in order, `laps` times round (a lap returns to the first).
    Path {
        waypoints_m: Vec<[f64; 2]>,
        tolerance_m: f64,
        laps: u32,
    },
    /// One goal; the run's task is done when the master is within tolerance.
    Goal {
        position_m: [f64; 2],
        tolerance_m: f64,
    },
}

impl Route {
    pub fn waypoints(&self) -> Vec<[f64; 2]> {
        match self {
            Route::Path { waypoints_m, .. } => waypoints_m.clone(),
            Route::Goal { position_m, .. } => vec![*position_m],
        }
    }

    pub fn tolerance_m(&self) -> f64 {
        match self {
            Route::Path { tolerance_m, .. } | Route::Goal { tolerance_m, .. } => *tolerance_m,
        }
    }

    /// Laps to drive (a goal is one pass).
    pub fn laps(&self) -> u32 {
        match self {
            Route::Path { laps, .. } => *laps,
            Route::Goal { .. } => 1,
        }
    }

    /// A path returns to its first waypoint at the end of every lap.
    pub fn closes_loop(&self) -> bool {
        matches!(self, Route::Path { .. })
    }
}

/// When a formation phase takes effect.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum Trigger {
    /// When the master starts heading for this waypoint (0-based).
    Waypoint(u32),
    /// At this simulated time.
    Time(f64),
}

/// A set of offsets in force from its trigger on.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Phase {
    pub trigger: Trigger,
    /// Offset of every slave from its leader (index = agent id; the master's is zero).
    pub offsets_m: Vec<[f64; 2]>,
}

/// Yaw consensus settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct YawSpec {
    pub enabled: bool,
    pub k_r: f64,
    pub k_c: f64,
    /// Followers pause position consensus (and a UGV master turns in place)
    /// while the master's heading error exceeds this.
    pub turn_threshold_rad: f64,
    pub stop_to_turn: bool,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    pub dt_s: f64,
    pub duration_s: f64,
    pub clock: Clock,
    pub settle_s: f64,
    pub seed: u64,
    /// Lockstep: wall-clock wait per tick before missing agents count stale.
    pub deadline_ms: f64,
    /// Realtime: a stale set point is held this long, then the robot brakes.
    pub hold_s: f64,
    pub agents: Vec<AgentSpec>,
    /// `leader[i]` is agent i's leader; `None` for the master.
    pub leader: Vec<Option<usize>>,
    pub master: usize,
    pub route: Route,
    /// Master reference gain (x, y); negative.
    pub k_r: [f64; 2],
    pub yaw: YawSpec,
    pub transition_s: f64,
    /// Formation error tolerance for "recovered"/"restored" judgements.
    pub formation_tolerance_m: f64,
    /// Phase 0 is the initial formation (trigger `Time(0)`).
    pub phases: Vec<Phase>,
    /// The cameras (defaults even without obstacles).
    pub sensing: SensingSpec,
    /// Empty: no detector process is spawned.
    pub obstacles: Vec<ObstacleSpec>,
    pub supervision: Supervision,
    /// Faults on purpose from `[[chaos]]` (`--chaos` adds to them).
    pub chaos: crate::chaos::ChaosPlan,
    /// `[programs]`: users' own plant and detector programs (argv, as
    /// written; the orchestrator resolves them) run instead of `formica
    /// plant` / `formica sense`.
    pub programs: Programs,
}

/// `[programs]`, as written.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct Programs {
    pub plant: Option<Vec<String>>,
    pub sense: Option<Vec<String>>,
}

/// When the orchestrator restarts a dead process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Restart {
    Never,
    /// Only after a death that was not a clean exit.
    OnFailure,
    Always,
}

/// Restart policy of one process kind.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Policy {
    pub restart: Restart,
    /// At most this many restarts within `window_s`; one more fails the run.
    pub max_restarts: u32,
    pub window_s: f64,
    /// Delay before restarting a process that died within `min_uptime_s` of
    /// its start: `backoff_ms · 2^(k−1)` after k such deaths in a row, at
    /// most `backoff_max_ms`. A process that ran longer restarts at once.
    pub backoff_ms: f64,
    pub backoff_max_ms: f64,
    pub min_uptime_s: f64,
}

/// `[supervision]`, resolved.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Supervision {
    pub agents: Policy,
    pub sense: Policy,
    pub plant: Policy,
    /// An alive process silent this long (wall clock) is killed and restarted.
    pub hang_timeout_ms: f64,
}

/// Most obstacles a scenario may have (the detector's work per tick is
/// robots × obstacles).
pub const MAX_OBSTACLES: usize = 256;

/// Defaults, in one place so the docs can quote them.
pub mod defaults {
    pub const DT_S: f64 = 0.01;
    pub const DURATION_S: f64 = 60.0;
    pub const SETTLE_S: f64 = 2.0;
    pub const DEADLINE_MS: f64 = 5000.0;
    pub const HOLD_S: f64 = 0.1;
    pub const MAX_SPEED_MPS: f64 = 0.3;
    pub const RADIUS_M: f64 = 0.16;
    pub const K_R: [f64; 2] = [-0.28, -0.28];
    pub const K_C: [f64; 2] = [-0.7, -0.7];
    pub const YAW_K_R: f64 = -0.56;
    pub const YAW_K_C: f64 = -1.07;
    pub const TURN_THRESHOLD_RAD: f64 = 0.35;
    pub const TOLERANCE_M: f64 = 0.05;
    pub const TRANSITION_S: f64 = 2.0;
    pub const FORMATION_TOLERANCE_M: f64 = 0.1;
    pub const SPACING_M: f64 = 0.8;
    pub const MAX_RESTARTS: u32 = 10;
    pub const RESTART_WINDOW_S: f64 = 60.0;
    pub const BACKOFF_MS: f64 = 10.0;
    pub const BACKOFF_MAX_MS: f64 = 2000.0;
    pub const MIN_UPTIME_S: f64 = 1.0;
    pub const HANG_TIMEOUT_MS: f64 = 1000.0;
}

struct Ctx<'a> {
    file: &'a str,
    text: &'a str,
    /// Whether to check that no phase or start puts two robots inside each
    /// other (see [`Scenario::load_as_run`]).
    geometry: bool,
}

impl Ctx<'_> {
    fn at(
        &self,
        span: Option<Range<usize>>,
        field: &str,
        message: impl Into<String>,
    ) -> ScenarioError {
        let (line, column) = match span {
            Some(r) => line_col(self.text, r.start),
            None => (1, 1),
        };
        ScenarioError {
            file: self.file.to_string(),
            line,
            column,
            field: field.to_string(),
            message: message.into(),
        }
    }
}

/// Longest scenario `name`.
pub const MAX_NAME_LEN: usize = 64;

/// A scenario's `name` becomes a path component (`runs/<name>-<run id>/`):
/// it must not climb out of `runs/` (`../..`), start at the root (`/etc/x`)
/// or hide (`.x`), so it is one word of `[A-Za-z0-9._-]`.
fn check_name(name: &str) -> Result<(), String> {
    let safe = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-');
    if name.is_empty() || name.len() > MAX_NAME_LEN {
        return Err(format!(
            "{name:?}: give 1 to {MAX_NAME_LEN} characters from [A-Za-z0-9._-]"
        ));
    }
    if let Some(c) = name.chars().find(|c| !safe(*c)) {
        return Err(format!(
            "{name:?}: {c:?} is not allowed (the name is part of the run directory's path); use [A-Za-z0-9._-]"
        ));
    }
    if name.starts_with('.') {
        return Err(format!(
            "{name:?}: must not start with '.' (the name is part of the run directory's path)"
        ));
    }
    Ok(())
}

/// A file's text, refusing one larger than `max` bytes (`/dev/zero` never
/// ends; a file's size on disk may lie, so the read itself is bounded).
fn read_bounded(path: &Path, max: u64) -> std::io::Result<String> {
    use std::io::Read;
    let mut text = String::new();
    std::fs::File::open(path)?
        .take(max + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > max {
        return Err(std::io::Error::other(format!(
            "larger than {} MiB (limits::MAX_SCENARIO_BYTES)",
            max >> 20
        )));
    }
    Ok(text)
}

/// Fixed-size arrays (`[number, number]` in the key reference) hold exactly
/// their size: serde reads the first two elements of `[0, 1, 2]` and drops
/// the rest, so an edge or a position with a typo would fly silently wrong.
/// The shapes come from [`crate::keys::KEYS`], which the key tests hold to
/// the raw schema.
fn exact_tuples(cx: &Ctx) -> Result<(), ScenarioError> {
    use toml::de::{DeTable, DeValue};
    // The document parsed once already; a second parse cannot fail.
    let Ok(doc) = DeTable::parse(cx.text) else {
        return Ok(());
    };
    /// `ty`'s fixed array size and the type of its elements, for
    /// `[T, T]`; the element type of `array of T` / `table of T`.
    fn fixed(ty: &str) -> Option<(usize, &str)> {
        let inner = ty.strip_prefix('[')?.strip_suffix(']')?;
        // `[[a, b], [a, b]]` splits at the top-level comma only.
        let mut depth = 0;
        let mut parts = vec![0];
        for (i, c) in inner.char_indices() {
            match c {
                '[' => depth += 1,
                ']' => depth -= 1,
                ',' if depth == 0 => parts.push(i + 1),
                _ => {}
            }
        }
        let first_end = parts.get(1).map_or(inner.len(), |e| e - 1);
        Some((parts.len(), inner[..first_end].trim()))
    }
    fn check(cx: &Ctx, v: &Spanned<DeValue>, ty: &str, field: &str) -> Result<(), ScenarioError> {
        let ty = ty.trim();
        if let Some(elem) = ty.strip_prefix("array of ") {
            if let DeValue::Array(a) = v.get_ref() {
                for (k, e) in a.iter().enumerate() {
                    check(cx, e, elem, &format!("{field}[{k}]"))?;
                }
            }
        } else if let Some(elem) = ty.strip_prefix("table of ") {
            if let DeValue::Table(t) = v.get_ref() {
                for (k, e) in t.iter() {
                    check(cx, e, elem, &format!("{field}.{}", k.get_ref()))?;
                }
            }
        } else if let Some((n, elem)) = fixed(ty)
            && let DeValue::Array(a) = v.get_ref()
        {
            if a.len() != n {
                return Err(cx.at(
                    Some(v.span()),
                    field,
                    format!("has {} elements: write exactly {n} ({ty})", a.len()),
                ));
            }
            for (k, e) in a.iter().enumerate() {
                check(cx, e, elem, &format!("{field}[{k}]"))?;
            }
        }
        Ok(())
    }
    fn walk(cx: &Ctx, t: &DeTable, path: &str, field: &str) -> Result<(), ScenarioError> {
        for (k, v) in t.iter() {
            let key = k.get_ref();
            let path = if path.is_empty() {
                key.to_string()
            } else {
                format!("{path}.{key}")
            };
            let field = if field.is_empty() {
                key.to_string()
            } else {
                format!("{field}.{key}")
            };
            let doc = crate::keys::KEYS.iter().find(|d| d.path == path);
            match v.get_ref() {
                DeValue::Table(sub) if doc.is_none_or(|d| !d.ty.starts_with("table of ")) => {
                    walk(cx, sub, &path, &field)?
                }
                DeValue::Array(a)
                    if a.iter().all(|e| matches!(e.get_ref(), DeValue::Table(_)))
                        && !a.is_empty() =>
                {
                    for (i, e) in a.iter().enumerate() {
                        if let DeValue::Table(sub) = e.get_ref() {
                            walk(cx, sub, &format!("{path}[]"), &format!("{field}[{i}]"))?;
                        }
                    }
                }
                _ => {
                    if let Some(doc) = doc {
                        check(cx, v, doc.ty, &field)?;
                    }
                }
            }
        }
        Ok(())
    }
    walk(cx, doc.get_ref(), "", "")
}

/// 1-based line and column of a byte offset.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let column = before.rfind('\n').map_or(offset, |nl| offset - nl - 1) + 1;
    (line, column)
}

impl Scenario {
    /// Load and validate a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        Self::load_with(path, true)
    }

    /// Load the scenario a run's processes fly: the copy `formica run`
    /// wrote into the run directory after checking all of it. Everything is
    /// parsed and checked as by [`Scenario::load`] except the robots'
    /// geometry (no formation phase and no start puts two robots inside
    /// each other): a sort and sweep over the whole swarm for every phase,
    /// which in every one of N processes made the swarm's start-up
    /// O(N² log N) — a sixth of an agent's start-up at 1024 agents — for an
    /// answer the orchestrator already has.
    pub fn load_as_run(path: &Path) -> Result<Self, ScenarioError> {
        Self::load_with(path, false)
    }

    fn load_with(path: &Path, geometry: bool) -> Result<Self, ScenarioError> {
        let file = path.display().to_string();
        let fail = |message: String| ScenarioError {
            file: file.clone(),
            line: 0,
            column: 0,
            field: String::new(),
            message,
        };
        let text = read_bounded(path, limits::MAX_SCENARIO_BYTES)
            .map_err(|e| fail(format!("cannot read the scenario: {e}")))?;
        Self::parse_with(&file, &text, geometry)
    }

    /// Parse and validate scenario text; `file` names it in errors.
    pub fn parse(file: &str, text: &str) -> Result<Self, ScenarioError> {
        Self::parse_with(file, text, true)
    }

    fn parse_with(file: &str, text: &str, geometry: bool) -> Result<Self, ScenarioError> {
        let cx = Ctx {
            file,
            text,
            geometry,
        };
        let raw: raw::File = toml::from_str(text).map_err(|e| {
            let msg = e.message().trim().replace('\n', " ");
            cx.at(e.span(), "", msg)
        })?;
        exact_tuples(&cx)?;
        resolve(&cx, raw)
    }

    pub fn n_agents(&self) -> usize {
        self.agents.len()
    }

    /// Followers of each agent, in id order.
    pub fn followers(&self, agent: usize) -> Vec<usize> {
        (0..self.agents.len())
            .filter(|&j| self.leader[j] == Some(agent))
            .collect()
    }

    /// Depth of each agent in the tree (master 0).
    pub fn depth(&self, agent: usize) -> usize {
        let mut d = 0;
        let mut a = agent;
        while let Some(l) = self.leader[a] {
            d += 1;
            a = l;
        }
        d
    }

    pub fn ticks(&self) -> u64 {
        (self.duration_s / self.dt_s).round() as u64
    }

    /// Desired position of every agent relative to the master for a phase.
    pub fn formation_positions(&self, phase: &Phase) -> Vec<[f64; 2]> {
        (0..self.agents.len())
            .map(|i| {
                let mut p = [0.0, 0.0];
                let mut a = i;
                while let Some(l) = self.leader[a] {
                    p[0] += phase.offsets_m[a][0];
                    p[1] += phase.offsets_m[a][1];
                    a = l;
                }
                p
            })
            .collect()
    }

    /// Incidence matrix Q_i (N×L, one column per edge, +1 at the leader — the
    /// head — and −1 at the follower), the consensus matrix Q_c (−1 where the
    /// agent is the follower of that edge: it uses the edge) and the reference
    /// matrix Q_r (N×1, 1 for the master). Rows are agents, columns edges in
    /// follower-id order.
    pub fn graph_matrices(&self) -> GraphMatrices {
        let edges: Vec<(usize, usize)> = (0..self.agents.len())
            .filter_map(|f| self.leader[f].map(|l| (l, f)))
            .collect();
        let n = self.agents.len();
        let mut qi = vec![vec![0i8; edges.len()]; n];
        let mut qc = vec![vec![0i8; edges.len()]; n];
        for (e, &(l, f)) in edges.iter().enumerate() {
            qi[l][e] = 1;
            qi[f][e] = -1;
            qc[f][e] = -1;
        }
        let qr = (0..n).map(|i| i8::from(i == self.master)).collect();
        GraphMatrices {
            edges,
            incidence: qi,
            consensus: qc,
            reference: qr,
        }
    }
}

/// The paper's graph matrices for a scenario's tree.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GraphMatrices {
    /// (leader, follower) per column.
    pub edges: Vec<(usize, usize)>,
    pub incidence: Vec<Vec<i8>>,
    pub consensus: Vec<Vec<i8>>,
    pub reference: Vec<i8>,
}

fn finite_positive(
    cx: &Ctx,
    v: &Option<Spanned<f64>>,
    field: &str,
    default: f64,
) -> Result<f64, ScenarioError> {
    match v {
        None => Ok(default),
        Some(s) => {
            let x = *s.get_ref();
            if x.is_finite() && x > 0.0 {
                Ok(x)
            } else {
                Err(cx.at(
                    Some(s.span()),
                    field,
                    format!("must be a positive number, got {x}"),
                ))
            }
        }
    }
}

/// What a coordinate out of range is told.
const COORDINATES: &str = "coordinates must be finite and within ±1e6 m (limits::MAX_COORD_M)";

/// [`finite_positive`] that is also at most `max`.
fn at_most(
    cx: &Ctx,
    v: &Option<Spanned<f64>>,
    field: &str,
    default: f64,
    max: f64,
) -> Result<f64, ScenarioError> {
    let x = finite_positive(cx, v, field, default)?;
    match v {
        Some(s) if x > max => Err(cx.at(
            Some(s.span()),
            field,
            format!("{}: at most {max}", limits::show(x)),
        )),
        _ => Ok(x),
    }
}

fn negative_pair(
    cx: &Ctx,
    v: &Option<Spanned<[f64; 2]>>,
    field: &str,
    default: [f64; 2],
) -> Result<[f64; 2], ScenarioError> {
    match v {
        None => Ok(default),
        Some(s) => {
            let k = *s.get_ref();
            if k.iter().all(|x| x.is_finite() && *x < 0.0) {
                Ok(k)
            } else {
                Err(cx.at(
                    Some(s.span()),
                    field,
                    format!(
                        "gains must be negative (positive-feedback NI form, u = K·e with K < 0), got [{}, {}]",
                        k[0], k[1]
                    ),
                ))
            }
        }
    }
}

fn negative(
    cx: &Ctx,
    v: &Option<Spanned<f64>>,
    field: &str,
    default: f64,
) -> Result<f64, ScenarioError> {
    match v {
        None => Ok(default),
        Some(s) => {
            let k = *s.get_ref();
            if k.is_finite() && k < 0.0 {
                Ok(k)
            } else {
                Err(cx.at(
                    Some(s.span()),
                    field,
                    format!("gain must be negative (positive-feedback NI form), got {k}"),
                ))
            }
        }
    }
}

fn resolve(cx: &Ctx, raw: raw::File) -> Result<Scenario, ScenarioError> {
    let dt_s = finite_positive(cx, &raw.dt_s, "dt_s", defaults::DT_S)?;
    let duration_s = finite_positive(cx, &raw.duration_s, "duration_s", defaults::DURATION_S)?;
    let realtime = raw.clock == Some(Clock::Realtime);
    if let Err((field, message)) = limits::run_length(dt_s, duration_s, realtime, "duration_s") {
        let span = match field {
            "dt_s" => raw.dt_s.as_ref(),
            _ => raw.duration_s.as_ref(),
        };
        return Err(cx.at(span.map(|s| s.span()), field, message));
    }
    let settle_s = match &raw.settle_s {
        None => defaults::SETTLE_S,
        Some(s) if s.get_ref().is_finite() && *s.get_ref() >= 0.0 => *s.get_ref(),
        Some(s) => {
            return Err(cx.at(
                Some(s.span()),
                "settle_s",
                format!("must be ≥ 0, got {}", s.get_ref()),
            ));
        }
    };
    let (deadline_ms, hold_s) = match &raw.timing {
        None => (defaults::DEADLINE_MS, defaults::HOLD_S),
        Some(t) => (
            at_most(
                cx,
                &t.deadline_ms,
                "timing.deadline_ms",
                defaults::DEADLINE_MS,
                limits::MAX_TIME_MS,
            )?,
            at_most(
                cx,
                &t.hold_s,
                "timing.hold_s",
                defaults::HOLD_S,
                limits::MAX_TIME_S,
            )?,
        ),
    };

    // Gains and horizon first: agents take their defaults from them.
    let gains = raw.gains.as_ref();
    let k_r = negative_pair(
        cx,
        &gains.and_then(|g| g.k_r.clone()),
        "gains.k_r",
        defaults::K_R,
    )?;
    let k_c_default = negative_pair(
        cx,
        &gains.and_then(|g| g.k_c.clone()),
        "gains.k_c",
        defaults::K_C,
    )?;
    let horizon: Option<f64> = match gains.and_then(|g| g.horizon_s.as_ref()) {
        None => None,
        Some(s) => match s.get_ref() {
            toml::Value::String(a) if a == AUTO => None,
            toml::Value::Float(h) if h.is_finite() && *h >= 0.0 => Some(*h),
            toml::Value::Integer(h) if *h >= 0 => Some(*h as f64),
            other => {
                return Err(cx.at(
                    Some(s.span()),
                    "gains.horizon_s",
                    format!("must be a number ≥ 0 or \"auto\", got {other}"),
                ));
            }
        },
    };

    // Agents and edges: explicit, or from the swarm generator.
    let (mut agents, edges, explicit_offsets, edges_span): Resolved =
        match (&raw.swarm, raw.agents.is_empty()) {
            (Some(sw), true) => {
                if let Some(e) = &raw.edges {
                    return Err(cx.at(
                        Some(e.span()),
                        "edges",
                        "a [swarm] generates its own edges; remove `edges`",
                    ));
                }
                let (a, e, o) = generate_swarm(cx, sw, k_c_default, horizon)?;
                let span = sw.span();
                (
                    a,
                    e.into_iter().map(|(l, f)| (l, f, span.clone())).collect(),
                    o,
                    Some(span),
                )
            }
            (Some(sw), false) => {
                return Err(cx.at(
                    Some(sw.span()),
                    "swarm",
                    "give either [swarm] or [[agents]], not both",
                ));
            }
            (None, true) => {
                return Err(cx.at(
                    None,
                    "agents",
                    "no agents: add [[agents]] tables or a [swarm] generator",
                ));
            }
            (None, false) => {
                let mut agents = Vec::new();
                let mut offsets = Vec::new();
                for (idx, a) in raw.agents.iter().enumerate() {
                    let span = a.span();
                    let a = a.get_ref();
                    let field = format!("agents[{idx}]");
                    if a.id < 0 || a.id as usize >= raw.agents.len() {
                        return Err(cx.at(
                            Some(span),
                            &format!("{field}.id"),
                            format!(
                                "ids must be 0..{} (one per agent), got {}",
                                raw.agents.len(),
                                a.id
                            ),
                        ));
                    }
                    if !limits::coordinates_ok(&a.start_m) {
                        return Err(cx.at(Some(span), &format!("{field}.start_m"), COORDINATES));
                    }
                    let k_c = negative_pair(cx, &a.k_c, &format!("{field}.k_c"), k_c_default)?;
                    let models = a.model.as_ref();
                    if let Some(m) = models {
                        for (axis, model) in [("x", &m.x), ("y", &m.y), ("yaw", &m.yaw)] {
                            if let Some(Model::Tf { num, den }) = model {
                                let field = format!("{field}.model.{axis}");
                                if let Err(why) = limits::transfer_function_ok(num, den) {
                                    return Err(cx.at(Some(span), &field, &why));
                                }
                            }
                        }
                    }
                    let kind = a.kind.name();
                    agents.push(AgentSpec {
                        id: a.id as usize,
                        kind: a.kind,
                        model_x: models
                            .and_then(|m| m.x.clone())
                            .unwrap_or(Model::Named(format!("{kind}-x-int"))),
                        model_y: models
                            .and_then(|m| m.y.clone())
                            .unwrap_or(Model::Named(format!("{kind}-y-int"))),
                        model_yaw: models
                            .and_then(|m| m.yaw.clone())
                            .unwrap_or(Model::Named("ugv-yaw".into())),
                        start_m: a.start_m,
                        start_yaw_rad: a.start_yaw_rad.unwrap_or(0.0),
                        max_speed_mps: finite_positive(
                            cx,
                            &a.max_speed_mps,
                            &format!("{field}.max_speed_mps"),
                            defaults::MAX_SPEED_MPS,
                        )?,
                        radius_m: at_most(
                            cx,
                            &a.radius_m,
                            &format!("{field}.radius_m"),
                            defaults::RADIUS_M,
                            limits::MAX_COORD_M,
                        )?,
                        k_c,
                        horizon_s: horizon_for(k_c, horizon),
                        program: a.program.clone(),
                    });
                    offsets.push(a.offset_m);
                    if !a.start_yaw_rad.unwrap_or(0.0).is_finite() {
                        return Err(cx.at(
                            Some(span),
                            &format!("{field}.start_yaw_rad"),
                            "must be finite",
                        ));
                    }
                }
                // Duplicate ids: sort by id, then adjacent equal ones.
                let mut order: Vec<usize> = (0..agents.len()).collect();
                order.sort_by_key(|&i| agents[i].id);
                for w in order.windows(2) {
                    if agents[w[0]].id == agents[w[1]].id {
                        return Err(cx.at(
                            Some(raw.agents[w[1]].span()),
                            &format!("agents[{}].id", w[1]),
                            format!("duplicate agent id {}", agents[w[1]].id),
                        ));
                    }
                }
                let sorted_agents: Vec<AgentSpec> =
                    order.iter().map(|&i| agents[i].clone()).collect();
                let sorted_offsets: Vec<Option<[f64; 2]>> =
                    order.iter().map(|&i| offsets[i]).collect();
                let n = sorted_agents.len() as i64;
                let mut edges = Vec::new();
                let mut edges_span = None;
                if let Some(es) = &raw.edges {
                    edges_span = Some(es.span());
                    for (k, e) in es.get_ref().iter().enumerate() {
                        let [l, f] = *e.get_ref();
                        for (which, v) in [("leader", l), ("follower", f)] {
                            if v < 0 || v >= n {
                                return Err(cx.at(
                                    Some(e.span()),
                                    &format!("edges[{k}]"),
                                    format!("{which} {v} is not an agent (ids are 0..{n})"),
                                ));
                            }
                        }
                        if l == f {
                            return Err(cx.at(
                                Some(e.span()),
                                &format!("edges[{k}]"),
                                format!("agent {l} cannot follow itself"),
                            ));
                        }
                        edges.push((l as usize, f as usize, e.span()));
                    }
                }
                (sorted_agents, edges, sorted_offsets, edges_span)
            }
        };
    let n = agents.len();
    if n > crate::wire::MAX_AGENTS {
        return Err(cx.at(
            None,
            "agents",
            format!("{n} agents: at most {}", crate::wire::MAX_AGENTS),
        ));
    }

    // The tree: one leader per follower, no cycle, exactly one root (the master).
    let mut leader: Vec<Option<usize>> = vec![None; n];
    for (k, (l, f, span)) in edges.iter().enumerate() {
        if let Some(prev) = leader[*f] {
            return Err(cx.at(
                Some(span.clone()),
                &format!("edges[{k}]"),
                format!("agent {f} already follows {prev}: a follower has exactly one leader"),
            ));
        }
        leader[*f] = Some(*l);
    }
    for start in 0..n {
        let mut a = start;
        let mut steps = 0;
        while let Some(l) = leader[a] {
            a = l;
            steps += 1;
            if steps > n {
                return Err(cx.at(
                    edges_span.clone(),
                    "edges",
                    format!("the edges form a cycle through agent {start}: the graph must be a leader–follower tree"),
                ));
            }
        }
    }
    let roots: Vec<usize> = (0..n).filter(|&i| leader[i].is_none()).collect();
    if roots.len() != 1 {
        return Err(cx.at(
            edges_span.clone(),
            "edges",
            format!(
                "the graph must have exactly one master (an agent that follows nobody); found {}: {:?}",
                roots.len(),
                roots
            ),
        ));
    }
    let master = roots[0];
    // The master keeps the consensus gain unused; its horizon too.
    agents[master].horizon_s = [0.0, 0.0];

    // Route.
    let route = match (&raw.path, &raw.goal) {
        (Some(p), None) => {
            let span = p.span();
            let p = p.get_ref();
            if p.waypoints_m.is_empty() || !p.waypoints_m.iter().all(|w| limits::coordinates_ok(w))
            {
                return Err(cx.at(
                    Some(span),
                    "path.waypoints_m",
                    format!("needs at least one waypoint; {COORDINATES}"),
                ));
            }
            let tolerance_m = p.tolerance_m.unwrap_or(defaults::TOLERANCE_M);
            if !(tolerance_m.is_finite() && tolerance_m > 0.0) {
                return Err(cx.at(
                    Some(span),
                    "path.tolerance_m",
                    format!("must be positive, got {tolerance_m}"),
                ));
            }
            Route::Path {
                waypoints_m: p.waypoints_m.clone(),
                tolerance_m,
                laps: p.laps.unwrap_or(1).max(1),
            }
        }
        (None, Some(g)) => {
            let span = g.span();
            let g = g.get_ref();
            let tolerance_m = g.tolerance_m.unwrap_or(defaults::TOLERANCE_M);
            if !limits::coordinates_ok(&g.position_m) {
                return Err(cx.at(Some(span), "goal.position_m", COORDINATES));
            }
            if !(tolerance_m.is_finite() && tolerance_m > 0.0) {
                return Err(cx.at(
                    Some(span),
                    "goal.tolerance_m",
                    format!("must be positive, got {tolerance_m}"),
                ));
            }
            Route::Goal {
                position_m: g.position_m,
                tolerance_m,
            }
        }
        (Some(p), Some(_)) => {
            return Err(cx.at(
                Some(p.span()),
                "path",
                "give either [path] or [goal], not both",
            ));
        }
        (None, None) => {
            return Err(cx.at(
                None,
                "path",
                "no route: add a [path] with waypoints_m or a [goal]",
            ));
        }
    };

    // Yaw.
    let y = raw.yaw.as_ref();
    let yaw = YawSpec {
        enabled: y.and_then(|y| y.enabled).unwrap_or(true),
        k_r: negative(
            cx,
            &y.and_then(|y| y.k_r.clone()),
            "yaw.k_r",
            defaults::YAW_K_R,
        )?,
        k_c: negative(
            cx,
            &y.and_then(|y| y.k_c.clone()),
            "yaw.k_c",
            defaults::YAW_K_C,
        )?,
        turn_threshold_rad: finite_positive(
            cx,
            &y.and_then(|y| y.turn_threshold_rad.clone()),
            "yaw.turn_threshold_rad",
            defaults::TURN_THRESHOLD_RAD,
        )?,
        stop_to_turn: y.and_then(|y| y.stop_to_turn).unwrap_or(true),
    };

    // Formation phases. Phase 0: the agents' own offsets (or the generator's).
    let f = raw.formation.as_ref();
    let transition_s = match f.and_then(|f| f.transition_s.as_ref()) {
        None => defaults::TRANSITION_S,
        Some(s) if s.get_ref().is_finite() && *s.get_ref() >= 0.0 => *s.get_ref(),
        Some(s) => {
            return Err(cx.at(
                Some(s.span()),
                "formation.transition_s",
                format!("must be ≥ 0, got {}", s.get_ref()),
            ));
        }
    };
    let formation_tolerance_m = finite_positive(
        cx,
        &f.and_then(|f| f.tolerance_m.clone()),
        "formation.tolerance_m",
        defaults::FORMATION_TOLERANCE_M,
    )?;
    let initial: Vec<[f64; 2]> = (0..n)
        .map(|i| {
            if i == master {
                [0.0, 0.0]
            } else {
                explicit_offsets[i].unwrap_or([0.0, 0.0])
            }
        })
        .collect();
    for (i, o) in initial.iter().enumerate() {
        if !limits::coordinates_ok(o) {
            return Err(cx.at(None, &format!("agents[{i}].offset_m"), COORDINATES));
        }
    }
    let mut phases = vec![Phase {
        trigger: Trigger::Time(0.0),
        offsets_m: initial,
    }];
    let waypoint_count = route.waypoints().len() as u32;
    for (k, p) in f
        .map(|f| f.phases.as_slice())
        .unwrap_or(&[])
        .iter()
        .enumerate()
    {
        let span = p.span();
        let p = p.get_ref();
        let field = format!("formation.phases[{k}]");
        let trigger = match (p.at_waypoint, p.at_s) {
            (Some(w), None) if w < waypoint_count => Trigger::Waypoint(w),
            (Some(w), None) => {
                return Err(cx.at(
                    Some(span),
                    &format!("{field}.at_waypoint"),
                    format!("waypoint {w} does not exist (the route has {waypoint_count})"),
                ));
            }
            (None, Some(t)) if t.is_finite() && t >= 0.0 => Trigger::Time(t),
            (None, Some(t)) => {
                return Err(cx.at(
                    Some(span),
                    &format!("{field}.at_s"),
                    format!("must be ≥ 0, got {t}"),
                ));
            }
            _ => {
                return Err(cx.at(
                    Some(span),
                    &field,
                    "give exactly one of at_waypoint or at_s",
                ));
            }
        };
        let mut offsets = phases
            .last()
            .map(|p| p.offsets_m.clone())
            .unwrap_or_default();
        for (key, off) in &p.offsets_m {
            let id: usize = key.parse().map_err(|_| {
                cx.at(
                    Some(span.clone()),
                    &format!("{field}.offsets_m.{key}"),
                    "keys are agent ids",
                )
            })?;
            if id >= n {
                return Err(cx.at(
                    Some(span.clone()),
                    &format!("{field}.offsets_m.{key}"),
                    format!("agent {id} does not exist"),
                ));
            }
            if id == master {
                return Err(cx.at(
                    Some(span.clone()),
                    &format!("{field}.offsets_m.{key}"),
                    "the master has no offset",
                ));
            }
            if !limits::coordinates_ok(off) {
                return Err(cx.at(
                    Some(span.clone()),
                    &format!("{field}.offsets_m.{key}"),
                    COORDINATES,
                ));
            }
            offsets[id] = *off;
        }
        phases.push(Phase {
            trigger,
            offsets_m: offsets,
        });
    }

    let max_radius = agents.iter().map(|a| a.radius_m).fold(0.0, f64::max);
    let sensing =
        crate::obstacles::resolve_sensing(raw.sensing.as_ref().map(|s| s.get_ref()), max_radius)
            .map_err(|e| cx.at(raw.sensing.as_ref().map(|s| s.span()), &e.field, e.message))?;
    let seed = raw.seed.unwrap_or(0);
    let mut obstacles = Vec::with_capacity(raw.obstacles.len());
    for (k, o) in raw.obstacles.iter().enumerate() {
        obstacles.push(
            crate::obstacles::resolve_obstacle(o.get_ref(), k, seed)
                .map_err(|e| cx.at(Some(o.span()), &e.field, e.message))?,
        );
    }
    if obstacles.len() > MAX_OBSTACLES {
        return Err(cx.at(
            None,
            "obstacles",
            format!("{} obstacles: at most {MAX_OBSTACLES}", obstacles.len()),
        ));
    }

    let supervision = resolve_supervision(cx, raw.supervision.as_ref())?;
    let mut chaos = crate::chaos::ChaosPlan::default();
    for (k, c) in raw.chaos.iter().enumerate() {
        let plan = crate::chaos::parse(&c.get_ref().fault, agents.len())
            .map_err(|e| cx.at(Some(c.span()), &format!("chaos[{k}].fault"), e.message))?;
        chaos.extend(plan);
    }

    let name = match raw.name {
        Some(n) => {
            check_name(n.get_ref()).map_err(|m| cx.at(Some(n.span()), "name", m))?;
            n.into_inner()
        }
        None => "unnamed".into(),
    };
    let scenario = Scenario {
        name,
        description: raw.description.unwrap_or_default(),
        dt_s,
        duration_s,
        clock: raw.clock.unwrap_or(Clock::Lockstep),
        settle_s,
        seed,
        deadline_ms,
        hold_s,
        agents,
        leader,
        master,
        route,
        k_r,
        yaw,
        transition_s,
        formation_tolerance_m,
        phases,
        sensing,
        obstacles,
        supervision,
        chaos,
        programs: raw
            .programs
            .as_ref()
            .map(|p| Programs {
                plant: p.plant.clone(),
                sense: p.sense.clone(),
            })
            .unwrap_or_default(),
    };

    // Geometry: no phase may ask two robots to stand inside each other, and
    // nobody may start inside another.
    if !cx.geometry {
        return Ok(scenario);
    }
    for (k, phase) in scenario.phases.iter().enumerate() {
        let pos = scenario.formation_positions(phase);
        if let Some((i, j, d)) = first_overlap(&scenario.agents, &pos) {
            let field = if k == 0 {
                "agents.offset_m".to_string()
            } else {
                format!("formation.phases[{}]", k - 1)
            };
            return Err(cx.at(
                None,
                &field,
                format!(
                    "offsets put agents {i} and {j} inside each other ({d:.3} m apart, their circles need {:.3} m)",
                    scenario.agents[i].radius_m + scenario.agents[j].radius_m
                ),
            ));
        }
    }
    let starts: Vec<[f64; 2]> = scenario.agents.iter().map(|a| a.start_m).collect();
    if let Some((i, j, d)) = first_overlap(&scenario.agents, &starts) {
        return Err(cx.at(
            None,
            &format!("agents[{j}].start_m"),
            format!("agents {i} and {j} start inside each other ({d:.3} m apart)"),
        ));
    }
    Ok(scenario)
}

fn resolve_supervision(
    cx: &Ctx,
    raw: Option<&Spanned<raw::Supervision>>,
) -> Result<Supervision, ScenarioError> {
    let span = raw.map(|r| r.span());
    let r = raw.map(|r| r.get_ref());
    let err = |field: String, msg: String| cx.at(span.clone(), &field, msg);
    let policy = |p: Option<&raw::Policy>, name: &str, default: Restart| {
        let f = |k: &str| format!("supervision.{name}.{k}");
        let restart = match p.and_then(|p| p.restart.as_deref()) {
            None => default,
            Some("never") => Restart::Never,
            Some("on-failure") => Restart::OnFailure,
            Some("always") => Restart::Always,
            Some(other) => {
                return Err(err(
                    f("restart"),
                    format!(
                        "unknown policy {other:?}: use \"never\", \"on-failure\" or \"always\""
                    ),
                ));
            }
        };
        // Every one of these becomes a Duration: bounded like all times.
        let num = |v: Option<f64>, k: &str, d: f64, positive: bool| {
            let max = if k.ends_with("_ms") {
                limits::MAX_TIME_MS
            } else {
                limits::MAX_TIME_S
            };
            match v {
                None => Ok(d),
                Some(x) if x.is_finite() && x > max => Err(err(
                    f(k),
                    format!("{}: at most {max} (one day)", limits::show(x)),
                )),
                Some(x) if x.is_finite() && (x > 0.0 || (!positive && x == 0.0)) => Ok(x),
                Some(x) => Err(err(
                    f(k),
                    format!(
                        "must be {}, got {x}",
                        if positive { "positive" } else { "≥ 0" }
                    ),
                )),
            }
        };
        Ok(Policy {
            restart,
            max_restarts: p
                .and_then(|p| p.max_restarts)
                .unwrap_or(defaults::MAX_RESTARTS),
            window_s: num(
                p.and_then(|p| p.window_s),
                "window_s",
                defaults::RESTART_WINDOW_S,
                true,
            )?,
            backoff_ms: num(
                p.and_then(|p| p.backoff_ms),
                "backoff_ms",
                defaults::BACKOFF_MS,
                false,
            )?,
            backoff_max_ms: num(
                p.and_then(|p| p.backoff_max_ms),
                "backoff_max_ms",
                defaults::BACKOFF_MAX_MS,
                false,
            )?,
            min_uptime_s: num(
                p.and_then(|p| p.min_uptime_s),
                "min_uptime_s",
                defaults::MIN_UPTIME_S,
                false,
            )?,
        })
    };
    let hang = match r.and_then(|r| r.hang_timeout_ms) {
        None => defaults::HANG_TIMEOUT_MS,
        Some(x) if x.is_finite() && x > limits::MAX_TIME_MS => {
            return Err(err(
                "supervision.hang_timeout_ms".into(),
                format!(
                    "{}: at most {} (one day)",
                    limits::show(x),
                    limits::MAX_TIME_MS
                ),
            ));
        }
        Some(x) if x.is_finite() && x > 0.0 => x,
        Some(x) => {
            return Err(err(
                "supervision.hang_timeout_ms".into(),
                format!("must be positive, got {x}"),
            ));
        }
    };
    Ok(Supervision {
        agents: policy(r.and_then(|r| r.agents.as_ref()), "agents", Restart::Always)?,
        sense: policy(r.and_then(|r| r.sense.as_ref()), "sense", Restart::Always)?,
        plant: policy(
            r.and_then(|r| r.plant.as_ref()),
            "plant",
            Restart::OnFailure,
        )?,
        hang_timeout_ms: hang,
    })
}

fn horizon_for(k_c: [f64; 2], horizon: Option<f64>) -> [f64; 2] {
    match horizon {
        Some(h) => [h, h],
        // 1/|K_c|: with the leader's commanded velocity this turns the
        // prediction term into exact velocity feed-forward (−K_c·h = 1).
        None => [1.0 / k_c[0].abs(), 1.0 / k_c[1].abs()],
    }
}

/// The first pair (i < j, in lexicographic order) of robots whose circles
/// overlap at `pos`, and their distance. Sort and sweep along x: only pairs
/// closer in x than the largest sum of radii are measured, so a swarm costs
/// O(N log N) here, not O(N²) — every process of the swarm loads the
/// scenario, so a quadratic check was cubic for the whole start-up.
fn first_overlap(agents: &[AgentSpec], pos: &[[f64; 2]]) -> Option<(usize, usize, f64)> {
    let dist = |i: usize, j: usize| {
        ((pos[i][0] - pos[j][0]).powi(2) + (pos[i][1] - pos[j][1]).powi(2)).sqrt()
    };
    let r_max = agents[..pos.len()]
        .iter()
        .map(|a| a.radius_m)
        .fold(0.0, f64::max);
    let mut order: Vec<usize> = (0..pos.len()).collect();
    order.sort_by(|&a, &b| pos[a][0].total_cmp(&pos[b][0]));
    let mut first: Option<(usize, usize)> = None;
    for (k, &a) in order.iter().enumerate() {
        for &b in &order[k + 1..] {
            // Further along x than any two circles reach: so is the rest.
            if pos[b][0] - pos[a][0] >= agents[a].radius_m + r_max {
                break;
            }
            let (i, j) = (a.min(b), a.max(b));
            if first.is_some_and(|f| f <= (i, j)) {
                continue;
            }
            if dist(i, j) < agents[i].radius_m + agents[j].radius_m {
                first = Some((i, j));
            }
        }
    }
    first.map(|(i, j)| (i, j, dist(i, j)))
}

type Generated = (Vec<AgentSpec>, Vec<(usize, usize)>, Vec<Option<[f64; 2]>>);
/// Agents, edges (with the span to blame), phase-0 offsets, span of `edges`.
type Resolved = (
    Vec<AgentSpec>,
    Vec<(usize, usize, Range<usize>)>,
    Vec<Option<[f64; 2]>>,
    Option<Range<usize>>,
);

/// Expand `[swarm]`: agent 0 is the master; shapes are trees of chains so
/// they exercise depth as well as breadth.
/// - `line`: a single chain behind the master, each `spacing` further in −x;
/// - `wedge`: two chains, left (−x, +y) and right (−x, −y) arms;
/// - `grid`: `columns` chains; column heads follow the master's row.
fn generate_swarm(
    cx: &Ctx,
    sw: &Spanned<raw::Swarm>,
    k_c: [f64; 2],
    horizon: Option<f64>,
) -> Result<Generated, ScenarioError> {
    let span = sw.span();
    let s = sw.get_ref();
    if s.count == 0 || s.count > crate::wire::MAX_AGENTS {
        return Err(cx.at(
            Some(span),
            "swarm.count",
            format!("must be 1..={}, got {}", crate::wire::MAX_AGENTS, s.count),
        ));
    }
    let spacing = s.spacing_m.unwrap_or(defaults::SPACING_M);
    if !(spacing.is_finite() && spacing > 0.0) {
        return Err(cx.at(
            Some(span),
            "swarm.spacing_m",
            format!("must be positive, got {spacing}"),
        ));
    }
    let kind = s.kind.unwrap_or(Kind::Ugv);
    let start = s.start_m.unwrap_or([0.0, 0.0]);
    // The whole swarm, not only its master, must lie in range.
    let reach = spacing * s.count as f64;
    if !limits::coordinates_ok(&start)
        || !limits::coordinates_ok(&[start[0].abs() + reach, start[1].abs() + reach])
    {
        return Err(cx.at(
            Some(span),
            "swarm.start_m",
            format!("{COORDINATES} (with spacing_m × count = {reach} m of swarm)"),
        ));
    }
    let radius = s.radius_m.unwrap_or(defaults::RADIUS_M);
    let speed = s.max_speed_mps.unwrap_or(defaults::MAX_SPEED_MPS);
    if !(radius > 0.0 && radius.is_finite() && speed > 0.0 && speed.is_finite()) {
        return Err(cx.at(
            Some(span),
            "swarm",
            "radius_m and max_speed_mps must be positive",
        ));
    }
    let n = s.count;
    let mut edges = Vec::new();
    let mut offsets = vec![None; n];
    match s.shape.as_str() {
        "line" => {
            for (i, off) in offsets.iter_mut().enumerate().skip(1) {
                edges.push((i - 1, i));
                *off = Some([-spacing, 0.0]);
            }
        }
        "wedge" => {
            let d = spacing * core::f64::consts::FRAC_1_SQRT_2;
            for (i, off) in offsets.iter_mut().enumerate().skip(1) {
                edges.push((i.saturating_sub(2), i));
                let side = if i % 2 == 1 { 1.0 } else { -1.0 };
                *off = Some([-d, side * d]);
            }
        }
        "grid" => {
            let cols = s
                .columns
                .unwrap_or_else(|| (n as f64).sqrt().ceil() as usize)
                .max(1);
            for (i, off) in offsets.iter_mut().enumerate().skip(1) {
                if i < cols {
                    edges.push((i - 1, i));
                    *off = Some([0.0, -spacing]);
                } else {
                    edges.push((i - cols, i));
                    *off = Some([-spacing, 0.0]);
                }
            }
        }
        other => {
            return Err(cx.at(
                Some(span),
                "swarm.shape",
                format!("unknown shape {other:?}: use \"line\", \"wedge\" or \"grid\""),
            ));
        }
    }
    // Start every robot in its formation slot.
    let mut pos = vec![start; n];
    for &(l, f) in &edges {
        let o = offsets[f].unwrap_or([0.0, 0.0]);
        pos[f] = [pos[l][0] + o[0], pos[l][1] + o[1]];
    }
    // Every robot flies the same models: their names are made once (a
    // `format!` per robot was half of a swarm's scenario load, which each
    // of the swarm's processes pays at start-up).
    let k = kind.name();
    let (x, y, yaw) = (
        Model::Named(format!("{k}-x-int")),
        Model::Named(format!("{k}-y-int")),
        Model::Named("ugv-yaw".into()),
    );
    let agents = (0..n)
        .map(|i| AgentSpec {
            id: i,
            kind,
            model_x: x.clone(),
            model_y: y.clone(),
            model_yaw: yaw.clone(),
            start_m: pos[i],
            start_yaw_rad: 0.0,
            max_speed_mps: speed,
            radius_m: radius,
            k_c,
            horizon_s: horizon_for(k_c, horizon),
            program: None,
        })
        .collect();
    Ok((agents, edges, offsets))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "t"
dt_s = 0.01
duration_s = 10
edges = [[0, 1], [0, 2]]

[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]

[[agents]]
id = 1
kind = "uav"
start_m = [-1.0, 1.0]
offset_m = [-1.0, 1.0]

[[agents]]
id = 2
kind = "ugv"
start_m = [-1.0, -1.0]
offset_m = [-1.0, -1.0]

[path]
waypoints_m = [[1.0, 0.0], [1.0, 1.0]]
"#;

    fn err(text: &str) -> ScenarioError {
        Scenario::parse("s.toml", text).expect_err("should fail")
    }

    /// The sweep finds the same first overlapping pair as checking every
    /// pair does (the error message names it), or none when none overlap.
    #[test]
    fn the_overlap_sweep_agrees_with_checking_every_pair() {
        let brute = |agents: &[AgentSpec], pos: &[[f64; 2]]| {
            for i in 0..pos.len() {
                for j in i + 1..pos.len() {
                    let d =
                        ((pos[i][0] - pos[j][0]).powi(2) + (pos[i][1] - pos[j][1]).powi(2)).sqrt();
                    if d < agents[i].radius_m + agents[j].radius_m {
                        return Some((i, j, d));
                    }
                }
            }
            None
        };
        let base = Scenario::parse("s.toml", GOOD).unwrap().agents[0].clone();
        let mut rng = crate::rng::Rng::new(7);
        let mut found = 0;
        for case in 0..300 {
            let n = 1 + rng.below(40);
            let spread = 0.5 + 10.0 * rng.next_f64();
            let agents: Vec<AgentSpec> = (0..n)
                .map(|id| AgentSpec {
                    id,
                    radius_m: rng.uniform(0.05, 0.4),
                    ..base.clone()
                })
                .collect();
            let pos: Vec<[f64; 2]> = (0..n)
                .map(|_| {
                    // Some on one vertical line: ties along the sweep axis.
                    let x = if rng.chance(0.3) {
                        1.0
                    } else {
                        rng.uniform(0.0, spread)
                    };
                    [x, rng.uniform(0.0, spread)]
                })
                .collect();
            let want = brute(&agents, &pos);
            found += usize::from(want.is_some());
            assert_eq!(first_overlap(&agents, &pos), want, "case {case}");
        }
        assert!(found > 30 && found < 270, "{found} cases overlapped");
    }

    #[test]
    fn good_scenario_resolves_defaults_and_tree() {
        let s = Scenario::parse("s.toml", GOOD).unwrap();
        assert_eq!(s.n_agents(), 3);
        assert_eq!(s.master, 0);
        assert_eq!(s.leader, vec![None, Some(0), Some(0)]);
        assert_eq!(s.agents[1].model_x, Model::Named("uav-x-int".into()));
        assert_eq!(s.agents[1].horizon_s, [1.0 / 0.7, 1.0 / 0.7]);
        assert_eq!(s.ticks(), 1000);
        let g = s.graph_matrices();
        assert_eq!(g.incidence, vec![vec![1, 1], vec![-1, 0], vec![0, -1]]);
        assert_eq!(g.consensus, vec![vec![0, 0], vec![-1, 0], vec![0, -1]]);
        assert_eq!(g.reference, vec![1, 0, 0]);
    }

    #[test]
    fn unknown_key_names_line_and_column() {
        let e = err(&GOOD.replace("duration_s = 10", "duration_s = 10\nspeeed = 3"));
        assert_eq!(e.line, 5, "{e}");
        assert!(e.message.contains("speeed"), "{e}");
    }

    #[test]
    fn a_name_that_is_not_one_safe_path_word_is_refused() {
        for bad in ["/etc/x", "../../..", "a/b", ".hidden", "", "a b", "ü"] {
            let e = err(&GOOD.replace("name = \"t\"", &format!("name = {bad:?}")));
            assert_eq!((e.field.as_str(), e.line), ("name", 2), "{bad:?}: {e}");
        }
        let long = "x".repeat(MAX_NAME_LEN + 1);
        let e = err(&GOOD.replace("name = \"t\"", &format!("name = {long:?}")));
        assert_eq!(e.field, "name", "{e}");
        for good in ["paper-case1", "a.b_c-9", &"x".repeat(MAX_NAME_LEN)] {
            let s = Scenario::parse(
                "s.toml",
                &GOOD.replace("name = \"t\"", &format!("name = {good:?}")),
            );
            assert_eq!(s.expect("a safe name").name, *good);
        }
    }

    #[test]
    fn wrong_type_is_reported() {
        let e = err(&GOOD.replace("dt_s = 0.01", "dt_s = \"fast\""));
        assert_eq!(e.line, 3, "{e}");
    }

    #[test]
    fn edge_to_missing_agent() {
        let e = err(&GOOD.replace("[0, 2]]", "[0, 7]]"));
        assert!(e.field.starts_with("edges[1]"), "{e}");
        assert!(e.message.contains("7"), "{e}");
    }

    #[test]
    fn cycle_is_rejected() {
        let e = err(&GOOD.replace("edges = [[0, 1], [0, 2]]", "edges = [[2, 1], [1, 2]]"));
        assert!(e.message.contains("cycle"), "{e}");
    }

    #[test]
    fn dt_must_be_positive() {
        let e = err(&GOOD.replace("dt_s = 0.01", "dt_s = 0.0"));
        assert_eq!(e.field, "dt_s");
        assert_eq!(e.line, 3);
    }

    #[test]
    fn positive_gain_is_rejected() {
        let e = err(&format!("{GOOD}\n[gains]\nk_r = [0.28, -0.28]\n"));
        assert_eq!(e.field, "gains.k_r");
    }

    #[test]
    fn overlapping_offsets_are_rejected() {
        let e = err(&GOOD.replace("offset_m = [-1.0, -1.0]", "offset_m = [-1.0, 0.9]"));
        assert!(e.message.contains("inside each other"), "{e}");
    }

    /// A run's processes read back what `formica run` checked: the same
    /// scenario, without the whole-swarm geometry pass (and so they do not
    /// refuse a file only that pass would).
    #[test]
    fn the_run_copy_is_read_without_the_geometry_pass() {
        let dir = std::env::temp_dir().join(format!("formica-as-run-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.toml");
        std::fs::write(&good, GOOD).unwrap();
        assert_eq!(
            format!("{:?}", Scenario::load_as_run(&good).unwrap()),
            format!("{:?}", Scenario::load(&good).unwrap())
        );
        let overlapping = dir.join("overlapping.toml");
        std::fs::write(
            &overlapping,
            GOOD.replace("offset_m = [-1.0, -1.0]", "offset_m = [-1.0, 0.9]"),
        )
        .unwrap();
        assert!(Scenario::load(&overlapping).is_err());
        let s = Scenario::load_as_run(&overlapping).unwrap();
        assert_eq!(s.phases[0].offsets_m[2], [-1.0, 0.9]);
        // Everything else is still checked.
        std::fs::write(&overlapping, GOOD.replace("dt_s = 0.01", "dt_s = -1.0")).unwrap();
        assert!(Scenario::load_as_run(&overlapping).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn phases_inherit_and_override() {
        let text = format!(
            "{GOOD}\n[formation]\ntransition_s = 2\n[[formation.phases]]\nat_waypoint = 1\noffsets_m = {{ 1 = [-0.5, 0.5] }}\n"
        );
        let s = Scenario::parse("s.toml", &text).unwrap();
        assert_eq!(s.phases.len(), 2);
        assert_eq!(s.phases[1].trigger, Trigger::Waypoint(1));
        assert_eq!(s.phases[1].offsets_m[1], [-0.5, 0.5]);
        assert_eq!(s.phases[1].offsets_m[2], [-1.0, -1.0]);
    }

    #[test]
    fn swarm_generator_builds_trees() {
        for shape in ["line", "wedge", "grid"] {
            let text = format!(
                "dt_s = 0.01\n[swarm]\ncount = 20\nshape = \"{shape}\"\n[path]\nwaypoints_m = [[5.0, 0.0]]\n"
            );
            let s = Scenario::parse("s.toml", &text).unwrap();
            assert_eq!(s.n_agents(), 20);
            assert_eq!(s.master, 0);
            assert!((1..20).all(|i| s.leader[i].is_some()));
        }
    }

    #[test]
    fn line_col_counts_from_one() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }

    /// Every number that becomes a Duration is bounded: 1e300 panicked the
    /// orchestrator (exit 134) in `Duration::from_secs_f64`.
    #[test]
    fn times_that_become_durations_are_bounded() {
        for (edit, field) in [
            ("[timing]\ndeadline_ms = 1e300", "timing.deadline_ms"),
            ("[timing]\nhold_s = 1e300", "timing.hold_s"),
            (
                "[supervision]\nhang_timeout_ms = 1e300",
                "supervision.hang_timeout_ms",
            ),
            (
                "[supervision.agents]\nwindow_s = 1e300",
                "supervision.agents.window_s",
            ),
            (
                "[supervision.plant]\nbackoff_ms = 1e300",
                "supervision.plant.backoff_ms",
            ),
            (
                "[supervision.sense]\nmin_uptime_s = 1e300",
                "supervision.sense.min_uptime_s",
            ),
        ] {
            let e = err(&format!("{GOOD}\n{edit}\n"));
            assert_eq!(e.field, field, "{e}");
            assert!(e.message.contains("at most"), "{e}");
        }
        // A day is still allowed.
        Scenario::parse(
            "s.toml",
            &format!("{GOOD}\n[timing]\ndeadline_ms = 86400000\n"),
        )
        .unwrap();
    }

    #[test]
    fn run_length_is_bounded() {
        let e = err(&GOOD.replace("duration_s = 10", "duration_s = 1e7"));
        assert_eq!(e.field, "duration_s", "{e}");
        let e = err(&GOOD.replace("duration_s = 10", "duration_s = 0.005"));
        assert!(e.message.contains("shorter than one tick"), "{e}");
        let e = err(&GOOD.replace("dt_s = 0.01", "dt_s = 1e-6\nclock = \"realtime\""));
        assert_eq!(e.field, "dt_s", "{e}");
        // Lockstep may tick that fine as long as the ticks stay bounded.
        let e = err(&GOOD.replace("dt_s = 0.01", "dt_s = 1e-7"));
        assert!(e.message.contains("ticks"), "{e}");
    }

    #[test]
    fn a_model_is_a_name_or_an_inline_transfer_function_with_bounded_coefficients() {
        let with = |m: &str| {
            GOOD.replacen(
                "kind = \"ugv\"",
                &format!("kind = \"ugv\"\nmodel = {{ x = {m} }}"),
                1,
            )
        };
        let s = Scenario::parse("t.toml", &with("{ num = [0.5], den = [1.0, 0.5, 0.0] }")).unwrap();
        assert_eq!(
            s.agents[0].model_x,
            Model::Tf {
                num: vec![0.5],
                den: vec![1.0, 0.5, 0.0]
            }
        );
        assert_eq!(
            s.agents[0].model_x.to_string(),
            "tf([0.5], [1.0, 0.5, 0.0])"
        );
        assert_eq!(s.agents[0].model_y.name(), Some("ugv-y-int"));
        let s = Scenario::parse("t.toml", &with("\"ugv-x\"")).unwrap();
        assert_eq!(s.agents[0].model_x, Model::from("ugv-x"));
        let e = err(&with(&format!(
            "{{ num = [1.0], den = [{}] }}",
            ["1.0"; 13].join(", ")
        )));
        assert_eq!(e.field, "agents[0].model.x", "{e}");
        assert!(e.message.contains("1 to 12 coefficients"), "{e}");
        let e = err(&with("{ num = [], den = [1.0] }"));
        assert_eq!(e.field, "agents[0].model.x", "{e}");
        let e = err(&with("{ num = [1.0], den = [0.0, 0.0] }"));
        assert!(e.message.contains("all zeros"), "{e}");
        let e = err(&with("{ num = [inf], den = [1.0] }"));
        assert!(e.message.contains("finite"), "{e}");
        // Not a name, not exactly { num, den }: refused, not ignored.
        for bad in [
            "3",
            "{ num = [1.0] }",
            "{ num = [1.0], den = [1.0], gain = 2.0 }",
        ] {
            let e = err(&with(bad));
            assert!(
                e.message
                    .contains("a model name or an inline transfer function"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn coordinates_are_bounded() {
        let e = err(&GOOD.replace("start_m = [0.0, 0.0]", "start_m = [1e308, 0.0]"));
        assert_eq!(e.field, "agents[0].start_m", "{e}");
        let e = err(&GOOD.replace("[[1.0, 0.0], [1.0, 1.0]]", "[[1.0, 0.0], [1e308, 1.0]]"));
        assert_eq!(e.field, "path.waypoints_m", "{e}");
        let e = err(&format!(
            "{GOOD}\n[[obstacles]]\ncircle = {{ center_m = [1e308, 1e308], radius_m = 0.2 }}\n"
        ));
        assert_eq!(e.field, "obstacles[0].circle.center_m", "{e}");
        let e = err(&format!(
            "{GOOD}\n[[obstacles]]\ncircle = {{ center_m = [3.0, 3.0], radius_m = 1e300 }}\n"
        ));
        assert_eq!(e.field, "obstacles[0].circle.radius_m", "{e}");
    }

    #[test]
    fn polygons_have_a_bounded_vertex_count() {
        let n = crate::limits::MAX_POLYGON_VERTICES + 1;
        let ring: Vec<String> = (0..n)
            .map(|k| {
                let a = k as f64 / n as f64 * std::f64::consts::TAU;
                format!("[{}, {}]", 5.0 + a.cos(), 5.0 + a.sin())
            })
            .collect();
        let e = err(&format!(
            "{GOOD}\n[[obstacles]]\npolygon_m = [{}]\n",
            ring.join(", ")
        ));
        assert_eq!(e.field, "obstacles[0].polygon_m", "{e}");
        assert!(e.message.contains("at most 1024"), "{e}");
    }

    /// serde reads two elements of `[0, 1, 2]` and dropped the third.
    #[test]
    fn fixed_size_arrays_hold_exactly_their_size() {
        let e = err(&GOOD.replace("[[0, 1], [0, 2]]", "[[0, 1], [0, 2, 1]]"));
        assert_eq!(e.field, "edges[1]", "{e}");
        assert!(e.message.contains("exactly 2"), "{e}");
        assert_eq!(e.line, 5, "{e}");
        let e = err(&GOOD.replace("start_m = [-1.0, 1.0]", "start_m = [-1.0, 1.0, 4.0]"));
        assert_eq!(e.field, "agents[1].start_m", "{e}");
        let e = err(&GOOD.replace("[[1.0, 0.0], [1.0, 1.0]]", "[[1.0, 0.0], [1.0, 1.0, 2.0]]"));
        assert_eq!(e.field, "path.waypoints_m[1]", "{e}");
        let e = err(&format!(
            "{GOOD}\n[[formation.phases]]\nat_s = 1.0\noffsets_m = {{ 1 = [-1.0, 1.0, 0.0] }}\n"
        ));
        assert_eq!(e.field, "formation.phases[0].offsets_m.1", "{e}");
    }

    #[test]
    fn an_endless_file_is_not_read_whole() {
        let e = Scenario::load(Path::new("/dev/zero")).unwrap_err();
        assert!(e.message.contains("larger than"), "{e}");
    }
}
