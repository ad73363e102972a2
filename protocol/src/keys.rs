//! The scenario key reference: every key a scenario file may hold, with its
//! type, unit, default and meaning — the table `formica keys` prints and the
//! README carries.
//!
//! The table is written by hand (a meaning needs words), so the tests below
//! hold it to the code: its key paths and types must be exactly what the raw
//! schema's serde derives accept (a walk of [`crate::scenario::raw`] with a
//! field-capturing deserializer), and every stated default must be what the
//! loader resolves when the key is left out.

use std::fmt::Write as _;

use Omitted::{Optional, Required, Rule, Value};

/// What a scenario means when it leaves a key out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Omitted {
    /// The key must be given whenever the table holding it is.
    Required,
    /// This value, as a TOML literal: writing it changes nothing.
    Value(&'static str),
    /// Derived from other keys, or required only in some shapes of file.
    Rule(&'static str),
    /// Leaving it out has its own meaning, given in the key's `meaning`
    /// (for a table: every key in it takes its default).
    Optional,
}

/// One key of the scenario schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyDoc {
    /// Path from the top of the file; see [`NOTATION`].
    pub path: &'static str,
    /// The TOML type, as the walk of the raw schema names it.
    pub ty: &'static str,
    /// SI unit of the value; empty when it has none.
    pub unit: &'static str,
    pub default: Omitted,
    /// One line: what the key does and what the loader checks.
    pub meaning: &'static str,
}

/// How to read a key path, printed above the table.
pub const NOTATION: &str = "\
Keys are paths from the top of the file: `a.b` is key `b` of the table `[a]`
(or of an inline `a = { b = … }`), and `a[]` is every table of the array
`[[a]]`, so `agents[].model.x` is `x` in the `model` table of each
`[[agents]]`. A `number` may be written as an integer; *required* means
required whenever the table holding the key is given.";

const fn key(
    path: &'static str,
    ty: &'static str,
    unit: &'static str,
    default: Omitted,
    meaning: &'static str,
) -> KeyDoc {
    KeyDoc {
        path,
        ty,
        unit,
        default,
        meaning,
    }
}

const NUM: &str = "number";
const UINT: &str = "integer ≥ 0";
const BOOL: &str = "boolean";
const STR: &str = "string";
const PAIR: &str = "[number, number]";
const TABLE: &str = "table";
const TABLES: &str = "array of tables";
const POINTS: &str = "array of [number, number]";
const KIND: &str = "\"ugv\" | \"uav\"";

