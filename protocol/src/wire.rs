//! Wire types: the fixed-size `#[repr(C)]` samples formica's processes
//! exchange over iceoryx2 shared memory.
//!
//! Rules every type here follows (they are what makes a sample zero-copy and
//! safe to read from another process, and later from another host):
//! - plain values only: no pointers, no heap, no glam types (the orphan rule
//!   blocks `ZeroCopySend` for them); arrays with `From` conversions at the edge;
//! - fixed capacities with an explicit length and an `as_slice()`;
//! - integer codes instead of enums, decoded with `TryFrom`;
//! - units in field names (`_m`, `_rad`, `_mps`, `_ns`);
//! - the size of each type is asserted at compile time: it is part of the
//!   contract between two binaries.
//! - each type's iceoryx2 type name is given, `formica::wire::<Type>` (iceoryx2
//!   compares it, with size and alignment, before two ends connect): it is
//!   part of the contract too, and must not follow the crate's name or
//!   module path, which a refactoring may change (a program in another
//!   language, `python/formica/wire.py`, registers the same; `formica
//!   layout` prints them).

#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// Largest swarm a world-state sample can carry.
pub const MAX_AGENTS: usize = 1024;
/// Neighbours carried in one measurement (the leader first, then followers).
pub const MAX_NEIGHBOURS: usize = 8;
/// Virtual obstacle circles carried in one obstacle sample.
pub const MAX_CIRCLES: usize = 16;
/// Robots within sensing range carried in one measurement (the nearest).
pub const MAX_NEARBY: usize = 8;

/// Common header on every sample.
///
/// `publish_ns` is CLOCK_MONOTONIC of the publishing host. Two stamps are only
/// comparable when `host` matches; across hosts measure by round trip.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::Header"))]
#[repr(C)]
pub struct Header {
    /// Plant tick the sample belongs to.
    pub tick: u64,
    /// Per-publisher sequence number, +1 per sample.
    pub seq: u64,
    /// CLOCK_MONOTONIC at publish, in ns.
    pub publish_ns: u64,
    /// Publisher: an agent id, or one of [`PUBLISHER_PLANT`], [`PUBLISHER_SENSE`].
    pub publisher: u32,
    /// Host id of the publisher (0 on a single machine).
    pub host: u32,
}
const _: () = assert!(core::mem::size_of::<Header>() == 32);

/// Publisher id of the plant process.
pub const PUBLISHER_PLANT: u32 = u32::MAX;
/// Publisher id of the detector process.
pub const PUBLISHER_SENSE: u32 = u32::MAX - 1;
/// Publisher id of `formica chaos` and the orchestrator.
pub const PUBLISHER_TOOL: u32 = u32::MAX - 2;

impl Header {
    pub fn new(tick: u64, seq: u64, publisher: u32, publish_ns: u64) -> Self {
        Self {
            tick,
            seq,
            publish_ns,
            publisher,
            host: 0,
        }
    }
}

/// Which of one publisher's samples are new to a receiver: those of a tick
/// after the last one it took — or, once the publisher has restarted (and
/// resumes at a tick already seen), that tick too.
///
/// A restart shows as a sequence number that goes back, or that repeats
/// with another publish time: a plant killed just after it sent tick 0 and
/// started again from the scenario sends tick 0 with the very same
/// sequence numbers, and only the time tells the two apart (a sample seen
/// twice has both the same).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Freshness {
    last_tick: Option<u64>,
    last_seq: u64,
    last_publish_ns: u64,
}

impl Freshness {
    /// Look at a received header: whether its sample is new.
    pub fn is_new(&mut self, h: &Header) -> bool {
        let again = h.seq == self.last_seq && h.publish_ns != self.last_publish_ns;
        if h.seq < self.last_seq || again {
            self.last_tick = h.tick.checked_sub(1);
        }
        self.last_seq = h.seq;
        self.last_publish_ns = h.publish_ns;
        self.last_tick.is_none_or(|t| h.tick > t)
    }

    /// The sample of `tick` was taken (answered, processed).
    pub fn take(&mut self, tick: u64) {
        self.last_tick = Some(tick);
    }

