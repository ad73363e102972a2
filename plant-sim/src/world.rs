//! The world stepper: every robot's dynamics, the only owner of true state.
//!
//! Each robot has three independent axes (x, y: velocity set point → position;
//! yaw: yaw-rate set point → yaw), each a discretised (ZOH) plant stepped from
//! flat arrays. The models are deviation models (CONVENTIONS.md):
//! `y = p0 + P(s)·u` from a zero initial state, so a robot starts exactly at
//! its scenario pose. Set points are saturated here too — the vehicle's
//! velocity controller cannot exceed its limit whatever it is told.
//!
//! Pure: no IPC, no clock; one call to [`World::step`] is one tick of `dt`.

use protocol::scenario::{Model, Scenario};
use std::cell::RefCell;

use protocol::wire::{
    Header, MAX_NEIGHBOURS, MEAS_HAS_ABSOLUTE, MEAS_HAS_LEADER, Measurement, Neighbour, RobotState,
};

use crate::models;
use crate::proximity::Proximity;
use crate::ss::StateSpace;

pub use protocol::limits::MAX_YAW_RATE_RADPS;

/// A model could not be built for a robot.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error("agent {agent}: {axis} model {name:?}: {reason}")]
    Model {
        agent: usize,
        axis: &'static str,
        name: String,
        reason: String,
    },
}

/// One discretised axis in flat arrays: `x⁺ = Ad x + Bd u`, `y = C x + D u`,
/// and the rate `ẏ = (C A) x + (C B) u` for velocity read-outs.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisModel {
    n: usize,
    ad: Vec<f64>,
    bd: Vec<f64>,
    c: Vec<f64>,
    d: f64,
    ca: Vec<f64>,
    cb: f64,
}

impl AxisModel {
    /// Discretise a scenario's model (named or inline) at `dt`.
    pub fn of(model: &Model, dt: f64) -> Result<Self, String> {
        let tf = models::resolve(model).map_err(|e| e.to_string())?;
        let ss = StateSpace::controllable(&tf);
        let dss = ss.discretize_zoh(dt).map_err(|e| e.to_string())?;
        let flat = dss.to_flat();
        let n = flat.n;
        let a = ss.a();
        let b = ss.b();
        let c = ss.c();
        let ca: Vec<f64> = (0..n)
            .map(|j| (0..n).map(|i| c[i] * a[(i, j)]).sum())
            .collect();
        let cb: f64 = (0..n).map(|i| c[i] * b[i]).sum();
        Ok(Self {
            n,
            ad: flat.ad,
            bd: flat.bd,
            c: flat.c,
            d: flat.d,
            ca,
            cb,
        })
    }

    pub fn order(&self) -> usize {
        self.n
    }

    fn output(&self, x: &[f64], u: f64) -> f64 {
        self.d * u + self.c.iter().zip(x).map(|(c, x)| c * x).sum::<f64>()
    }

    fn rate(&self, x: &[f64], u: f64) -> f64 {
        self.cb * u + self.ca.iter().zip(x).map(|(c, x)| c * x).sum::<f64>()
    }

    /// How this axis's velocity follows a velocity set point, fitted as a
    /// first-order lag `v̇ = (g·u − v)/τ` to its unit step response over
    /// `horizon_s`: `g` is the response's peak, `τ` the time it first
    /// reaches 63 % of it. What the safety filter plans its braking with.
    pub fn velocity_lag(&self, dt_s: f64, horizon_s: f64) -> VelocityLag {
        let steps = (horizon_s / dt_s).ceil().clamp(1.0, 1e6) as usize;
        let mut x = vec![0.0; self.n];
        let mut scratch = vec![0.0; self.n];
        let mut response = Vec::with_capacity(steps);
        for _ in 0..steps {
            self.advance(&mut x, 1.0, &mut scratch);
            response.push(self.rate(&x, 1.0));
        }
        let gain = response.iter().copied().fold(0.0, f64::max);
        let reach = response
            .iter()
            .position(|&v| v >= 0.632 * gain)
            .unwrap_or(steps - 1);
        VelocityLag {
            tau_s: ((reach + 1) as f64 * dt_s).max(dt_s),
            gain,
        }
    }

