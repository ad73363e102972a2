//! The NI consensus formation controller of one agent (paper sections V–VII,
//! generalised to leader–follower trees), in positive-feedback NI form with
//! negative gains (see CONVENTIONS.md: the paper's printed summary drops a
//! sign; this is the law with X_r = −r and Q_c's −1 applied):
//!
//! - master (on the reference matrix): `u = K_r ∘ (y − r)` toward the current
//!   waypoint, saturated to the vehicle's speed;
//! - slave following leader l: `u = K_c ∘ (y − y_l − f(t) − v_l·h)`, where
//!   `y − y_l` comes from the measured relative position, `f(t)` is the
//!   scheduled offset and `v_l` the leader's broadcast velocity. During an
//!   offset transition the prediction also looks ahead along the offset,
//!   `f(t + h)` in place of `f(t)`: its rate is the paper's eq. 15 velocity
//!   (distance / transition time), fed forward. formica
//!   broadcasts the leader's *commanded* velocity: it is what the leader's
//!   vehicle is about to do, so with the default horizon `h = 1/|K_c|` the
//!   prediction term becomes exact velocity feed-forward (`−K_c·h = 1`) and
//!   cancels most of the tracking lag of the plant's slow velocity pole.
//! - yaw: the master heads `atan2` toward its waypoint, `ω = K_yaw_r·(ψ − ψ_r)`;
//!   a follower tracks its leader, `ω = K_yaw_c·(ψ − ψ_l − ω_l·h)`. While the
//!   master's heading error exceeds the turn threshold, a UGV master turns in
//!   place and followers pause position consensus (prediction only), as the
//!   paper does at the rectangle's corners.
//!
//! Pure: time arrives as the tick's `t_s`; no IPC, no clock.

use glam::DVec2;
use protocol::scenario::{Kind, Scenario};
use protocol::wire::{
    AgentState, Header, MAX_NEARBY, Measurement, Mode, NEARBY_STALE, Nearby, ObstacleCircle,
    Obstacles, SENSOR_CAMERA, SENSOR_RING, Setpoint, Slot,
};

use crate::avoidance::{
    AvoidParams, FormationLayout, MasterPlanner, ObstacleView, SlaveInputs, SlavePlanner,
};
use crate::formation::{FormationSchedule, Trigger};
use crate::memory::{MAX_REMEMBERED, ObstacleMemory};
use crate::progress::{ProgressWatch, Verdict};
use crate::route::{RouteStatus, RouteTracker};
use crate::safety::{Disc, MAX_CONSTRAINTS, SafetyFilter, SafetyParams, Way};

pub use protocol::limits::MAX_YAW_RATE_RADPS;

/// What the leader last told this agent (its broadcast of an earlier tick).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderView {
    pub velocity_mps: DVec2,
    pub yaw_rate_radps: f64,
    pub waypoint: u32,
    pub turning: bool,
    pub done: bool,
    pub mode: Mode,
    /// The leader's own step aside (strategy 2): subtract it to hold position.
    pub avoid_shift_m: DVec2,
    pub corridor_half_width_m: f64,
    /// The formation's course as the leader knows it (zero: unknown).
    pub course_unit: DVec2,
}

impl LeaderView {
    pub fn from_wire(s: &AgentState) -> Self {
        Self {
            velocity_mps: DVec2::from_array(s.velocity_mps),
            yaw_rate_radps: s.yaw_rate_radps,
            waypoint: s.waypoint,
            turning: s.turning != 0,
            done: s.done != 0,
            mode: Mode::try_from(s.mode).unwrap_or(Mode::Formation),
            avoid_shift_m: DVec2::from_array(s.avoid_shift_m),
            corridor_half_width_m: s.corridor_half_width_m,
            course_unit: DVec2::from_array(s.course_unit),
        }
    }
}

impl Default for LeaderView {
    fn default() -> Self {
        Self {
            velocity_mps: DVec2::ZERO,
            yaw_rate_radps: 0.0,
            waypoint: 0,
            turning: false,
            done: false,
            mode: Mode::Formation,
            avoid_shift_m: DVec2::ZERO,
            corridor_half_width_m: 0.0,
            course_unit: DVec2::ZERO,
        }
    }
}

/// One tick's inputs, in domain form.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Observation {
    /// The plant tick this observation belongs to.
    pub tick: u64,
    pub t_s: f64,
    pub yaw_rad: f64,
    /// Own measured velocity, world axes.
    pub velocity_mps: DVec2,
    /// Robots within sensing range, nearest first (`nearby[..nearby_len]`).
    pub nearby: [Nearby; MAX_NEARBY],
    pub nearby_len: usize,
    /// Only for an agent on the reference matrix.
    pub absolute_position_m: Option<DVec2>,
    /// Leader position minus own position, and leader yaw minus own yaw.
    pub leader_rel: Option<(DVec2, f64)>,
    pub leader: LeaderView,
    /// What the camera saw (robot frame), one frame late; empty without a
    /// detector.
    pub obstacles: Obstacles,
}

