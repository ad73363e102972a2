"""formica's wire types as ctypes structures.

Mirrors ``protocol/src/wire.rs`` field for field: the same ``#[repr(C)]``
layout (sizes, alignments, offsets) and the iceoryx2 type names the Rust
side registers, which iceoryx2 compares (with size and alignment) before it
lets two ends of a service connect. ``formica layout`` prints the Rust side;
``tests/python.rs`` runs ``python/tests/check_layout.py`` against it, so the
two cannot drift apart.

This module needs only the standard library: the layout check runs without
iceoryx2.
"""

import ctypes
import math

# Capacities (protocol::wire).
MAX_AGENTS = 1024
MAX_NEIGHBOURS = 8
MAX_CIRCLES = 16
MAX_NEARBY = 8

MEAS_HAS_ABSOLUTE = 1 << 0
MEAS_HAS_LEADER = 1 << 1
MEAS_HAS_LEADER_STATE = 1 << 2
# Nearby.flags: the plant drove that robot on a stale set point last tick.
NEARBY_STALE = 1 << 0
SENSOR_CAMERA = 0
SENSOR_RING = 1
PUBLISHER_PLANT = 0xFFFF_FFFF
PUBLISHER_SENSE = 0xFFFF_FFFF - 1
PUBLISHER_TOOL = 0xFFFF_FFFF - 2
NEVER = 0xFFFF_FFFF_FFFF_FFFF

# Mode codes (protocol::wire::Mode).
MODE_FORMATION = 0
MODE_TURNING = 1
MODE_DONE = 2
MODE_AVOID_SLAVE = 3
MODE_AVOID_MASTER = 4
MODE_PASS = 5
MODE_SQUEEZE = 6
MODE_QUEUE = 7
MODE_HOLD_NO_LEADER = 8

_u8, _u16, _u32, _u64 = ctypes.c_uint8, ctypes.c_uint16, ctypes.c_uint32, ctypes.c_uint64
_f32, _f64 = ctypes.c_float, ctypes.c_double
_PAIR = _f64 * 2

# The iceoryx2 type names protocol/src/wire.rs gives its types
# (`#[type_name("formica::wire::Header")]`, …).
RUST_MODULE = "formica::wire"


class _Wire(ctypes.Structure):
    """A wire type: its iceoryx2 type name is the Rust type's."""

    @classmethod
    def type_name(cls) -> str:
        return f"{RUST_MODULE}::{cls.__name__}"

    def __repr__(self) -> str:
        parts = []
        for name, _ in self._fields_:
            if name.startswith("_pad"):
                continue
            v = getattr(self, name)
            if isinstance(v, ctypes.Array) and len(v) <= 4:
                v = list(v)
            elif isinstance(v, ctypes.Array):
                v = f"[{len(v)} × {type(v)._type_.__name__}]"
            parts.append(f"{name}={v!r}")
        return f"{type(self).__name__}({', '.join(parts)})"


class Header(_Wire):
    _fields_ = [
        ("tick", _u64),
        ("seq", _u64),
        ("publish_ns", _u64),
        ("publisher", _u32),
        ("host", _u32),
    ]


class RobotState(_Wire):
    _fields_ = [
        ("position_m", _PAIR),
        ("velocity_mps", _PAIR),
        ("yaw_rad", _f64),
        ("yaw_rate_radps", _f64),
    ]


class WorldState(_Wire):
    _fields_ = [
        ("header", Header),
        ("sim_time_s", _f64),
        ("len", _u32),
        ("_pad", _u32),
        ("robots", RobotState * MAX_AGENTS),
    ]


class Neighbour(_Wire):
    _fields_ = [
        ("agent", _u32),
        ("_pad", _u32),
        ("rel_position_m", _PAIR),
        ("rel_yaw_rad", _f64),
    ]


class Nearby(_Wire):
    _fields_ = [
        ("agent", _u32),
        ("flags", _u32),
        ("rel_position_m", _PAIR),
        ("rel_velocity_mps", _PAIR),
        ("radius_m", _f64),
    ]


class PlantStatus(_Wire):
    _fields_ = [
        ("header", Header),
        ("len", _u32),
        ("_pad", _u32),
        ("ticks", _u64),
        ("deadline_misses", _u64),
        ("stale_setpoints", _u64),
        ("rejected_samples", _u64),
        ("late_ticks", _u64),
        ("last_answer_tick", _u64 * MAX_AGENTS),
    ]


class AgentLive(_Wire):
    _fields_ = [
        ("formation_error_m", _f32),
        ("loop_us", _f32),
        ("restarts", _u16),
        ("mode", _u8),
        ("alive", _u8),
    ]


class LiveStatus(_Wire):
    _fields_ = [
        ("header", Header),
        ("len", _u32),
        ("clock", _u32),
        ("ticks_total", _u64),
        ("sim_time_s", _f64),
        ("wall_s", _f64),
        ("loop_p50_us", _f64),
        ("loop_p99_us", _f64),
        ("deadline_misses", _u64),
        ("restarts", _u32),
        ("alive", _u32),
        ("agents", AgentLive * MAX_AGENTS),
    ]


class ChaosApplied(_Wire):
    _fields_ = [("header", Header)]


class ChaosRequest(_Wire):
    _fields_ = [
        ("header", Header),
        ("len", _u32),
        ("_pad", _u32),
        ("text", _u8 * 216),
    ]