    fn advance(&self, x: &mut [f64], u: f64, scratch: &mut [f64]) {
        let n = self.n;
        for (i, out) in scratch[..n].iter_mut().enumerate() {
            let row = &self.ad[i * n..(i + 1) * n];
            *out = self.bd[i] * u + row.iter().zip(x.iter()).map(|(a, x)| a * x).sum::<f64>();
        }
        x.copy_from_slice(&scratch[..n]);
    }
}

/// A first-order fit of an axis's velocity response (see
/// [`AxisModel::velocity_lag`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityLag {
    pub tau_s: f64,
    pub gain: f64,
}

#[derive(Debug, Clone, PartialEq)]
struct Robot {
    axes: [AxisModel; 3],
    states: [Vec<f64>; 3],
    /// Deviation-model origin: x, y, yaw.
    origin: [f64; 3],
    /// The set point applied during the last step (ZOH).
    applied: [f64; 3],
    max_speed_mps: f64,
}

/// How far robot `me` is from its place in the formation: |p − p_leader −
/// offset|, m (the offset is the leader-to-robot vector, world frame).
pub fn formation_error_m(me: &RobotState, leader: &RobotState, offset_m: [f64; 2]) -> f64 {
    let (p, q) = (me.position_m, leader.position_m);
    (p[0] - q[0] - offset_m[0]).hypot(p[1] - q[1] - offset_m[1])
}

/// Every robot of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    robots: Vec<Robot>,
    tick: u64,
    dt_s: f64,
    scratch: Vec<f64>,
    leader: Vec<Option<usize>>,
    followers: Vec<Vec<usize>>,
    radius_m: Vec<f64>,
    sensing_range_m: f64,
    /// Every robot's state at the current tick, and the grid over them that
    /// finds who is near whom (rebuilt once a tick, on first use).
    current: RefCell<Current>,
}

#[derive(Debug, Clone, PartialEq)]
struct Current {
    tick: Option<u64>,
    states: Vec<RobotState>,
    grid: Proximity,
}