    pub fn last_tick(&self) -> Option<u64> {
        self.last_tick
    }
}

/// True state of one robot.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::RobotState"))]
#[repr(C)]
pub struct RobotState {
    pub position_m: [f64; 2],
    pub velocity_mps: [f64; 2],
    pub yaw_rad: f64,
    pub yaw_rate_radps: f64,
}
const _: () = assert!(core::mem::size_of::<RobotState>() == 48);

impl RobotState {
    pub fn is_finite(&self) -> bool {
        self.position_m.iter().all(|v| v.is_finite())
            && self.velocity_mps.iter().all(|v| v.is_finite())
            && self.yaw_rad.is_finite()
            && self.yaw_rate_radps.is_finite()
    }
}

/// Every robot's true pose at one tick: published by the plant, read by the
/// detector and the recorder. The plant also reads its own last sample back
/// (history) to resume after a restart without teleporting robots.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::WorldState"))]
#[repr(C)]
pub struct WorldState {
    pub header: Header,
    pub sim_time_s: f64,
    pub len: u32,
    pub _pad: u32,
    pub robots: [RobotState; MAX_AGENTS],
}
const _: () = assert!(core::mem::size_of::<WorldState>() == 48 + 48 * MAX_AGENTS);

impl Default for WorldState {
    fn default() -> Self {
        Self {
            header: Header::default(),
            sim_time_s: 0.0,
            len: 0,
            _pad: 0,
            robots: [RobotState::default(); MAX_AGENTS],
        }
    }
}

impl WorldState {
    pub fn as_slice(&self) -> &[RobotState] {
        &self.robots[..(self.len as usize).min(MAX_AGENTS)]
    }
}

/// What one robot's sensors tell it about one graph neighbour.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::Neighbour"))]
#[repr(C)]
pub struct Neighbour {
    pub agent: u32,
    pub _pad: u32,
    /// Neighbour position minus own position, world axes.
    pub rel_position_m: [f64; 2],
    /// Neighbour yaw minus own yaw, wrapped to (−π, π].
    pub rel_yaw_rad: f64,
}
const _: () = assert!(core::mem::size_of::<Neighbour>() == 32);

/// Another robot within sensing range of the measuring one, whoever it is in
/// the graph: what the safety filter keeps clear of. The plant's
/// relative-positioning sensor reports it (omnidirectional, the camera's
/// range; see README *Safety*).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::Nearby"))]
#[repr(C)]
pub struct Nearby {
    pub agent: u32,
    /// [`NEARBY_STALE`], or 0.
    pub flags: u32,
    /// Its position minus own position, world axes.
    pub rel_position_m: [f64; 2],
    /// Its velocity minus own velocity, world axes.
    pub rel_velocity_mps: [f64; 2],
    /// Its physical radius.
    pub radius_m: f64,
}
const _: () = assert!(core::mem::size_of::<Nearby>() == 48);

/// Nearby flag: the plant drove this robot on a stale set point (held or
/// braked) last tick, so its controller is dead, hung or late and cannot be
/// counted on to give way.
pub const NEARBY_STALE: u32 = 1 << 0;

/// Measurement flag: `absolute_position_m` is valid (the agent is on Q_r).
pub const MEAS_HAS_ABSOLUTE: u32 = 1 << 0;
/// Measurement flag: `neighbours[0]` is this agent's leader.
pub const MEAS_HAS_LEADER: u32 = 1 << 1;
/// Measurement flag: `leader_state` holds the leader's broadcast (of the
/// tick in its header), relayed by the plant.
pub const MEAS_HAS_LEADER_STATE: u32 = 1 << 2;

/// The plant's report after each tick, for the orchestrator's supervision
/// (who answered when) and live status. Counters are this plant process's
/// own, since it started.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::PlantStatus"))]
#[repr(C)]
pub struct PlantStatus {
    pub header: Header,
    /// Agents in `last_answer_tick`.
    pub len: u32,
    pub _pad: u32,
    pub ticks: u64,
    pub deadline_misses: u64,
    pub stale_setpoints: u64,
    pub rejected_samples: u64,
    pub late_ticks: u64,
    /// Tick of each agent's newest set point; [`NEVER`] before the first.
    pub last_answer_tick: [u64; MAX_AGENTS],
}
const _: () = assert!(core::mem::size_of::<PlantStatus>() == 40 + 40 + 8 * MAX_AGENTS);