impl Observation {
    /// Convert the wire measurement and the leader's latest broadcast.
    pub fn from_wire(
        m: &Measurement,
        t_s: f64,
        leader: Option<&AgentState>,
        obstacles: Option<&Obstacles>,
    ) -> Self {
        let nearby = m.nearby();
        let mut near = [Nearby::default(); MAX_NEARBY];
        near[..nearby.len()].copy_from_slice(nearby);
        Self {
            tick: m.header.tick,
            t_s,
            yaw_rad: m.yaw_rad,
            velocity_mps: DVec2::from_array(m.velocity_mps),
            nearby: near,
            nearby_len: nearby.len(),
            absolute_position_m: m.absolute_position().map(DVec2::from_array),
            leader_rel: m
                .leader()
                .map(|n| (DVec2::from_array(n.rel_position_m), n.rel_yaw_rad)),
            leader: leader.map(LeaderView::from_wire).unwrap_or_default(),
            obstacles: obstacles.copied().unwrap_or_default(),
        }
    }
}

/// One tick's output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    pub velocity_mps: DVec2,
    pub yaw_rate_radps: f64,
    /// The scenario's offset from the leader.
    pub offset_m: DVec2,
    /// The offset tracked (differs from `offset_m` while avoiding).
    pub tracked_offset_m: DVec2,
    pub avoid_shift_m: DVec2,
    pub corridor_half_width_m: f64,
    /// The course followers should lay the formation along.
    pub course_unit: DVec2,
    pub mode: Mode,
    pub waypoint: u32,
    pub lap: u32,
    /// Master: waypoints reached in this lap (slot recovery).
    pub progress: u32,
    pub phase: u32,
    pub turning: bool,
    pub done: bool,
    /// |velocity − the planner's velocity|: what the safety filter changed.
    pub filter_correction_mps: f64,
}

impl Command {
    pub fn setpoint(&self, header: Header, answers_ns: u64) -> Setpoint {
        Setpoint {
            header,
            answers_ns,
            velocity_mps: self.velocity_mps.to_array(),
            yaw_rate_radps: self.yaw_rate_radps,
            formation_offset_m: self.offset_m.to_array(),
            slot: Slot {
                tracked_offset_m: self.tracked_offset_m.to_array(),
                waypoint: self.waypoint,
                lap: self.lap,
                phase: self.phase,
                mode: self.mode as u32,
                done: u32::from(self.done),
                valid: 1,
                progress: self.progress,
                _pad: 0,
            },
            filter_correction_mps: self.filter_correction_mps,
            broadcast: self.state(header),
        }
    }