/// Every key of the schema, in the order the reference lists them.
#[rustfmt::skip]
pub const KEYS: &[KeyDoc] = &[
    key("name", STR, "", Value("\"unnamed\""),
        "names the run directory `runs/<name>-<run id>/` and the report; 1–64 of `A-Z a-z 0-9 . _ -`, not starting with `.`"),
    key("description", STR, "", Value("\"\""),
        "free text, shown in the report"),
    key("dt_s", NUM, "s", Value("0.01"),
        "tick: the plant's and every controller's step; positive, at least 0.001 on the realtime clock"),
    key("duration_s", NUM, "s", Value("60"),
        "simulated time of a run (`--duration` overrides); at least one tick, at most 86400 (a day) and 1e7 ticks"),
    key("clock", "\"lockstep\" | \"realtime\"", "", Value("\"lockstep\""),
        "`lockstep`: tick k+1 only when every live agent answered tick k (or a deadline passed); `realtime`: tick on the wall clock every `dt_s` (`--clock` overrides)"),
    key("settle_s", NUM, "s", Value("2"),
        "formation error is measured after this; ≥ 0"),
    key("seed", UINT, "", Value("0"),
        "seeds obstacle placement, the cameras' noise and dropout, and `[[chaos]]` sensor faults"),

    key("timing", TABLE, "", Optional,
        "how long the plant waits for missing set points"),
    key("timing.deadline_ms", NUM, "ms", Value("5000"),
        "lockstep: wall-clock wait per tick before missing agents count stale; positive, at most 86400000 (a day)"),
    key("timing.hold_s", NUM, "s", Value("0.1"),
        "realtime: a stale set point is held this long, then the robot brakes; positive, at most 86400"),

    key("agents", TABLES, "", Rule("required unless `[swarm]`"),
        "`[[agents]]`: one table per robot, at most 1024; not with `[swarm]`"),
    key("agents[].id", "integer", "", Required,
        "0..N−1, each once; edges name agents by it"),
    key("agents[].kind", KIND, "", Required,
        "vehicle kind: picks the default plant models"),
    key("agents[].model", TABLE, "", Optional,
        "plant model per axis: a name from `plant-sim/src/models.rs`, or your own transfer function inline, `{ num = [...], den = [...] }` (descending powers of s, at most 12 coefficients each); `run` and `check` reject an unknown name or an improper transfer function and certify either kind the same way"),
    key("agents[].model.x", "string or table", "", Rule("`\"<kind>-x-int\"`"),
        "plant model of the x axis"),
    key("agents[].model.y", "string or table", "", Rule("`\"<kind>-y-int\"`"),
        "plant model of the y axis"),
    key("agents[].model.yaw", "string or table", "", Value("\"ugv-yaw\""),
        "plant model of the heading (the default for a UAV too)"),
    key("agents[].start_m", PAIR, "m", Required,
        "start position, within ±1e6 m (as every coordinate and length); robots may not start inside each other"),
    key("agents[].start_yaw_rad", NUM, "rad", Value("0"),
        "start heading"),
    key("agents[].max_speed_mps", NUM, "m/s", Value("0.3"),
        "velocity saturation; positive"),
    key("agents[].radius_m", NUM, "m", Value("0.16"),
        "the robot's circle (the paper's 32 cm diameter); positive"),
    key("agents[].offset_m", PAIR, "m", Rule("required for a slave"),
        "desired position minus its leader's; ignored for the master (left out it is [0, 0], which puts a slave inside its leader and is rejected)"),
    key("agents[].k_c", PAIR, "", Rule("`gains.k_c`"),
        "this slave's consensus gain (x, y); negative"),
    key("agents[].program", "array of string", "", Optional,
        "`[\"path/or/name\", \"arg\", …]`: run this program as the agent instead of `formica agent` (left out: the built-in NI controller). A path with a `/` is relative to the scenario file's directory, a bare name is looked up on `PATH`; it runs in the scenario file's directory (so relative arguments resolve there too), with the run's identity in `FORMICA_*` variables (README *Bring your own agent*); `run` and `check` refuse an empty one or a program that is not an executable file"),

    key("edges", "array of [integer, integer]", "", Rule("required with more than one agent"),
        "`[[leader, follower], …]` (exactly two ids each, as every `[x, y]` pair holds exactly two numbers): a tree with exactly one master (the agent that follows nobody); not with `[swarm]`"),

    key("swarm", TABLE, "", Optional,
        "generates agents and edges instead of `[[agents]]` and `edges`; agent 0 is the master and every robot starts in its formation slot"),
    key("swarm.count", UINT, "", Required,
        "number of robots, 1..=1024"),
    key("swarm.shape", STR, "", Required,
        "`line` (one chain behind the master), `wedge` (a left and a right arm) or `grid` (`columns` chains)"),
    key("swarm.spacing_m", NUM, "m", Value("0.8"),
        "distance from each robot to its leader; positive"),
    key("swarm.kind", KIND, "", Value("\"ugv\""),
        "every robot's kind (models `<kind>-x-int`, `<kind>-y-int`, `ugv-yaw`)"),
    key("swarm.start_m", PAIR, "m", Value("[0.0, 0.0]"),
        "the master's start"),
    key("swarm.max_speed_mps", NUM, "m/s", Value("0.3"),
        "every robot's velocity saturation; positive"),
    key("swarm.radius_m", NUM, "m", Value("0.16"),
        "every robot's circle; positive"),
    key("swarm.columns", UINT, "", Rule("⌈√`count`⌉"),
        "`grid`: number of chains (0 counts as 1)"),

    key("gains", TABLE, "", Optional,
        "position gains of the NI consensus law"),
    key("gains.k_r", PAIR, "", Value("[-0.28, -0.28]"),
        "master reference gain (x, y); negative"),
    key("gains.k_c", PAIR, "", Value("[-0.7, -0.7]"),
        "consensus gain (x, y) of every slave without its own `k_c`; negative"),
    key("gains.horizon_s", "number | \"auto\"", "s", Value("\"auto\""),
        "prediction horizon h, ≥ 0; `auto` is 1/|K_c| per axis, which makes the prediction exact velocity feed-forward"),

    key("yaw", TABLE, "", Optional,
        "yaw consensus"),
    key("yaw.enabled", BOOL, "", Value("true"),
        "command yaw rates: the master turns towards its aim, followers take the leader's heading (off: no yaw rate, no stop to turn)"),
    key("yaw.k_r", NUM, "", Value("-0.56"),
        "master yaw reference gain; negative"),
    key("yaw.k_c", NUM, "", Value("-1.07"),
        "yaw consensus gain; negative"),
    key("yaw.turn_threshold_rad", NUM, "rad", Value("0.35"),
        "followers pause position consensus (and a UGV master turns in place) while the master's heading error exceeds this; positive"),
    key("yaw.stop_to_turn", BOOL, "", Value("true"),
        "a UGV master stops and turns in place above `turn_threshold_rad` (a UAV never does)"),

    key("path", TABLE, "", Rule("required unless `[goal]`"),
        "the master's route: waypoints in order, `laps` times round; not with `[goal]`"),
    key("path.waypoints_m", POINTS, "m", Required,
        "at least one; a lap ends back at the first"),
    key("path.tolerance_m", NUM, "m", Value("0.05"),
        "a waypoint counts as reached within this; positive"),
    key("path.laps", UINT, "", Value("1"),
        "laps round the waypoints (0 counts as 1)"),

    key("goal", TABLE, "", Rule("required unless `[path]`"),
        "one goal instead of a path: the task is done when the master is within tolerance"),
    key("goal.position_m", PAIR, "m", Required,
        "where the master goes"),
    key("goal.tolerance_m", NUM, "m", Value("0.05"),
        "the goal counts as reached within this; positive"),

    key("formation", TABLE, "", Optional,
        "offset transitions and formation changes"),
    key("formation.transition_s", NUM, "s", Value("2"),
        "each offset change moves linearly over this (eq. 15); ≥ 0"),
    key("formation.tolerance_m", NUM, "m", Value("0.1"),
        "formation error under which a slave counts as recovered or restored (the report's tolerance too); positive"),
    key("formation.phases", TABLES, "", Optional,
        "`[[formation.phases]]`: offsets in force from a trigger on; slaves a phase leaves out keep their offset"),
    key("formation.phases[].at_waypoint", UINT, "", Rule("one of `at_waypoint`, `at_s`"),
        "trigger: when the master starts heading for this waypoint (0-based, must exist)"),
    key("formation.phases[].at_s", NUM, "s", Rule("one of `at_waypoint`, `at_s`"),
        "trigger: at this simulated time; ≥ 0"),
    key("formation.phases[].offsets_m", "table of [number, number]", "m", Required,
        "`{ <agent id> = [x, y] }`: new offsets from the leader (not for the master)"),

    key("sensing", TABLE, "", Optional,
        "every robot's depth camera (in force even without obstacles)"),
    key("sensing.fov", STR, "", Value("\"sector\""),
        "field of view: `disc`, or `sector` about the heading"),
    key("sensing.range_m", NUM, "m", Value("2.2"),
        "camera range (the paper's); positive"),
    key("sensing.half_angle_rad", NUM, "rad", Value("0.759"),
        "`sector` only: half angle (±43.5°, an 87° depth camera); positive, at most π"),
    key("sensing.robot_radius_m", NUM, "m", Rule("largest `agents[].radius_m`"),
        "radius of each robot's virtual circle (`r` in the constructions); positive"),
    key("sensing.robot_diameter_m", NUM, "m", Rule("2 × `robot_radius_m`"),
        "`d` of the grouping rule; positive"),
    key("sensing.margin_m", NUM, "m", Value("0.05"),
        "clearance the avoidance constructions keep on top of the circles; ≥ 0"),
    key("sensing.range_sigma_m", NUM, "m", Value("0"),
        "standard deviation of the range error of each circle centre (seeded); ≥ 0"),
    key("sensing.dropout_probability", NUM, "", Value("0"),
        "probability that a circle is missing from a tick's output (seeded); in [0, 1]"),
    key("sensing.latency_ticks", UINT, "ticks", Value("0"),
        "ticks between a measurement and its publication; at most 64"),
    key("sensing.proximity_m", NUM, "m", Value("1.5"),
        "range of each robot's all-round proximity ring (sees beside and behind, where a sector camera cannot), at most `range_m`; 0: none"),

    key("obstacles", TABLES, "", Optional,
        "`[[obstacles]]`: one footprint per table, at most 256; none: no detector process runs"),
    key("obstacles[].box", TABLE, "", Rule("one of `box`, `polygon_m`, `circle`"),
        "a rectangle"),
    key("obstacles[].box.center_m", PAIR, "m", Required,
        "centre"),
    key("obstacles[].box.size_m", PAIR, "m", Required,
        "side lengths along its own x and y; positive"),
    key("obstacles[].box.rotation_rad", NUM, "rad", Value("0"),
        "rotation about the centre"),
    key("obstacles[].polygon_m", POINTS, "m", Rule("one of `box`, `polygon_m`, `circle`"),
        "a simple polygon, convex or not, either orientation; 3 to 1024 vertices"),
    key("obstacles[].circle", TABLE, "", Rule("one of `box`, `polygon_m`, `circle`"),
        "a disc"),
    key("obstacles[].circle.center_m", PAIR, "m", Required,
        "centre"),
    key("obstacles[].circle.radius_m", NUM, "m", Required,
        "radius; positive"),
    key("obstacles[].place_in_m", "[[number, number], [number, number]]", "m", Optional,
        "put a box's or circle's centre at a random point of `[[x_min, y_min], [x_max, y_max]]`, drawn from `seed`"),
    key("obstacles[].motion", TABLE, "", Optional,
        "the obstacle moves (left out: it stands still)"),
    key("obstacles[].motion.waypoints_m", POINTS, "m", Required,
        "displacements from its own position, visited in order from [0, 0]; at least one"),
    key("obstacles[].motion.speed_mps", NUM, "m/s", Required,
        "speed along the displacements; positive"),
    key("obstacles[].motion.repeat", BOOL, "", Value("false"),
        "go back to [0, 0] and round again (false: stop at the last point)"),

    key("programs", TABLE, "", Optional,
        "users' own programs for the plant and the detector (an agent's is `agents[].program`)"),
    key("programs.plant", "array of string", "", Optional,
        "`[\"path/or/name\", \"arg\", …]`: run this program as the plant instead of `formica plant`; it gets `formica plant`'s arguments appended (`--run`, `--scenario`, `--out`, `--clock`, …, `--resume` after a restart) and must speak the plant's side of the contract (README *Your own plant*). Resolved, run and refused as `agents[].program` is"),
    key("programs.sense", "array of string", "", Optional,
        "the same for the detector, instead of `formica sense` (its arguments appended: `--run`, `--scenario`, `--out`); used only with obstacles"),

    key("supervision", TABLE, "", Optional,
        "when the orchestrator restarts a dead or hung process"),
    key("supervision.agents", TABLE, "", Optional,
        "restart policy of the agent processes"),
    key("supervision.agents.restart", STR, "", Value("\"always\""),
        "`never`, `on-failure` (only after a death that was not a clean exit) or `always`"),
    key("supervision.agents.max_restarts", UINT, "", Value("10"),
        "at most this many restarts within `window_s`; one more fails the run"),
    key("supervision.agents.window_s", NUM, "s", Value("60"),
        "the window `max_restarts` counts in; positive, at most 86400"),
    key("supervision.agents.backoff_ms", NUM, "ms", Value("10"),
        "delay before restarting a process that died within `min_uptime_s` of its start, doubled per such death in a row; ≥ 0, at most 86400000"),
    key("supervision.agents.backoff_max_ms", NUM, "ms", Value("2000"),
        "longest backoff; ≥ 0, at most 86400000"),
    key("supervision.agents.min_uptime_s", NUM, "s", Value("1"),
        "a process that ran longer restarts at once; ≥ 0, at most 86400"),
    key("supervision.sense", TABLE, "", Optional,
        "restart policy of the detector process"),
    key("supervision.sense.restart", STR, "", Value("\"always\""),
        "as `supervision.agents.restart`"),
    key("supervision.sense.max_restarts", UINT, "", Value("10"),
        "as `supervision.agents.max_restarts`"),
    key("supervision.sense.window_s", NUM, "s", Value("60"),
        "as `supervision.agents.window_s`"),
    key("supervision.sense.backoff_ms", NUM, "ms", Value("10"),
        "as `supervision.agents.backoff_ms`"),
    key("supervision.sense.backoff_max_ms", NUM, "ms", Value("2000"),
        "as `supervision.agents.backoff_max_ms`"),
    key("supervision.sense.min_uptime_s", NUM, "s", Value("1"),
        "as `supervision.agents.min_uptime_s`"),
    key("supervision.plant", TABLE, "", Optional,
        "restart policy of the plant process"),
    key("supervision.plant.restart", STR, "", Value("\"on-failure\""),
        "as `supervision.agents.restart`"),
    key("supervision.plant.max_restarts", UINT, "", Value("10"),
        "as `supervision.agents.max_restarts`"),
    key("supervision.plant.window_s", NUM, "s", Value("60"),
        "as `supervision.agents.window_s`"),
    key("supervision.plant.backoff_ms", NUM, "ms", Value("10"),
        "as `supervision.agents.backoff_ms`"),
    key("supervision.plant.backoff_max_ms", NUM, "ms", Value("2000"),
        "as `supervision.agents.backoff_max_ms`"),
    key("supervision.plant.min_uptime_s", NUM, "s", Value("1"),
        "as `supervision.agents.min_uptime_s`"),
    key("supervision.hang_timeout_ms", NUM, "ms", Value("1000"),
        "an alive process silent this long (wall clock) is killed and restarted; positive, at most 86400000 (a day)"),

    key("chaos", TABLES, "", Optional,
        "`[[chaos]]`: faults on purpose (`--chaos` adds to them)"),
    key("chaos[].fault", STR, "", Required,
        "faults in the `formica chaos` language, e.g. `\"kill agent 2 at 10s\"` (`;` separates several)"),
];