/// One agent as people watch it live (`formica top`, the status line).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::AgentLive"))]
#[repr(C)]
pub struct AgentLive {
    /// |p − p_leader − formation offset| now, m; NaN for a master.
    pub formation_error_m: f32,
    /// Its slowest loop (measurement published → its set point received)
    /// over the last window, µs; NaN if it did not answer in the window.
    pub loop_us: f32,
    /// Restarts of its process so far (filled by the orchestrator).
    pub restarts: u16,
    /// [`Mode`] code of its last set point.
    pub mode: u8,
    /// 1 while its process runs and has answered since it started
    /// (filled by the orchestrator).
    pub alive: u8,
}
const _: () = assert!(core::mem::size_of::<AgentLive>() == 12);

/// The live view of a swarm, a few times a second: the plant publishes its
/// part on `plant/live` (errors, modes, loop times of the last window), the
/// orchestrator adds who is alive and restarts and republishes the whole on
/// `swarm/status` for `formica top`.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::LiveStatus"))]
#[repr(C)]
pub struct LiveStatus {
    pub header: Header,
    /// Agents in `agents`.
    pub len: u32,
    /// 0 lockstep, 1 realtime.
    pub clock: u32,
    pub ticks_total: u64,
    pub sim_time_s: f64,
    /// Wall time since the run started (orchestrator), s.
    pub wall_s: f64,
    /// Loop percentiles over the last window, µs (NaN: no answers).
    pub loop_p50_us: f64,
    pub loop_p99_us: f64,
    /// The plant's counters since it started.
    pub deadline_misses: u64,
    /// Restarts of any process so far (orchestrator).
    pub restarts: u32,
    /// Agents whose process is alive (orchestrator).
    pub alive: u32,
    pub agents: [AgentLive; MAX_AGENTS],
}
const _: () = assert!(core::mem::size_of::<LiveStatus>() == 32 + 64 + 12 * MAX_AGENTS);

impl Default for LiveStatus {
    fn default() -> Self {
        Self {
            header: Header::default(),
            len: 0,
            clock: 0,
            ticks_total: 0,
            sim_time_s: 0.0,
            wall_s: 0.0,
            loop_p50_us: f64::NAN,
            loop_p99_us: f64::NAN,
            deadline_misses: 0,
            restarts: 0,
            alive: 0,
            agents: [AgentLive::default(); MAX_AGENTS],
        }
    }
}

impl LiveStatus {
    pub fn agents(&self) -> &[AgentLive] {
        &self.agents[..(self.len as usize).min(MAX_AGENTS)]
    }

    /// The slave farthest from its place, if any: (agent, error m).
    pub fn worst_error(&self) -> Option<(usize, f32)> {
        self.agents()
            .iter()
            .enumerate()
            .filter(|(_, a)| a.formation_error_m.is_finite())
            .max_by(|a, b| a.1.formation_error_m.total_cmp(&b.1.formation_error_m))
            .map(|(i, a)| (i, a.formation_error_m))
    }
}

/// `PlantStatus::last_answer_tick` of an agent that never answered.
pub const NEVER: u64 = u64::MAX;

impl Default for PlantStatus {
    fn default() -> Self {
        Self {
            header: Header::default(),
            len: 0,
            _pad: 0,
            ticks: 0,
            deadline_misses: 0,
            stale_setpoints: 0,
            rejected_samples: 0,
            late_ticks: 0,
            last_answer_tick: [NEVER; MAX_AGENTS],
        }
    }
}

/// Orchestrator → plant, lockstep: every scheduled process fault due at or
/// before `header.tick` has been carried out. A plant holds a tick a fault
/// is due on until it reads this, so the fault lands on that tick in every
/// run (not wherever the wall clock happened to be).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::ChaosApplied"))]
#[repr(C)]
pub struct ChaosApplied {
    pub header: Header,
}
const _: () = assert!(core::mem::size_of::<ChaosApplied>() == 32);