impl World {
    /// Robots at their scenario start poses, at rest.
    pub fn new(s: &Scenario) -> Result<Self, WorldError> {
        let mut robots = Vec::with_capacity(s.agents.len());
        let mut max_order = 1;
        for (i, a) in s.agents.iter().enumerate() {
            let build = |axis: &'static str, model: &Model| {
                AxisModel::of(model, s.dt_s).map_err(|reason| WorldError::Model {
                    agent: i,
                    axis,
                    name: model.to_string(),
                    reason,
                })
            };
            let axes = [
                build("x", &a.model_x)?,
                build("y", &a.model_y)?,
                build("yaw", &a.model_yaw)?,
            ];
            max_order = axes
                .iter()
                .map(AxisModel::order)
                .fold(max_order, usize::max);
            let states = [
                vec![0.0; axes[0].order()],
                vec![0.0; axes[1].order()],
                vec![0.0; axes[2].order()],
            ];
            robots.push(Robot {
                axes,
                states,
                origin: [a.start_m[0], a.start_m[1], a.start_yaw_rad],
                applied: [0.0; 3],
                max_speed_mps: a.max_speed_mps,
            });
        }
        Ok(Self {
            robots,
            tick: 0,
            dt_s: s.dt_s,
            scratch: vec![0.0; max_order],
            leader: s.leader.clone(),
            followers: (0..s.agents.len()).map(|i| s.followers(i)).collect(),
            radius_m: s.agents.iter().map(|a| a.radius_m).collect(),
            sensing_range_m: s.sensing.fov.range_m(),
            current: RefCell::new(Current {
                tick: None,
                states: Vec::with_capacity(s.agents.len()),
                grid: Proximity::new(s.sensing.fov.range_m()),
            }),
        })
    }

    pub fn len(&self) -> usize {
        self.robots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.robots.is_empty()
    }

    pub fn tick(&self) -> u64 {
        self.tick
    }

    pub fn sim_time_s(&self) -> f64 {
        self.tick as f64 * self.dt_s
    }

    /// True state of robot `i` at the current tick.
    pub fn state(&self, i: usize) -> RobotState {
        let r = &self.robots[i];
        let out = |k: usize| r.origin[k] + r.axes[k].output(&r.states[k], 0.0);
        let rate = |k: usize| r.axes[k].rate(&r.states[k], r.applied[k]);
        RobotState {
            position_m: [out(0), out(1)],
            velocity_mps: [rate(0), rate(1)],
            yaw_rad: out(2),
            yaw_rate_radps: rate(2),
        }
    }

    /// Set points actually applied last tick (after saturation).
    pub fn applied(&self, i: usize) -> [f64; 3] {
        self.robots[i].applied
    }

    /// Advance every robot one tick under `commands[i] = [vx, vy, yaw_rate]`.
    /// Speeds are saturated to each vehicle's limit, keeping direction.
    pub fn step(&mut self, commands: &[[f64; 3]]) {
        debug_assert_eq!(commands.len(), self.robots.len());
        for (r, cmd) in self.robots.iter_mut().zip(commands) {
            let (vx, vy) = (cmd[0], cmd[1]);
            let speed = (vx * vx + vy * vy).sqrt();
            let scale = if speed > r.max_speed_mps {
                r.max_speed_mps / speed
            } else {
                1.0
            };
            let u = [
                vx * scale,
                vy * scale,
                cmd[2].clamp(-MAX_YAW_RATE_RADPS, MAX_YAW_RATE_RADPS),
            ];
            for ((axis, state), u) in r.axes.iter().zip(r.states.iter_mut()).zip(u) {
                axis.advance(state, u, &mut self.scratch);
            }
            r.applied = u;
        }
        self.tick += 1;
    }

    /// Resume from a published state after a restart of the plant process:
    /// the internal model states are not on the wire, so each robot restarts
    /// at rest exactly where it was (no jump in position or yaw).
    pub fn resume(&mut self, tick: u64, states: &[RobotState]) {
        for (r, s) in self.robots.iter_mut().zip(states) {
            r.origin = [s.position_m[0], s.position_m[1], s.yaw_rad];
            for st in r.states.iter_mut() {
                st.iter_mut().for_each(|v| *v = 0.0);
            }
            r.applied = [0.0; 3];
        }
        self.tick = tick;
        self.current.get_mut().tick = None;
    }

    /// What agent `i` measures this tick: own velocity and yaw, relative
    /// positions to its graph neighbours (leader first), its absolute
    /// position only if it is on the reference matrix (the master), and the
    /// robots within sensing range.
    pub fn measurement(&self, i: usize, header: Header) -> Measurement {
        let mut cur = self.current.borrow_mut();
        if cur.tick != Some(self.tick) {
            let Current { states, grid, tick } = &mut *cur;
            states.clear();
            states.extend((0..self.robots.len()).map(|j| self.state(j)));
            grid.rebuild(states);
            *tick = Some(self.tick);
        }
        let Current { states, grid, .. } = &mut *cur;
        self.measure(states, grid, i, header)
    }

    /// Robot `i`'s measurement when the robots are at `states` (one tick of
    /// a recording, say): what [`World::measurement`] sends (the slot echo
    /// is the caller's, as in the plant). `grid` must be rebuilt over
    /// `states` ([`World::proximity`] gives one of the right range).
    pub fn measurement_of(
        &self,
        states: &[RobotState],
        grid: &mut Proximity,
        i: usize,
        header: Header,
    ) -> Measurement {
        self.measure(states, grid, i, header)
    }

    /// An empty grid of this world's sensing range, for [`World::measurement_of`].
    pub fn proximity(&self) -> Proximity {
        Proximity::new(self.sensing_range_m)
    }

    fn measure(
        &self,
        states: &[RobotState],
        grid: &mut Proximity,
        i: usize,
        header: Header,
    ) -> Measurement {
        let state = |j: usize| states[j];
        let me = state(i);
        let mut m = Measurement {
            header,
            agent: i as u32,
            flags: 0,
            velocity_mps: me.velocity_mps,
            yaw_rad: me.yaw_rad,
            yaw_rate_radps: me.yaw_rate_radps,
            ..Default::default()
        };
        let push = |m: &mut Measurement, j: usize| {
            if (m.neighbours_len as usize) < MAX_NEIGHBOURS {
                let other = state(j);
                m.neighbours[m.neighbours_len as usize] = Neighbour {
                    agent: j as u32,
                    _pad: 0,
                    rel_position_m: [
                        other.position_m[0] - me.position_m[0],
                        other.position_m[1] - me.position_m[1],
                    ],
                    rel_yaw_rad: wrap(other.yaw_rad - me.yaw_rad),
                };
                m.neighbours_len += 1;
            }
        };
        match self.leader[i] {
            Some(l) => {
                push(&mut m, l);
                m.flags |= MEAS_HAS_LEADER;
            }
            None => {
                m.flags |= MEAS_HAS_ABSOLUTE;
                m.absolute_position_m = me.position_m;
            }
        }
        for &f in &self.followers[i] {
            push(&mut m, f);
        }
        m.nearby_len = grid.nearby(states, |j| self.radius_m[j], i, &mut m.nearby) as u32;
        m
    }
}