/// A table cell: `|` would end the cell early.
fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

/// The reference as Markdown: [`NOTATION`], a blank line, then one table row
/// per key of [`KEYS`].
pub fn markdown() -> String {
    let mut out = String::new();
    out.push_str(NOTATION);
    out.push_str("\n\n| key | type | unit | default | meaning |\n|---|---|---|---|---|\n");
    for k in KEYS {
        let default = match k.default {
            Required => "required".to_string(),
            Value(v) => format!("`{v}`"),
            Rule(r) => r.to_string(),
            Optional => "optional".to_string(),
        };
        // Writing to a String cannot fail.
        let _ = writeln!(
            out,
            "| `{}` | {} | {} | {} | {} |",
            k.path,
            cell(k.ty),
            cell(k.unit),
            cell(&default),
            cell(k.meaning)
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};
    use std::fmt;

    use serde::Deserialize;
    use serde::de::{self, DeserializeSeed, IntoDeserializer, Visitor};

    use super::*;
    use crate::scenario::{Scenario, raw};

    /// Fields whose type deserializes itself from whatever value it meets
    /// (`deserialize_any`), so the walk cannot see a shape inside. Each is
    /// read as a `toml::Value` and checked by hand; a new entry here needs
    /// its shapes documented and, if it holds tables, walked some other way.
    const OPAQUE: &[&str] = &[
        "agents[].model.x",
        "agents[].model.y",
        "agents[].model.yaw",
        "gains.horizon_s",
    ];

    /// The name under which `toml::Spanned` asks for its start, end and value.
    const SPANNED: &str = "$__serde_spanned_private_Spanned";

    /// What a walk of the raw schema found.
    #[derive(Debug, Default)]
    struct Schema {
        /// Every struct field by path, with the type its value takes.
        keys: BTreeMap<String, String>,
        /// Paths of fields that took any value.
        opaque: BTreeSet<String>,
        /// Type of the value walked last: how a parent learns its child's.
        last: String,
    }

    #[derive(Debug)]
    struct WalkError(String);

    impl fmt::Display for WalkError {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str(&self.0)
        }
    }

    impl std::error::Error for WalkError {}

    impl de::Error for WalkError {
        fn custom<T: fmt::Display>(msg: T) -> Self {
            WalkError(msg.to_string())
        }
    }

    /// A deserializer that hands every type one example of each field it
    /// asks for, recording the field's path and type on the way. Enums get
    /// their first variant and must be unit-only; an untagged enum shows up
    /// as an opaque path, and a `#[serde(flatten)]` struct as a `table of …`
    /// type, so neither slips past the tests unseen.
    struct Walker<'a> {
        schema: &'a mut Schema,
        path: String,
    }

    fn join(prefix: &str, key: &str) -> String {
        if prefix.is_empty() {
            key.to_string()
        } else {
            format!("{prefix}.{key}")
        }
    }

    /// A key or variant name; borrowed, since `toml::Spanned` matches its
    /// keys as `&str`.
    fn name(s: &'static str) -> de::value::BorrowedStrDeserializer<'static, WalkError> {
        de::value::BorrowedStrDeserializer::new(s)
    }

    /// The key of field `next` of a struct's `fields`, or the end.
    fn field_key<'de, K: DeserializeSeed<'de>>(
        fields: &'static [&'static str],
        next: usize,
        seed: K,
    ) -> Result<Option<K::Value>, WalkError> {
        match fields.get(next) {
            None => Ok(None),
            Some(field) => seed.deserialize(name(field)).map(Some),
        }
    }

    /// Array elements: `count` of them at `path`, their types in `types`.
    struct Elements<'a, 'b> {
        schema: &'a mut Schema,
        path: String,
        count: usize,
        types: &'b mut Vec<String>,
    }

    impl<'de> de::SeqAccess<'de> for Elements<'_, '_> {
        type Error = WalkError;
        fn next_element_seed<T: DeserializeSeed<'de>>(
            &mut self,
            seed: T,
        ) -> Result<Option<T::Value>, WalkError> {
            if self.count == 0 {
                return Ok(None);
            }
            self.count -= 1;
            let value = seed.deserialize(Walker {
                schema: self.schema,
                path: self.path.clone(),
            })?;
            self.types.push(self.schema.last.clone());
            Ok(Some(value))
        }
    }

    /// A struct's fields, each recorded once its value has been walked.
    struct Fields<'a> {
        schema: &'a mut Schema,
        prefix: String,
        fields: &'static [&'static str],
        next: usize,
    }

    impl<'de> de::MapAccess<'de> for Fields<'_> {
        type Error = WalkError;
        fn next_key_seed<K: DeserializeSeed<'de>>(
            &mut self,
            seed: K,
        ) -> Result<Option<K::Value>, WalkError> {
            field_key(self.fields, self.next, seed)
        }
        fn next_value_seed<V: DeserializeSeed<'de>>(
            &mut self,
            seed: V,
        ) -> Result<V::Value, WalkError> {
            let path = join(&self.prefix, self.fields[self.next]);
            self.next += 1;
            let value = seed.deserialize(Walker {
                schema: self.schema,
                path: path.clone(),
            })?;
            let ty = self.schema.last.clone();
            self.schema.keys.insert(path, ty);
            Ok(value)
        }
    }

    /// `toml::Spanned`'s three entries: the span as zeros, then the value
    /// itself at the same path (the wrapper is invisible in the file).
    struct Spanned<'a> {
        schema: &'a mut Schema,
        path: String,
        fields: &'static [&'static str],
        next: usize,
    }

    impl<'de> de::MapAccess<'de> for Spanned<'_> {
        type Error = WalkError;
        fn next_key_seed<K: DeserializeSeed<'de>>(
            &mut self,
            seed: K,
        ) -> Result<Option<K::Value>, WalkError> {
            field_key(self.fields, self.next, seed)
        }
        fn next_value_seed<V: DeserializeSeed<'de>>(
            &mut self,
            seed: V,
        ) -> Result<V::Value, WalkError> {
            let field = self.fields[self.next];
            self.next += 1;
            if field.ends_with("value") {
                seed.deserialize(Walker {
                    schema: self.schema,
                    path: self.path.clone(),
                })
            } else {
                seed.deserialize(0u64.into_deserializer())
            }
        }
    }

    /// A map with one entry whose key is `<key>`: the keys are the user's.
    struct OneEntry<'a> {
        schema: &'a mut Schema,
        path: String,
        given: bool,
    }

    impl<'de> de::MapAccess<'de> for OneEntry<'_> {
        type Error = WalkError;
        fn next_key_seed<K: DeserializeSeed<'de>>(
            &mut self,
            seed: K,
        ) -> Result<Option<K::Value>, WalkError> {
            if self.given {
                return Ok(None);
            }
            self.given = true;
            seed.deserialize(name("<key>")).map(Some)
        }
        fn next_value_seed<V: DeserializeSeed<'de>>(
            &mut self,
            seed: V,
        ) -> Result<V::Value, WalkError> {
            seed.deserialize(Walker {
                schema: self.schema,
                path: join(&self.path, "<key>"),
            })
        }
    }

    /// An enum's first variant; only unit variants (a TOML string) are known.
    struct FirstVariant {
        name: &'static str,
        variant: &'static str,
        path: String,
    }

    impl<'de> de::EnumAccess<'de> for FirstVariant {
        type Error = WalkError;
        type Variant = Self;
        fn variant_seed<V: DeserializeSeed<'de>>(
            self,
            seed: V,
        ) -> Result<(V::Value, Self), WalkError> {
            let v = seed.deserialize(name(self.variant))?;
            Ok((v, self))
        }
    }

    impl FirstVariant {
        fn unknown<T>(self) -> Result<T, WalkError> {
            Err(WalkError(format!(
                "{}: enum {} has a variant with data; teach the walk its shapes",
                self.path, self.name
            )))
        }
    }

    impl<'de> de::VariantAccess<'de> for FirstVariant {
        type Error = WalkError;
        fn unit_variant(self) -> Result<(), WalkError> {
            Ok(())
        }
        fn newtype_variant_seed<T: DeserializeSeed<'de>>(
            self,
            _: T,
        ) -> Result<T::Value, WalkError> {
            self.unknown()
        }
        fn tuple_variant<V: Visitor<'de>>(self, _: usize, _: V) -> Result<V::Value, WalkError> {
            self.unknown()
        }
        fn struct_variant<V: Visitor<'de>>(
            self,
            _: &'static [&'static str],
            _: V,
        ) -> Result<V::Value, WalkError> {
            self.unknown()
        }
    }

    impl<'de> de::Deserializer<'de> for Walker<'_> {
        type Error = WalkError;

        fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.schema.opaque.insert(self.path.clone());
            self.schema.last = "any".into();
            visitor.visit_str("")
        }
        fn deserialize_bool<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.schema.last = BOOL.into();
            visitor.visit_bool(false)
        }
        fn deserialize_i8<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_i64(visitor)
        }
        fn deserialize_i16<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_i64(visitor)
        }
        fn deserialize_i32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_i64(visitor)
        }
        fn deserialize_i64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.schema.last = "integer".into();
            visitor.visit_i64(0)
        }
        fn deserialize_u8<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_u64(visitor)
        }
        fn deserialize_u16<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_u64(visitor)
        }
        fn deserialize_u32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_u64(visitor)
        }
        fn deserialize_u64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.schema.last = UINT.into();
            visitor.visit_u64(0)
        }
        fn deserialize_f32<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_f64(visitor)
        }
        fn deserialize_f64<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.schema.last = NUM.into();
            visitor.visit_f64(0.0)
        }
        fn deserialize_char<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_str(visitor)
        }
        fn deserialize_str<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.schema.last = STR.into();
            visitor.visit_str("")
        }
        fn deserialize_string<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_str(visitor)
        }
        fn deserialize_bytes<V: Visitor<'de>>(self, _: V) -> Result<V::Value, WalkError> {
            Err(WalkError(format!("{}: TOML has no bytes", self.path)))
        }
        fn deserialize_byte_buf<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            self.deserialize_bytes(visitor)
        }
        fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            // Optional-ness is the `default` column's business, not the type's.
            visitor.visit_some(self)
        }
        fn deserialize_unit<V: Visitor<'de>>(self, _: V) -> Result<V::Value, WalkError> {
            Err(WalkError(format!("{}: TOML has no unit value", self.path)))
        }
        fn deserialize_unit_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            self.deserialize_unit(visitor)
        }
        fn deserialize_newtype_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            visitor.visit_newtype_struct(self)
        }
        fn deserialize_seq<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            let mut types = Vec::new();
            let value = visitor.visit_seq(Elements {
                schema: &mut *self.schema,
                path: format!("{}[]", self.path),
                count: 1,
                types: &mut types,
            })?;
            let element = types.pop().unwrap_or_default();
            self.schema.last = if element == TABLE {
                TABLES.into()
            } else {
                format!("array of {element}")
            };
            Ok(value)
        }
        fn deserialize_tuple<V: Visitor<'de>>(
            self,
            len: usize,
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            let mut types = Vec::new();
            let value = visitor.visit_seq(Elements {
                schema: &mut *self.schema,
                path: self.path.clone(),
                count: len,
                types: &mut types,
            })?;
            self.schema.last = format!("[{}]", types.join(", "));
            Ok(value)
        }
        fn deserialize_tuple_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            len: usize,
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            self.deserialize_tuple(len, visitor)
        }
        fn deserialize_map<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, WalkError> {
            let value = visitor.visit_map(OneEntry {
                schema: &mut *self.schema,
                path: self.path.clone(),
                given: false,
            })?;
            self.schema.last = format!("table of {}", self.schema.last);
            Ok(value)
        }
        fn deserialize_struct<V: Visitor<'de>>(
            self,
            name: &'static str,
            fields: &'static [&'static str],
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            if name == SPANNED {
                return visitor.visit_map(Spanned {
                    schema: self.schema,
                    path: self.path,
                    fields,
                    next: 0,
                });
            }
            let value = visitor.visit_map(Fields {
                schema: &mut *self.schema,
                prefix: self.path.clone(),
                fields,
                next: 0,
            })?;
            self.schema.last = TABLE.into();
            Ok(value)
        }
        fn deserialize_enum<V: Visitor<'de>>(
            self,
            name: &'static str,
            variants: &'static [&'static str],
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            let quoted: Vec<String> = variants.iter().map(|v| format!("\"{v}\"")).collect();
            self.schema.last = quoted.join(" | ");
            let Some(&variant) = variants.first() else {
                return Err(WalkError(format!("{}: enum {name} is empty", self.path)));
            };
            visitor.visit_enum(FirstVariant {
                name,
                variant,
                path: self.path,
            })
        }
        fn deserialize_identifier<V: Visitor<'de>>(
            self,
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            self.deserialize_str(visitor)
        }
        fn deserialize_ignored_any<V: Visitor<'de>>(
            self,
            visitor: V,
        ) -> Result<V::Value, WalkError> {
            visitor.visit_unit()
        }
    }

    /// Every field the raw schema accepts, by path, with its type.
    fn walk() -> Schema {
        let mut schema = Schema::default();
        raw::File::deserialize(Walker {
            schema: &mut schema,
            path: String::new(),
        })
        .unwrap_or_else(|e| panic!("walking the raw schema: {e}"));
        schema
    }

    #[test]
    fn keys_are_exactly_the_fields_serde_accepts() {
        let schema = walk();
        let documented: BTreeSet<&str> = KEYS.iter().map(|k| k.path).collect();
        assert_eq!(documented.len(), KEYS.len(), "a key is listed twice");
        let accepted: BTreeSet<&str> = schema.keys.keys().map(String::as_str).collect();
        let undocumented: Vec<&&str> = accepted.difference(&documented).collect();
        let unknown: Vec<&&str> = documented.difference(&accepted).collect();
        assert!(
            undocumented.is_empty() && unknown.is_empty(),
            "protocol/src/keys.rs is out of step with the raw schema:\n  \
             accepted but not in KEYS: {undocumented:?}\n  in KEYS but not accepted: {unknown:?}"
        );
        let opaque: BTreeSet<&str> = schema.opaque.iter().map(String::as_str).collect();
        assert_eq!(
            opaque,
            OPAQUE.iter().copied().collect(),
            "fields that take any value (the walk cannot see their shapes)"
        );
    }

    #[test]
    fn key_types_are_the_types_serde_reads() {
        let schema = walk();
        for k in KEYS {
            if OPAQUE.contains(&k.path) {
                continue;
            }
            assert_eq!(
                Some(k.ty),
                schema.keys.get(k.path).map(String::as_str),
                "type of `{}`",
                k.path
            );
        }
    }

    #[test]
    fn every_cell_is_one_line_and_every_key_has_a_meaning() {
        for k in KEYS {
            let default = match k.default {
                Value(s) | Rule(s) => s,
                Required | Optional => "",
            };
            for text in [k.path, k.ty, k.unit, default, k.meaning] {
                assert!(!text.contains('\n'), "`{}`: a cell spans lines", k.path);
            }
            assert!(!k.meaning.is_empty(), "`{}` has no meaning", k.path);
        }
        let md = markdown();
        assert_eq!(
            md.lines().filter(|l| l.starts_with("| `")).count(),
            KEYS.len()
        );
    }

    /// Two robots, every optional table present but empty, both shapes of
    /// obstacle with the optional parts, a phase and a fault: a place for
    /// nearly every key to be written without being given already.
    const AGENTS: &str = r#"