/// A fault request from `formica chaos` to a running orchestrator: the text
/// of one fault spec (see `protocol::chaos`), NUL-padded.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::ChaosRequest"))]
#[repr(C)]
pub struct ChaosRequest {
    pub header: Header,
    pub len: u32,
    pub _pad: u32,
    pub text: [u8; 216],
}
const _: () = assert!(core::mem::size_of::<ChaosRequest>() == 256);

impl ChaosRequest {
    /// `None` if `text` does not fit.
    pub fn new(header: Header, text: &str) -> Option<Self> {
        let b = text.as_bytes();
        if b.len() > 216 {
            return None;
        }
        let mut t = [0u8; 216];
        t[..b.len()].copy_from_slice(b);
        Some(Self {
            header,
            len: b.len() as u32,
            _pad: 0,
            text: t,
        })
    }

    pub fn text(&self) -> Option<&str> {
        std::str::from_utf8(&self.text[..(self.len as usize).min(216)]).ok()
    }
}

/// The orchestrator's answer to one [`ChaosRequest`]: `answers` is the
/// request's `header.seq` (its client's id), `accepted` 1 when the faults
/// were scheduled and 0 when the request was refused; `text` says which
/// faults, or why not (NUL-padded UTF-8).
#[derive(Debug, Clone, Copy)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::ChaosReply"))]
#[repr(C)]
pub struct ChaosReply {
    pub header: Header,
    pub answers: u64,
    pub accepted: u32,
    pub len: u32,
    pub text: [u8; 208],
}
const _: () = assert!(core::mem::size_of::<ChaosReply>() == 256);

impl ChaosReply {
    /// `text` is cut at 208 bytes (on a character boundary).
    pub fn new(header: Header, answers: u64, accepted: bool, text: &str) -> Self {
        let mut end = text.len().min(208);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        let mut t = [0u8; 208];
        t[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self {
            header,
            answers,
            accepted: u32::from(accepted),
            len: end as u32,
            text: t,
        }
    }

    pub fn text(&self) -> &str {
        std::str::from_utf8(&self.text[..(self.len as usize).min(208)]).unwrap_or("")
    }
}

/// What agent `agent` measures at one tick. Slaves get only relative
/// positions; the absolute position is filled only for agents on the
/// reference matrix, as in the paper.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::Measurement"))]
#[repr(C)]
pub struct Measurement {
    pub header: Header,
    pub agent: u32,
    pub flags: u32,
    pub velocity_mps: [f64; 2],
    pub yaw_rad: f64,
    pub yaw_rate_radps: f64,
    /// Valid only with [`MEAS_HAS_ABSOLUTE`]; zero otherwise.
    pub absolute_position_m: [f64; 2],
    pub neighbours_len: u32,
    pub _pad: u32,
    pub neighbours: [Neighbour; MAX_NEIGHBOURS],
    /// The slot of this agent's last set point, as the plant received it
    /// (`valid` = 0 before the first): how a restarted agent resumes.
    pub slot: Slot,
    pub nearby_len: u32,
    pub _pad2: u32,
    /// The nearest robots within sensing range, nearest first.
    pub nearby: [Nearby; MAX_NEARBY],
    /// Valid only with [`MEAS_HAS_LEADER_STATE`]: the leader's newest
    /// broadcast the plant holds at this tick — the one in the leader's set
    /// point of an earlier tick (its header's). The plant relays it so that
    /// one inbound sample carries everything an agent reads from the bus
    /// each tick; the agent checks it on its own ([`AgentState::is_finite`]),
    /// so a leader's bad broadcast costs the follower only that broadcast.
    pub leader_state: AgentState,
}
const _: () = assert!(
    core::mem::size_of::<Measurement>()
        == 32
            + 8
            + 16
            + 16
            + 16
            + 8
            + 32 * 8
            + 48
            + 8
            + 48 * MAX_NEARBY
            + core::mem::size_of::<AgentState>()
);

impl Measurement {
    pub fn neighbours(&self) -> &[Neighbour] {
        &self.neighbours[..(self.neighbours_len as usize).min(MAX_NEIGHBOURS)]
    }