class ChaosReply(_Wire):
    _fields_ = [
        ("header", Header),
        ("answers", _u64),
        ("accepted", _u32),
        ("len", _u32),
        ("text", _u8 * 208),
    ]


class Slot(_Wire):
    """Where an agent is in the route and the formation: every set point
    carries it, and the plant echoes the last one in the next measurement
    (how a restarted agent resumes)."""

    _fields_ = [
        ("tracked_offset_m", _PAIR),
        ("waypoint", _u32),
        ("lap", _u32),
        ("phase", _u32),
        ("mode", _u32),
        ("done", _u32),
        ("valid", _u32),
        ("progress", _u32),
        ("_pad", _u32),
    ]


class AgentState(_Wire):
    """What an agent tells its followers every tick: inside its set point, and
    relayed by the plant in each follower's next measurement."""

    _fields_ = [
        ("header", Header),
        ("velocity_mps", _PAIR),
        ("yaw_rate_radps", _f64),
        ("waypoint", _u32),
        ("lap", _u32),
        ("phase", _u32),
        ("mode", _u32),
        ("turning", _u32),
        ("done", _u32),
        ("formation_offset_m", _PAIR),
        ("avoid_shift_m", _PAIR),
        ("corridor_half_width_m", _f64),
        ("_pad", _u64),
        ("course_unit", _PAIR),
    ]

    def is_finite(self) -> bool:
        vals = [
            *self.velocity_mps,
            self.yaw_rate_radps,
            *self.formation_offset_m,
            *self.avoid_shift_m,
            self.corridor_half_width_m,
            *self.course_unit,
        ]
        return all(math.isfinite(v) for v in vals)


class Measurement(_Wire):
    """What agent ``agent`` measures at one tick (plant → agent)."""

    _fields_ = [
        ("header", Header),
        ("agent", _u32),
        ("flags", _u32),
        ("velocity_mps", _PAIR),
        ("yaw_rad", _f64),
        ("yaw_rate_radps", _f64),
        ("absolute_position_m", _PAIR),
        ("neighbours_len", _u32),
        ("_pad", _u32),
        ("neighbours", Neighbour * MAX_NEIGHBOURS),
        ("slot", Slot),
        ("nearby_len", _u32),
        ("_pad2", _u32),
        ("nearby", Nearby * MAX_NEARBY),
        ("leader_state", AgentState),
    ]

    def leader_state_or_none(self):
        """The leader's broadcast the plant relayed, or None."""
        if self.flags & MEAS_HAS_LEADER_STATE:
            return self.leader_state
        return None

    def neighbours_list(self):
        return list(self.neighbours[: min(self.neighbours_len, MAX_NEIGHBOURS)])

    def nearby_list(self):
        return list(self.nearby[: min(self.nearby_len, MAX_NEARBY)])

    def absolute_position(self):
        """[x, y], or None when this agent is not on the reference matrix."""
        if self.flags & MEAS_HAS_ABSOLUTE:
            return list(self.absolute_position_m)
        return None

    def leader(self):
        """The leader's Neighbour entry, or None (a master)."""
        if self.flags & MEAS_HAS_LEADER and self.neighbours_len > 0:
            return self.neighbours[0]
        return None

    def is_finite(self) -> bool:
        vals = [*self.velocity_mps, self.yaw_rad, self.yaw_rate_radps, *self.absolute_position_m]
        for n in self.neighbours_list():
            vals += [*n.rel_position_m, n.rel_yaw_rad]
        for n in self.nearby_list():
            vals += [*n.rel_position_m, *n.rel_velocity_mps, n.radius_m]
            if n.radius_m < 0:
                return False
        return all(math.isfinite(v) for v in vals)


class Setpoint(_Wire):
    """Velocity set point of one robot (agent → plant)."""

    _fields_ = [
        ("header", Header),
        ("answers_ns", _u64),
        ("velocity_mps", _PAIR),
        ("yaw_rate_radps", _f64),
        ("formation_offset_m", _PAIR),
        ("slot", Slot),
        ("filter_correction_mps", _f64),
        ("broadcast", AgentState),
    ]


class ObstacleCircle(_Wire):
    _fields_ = [
        ("center_m", _PAIR),
        ("radius_m", _f64),
        ("members", _u32),
        ("sensor", _u32),
    ]


class Obstacles(_Wire):
    """What one robot's depth camera sees at one tick (robot frame)."""

    _fields_ = [
        ("header", Header),
        ("len", _u32),
        ("_pad", _u32),
        ("circles", ObstacleCircle * MAX_CIRCLES),
    ]

    def circles_list(self):
        return list(self.circles[: min(self.len, MAX_CIRCLES)])

    def is_valid(self) -> bool:
        if self.len > MAX_CIRCLES:
            return False
        return all(
            math.isfinite(c.center_m[0])
            and math.isfinite(c.center_m[1])
            and math.isfinite(c.radius_m)
            and c.radius_m > 0
            for c in self.circles_list()
        )


class SenseDone(_Wire):
    _fields_ = [
        ("header", Header),
        ("circles", _u32),
        ("rejected", _u32),
    ]


# Every wire type, by its Rust name.
TYPES = {
    t.__name__: t
    for t in (
        Header,
        RobotState,
        WorldState,
        Neighbour,
        Nearby,
        PlantStatus,
        AgentLive,
        LiveStatus,
        ChaosApplied,
        ChaosRequest,
        ChaosReply,
        Measurement,
        Slot,
        Setpoint,
        AgentState,
        ObstacleCircle,
        Obstacles,
        SenseDone,
    )
}