edges = [[0, 1]]

[timing]

[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]
[agents.model]

[[agents]]
id = 1
kind = "uav"
start_m = [-1.0, 0.0]
offset_m = [-1.0, 0.0]
[agents.model]

[gains]
[yaw]

[path]
waypoints_m = [[1.0, 0.0], [1.0, 1.0]]

[formation]
[[formation.phases]]
at_s = 5.0
offsets_m = { 1 = [-1.0, 1.0] }

[sensing]

[[obstacles]]
box = { center_m = [3.0, 3.0], size_m = [0.5, 0.5] }
motion = { waypoints_m = [[1.0, 0.0]], speed_mps = 0.1 }

[[obstacles]]
circle = { center_m = [0.0, 0.0], radius_m = 0.2 }
place_in_m = [[4.0, 4.0], [5.0, 5.0]]

[supervision]
[supervision.agents]
[supervision.sense]
[supervision.plant]

[[chaos]]
fault = "kill agent 1 at 10s"
"#;

    /// The generator instead of `[[agents]]`.
    const SWARM: &str = r#"
[swarm]
count = 5
shape = "grid"

[path]
waypoints_m = [[1.0, 0.0]]
"#;

    /// A goal instead of a path.
    const GOAL: &str = r#"
[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]

[goal]
position_m = [1.0, 0.0]
"#;

    /// Writes `value` at `path` wherever the path's tables exist and the key
    /// is not given yet; how many places that was.
    fn write_key(table: &mut toml::Table, path: &[&str], value: &toml::Value) -> usize {
        let Some((first, rest)) = path.split_first() else {
            return 0;
        };
        if let Some(name) = first.strip_suffix("[]") {
            let Some(toml::Value::Array(items)) = table.get_mut(name) else {
                return 0;
            };
            return items
                .iter_mut()
                .filter_map(toml::Value::as_table_mut)
                .map(|t| write_key(t, rest, value))
                .sum();
        }
        if rest.is_empty() {
            if table.contains_key(*first) {
                return 0;
            }
            table.insert(first.to_string(), value.clone());
            return 1;
        }
        match table.get_mut(*first).and_then(toml::Value::as_table_mut) {
            Some(t) => write_key(t, rest, value),
            None => 0,
        }
    }

    /// Where two scenarios differ, as `field: left → right` (a whole
    /// `Debug` dump of each would bury the one field that matters).
    fn differences(left: &Scenario, right: &Scenario) -> String {
        fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
            use serde_json::Value::{Array, Object};
            match (a, b) {
                (Object(x), Object(y)) => {
                    for (k, v) in x {
                        walk(
                            &join(path, k),
                            v,
                            y.get(k).unwrap_or(&serde_json::Value::Null),
                            out,
                        );
                    }
                }
                (Array(x), Array(y)) if x.len() == y.len() => {
                    for (i, (v, w)) in x.iter().zip(y).enumerate() {
                        walk(&format!("{path}[{i}]"), v, w, out);
                    }
                }
                _ if a != b => out.push(format!("{path}: {a} → {b}")),
                _ => {}
            }
        }
        let json = |s: &Scenario| serde_json::to_value(s).expect("a scenario serializes");
        let mut out = Vec::new();
        walk("", &json(left), &json(right), &mut out);
        out.join("; ")
    }

    fn parse(text: &str) -> Scenario {
        Scenario::parse("base.toml", text).unwrap_or_else(|e| panic!("{e}\n{text}"))
    }

    #[test]
    fn stated_defaults_are_what_the_loader_uses() {
        for k in KEYS {
            let Value(literal) = k.default else {
                continue;
            };
            let value = toml::from_str::<toml::Table>(&format!("v = {literal}"))
                .unwrap_or_else(|e| panic!("`{}`: default {literal} is not TOML: {e}", k.path))
                .remove("v")
                .expect("the key just written");
            let segments: Vec<&str> = k.path.split('.').collect();
            let checked = [AGENTS, SWARM, GOAL].iter().any(|base| {
                let omitted: toml::Table = toml::from_str(base).expect("a base is TOML");
                let mut written = omitted.clone();
                if write_key(&mut written, &segments, &value) == 0 {
                    return false;
                }
                let render = |t: &toml::Table| toml::to_string(t).expect("a table renders");
                let (omitted, written) = (parse(&render(&omitted)), parse(&render(&written)));
                assert!(
                    omitted == written,
                    "`{}`: writing the stated default {literal} changes the scenario: {}",
                    k.path,
                    differences(&omitted, &written)
                );
                true
            });
            assert!(
                checked,
                "`{}`: no base scenario here can leave it out",
                k.path
            );
        }
    }

    #[test]
    fn rule_defaults_follow_their_rules() {
        let two = parse(AGENTS);
        assert_eq!(
            (two.agents[0].model_x.name(), two.agents[0].model_y.name()),
            (Some("ugv-x-int"), Some("ugv-y-int"))
        );
        assert_eq!(
            (two.agents[1].model_x.name(), two.agents[1].model_y.name()),
            (Some("uav-x-int"), Some("uav-y-int"))
        );
        assert_eq!(two.agents[1].k_c, crate::scenario::defaults::K_C);
        assert_eq!(
            two.sensing.robot_radius_m,
            crate::scenario::defaults::RADIUS_M
        );
        assert_eq!(
            two.sensing.robot_diameter_m,
            2.0 * two.sensing.robot_radius_m
        );

        let own = parse(
            &AGENTS
                .replace("[gains]", "[gains]\nk_c = [-0.5, -0.4]")
                .replace("[sensing]", "[sensing]\nrobot_radius_m = 0.3")
                .replace(
                    "offset_m = [-1.0, 0.0]",
                    "offset_m = [-1.0, 0.0]\nradius_m = 0.2",
                ),
        );
        assert_eq!(own.agents[1].k_c, [-0.5, -0.4], "agents[].k_c = gains.k_c");
        assert_eq!(
            own.agents[1].horizon_s,
            [2.0, 2.5],
            "horizon auto = 1/|K_c|"
        );
        assert_eq!(own.sensing.robot_diameter_m, 0.6, "2 × robot_radius_m");
        let wider = parse(&AGENTS.replace(
            "offset_m = [-1.0, 0.0]",
            "offset_m = [-1.0, 0.0]\nradius_m = 0.2",
        ));
        assert_eq!(wider.sensing.robot_radius_m, 0.2, "largest radius_m");

        // ⌈√5⌉ = 3 columns: agents 0–2 head them, 3 starts the second row.
        let grid = parse(SWARM);
        assert_eq!(grid.leader[1..4], [Some(0), Some(1), Some(0)]);
    }

    /// The `Rule` defaults that are really requirements: leaving the key out
    /// (or giving both alternatives) fails and names the field.
    #[test]
    fn conditional_requirements_are_enforced() {
        let fails = |text: &str, field: &str| {
            let e = Scenario::parse("s.toml", text).expect_err("should fail");
            assert!(e.field.starts_with(field), "{e}");
        };
        fails(
            &AGENTS.replace("offset_m = [-1.0, 0.0]", ""),
            "agents.offset_m",
        );
        fails(&AGENTS.replace("edges = [[0, 1]]", ""), "edges");
        fails(
            &GOAL.replace("[goal]", "[path]\nwaypoints_m = [[1.0, 0.0]]\n[goal]"),
            "path",
        );
        fails(
            SWARM
                .replace(
                    "[swarm]",
                    "[[agents]]\nid = 0\nkind = \"ugv\"\nstart_m = [9.0, 9.0]\n[swarm]",
                )
                .as_str(),
            "swarm",
        );
        fails(
            &AGENTS.replace("at_s = 5.0", "at_s = 5.0\nat_waypoint = 1"),
            "formation.phases[0]",
        );
        fails(
            &AGENTS.replace(
                "motion = {",
                "polygon_m = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]\nmotion = {",
            ),
            "obstacles[0]",
        );
    }
}