    pub fn nearby(&self) -> &[Nearby] {
        &self.nearby[..(self.nearby_len as usize).min(MAX_NEARBY)]
    }

    pub fn absolute_position(&self) -> Option<[f64; 2]> {
        (self.flags & MEAS_HAS_ABSOLUTE != 0).then_some(self.absolute_position_m)
    }

    /// The leader's relayed broadcast, if the plant had one.
    pub fn leader_state(&self) -> Option<&AgentState> {
        (self.flags & MEAS_HAS_LEADER_STATE != 0).then_some(&self.leader_state)
    }

    pub fn leader(&self) -> Option<&Neighbour> {
        (self.flags & MEAS_HAS_LEADER != 0 && self.neighbours_len > 0).then(|| &self.neighbours[0])
    }

    /// Every float the plant measured finite: a receiver rejects (and
    /// counts) anything else. The relayed `leader_state` is the leader's
    /// word, not the plant's, and is checked apart.
    pub fn is_finite(&self) -> bool {
        self.velocity_mps.iter().all(|v| v.is_finite())
            && self.yaw_rad.is_finite()
            && self.yaw_rate_radps.is_finite()
            && self.absolute_position_m.iter().all(|v| v.is_finite())
            && self.neighbours().iter().all(|n| {
                n.rel_position_m.iter().all(|v| v.is_finite()) && n.rel_yaw_rad.is_finite()
            })
            && self.nearby().iter().all(|n| {
                n.rel_position_m.iter().all(|v| v.is_finite())
                    && n.rel_velocity_mps.iter().all(|v| v.is_finite())
                    && n.radius_m.is_finite()
                    && n.radius_m >= 0.0
            })
    }
}

/// What an agent needs to take its slot back after a restart: where it is in
/// the route and the formation. Every set point carries it, and the plant
/// echoes the last one it received in the agent's next measurement, so the
/// slot outlives the agent process on the bus (the plant holds it).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::Slot"))]
#[repr(C)]
pub struct Slot {
    /// The offset the agent tracks: the formation's, or the one an obstacle
    /// forced (safe point, squeeze, queue).
    pub tracked_offset_m: [f64; 2],
    /// Master: index of the waypoint it heads for; slave: its leader's.
    pub waypoint: u32,
    /// Completed laps (master).
    pub lap: u32,
    /// Formation phase in force.
    pub phase: u32,
    /// [`Mode`] code.
    pub mode: u32,
    /// Nonzero once the route is done.
    pub done: u32,
    /// Nonzero when this holds a real slot (an echo of a set point).
    pub valid: u32,
    /// Master: waypoints reached in the current lap.
    pub progress: u32,
    pub _pad: u32,
}
const _: () = assert!(core::mem::size_of::<Slot>() == 48);

/// Velocity set point of one robot, answering one measurement, plus what the
/// agent was trying to do (for the recording, the formation-error metric and
/// slot recovery).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::Setpoint"))]
#[repr(C)]
pub struct Setpoint {
    pub header: Header,
    /// `publish_ns` of the measurement this answers: the plant measures the
    /// whole loop from it.
    pub answers_ns: u64,
    pub velocity_mps: [f64; 2],
    pub yaw_rate_radps: f64,
    /// The scenario's offset from the leader this tick (the formation asked for).
    pub formation_offset_m: [f64; 2],
    pub slot: Slot,
    /// How far the safety filter moved the planner's velocity, |u − u_nominal|
    /// (0 when it left the command alone).
    pub filter_correction_mps: f64,
    /// What this agent tells its followers (its header: this tick). The
    /// plant relays it inside each follower's next measurement, so no agent
    /// publishes or subscribes to anything but its own two samples.
    pub broadcast: AgentState,
}
const _: () = assert!(
    core::mem::size_of::<Setpoint>()
        == 32 + 8 + 16 + 8 + 16 + 48 + 8 + core::mem::size_of::<AgentState>()
);

impl Setpoint {
    pub fn is_finite(&self) -> bool {
        self.velocity_mps.iter().all(|v| v.is_finite())
            && self.yaw_rate_radps.is_finite()
            && self.formation_offset_m.iter().all(|v| v.is_finite())
            && self.slot.tracked_offset_m.iter().all(|v| v.is_finite())
            && self.filter_correction_mps.is_finite()
    }
}

/// What an agent tells its followers every tick: inside its set point, and
/// relayed by the plant in each follower's next measurement.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::AgentState"))]
#[repr(C)]
pub struct AgentState {
    pub header: Header,
    /// The velocity the agent commanded this tick: followers predict its next
    /// position from it (`v_leader·h`).
    pub velocity_mps: [f64; 2],
    pub yaw_rate_radps: f64,
    /// Index of the waypoint the formation's master heads for (propagated
    /// down the tree, so offsets per path segment work at any depth).
    pub waypoint: u32,
    /// Completed laps of the master.
    pub lap: u32,
    /// Formation phase index (which offset set is in force).
    pub phase: u32,
    /// [`Mode`] code.
    pub mode: u32,
    /// Nonzero while the master turns in place: followers pause position consensus.
    pub turning: u32,
    /// Nonzero once the master has reached its goal or finished its laps.
    pub done: u32,
    /// Desired offset from this agent's leader this tick.
    pub formation_offset_m: [f64; 2],
    /// How far this agent has stepped aside from where its own leader's
    /// consensus puts it (a master re-planning round an obstacle, strategy 2):
    /// followers subtract it, so they hold their lateral positions.
    pub avoid_shift_m: [f64; 2],
    /// Squeeze: half-width of the corridor through the gap, about the
    /// master's course line (0 otherwise).
    pub corridor_half_width_m: f64,
    pub _pad: u64,
    /// Unit direction of the formation's course (the master's line toward
    /// its waypoint; zero when unknown): followers lay the formation out
    /// along it, not along a detour.
    pub course_unit: [f64; 2],
}
const _: () = assert!(core::mem::size_of::<AgentState>() == 32 + 24 + 24 + 16 + 32 + 16);

impl AgentState {
    pub fn is_finite(&self) -> bool {
        self.velocity_mps.iter().all(|v| v.is_finite())
            && self.yaw_rate_radps.is_finite()
            && self.formation_offset_m.iter().all(|v| v.is_finite())
            && self.avoid_shift_m.iter().all(|v| v.is_finite())
            && self.corridor_half_width_m.is_finite()
            && self.course_unit.iter().all(|v| v.is_finite())
    }
}

/// One virtual obstacle circle, in the receiving robot's own frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::ObstacleCircle"))]
#[repr(C)]
pub struct ObstacleCircle {
    /// Circle centre relative to the robot, robot frame (x ahead, y left).
    pub center_m: [f64; 2],
    pub radius_m: f64,
    /// How many visible obstacles were grouped into this circle.
    pub members: u32,
    /// Which sensor saw it: [`SENSOR_CAMERA`] or [`SENSOR_RING`].
    pub sensor: u32,
}

/// [`ObstacleCircle::sensor`]: the depth camera (circles grouped by the
/// paper's rule, for the formation planner).
pub const SENSOR_CAMERA: u32 = 0;
/// [`ObstacleCircle::sensor`]: the all-round proximity ring (never grouped:
/// each circle one obstacle's visible part, for the safety filter).
pub const SENSOR_RING: u32 = 1;
const _: () = assert!(core::mem::size_of::<ObstacleCircle>() == 32);

/// What one robot's depth camera sees at one tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::Obstacles"))]
#[repr(C)]
pub struct Obstacles {
    pub header: Header,
    pub len: u32,
    pub _pad: u32,
    pub circles: [ObstacleCircle; MAX_CIRCLES],
}
const _: () = assert!(core::mem::size_of::<Obstacles>() == 40 + 32 * MAX_CIRCLES);

impl Obstacles {
    pub fn as_slice(&self) -> &[ObstacleCircle] {
        &self.circles[..(self.len as usize).min(MAX_CIRCLES)]
    }