use protocol::limits::wrap_angle as wrap;

#[cfg(test)]
mod tests {
    use super::*;

    const SCENARIO: &str = r#"
dt_s = 0.01
edges = [[0, 1]]
[[agents]]
id = 0
kind = "ugv"
start_m = [1.0, 2.0]
max_speed_mps = 0.5
[[agents]]
id = 1
kind = "uav"
start_m = [0.0, 2.0]
offset_m = [-1.0, 0.0]
[path]
waypoints_m = [[3.0, 2.0]]
"#;

    fn world() -> World {
        World::new(&Scenario::parse("t.toml", SCENARIO).unwrap()).unwrap()
    }

    #[test]
    fn robots_start_at_their_poses_at_rest() {
        let w = world();
        let s = w.state(0);
        assert_eq!(s.position_m, [1.0, 2.0]);
        assert_eq!(s.velocity_mps, [0.0, 0.0]);
    }

    #[test]
    fn integrator_model_holds_position_at_zero_command() {
        let mut w = world();
        for _ in 0..500 {
            w.step(&[[0.0; 3], [0.0; 3]]);
        }
        assert_eq!(w.state(0).position_m, [1.0, 2.0]);
    }

    #[test]
    fn unit_velocity_gain_reaches_commanded_speed() {
        let mut w = world();
        for _ in 0..3000 {
            w.step(&[[0.2, 0.0, 0.0], [0.0; 3]]);
        }
        let v = w.state(0).velocity_mps[0];
        assert!((v - 0.2).abs() < 1e-3, "{v}");
    }

    #[test]
    fn speed_is_saturated_per_vehicle() {
        let mut w = world();
        w.step(&[[3.0, 4.0, 0.0], [0.0; 3]]);
        let a = w.applied(0);
        assert!(((a[0] * a[0] + a[1] * a[1]).sqrt() - 0.5).abs() < 1e-12);
        assert!((a[0] / a[1] - 0.75).abs() < 1e-12);
    }

    #[test]
    fn only_the_master_gets_absolute_position() {
        let w = world();
        let m0 = w.measurement(0, Header::default());
        let m1 = w.measurement(1, Header::default());
        assert_eq!(m0.absolute_position(), Some([1.0, 2.0]));
        assert_eq!(m1.absolute_position(), None);
        let l = m1.leader().unwrap();
        assert_eq!(l.agent, 0);
        assert_eq!(l.rel_position_m, [1.0, 0.0]);
        assert_eq!(m0.neighbours()[0].agent, 1);
    }

    #[test]
    fn resume_keeps_position() {
        let mut w = world();
        for _ in 0..200 {
            w.step(&[[0.3, 0.0, 0.0], [0.0; 3]]);
        }
        let before: Vec<RobotState> = (0..2).map(|i| w.state(i)).collect();
        let mut fresh = world();
        fresh.resume(w.tick(), &before);
        assert_eq!(fresh.state(0).position_m, before[0].position_m);
        assert_eq!(fresh.tick(), 200);
    }
}