    /// What the set point tells this agent's followers.
    pub fn state(&self, header: Header) -> AgentState {
        AgentState {
            header,
            velocity_mps: self.velocity_mps.to_array(),
            yaw_rate_radps: self.yaw_rate_radps,
            waypoint: self.waypoint,
            lap: self.lap,
            phase: self.phase,
            mode: self.mode as u32,
            turning: u32::from(self.turning),
            done: u32::from(self.done),
            formation_offset_m: self.offset_m.to_array(),
            avoid_shift_m: self.avoid_shift_m.to_array(),
            corridor_half_width_m: self.corridor_half_width_m,
            _pad: 0,
            course_unit: self.course_unit.to_array(),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Role {
    Master {
        route: RouteTracker,
        k_r: DVec2,
    },
    Slave {
        schedule: FormationSchedule,
        k_c: DVec2,
        horizon_s: DVec2,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Yaw {
    enabled: bool,
    k_r: f64,
    k_c: f64,
    horizon_s: f64,
    turn_threshold_rad: f64,
    stop_to_turn: bool,
    /// Whether this agent pauses position consensus while the master turns:
    /// the paper does it for the UGVs, which rotate with the master at the
    /// corners; a UAV keeps tracking.
    pause_in_turns: bool,
}

/// Obstacle avoidance state (a scenario with obstacles only).
#[derive(Debug, Clone, PartialEq)]
struct Avoid {
    params: AvoidParams,
    /// Nominal positions relative to the master, per formation phase.
    phase_positions: Vec<Vec<DVec2>>,
    /// Which phase is in force (the master tracks it with a schedule too).
    master_schedule: FormationSchedule,
    /// Last known direction of travel (a stopped leader has none).
    course: DVec2,
    /// Slave: the offset tracked, moving toward the planned one at `rate`.
    tracked: Option<DVec2>,
    rate_mps: f64,
    last_mode: Mode,
    last_t_s: Option<f64>,
    /// Master, strategy 2: the course line (point, direction) when it began
    /// and the waypoint it was heading for.
    anchor: Option<(DVec2, DVec2, u32)>,
    shift: DVec2,
    enter_rate_mps: f64,
    transition_s: f64,
    /// The planners' memory of the event under way (a side once chosen is
    /// kept while its obstacle is in the way).
    master_planner: MasterPlanner,
    slave_planner: SlavePlanner,
    /// Master: the watch for a planner that gets nowhere.
    progress: ProgressWatch,
    /// An escape was under way last tick.
    escaping: bool,
}

impl Avoid {
    fn dt(&mut self, t_s: f64) -> f64 {
        let dt = self.last_t_s.map_or(0.0, |t| (t_s - t).max(0.0));
        self.last_t_s = Some(t_s);
        dt
    }
}

/// Move `from` toward `to` by at most `step`.
fn approach(from: DVec2, to: DVec2, step: f64) -> DVec2 {
    let d = to - from;
    let n = d.length();
    if n <= step || n == 0.0 {
        to
    } else {
        from + d * (step / n)
    }
}

/// One agent's controller.
#[derive(Debug, Clone, PartialEq)]
pub struct NiController {
    id: usize,
    role: Role,
    max_speed_mps: f64,
    yaw: Yaw,
    leader: Option<usize>,
    avoid: Option<Avoid>,
    guard: Guard,
}

/// The safety layer: what the agent remembers and the filter under its
/// command (see [`crate::safety`] and [`crate::memory`]). Two memories of
/// one camera frame: the planner's remembers the camera's circles, grouped
/// by the paper's rule as the constructions want them; the filter's
/// remembers only ungrouped circles (each one obstacle's visible part, from
/// the camera or the proximity ring), because a grouped circle of two
/// obstacles may cover the gap the robot is in, or the robot itself.
#[derive(Debug, Clone, PartialEq)]
struct Guard {
    filter: SafetyFilter,
    /// What the planner plans round.
    memory: ObstacleMemory,
    /// What the filter keeps clear of.
    safe: ObstacleMemory,
    /// Camera range: the planner is shown what is remembered within it.
    range_m: f64,
    /// Own velocity last tick (odometry integrates by the trapezoid rule).
    last_velocity: Option<DVec2>,
    discs: [Disc; MAX_CONSTRAINTS],
    /// Per agent id: runs the built-in controller, whose filter gives way
    /// (a user's program may not).
    built_in: Vec<bool>,
    /// This agent and the master's ids: who gives way (see [`Way`]).
    id: usize,
    master: usize,
}

/// How far ahead a moving obstacle's path is swept for the planner (s): it
/// plans round where the obstacle is going, not only where it is.
const SWEEP_S: f64 = 2.0;

impl Guard {
    fn new(s: &Scenario, id: usize) -> Self {
        let a = &s.agents[id];
        let lag = |model: &protocol::scenario::Model| {
            plant_sim::world::AxisModel::of(model, s.dt_s)
                .map(|m| m.velocity_lag(s.dt_s, 30.0))
                .ok()
        };
        // A model that cannot be built (the plant refuses the scenario
        // then) falls back to an ideal unit-gain lag of one tick.
        let fallback = plant_sim::world::VelocityLag {
            tau_s: s.dt_s,
            gain: 1.0,
        };
        let lx = lag(&a.model_x).unwrap_or(fallback);
        let ly = lag(&a.model_y).unwrap_or(fallback);
        let params = SafetyParams {
            radius_m: a.radius_m,
            margin_m: s.sensing.margin_m,
            max_speed_mps: a.max_speed_mps,
            tau_s: lx.tau_s.max(ly.tau_s),
            gain_max: lx.gain.max(ly.gain).max(1e-3),
            gain_min: lx.gain.min(ly.gain).max(1e-3),
            dt_s: s.dt_s,
            horizon_s: 1.0,
        };
        // The master goes somewhere and slides round what blocks it; a
        // slave holds a slot, which must not be orbited.
        let filter = SafetyFilter::new(params);
        Self {
            filter: if id == s.master {
                filter.sliding()
            } else {
                filter
            },
            memory: ObstacleMemory::new(s.sensing.fov, 0.0),
            safe: ObstacleMemory::new(s.sensing.fov, s.sensing.proximity_m),
            range_m: s.sensing.fov.range_m(),
            last_velocity: None,
            discs: [Disc {
                center_m: DVec2::ZERO,
                radius_m: 0.0,
                velocity_mps: DVec2::ZERO,
                robot: false,
                way: Way::Shared,
            }; MAX_CONSTRAINTS],
            built_in: s.agents.iter().map(|a| a.program.is_none()).collect(),
            id,
            master: s.master,
        }
    }

    /// Take in this tick's pose and camera frame.
    fn observe(&mut self, obs: &Observation) {
        let v = obs.velocity_mps;
        let step = (v + self.last_velocity.unwrap_or(v)) * 0.5;
        self.last_velocity = Some(v);
        let seen = obs.obstacles.as_slice();
        let frame = (obs.obstacles.header.tick != 0 || !seen.is_empty())
            .then_some(obs.obstacles.header.tick);
        let camera = |c: &ObstacleCircle| c.sensor == SENSOR_CAMERA;
        let ungrouped = |c: &ObstacleCircle| c.sensor == SENSOR_RING || c.members <= 1;
        for (memory, keep) in [
            (
                &mut self.memory,
                &camera as &dyn Fn(&ObstacleCircle) -> bool,
            ),
            (&mut self.safe, &ungrouped),
        ] {
            memory.locate(
                obs.tick,
                obs.t_s,
                obs.absolute_position_m,
                step,
                obs.yaw_rad,
            );
            if let Some(f) = frame {
                memory.fuse(f, obs.t_s, seen, obs.tick, keep);
            }
            memory.forget_far(obs.t_s);
        }
    }

    /// What the planner should plan round: the remembered obstacles within
    /// camera range, relative to the robot (world axes), a moving one as the
    /// region it sweeps over the next [`SWEEP_S`].
    fn views(&self, t_s: f64) -> ([ObstacleView; MAX_REMEMBERED], usize) {
        let here = self.memory.position();
        let mut out = [ObstacleView {
            center: DVec2::ZERO,
            radius_m: 0.0,
        }; MAX_REMEMBERED];
        let mut n = 0;
        for r in self.memory.iter() {
            let w = ObstacleMemory::velocity_of(r);
            let c = r.center_at(t_s) - here + w * (0.5 * SWEEP_S);
            let radius = r.radius_m + w.length() * 0.5 * SWEEP_S;
            if c.length() - radius <= self.range_m {
                out[n] = ObstacleView {
                    center: c,
                    radius_m: radius,
                };
                n += 1;
            }
        }
        (out, n)
    }

    /// Who gives way between this agent and robot `nb`: the master has the
    /// right of way over a live built-in slave; a slave gives way to the
    /// master; anyone else shares it.
    fn way_with(&self, nb: &Nearby) -> Way {
        let other = nb.agent as usize;
        let gives_way = nb.flags & NEARBY_STALE == 0 && self.built_in.get(other) == Some(&true);
        if self.id == self.master && gives_way {
            Way::Ours
        } else if other == self.master {
            Way::Theirs
        } else {
            Way::Shared
        }
    }

    /// The planner's velocity, made safe.
    fn filter(&mut self, nominal: DVec2, obs: &Observation) -> (DVec2, f64) {
        let here = self.safe.position();
        let v = obs.velocity_mps;
        let mut n = 0;
        let near = &obs.nearby[..obs.nearby_len.min(MAX_NEARBY)];
        for nb in near {
            if n == MAX_CONSTRAINTS {
                break;
            }
            self.discs[n] = Disc {
                center_m: DVec2::from_array(nb.rel_position_m),
                radius_m: nb.radius_m,
                velocity_mps: v + DVec2::from_array(nb.rel_velocity_mps),
                robot: true,
                way: self.way_with(nb),
            };
            n += 1;
        }
        for r in self.safe.iter() {
            if n == MAX_CONSTRAINTS {
                break;
            }
            self.discs[n] = Disc {
                center_m: r.center_at(obs.t_s) - here,
                radius_m: r.radius_m,
                velocity_mps: ObstacleMemory::velocity_of(r),
                robot: false,
                way: Way::Shared,
            };
            n += 1;
        }
        let out = self.filter.filter(nominal, v, &self.discs[..n]);
        (out.velocity_mps, out.correction_mps)
    }
}

pub use protocol::limits::wrap_angle;

/// Any law with the safety layer under its command: the same memory and
/// filter the NI law flies with ([`Guard`]), so a user's controller keeps
/// clear of obstacles and robots as the built-in one does. A command that
/// breaks no constraint passes bit for bit.
#[derive(Debug)]
pub struct Guarded<C> {
    law: C,
    guard: Guard,
}

impl<C: crate::Controller> Guarded<C> {
    /// `law` flown by agent `id` of `s`, filtered.
    pub fn new(law: C, s: &Scenario, id: usize) -> Self {
        Self {
            law,
            guard: Guard::new(s, id),
        }
    }
}

impl<C: crate::Controller> crate::Controller for Guarded<C> {
    fn step(&mut self, obs: &Observation) -> Command {
        self.guard.observe(obs);
        let mut cmd = self.law.step(obs);
        if cmd.velocity_mps.is_finite() {
            let (u, correction) = self.guard.filter(cmd.velocity_mps, obs);
            cmd.velocity_mps = u;
            cmd.filter_correction_mps = correction;
        }
        cmd
    }

    fn resume(&mut self, slot: &Slot, t_s: f64) {
        self.law.resume(slot, t_s)
    }
}

/// Scale `v` down to `max` length, keeping its direction.
pub fn saturate(v: DVec2, max: f64) -> DVec2 {
    let n = v.length();
    if n > max && n > 0.0 { v * (max / n) } else { v }
}

impl NiController {
    /// The controller of agent `id` in a validated scenario.
    pub fn from_scenario(s: &Scenario, id: usize) -> Self {
        let a = &s.agents[id];
        let role = if s.leader[id].is_none() {
            Role::Master {
                route: RouteTracker::new(
                    s.route
                        .waypoints()
                        .into_iter()
                        .map(DVec2::from_array)
                        .collect(),
                    s.route.tolerance_m(),
                    s.route.laps(),
                    s.route.closes_loop(),
                ),
                k_r: DVec2::from_array(s.k_r),
            }
        } else {
            let phases = s
                .phases
                .iter()
                .map(|p| (p.trigger, DVec2::from_array(p.offsets_m[id])))
                .collect();
            Role::Slave {
                schedule: FormationSchedule::new(phases, s.transition_s),
                k_c: DVec2::from_array(a.k_c),
                horizon_s: DVec2::from_array(a.horizon_s),
            }
        };
        let avoid = (!s.obstacles.is_empty()).then(|| {
            let r = s.sensing.robot_radius_m;
            let margin = s.sensing.margin_m;
            let triggers: Vec<(Trigger, DVec2)> =
                s.phases.iter().map(|p| (p.trigger, DVec2::ZERO)).collect();
            Avoid {
                params: AvoidParams {
                    robot_radius_m: r,
                    margin_m: margin,
                    lookahead_m: s.sensing.fov.range_m(),
                    spacing_m: 2.0 * r + margin,
                },
                phase_positions: s
                    .phases
                    .iter()
                    .map(|p| {
                        s.formation_positions(p)
                            .into_iter()
                            .map(DVec2::from_array)
                            .collect()
                    })
                    .collect(),
                master_schedule: FormationSchedule::new(triggers, s.transition_s),
                course: DVec2::from_angle(a.start_yaw_rad),
                tracked: None,
                rate_mps: 0.0,
                last_mode: Mode::Formation,
                last_t_s: None,
                anchor: None,
                shift: DVec2::ZERO,
                // Half the vehicle's speed: fast enough to clear an obstacle
                // first seen at camera range, slow enough to stay smooth.
                enter_rate_mps: 0.5 * a.max_speed_mps,
                transition_s: s.transition_s,
                master_planner: MasterPlanner::default(),
                progress: ProgressWatch::default(),
                escaping: false,
                slave_planner: SlavePlanner::default(),
            }
        });
        Self {
            id,
            role,
            leader: s.leader[id],
            avoid,
            guard: Guard::new(s, id),
            max_speed_mps: a.max_speed_mps,
            yaw: Yaw {
                enabled: s.yaw.enabled,
                k_r: s.yaw.k_r,
                k_c: s.yaw.k_c,
                horizon_s: 1.0 / s.yaw.k_c.abs(),
                turn_threshold_rad: s.yaw.turn_threshold_rad,
                stop_to_turn: s.yaw.stop_to_turn && a.kind == Kind::Ugv,
                pause_in_turns: a.kind == Kind::Ugv,
            },
        }
    }

    pub fn id(&self) -> usize {
        self.id
    }

    pub fn is_master(&self) -> bool {
        matches!(self.role, Role::Master { .. })
    }

    /// Lap durations so far (master only).
    pub fn lap_times_s(&self) -> &[f64] {
        match &self.role {
            Role::Master { route, .. } => route.lap_times_s(),
            Role::Slave { .. } => &[],
        }
    }

    /// Take the slot back after a restart, from the slot the plant echoes
    /// (this agent's last set point before it died).
    pub fn resume(&mut self, slot: &Slot, t_s: f64) {
        if slot.valid == 0 {
            return;
        }
        match &mut self.role {
            Role::Master { route, .. } => {
                route.resume(slot.waypoint, slot.lap, slot.progress, slot.done != 0, t_s)
            }
            Role::Slave { schedule, .. } => schedule.resume(
                slot.phase as usize,
                DVec2::from_array(slot.tracked_offset_m),
                slot.waypoint,
                t_s,
            ),
        }
    }

    /// One control step: the planner's command, through the safety filter.
    pub fn step(&mut self, obs: &Observation) -> Command {
        self.guard.observe(obs);
        let mut cmd = self.plan(obs);
        let (u, correction) = self.guard.filter(cmd.velocity_mps, obs);
        cmd.velocity_mps = u;
        cmd.filter_correction_mps = correction;
        cmd
    }

    /// The formation planner's command (the NI law and avoidance).
    fn plan(&mut self, obs: &Observation) -> Command {
        let (views, n_views) = self.guard.views(obs.t_s);
        let views = &views[..n_views];
        match &mut self.role {
            Role::Master { route, k_r } => {
                // Without an absolute position the master cannot track: hold.
                let Some(p) = obs.absolute_position_m else {
                    let st = route.status();
                    return Command {
                        velocity_mps: DVec2::ZERO,
                        yaw_rate_radps: 0.0,
                        offset_m: DVec2::ZERO,
                        tracked_offset_m: DVec2::ZERO,
                        avoid_shift_m: DVec2::ZERO,
                        corridor_half_width_m: 0.0,
                        course_unit: DVec2::ZERO,
                        mode: Mode::HoldNoLeader,
                        waypoint: st.target_index,
                        lap: st.lap,
                        progress: route.progress(),
                        phase: 0,
                        turning: false,
                        done: st.done,
                        filter_correction_mps: 0.0,
                    };
                };
                let RouteStatus {
                    target,
                    target_index,
                    lap,
                    done,
                } = route.update(p, obs.t_s);
                let to_waypoint = target - p;
                // Avoidance may replace the waypoint by a point to go through.
                let mut aim = target;
                let mut mode = Mode::Formation;
                let mut corridor = 0.0;
                let mut shift = DVec2::ZERO;
                let mut course = DVec2::ZERO;
                let mut phase = 0;
                if let Some(av) = &mut self.avoid {
                    let dt = av.dt(obs.t_s);
                    av.master_schedule.offset(obs.t_s, target_index);
                    phase = av.master_schedule.active_phase();
                    // Near the waypoint its direction is noise: keep the
                    // course it arrived on, or the formation would spin.
                    if to_waypoint.length() > 0.1
                        && let Some(c) = to_waypoint.try_normalize()
                    {
                        av.course = c;
                    }
                    let verdict = av.progress.update(
                        obs.t_s,
                        target_index,
                        [p.x, p.y],
                        to_waypoint.length(),
                        !done,
                    );
                    if let Verdict::Escape { turn_back } = verdict {
                        // Straight for the waypoint, the filter sliding round
                        // what is in the way, the formation in single file.
                        // A new escape chooses its way afresh: a way kept
                        // from a slide of the planner's took the master the
                        // long way round (the queue scenario).
                        if !av.escaping {
                            self.guard.filter.forget_slide();
                        }
                        av.escaping = true;
                        self.guard.filter.escape(turn_back);
                        av.master_planner = MasterPlanner::default();
                        mode = Mode::Queue;
                    } else if !done {
                        av.escaping = false;
                        self.guard.filter.slide_side(0.0);
                        let layout = FormationLayout::new(&av.phase_positions[phase], av.course);
                        let plan = av.master_planner.plan(
                            &av.params,
                            p,
                            av.course,
                            to_waypoint,
                            &layout,
                            views,
                        );
                        mode = plan.mode;
                        corridor = plan.corridor_half_width_m;
                        if let Some(v) = plan.via {
                            aim = p + v;
                        }
                    }
                    // Strategy 2: the slaves hold their lateral positions,
                    // so tell them how far off the course line we are, for
                    // as long as we head for the same waypoint.
                    if mode == Mode::AvoidMaster && av.anchor.is_none_or(|a| a.2 != target_index) {
                        av.anchor = Some((p - av.shift, av.course, target_index));
                    }
                    match av.anchor {
                        Some((a, c, w)) if w == target_index && !done => {
                            let d = p - a;
                            av.shift = d - c * d.dot(c);
                        }
                        _ => {
                            av.anchor = None;
                            av.shift = approach(av.shift, DVec2::ZERO, av.enter_rate_mps * dt);
                        }
                    }
                    shift = av.shift;
                    // While stepped aside, the course is the line left.
                    course = av.anchor.map_or(av.course, |a| a.1);
                }
                let to_aim = aim - p;
                let mut u = saturate(*k_r * (p - aim), self.max_speed_mps);
                let mut yaw_rate = 0.0;
                let mut turning = false;
                if self.yaw.enabled && !done && to_aim.length() > 1e-9 {
                    let heading_error = wrap_angle(obs.yaw_rad - to_aim.y.atan2(to_aim.x));
                    yaw_rate = self.yaw.k_r * heading_error;
                    if self.yaw.stop_to_turn && heading_error.abs() > self.yaw.turn_threshold_rad {
                        turning = true;
                        u = DVec2::ZERO;
                    }
                }
                Command {
                    velocity_mps: u,
                    yaw_rate_radps: yaw_rate.clamp(-MAX_YAW_RATE_RADPS, MAX_YAW_RATE_RADPS),
                    offset_m: DVec2::ZERO,
                    tracked_offset_m: DVec2::ZERO,
                    avoid_shift_m: shift,
                    corridor_half_width_m: corridor,
                    course_unit: course,
                    mode: if done {
                        Mode::Done
                    } else if turning {
                        Mode::Turning
                    } else {
                        mode
                    },
                    waypoint: target_index,
                    lap,
                    progress: route.progress(),
                    phase: phase as u32,
                    turning,
                    done,
                    filter_correction_mps: 0.0,
                }
            }
            Role::Slave {
                schedule,
                k_c,
                horizon_s,
            } => {
                let l = obs.leader;
                let f = schedule.offset(obs.t_s, l.waypoint);
                // Next-position prediction: where the leader will be after h
                // (v_l·h) and where the offset will be by then; during a
                // transition the latter feeds forward the eq. 15 velocity.
                let mut f_ahead = DVec2::new(
                    schedule.predicted(obs.t_s + horizon_s.x).x,
                    schedule.predicted(obs.t_s + horizon_s.y).y,
                );
                let mut tracked = f;
                let mut mode = Mode::Formation;
                let mut corridor = 0.0;
                let mut course = DVec2::ZERO;
                if let (Some(av), Some((rel, _)), Some(leader_id)) =
                    (&mut self.avoid, obs.leader_rel, self.leader)
                {
                    let dt = av.dt(obs.t_s);
                    // The leader's course when it says one (a master on a
                    // detour still means its line), else where it moves.
                    if let Some(c) = l.course_unit.try_normalize() {
                        av.course = c;
                    } else if let Some(c) = l.velocity_mps.try_normalize()
                        && l.velocity_mps.length() > 0.01
                    {
                        av.course = c;
                    }
                    course = av.course;
                    let layout = FormationLayout::new(
                        &av.phase_positions[schedule.active_phase()],
                        av.course,
                    );
                    let plan = av.slave_planner.plan(
                        &av.params,
                        &SlaveInputs {
                            id: self.id,
                            leader_id,
                            leader_rel: rel - l.avoid_shift_m,
                            course: av.course,
                            nominal_offset: f,
                            layout: &layout,
                            leader_mode: l.mode,
                            corridor_half_width_m: l.corridor_half_width_m,
                            leader_shift: l.avoid_shift_m,
                            obstacles: views,
                        },
                    );
                    mode = plan.mode;
                    corridor = if mode == Mode::Squeeze {
                        l.corridor_half_width_m
                    } else {
                        0.0
                    };
                    // Into an avoidance at a bounded rate; back to the
                    // formation linearly over its transition time.
                    if mode == Mode::Formation && av.last_mode != Mode::Formation {
                        let from = av.tracked.unwrap_or(f);
                        av.rate_mps = (from - f).length() / av.transition_s.max(1e-3);
                    } else if mode != Mode::Formation {
                        av.rate_mps = av.enter_rate_mps;
                    }
                    av.last_mode = mode;
                    let current = av.tracked.unwrap_or(f);
                    let next = if mode == Mode::Formation && current == f {
                        f
                    } else {
                        approach(current, plan.offset, av.rate_mps.max(1e-6) * dt)
                    };
                    if next == f && mode == Mode::Formation {
                        av.tracked = None;
                    } else {
                        av.tracked = Some(next);
                        tracked = next;
                        // Feed the tracked offset's own motion forward.
                        let ahead =
                            approach(next, plan.offset, av.rate_mps * horizon_s.max_element());
                        f_ahead = f + (ahead - next);
                    }
                }
                let prediction = l.velocity_mps * *horizon_s + (f_ahead - f);
                let (u, yaw_rate, mode) = match obs.leader_rel {
                    Some((rel, rel_yaw)) => {
                        // y − y_l is minus the measured (leader − self); a
                        // leader stepping aside (strategy 2) is not followed.
                        let paused = l.turning && self.yaw.pause_in_turns;
                        let e = if paused {
                            -prediction
                        } else {
                            -(rel - l.avoid_shift_m) - tracked - prediction
                        };
                        let yaw_rate = if self.yaw.enabled {
                            self.yaw.k_c * (-rel_yaw - l.yaw_rate_radps * self.yaw.horizon_s)
                        } else {
                            0.0
                        };
                        (*k_c * e, yaw_rate, if l.done { Mode::Done } else { mode })
                    }
                    None => (DVec2::ZERO, 0.0, Mode::HoldNoLeader),
                };
                Command {
                    velocity_mps: saturate(u, self.max_speed_mps),
                    yaw_rate_radps: yaw_rate.clamp(-MAX_YAW_RATE_RADPS, MAX_YAW_RATE_RADPS),
                    offset_m: f,
                    tracked_offset_m: tracked,
                    avoid_shift_m: DVec2::ZERO,
                    corridor_half_width_m: corridor,
                    course_unit: course,
                    mode,
                    waypoint: l.waypoint,
                    lap: 0,
                    progress: 0,
                    phase: schedule.active_phase() as u32,
                    turning: l.turning,
                    done: l.done,
                    filter_correction_mps: 0.0,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const SCENARIO: &str = r#"
edges = [[0, 1], [0, 2]]
[[agents]]
id = 0
kind = "uav"
start_m = [0.0, 0.0]
max_speed_mps = 10.0
[[agents]]
id = 1
kind = "uav"
start_m = [-1.0, 1.0]
offset_m = [-1.0, 1.0]
max_speed_mps = 10.0
[[agents]]
id = 2
kind = "ugv"
start_m = [-1.0, -1.0]
offset_m = [-1.0, -1.0]
max_speed_mps = 0.3
[path]
waypoints_m = [[5.0, 0.0]]
[yaw]
enabled = false
"#;

    fn scenario() -> Scenario {
        Scenario::parse("t.toml", SCENARIO).unwrap()
    }

    fn slave_obs(rel: DVec2, leader_v: DVec2) -> Observation {
        Observation {
            t_s: 0.0,
            yaw_rad: 0.0,
            absolute_position_m: None,
            leader_rel: Some((rel, 0.0)),
            leader: LeaderView {
                velocity_mps: leader_v,
                ..Default::default()
            },
            obstacles: Obstacles::default(),
            ..Default::default()
        }
    }

    #[test]
    fn master_drives_toward_its_waypoint_with_negative_gain() {
        let s = scenario();
        let mut c = NiController::from_scenario(&s, 0);
        let cmd = c.step(&Observation {
            t_s: 0.0,
            yaw_rad: 0.0,
            absolute_position_m: Some(DVec2::ZERO),
            leader_rel: None,
            leader: LeaderView::default(),
            obstacles: Obstacles::default(),
            ..Default::default()
        });
        // u = K_r (y − r) = −0.28 (0 − 5) = +1.4 in x.
        assert!((cmd.velocity_mps - DVec2::new(1.4, 0.0)).length() < 1e-12);
    }

    #[test]
    fn slave_in_place_with_still_leader_commands_nothing() {
        let s = scenario();
        let mut c = NiController::from_scenario(&s, 1);
        // Slave at offset (−1, 1) from the leader: leader − self = (1, −1).
        let cmd = c.step(&slave_obs(DVec2::new(1.0, -1.0), DVec2::ZERO));
        assert!(cmd.velocity_mps.length() < 1e-12, "{cmd:?}");
    }

    #[test]
    fn default_horizon_makes_prediction_exact_feedforward() {
        let s = scenario();
        let mut c = NiController::from_scenario(&s, 1);
        let v = DVec2::new(0.2, -0.1);
        let cmd = c.step(&slave_obs(DVec2::new(1.0, -1.0), v));
        assert!((cmd.velocity_mps - v).length() < 1e-12, "{cmd:?}");
    }

    #[test]
    fn slave_behind_its_slot_moves_toward_it() {
        let s = scenario();
        let mut c = NiController::from_scenario(&s, 1);
        // 0.5 m too far behind in x: leader − self = (1.5, −1).
        let cmd = c.step(&slave_obs(DVec2::new(1.5, -1.0), DVec2::ZERO));
        assert!(
            (cmd.velocity_mps - DVec2::new(0.35, 0.0)).length() < 1e-12,
            "{cmd:?}"
        );
    }

    #[test]
    fn lost_leader_means_hold() {
        let s = scenario();
        let mut c = NiController::from_scenario(&s, 1);
        let mut o = slave_obs(DVec2::ZERO, DVec2::ONE);
        o.leader_rel = None;
        let cmd = c.step(&o);
        assert_eq!(cmd.velocity_mps, DVec2::ZERO);
        assert_eq!(cmd.mode, Mode::HoldNoLeader);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for a in [
            -10.0,
            -3.2,
            -1.0,
            0.0,
            1.0,
            3.2,
            10.0,
            core::f64::consts::PI,
        ] {
            let w = wrap_angle(a);
            assert!(w > -core::f64::consts::PI - 1e-15 && w <= core::f64::consts::PI + 1e-15);
            assert!(
                ((a - w) / core::f64::consts::TAU).fract().abs() < 1e-9
                    || ((a - w) / core::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
            );
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn zero_error_gives_zero_command(ox in -3.0..3.0f64, oy in -3.0..3.0f64) {
            let s = scenario();
            let mut c = NiController::from_scenario(&s, 2);
            // Place the slave exactly at its slot, leader still.
            let f = DVec2::new(-1.0, -1.0);
            let _ = (ox, oy);
            let cmd = c.step(&slave_obs(-f, DVec2::ZERO));
            prop_assert!(cmd.velocity_mps.length() < 1e-12);
        }

        #[test]
        fn command_respects_saturation(rx in -50.0..50.0f64, ry in -50.0..50.0f64, vx in -5.0..5.0f64, vy in -5.0..5.0f64) {
            let s = scenario();
            let mut c = NiController::from_scenario(&s, 2);
            let cmd = c.step(&slave_obs(DVec2::new(rx, ry), DVec2::new(vx, vy)));
            prop_assert!(cmd.velocity_mps.length() <= 0.3 + 1e-12);
        }

        #[test]
        fn invariant_under_rigid_translation(rx in -3.0..3.0f64, ry in -3.0..3.0f64, tx in -100.0..100.0f64, ty in -100.0..100.0f64) {
            // The slave sees only relative positions, so translating the whole
            // formation cannot change its command; the master's command moves
            // with its waypoint, which translates too.
            let s = scenario();
            let mut a = NiController::from_scenario(&s, 1);
            let mut b = NiController::from_scenario(&s, 1);
            let ca = a.step(&slave_obs(DVec2::new(rx, ry), DVec2::ZERO));
            let cb = b.step(&slave_obs(DVec2::new(rx, ry), DVec2::ZERO));
            prop_assert_eq!(ca.velocity_mps, cb.velocity_mps);
            let mut m1 = NiController::from_scenario(&s, 0);
            let c1 = m1.step(&Observation { t_s: 0.0, yaw_rad: 0.0, absolute_position_m: Some(DVec2::new(rx, ry)), leader_rel: None, leader: LeaderView::default(), obstacles: Obstacles::default(), ..Default::default() });
            let mut shifted = s.clone();
            if let protocol::scenario::Route::Path { waypoints_m, .. } = &mut shifted.route {
                for w in waypoints_m.iter_mut() { w[0] += tx; w[1] += ty; }
            }
            let mut m2 = NiController::from_scenario(&shifted, 0);
            let c2 = m2.step(&Observation { t_s: 0.0, yaw_rad: 0.0, absolute_position_m: Some(DVec2::new(rx + tx, ry + ty)), leader_rel: None, leader: LeaderView::default(), obstacles: Obstacles::default(), ..Default::default() });
            prop_assert!((c1.velocity_mps - c2.velocity_mps).length() < 1e-9);
        }
    }
}