    /// Every circle finite with a positive radius (what a receiver accepts).
    pub fn is_valid(&self) -> bool {
        (self.len as usize) <= MAX_CIRCLES
            && self.as_slice().iter().all(|c| {
                c.center_m.iter().all(|v| v.is_finite())
                    && c.radius_m.is_finite()
                    && c.radius_m > 0.0
            })
    }
}

/// The detector's answer to a world tick: every robot's obstacles of `tick`
/// are published. In lockstep the plant waits for it before the next tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::SenseDone"))]
#[repr(C)]
pub struct SenseDone {
    pub header: Header,
    /// Circles published this tick, over all robots.
    pub circles: u32,
    /// Circles rejected as invalid so far (non-finite, impossible).
    pub rejected: u32,
}
const _: () = assert!(core::mem::size_of::<SenseDone>() == 40);

/// What an agent is doing. Integer codes on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Mode {
    /// Holding the formation (or tracking waypoints, for a master).
    Formation = 0,
    /// Master turning in place at a sharp corner; followers pause consensus.
    Turning = 1,
    /// Goal reached or laps done: holding position.
    Done = 2,
    /// One obstacle, strategy 1: a slave moves to the safe point.
    AvoidSlave = 3,
    /// One obstacle, strategy 2: the master re-plans through the safe point.
    AvoidMaster = 4,
    /// Two facing obstacles, formation passes as it is.
    Pass = 5,
    /// Two facing obstacles, narrower formation.
    Squeeze = 6,
    /// Two facing obstacles, single file.
    Queue = 7,
    /// Leader lost: holding position until it is back.
    HoldNoLeader = 8,
}

impl Mode {
    pub const ALL: [Mode; 9] = [
        Mode::Formation,
        Mode::Turning,
        Mode::Done,
        Mode::AvoidSlave,
        Mode::AvoidMaster,
        Mode::Pass,
        Mode::Squeeze,
        Mode::Queue,
        Mode::HoldNoLeader,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Mode::Formation => "formation",
            Mode::Turning => "turning",
            Mode::Done => "done",
            Mode::AvoidSlave => "avoid-slave",
            Mode::AvoidMaster => "avoid-master",
            Mode::Pass => "pass",
            Mode::Squeeze => "squeeze",
            Mode::Queue => "queue",
            Mode::HoldNoLeader => "hold-no-leader",
        }
    }
}

/// A mode code that no [`Mode`] has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("unknown mode code {0}")]
pub struct UnknownMode(pub u32);

/// A mode is written by its name (`avoid-slave`), in metrics and recordings.
impl serde::Serialize for Mode {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Mode {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        Mode::ALL
            .into_iter()
            .find(|m| m.name() == name)
            .ok_or_else(|| serde::de::Error::custom(format!("unknown mode {name:?}")))
    }
}

impl TryFrom<u32> for Mode {
    type Error = UnknownMode;
    fn try_from(code: u32) -> Result<Self, Self::Error> {
        Mode::ALL
            .into_iter()
            .find(|m| *m as u32 == code)
            .ok_or(UnknownMode(code))
    }
}

/// Orchestrator → its host gateway: start, signal or cut off a process on
/// another host (README *Across hosts*). Not part of the agent contract:
/// only formica's own orchestrator and gateway speak it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::HostRequest"))]
#[repr(C)]
pub struct HostRequest {
    /// +1 per request; a start's `seq` names that process in its events.
    pub seq: u64,
    /// One of the `HOST_*` request codes.
    pub op: u32,
    pub agent: u32,
    /// The host's index in the run's host list (0 is this host).
    pub host: u32,
    /// `HOST_START`: 1 to start with `--resume`. `HOST_SIGNAL`: the signal.
    pub arg: i32,
    /// `HOST_PARTITION`: how long, in ms.
    pub duration_ms: u64,
}
const _: () = assert!(core::mem::size_of::<HostRequest>() == 32);

/// Start agent `agent` on its host.
pub const HOST_START: u32 = 1;
/// Send signal `arg` to agent `agent`'s process.
pub const HOST_SIGNAL: u32 = 2;
/// Drop all of host `host`'s traffic for `duration_ms` (a partition).
pub const HOST_PARTITION: u32 = 3;
/// Kill host `host`: its daemon kills the run's processes there and exits.
pub const HOST_KILL: u32 = 4;

/// Host gateway → orchestrator: what became of a process on another host,
/// or of a whole host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "ipc", derive(ZeroCopySend))]
#[cfg_attr(feature = "ipc", type_name("formica::wire::HostEvent"))]
#[repr(C)]
pub struct HostEvent {
    /// The `seq` of the start request this is about (0 for a host event).
    pub seq: u64,
    /// One of the `HOST_EV_*` codes.
    pub kind: u32,
    pub agent: u32,
    pub host: u32,
    /// `HOST_EV_STARTED`: its pid there. `HOST_EV_EXITED`: its raw wait
    /// status (as `waitpid` gives it). `HOST_EV_FAILED`: 0.
    pub value: i32,
    /// `HOST_EV_FAILED`: why, NUL-padded.
    pub text: [u8; 232],
}
const _: () = assert!(core::mem::size_of::<HostEvent>() == 256);

impl Default for HostEvent {
    fn default() -> Self {
        Self {
            seq: 0,
            kind: 0,
            agent: 0,
            host: 0,
            value: 0,
            text: [0; 232],
        }
    }
}

impl HostEvent {
    pub fn text(&self) -> &str {
        let end = self.text.iter().position(|&b| b == 0).unwrap_or(232);
        std::str::from_utf8(&self.text[..end]).unwrap_or("")
    }

    pub fn with_text(mut self, text: &str) -> Self {
        let mut end = text.len().min(232);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        self.text = [0; 232];
        self.text[..end].copy_from_slice(&text.as_bytes()[..end]);
        self
    }
}

/// The process started (`value` = its pid on its host).
pub const HOST_EV_STARTED: u32 = 1;
/// The process ended (`value` = its raw wait status).
pub const HOST_EV_EXITED: u32 = 2;
/// It could not be started (`text` says why).
pub const HOST_EV_FAILED: u32 = 3;
/// The host's daemon is gone (its processes with it).
pub const HOST_EV_LOST: u32 = 4;
/// The host's daemon is back and has the run again.
pub const HOST_EV_BACK: u32 = 5;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn freshness_takes_newer_ticks_and_a_restarted_publishers() {
        let mut f = Freshness::default();
        let h = |tick, seq| Header::new(tick, seq, 0, 0);
        assert!(f.is_new(&h(0, 1)));
        f.take(0);
        assert!(!f.is_new(&h(0, 1)));
        assert!(f.is_new(&h(1, 2)));
        f.take(1);
        // A restarted publisher starts its sequence afresh and resumes at
        // tick 1, already taken from the old one: new all the same.
        assert!(f.is_new(&h(1, 1)));
        f.take(1);
        assert!(!f.is_new(&h(1, 2)));
        assert_eq!(f.last_tick(), Some(1));
        // Killed right after sending tick 0 and started again from the
        // scenario: tick 0 with the same sequence number, sent later. A
        // sample seen twice (same time too) stays old.
        let at = |tick, seq, ns| Header::new(tick, seq, 0, ns);
        let mut f = Freshness::default();
        assert!(f.is_new(&at(0, 1, 100)));
        f.take(0);
        assert!(!f.is_new(&at(0, 1, 100)));
        assert!(f.is_new(&at(0, 1, 900)));
        f.take(0);
        assert!(!f.is_new(&at(0, 1, 900)));
    }

    #[test]
    fn mode_codes_round_trip() {
        for m in Mode::ALL {
            assert_eq!(Mode::try_from(m as u32), Ok(m));
        }
        assert_eq!(Mode::try_from(99), Err(UnknownMode(99)));
    }

    #[test]
    fn slices_clamp_to_capacity() {
        let mut o = Obstacles {
            len: 1000,
            ..Default::default()
        };
        assert_eq!(o.as_slice().len(), MAX_CIRCLES);
        o.len = 2;
        assert_eq!(o.as_slice().len(), 2);
    }

    #[test]
    fn non_finite_measurement_is_detected() {
        let mut m = Measurement::default();
        assert!(m.is_finite());
        m.neighbours_len = 1;
        m.neighbours[0].rel_position_m[1] = f64::NAN;
        assert!(!m.is_finite());
    }
}
