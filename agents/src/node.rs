//! The agent node: everything one agent decides between receiving a sample
//! and sending its answer, with no transport.
//!
//! The `formica agent` process (`formica_node::agent`), a user's own agent
//! binary (`formica_node::run_agent`) and the in-process runner all drive
//! this one stepper, so the policy below exists once and is tested here:
//!
//! - **which samples count**: a measurement of a tick already answered (a
//!   restarted plant resumes at one) or with a non-finite number is
//!   refused; so are a non-finite leader broadcast (which the plant relays
//!   inside the measurement, from the leader's set point) and an obstacle
//!   sample with an invalid circle;
//! - **one tick late**: tick k uses the leader's broadcast and the camera's
//!   frame of the newest tick *before* k ([`EarlierBuffer`]) — the one-tick
//!   delay of a radio link and a camera, and what makes lockstep runs
//!   deterministic;
//! - **resume**: a restarted agent's first measurement echoes the slot of
//!   its last set point before it died, and the controller takes it back;
//! - **leader loss**: a leader broadcast older than the plant's hold time
//!   means the leader is down: the agent holds the formation where it is;
//! - **sensor faults** (chaos) act on the observation, before the
//!   controller sees it.
//!
//! Pure: no IPC, no clock. Headers leave with `publish_ns = 0`; the
//! transport stamps them as it sends.

use glam::DVec2;
use protocol::scenario::{AgentSpec, Scenario};
use protocol::wire::{AgentState, Freshness, Header, Measurement, Mode, Obstacles, Setpoint, Slot};

use crate::controller::{Command, Observation};
use crate::faults::SensorFaults;

/// A control law: one observation in, one command out, every tick.
///
/// The built-in NI consensus law ([`crate::controller::NiController`]) is one;
/// a user's law is another, flown by the same runtime (see the README's
/// "Bring your own agent").
pub trait Controller {
    /// One tick. `obs` is already what the sensors and the radio give this
    /// agent (relative position and yaw to the leader, the leader's
    /// broadcast of an earlier tick, robots nearby, the camera's circles).
    fn step(&mut self, obs: &Observation) -> Command;

    /// A restarted agent's first tick: the slot the plant echoes (this
    /// agent's last set point before it died; `slot.valid == 0` when there
    /// is none). A law without a slot to take back ignores it.
    fn resume(&mut self, slot: &Slot, t_s: f64) {
        let _ = (slot, t_s);
    }
}

impl<C: Controller + ?Sized> Controller for Box<C> {
    fn step(&mut self, obs: &Observation) -> Command {
        (**self).step(obs)
    }
    fn resume(&mut self, slot: &Slot, t_s: f64) {
        (**self).resume(slot, t_s)
    }
}

impl Controller for crate::controller::NiController {
    fn step(&mut self, obs: &Observation) -> Command {
        crate::controller::NiController::step(self, obs)
    }
    fn resume(&mut self, slot: &Slot, t_s: f64) {
        crate::controller::NiController::resume(self, slot, t_s)
    }
}

/// Who an agent is in its run: what a controller is built from.
#[derive(Debug, Clone, Copy)]
pub struct AgentContext<'a> {
    pub scenario: &'a Scenario,
    pub id: usize,
}

impl<'a> AgentContext<'a> {
    /// This agent's entry in the scenario (model, gains, offsets, radius).
    pub fn spec(&self) -> &'a AgentSpec {
        &self.scenario.agents[self.id]
    }

    /// The agent this one follows (`None`: the master).
    pub fn leader(&self) -> Option<usize> {
        self.scenario.leader[self.id]
    }
}

impl Command {
    /// A command that only moves: velocity (world axes, m/s) and yaw rate
    /// (rad/s), in formation mode, with no slot to resume. What a simple
    /// user law returns.
    pub fn velocity(velocity_mps: DVec2, yaw_rate_radps: f64) -> Self {
        Self {
            velocity_mps,
            yaw_rate_radps,
            offset_m: DVec2::ZERO,
            tracked_offset_m: DVec2::ZERO,
            avoid_shift_m: DVec2::ZERO,
            corridor_half_width_m: 0.0,
            course_unit: DVec2::ZERO,
            mode: Mode::Formation,
            waypoint: 0,
            lap: 0,
            progress: 0,
            phase: 0,
            turning: false,
            done: false,
            filter_correction_mps: 0.0,
        }
    }

    /// Whether every number a plant would apply is finite.
    pub fn is_finite(&self) -> bool {
        self.velocity_mps.is_finite() && self.yaw_rate_radps.is_finite()
    }
}

/// A sample with the tick it belongs to.
pub trait Ticked: Copy {
    fn tick(&self) -> u64;
}

impl Ticked for AgentState {
    fn tick(&self) -> u64 {
        self.header.tick
    }
}

impl Ticked for Obstacles {
    fn tick(&self) -> u64 {
        self.header.tick
    }
}

/// The last few samples of a peer (the leader's broadcast, the camera), so
/// that a tick-k sample arriving before our own tick k is neither lost nor
/// used too early: tick k uses the newest sample of a tick before k.
#[derive(Debug, Clone)]
pub struct EarlierBuffer<T> {
    slots: [Option<T>; 4],
}

impl<T: Copy> Default for EarlierBuffer<T> {
    fn default() -> Self {
        Self { slots: [None; 4] }
    }
}

impl<T: Ticked> EarlierBuffer<T> {
    pub fn push(&mut self, s: T) {
        // Replace the oldest (or an empty) slot.
        let idx = (0..self.slots.len())
            .min_by_key(|&i| self.slots[i].map_or(0, |x| x.tick() + 1))
            .expect("four slots");
        self.slots[idx] = Some(s);
    }

    /// The newest sample of a tick before `k`.
    pub fn before(&self, k: u64) -> Option<T> {
        self.slots
            .iter()
            .flatten()
            .filter(|s| s.tick() < k)
            .max_by_key(|s| s.tick())
            .copied()
    }
}

/// What a tick changed that a person should hear of (the transport logs it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum News {
    /// A restarted agent took its slot back from the plant's echo.
    Resumed {
        tick: u64,
        slot: Slot,
    },
    /// The leader's broadcast went stale: holding the formation.
    LeaderLost {
        tick: u64,
    },
    LeaderBack {
        tick: u64,
    },
}

/// One tick's answer: the set point (with the broadcast the plant relays
/// to this agent's followers inside it).
#[derive(Debug, Clone, Copy)]
pub struct Answer {
    pub setpoint: Setpoint,
    pub news: Option<News>,
}

/// One agent between its samples and its answers.
#[derive(Debug)]
pub struct AgentNode<C> {
    id: usize,
    dt_s: f64,
    has_leader: bool,
    /// A broadcast older than this many ticks means the leader is down.
    stale_ticks: u64,
    controller: C,
    faults: SensorFaults,
    leader: EarlierBuffer<AgentState>,
    seen: EarlierBuffer<Obstacles>,
    fresh: Freshness,
    leader_lost: bool,
    leader_heard: bool,
    seq: u64,
}

impl<C: Controller> AgentNode<C> {
    /// Agent `id` of `s` flying `controller`, with the sensor faults of the
    /// run's chaos plan.
    pub fn new(s: &Scenario, id: usize, controller: C, faults: SensorFaults) -> Self {
        Self {
            id,
            dt_s: s.dt_s,
            has_leader: s.leader[id].is_some(),
            stale_ticks: (s.hold_s / s.dt_s).ceil() as u64 + 1,
            controller,
            faults,
            leader: EarlierBuffer::default(),
            seen: EarlierBuffer::default(),
            fresh: Freshness::default(),
            leader_lost: false,
            leader_heard: false,
            seq: 0,
        }
    }

    pub fn controller(&self) -> &C {
        &self.controller
    }

    /// Look at a received measurement: whether it is worth answering (a
    /// tick not answered yet — or one a restarted plant sends again — with
    /// every number finite).
    pub fn accepts(&mut self, m: &Measurement) -> bool {
        self.fresh.is_new(&m.header) && m.is_finite()
    }

    /// The leader's broadcast (relayed in a measurement); false (and
    /// dropped) if not finite.
    fn offer_leader(&mut self, s: &AgentState) -> bool {
        let ok = s.is_finite();
        if ok {
            self.leader.push(*s);
        }
        ok
    }

    /// The camera's frame arrived; false (and dropped whole) if a circle
    /// in it is invalid — the detector never publishes one.
    pub fn offer_obstacles(&mut self, o: &Obstacles) -> bool {
        let ok = o.is_valid();
        if ok {
            self.seen.push(*o);
        }
        ok
    }

    /// Answer measurement `m` (one that [`Self::accepts`]).
    pub fn tick(&mut self, m: &Measurement) -> Answer {
        let k = m.header.tick;
        let t_s = k as f64 * self.dt_s;
        if self.has_leader
            && let Some(b) = m.leader_state()
        {
            self.offer_leader(b);
        }
        let mut news = None;
        if self.fresh.last_tick().is_none() {
            // A (re)started agent: the plant still holds the slot of its
            // last set point and echoes it.
            self.controller.resume(&m.slot, t_s);
            if m.slot.valid != 0 {
                news = Some(News::Resumed {
                    tick: k,
                    slot: m.slot,
                });
            }
        }
        let leader_state = self.leader.before(k);
        let lost = self.has_leader
            && k > self.stale_ticks
            && leader_state.is_none_or(|l| k - l.header.tick > self.stale_ticks);
        // A process that just started has not heard its leader yet: that is
        // no news.
        if lost != self.leader_lost && self.leader_heard {
            news = Some(if lost {
                News::LeaderLost { tick: k }
            } else {
                News::LeaderBack { tick: k }
            });
        }
        self.leader_lost = lost;
        self.leader_heard |= leader_state.is_some();
        let mut obs = Observation::from_wire(
            m,
            t_s,
            leader_state.filter(|_| !lost).as_ref(),
            self.seen.before(k).as_ref(),
        );
        self.faults.apply(&mut obs);
        let mut cmd = self.controller.step(&obs);
        if !cmd.is_finite() {
            // A law that returns NaN must not move the robot: brake. (The
            // plant would refuse the sample and hold the last one instead.)
            cmd.velocity_mps = DVec2::ZERO;
            cmd.yaw_rate_radps = 0.0;
        }
        if lost {
            cmd.mode = Mode::HoldNoLeader;
        }
        self.seq += 1;
        let header = Header::new(k, self.seq, self.id as u32, 0);
        self.fresh.take(k);
        Answer {
            setpoint: cmd.setpoint(header, m.header.publish_ns),
            news,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::wire::{MEAS_HAS_LEADER, MEAS_HAS_LEADER_STATE, Neighbour};

    /// A law that remembers what it was shown.
    #[derive(Debug, Default)]
    struct Probe {
        seen: Vec<Observation>,
        resumed: Option<Slot>,
        answer: DVec2,
    }

    impl Controller for Probe {
        fn step(&mut self, obs: &Observation) -> Command {
            self.seen.push(*obs);
            Command::velocity(self.answer, 0.0)
        }
        fn resume(&mut self, slot: &Slot, _t_s: f64) {
            self.resumed = Some(*slot);
        }
    }

    fn scenario() -> Scenario {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-test1.toml");
        Scenario::load(&path).unwrap()
    }

    fn node(s: &Scenario, id: usize) -> AgentNode<Probe> {
        AgentNode::new(s, id, Probe::default(), SensorFaults::new(&[], 0, id))
    }

    fn measurement(k: u64, leader_rel: Option<[f64; 2]>) -> Measurement {
        let mut m = Measurement {
            header: Header::new(k, k + 1, 0, 1000 + k),
            ..Default::default()
        };
        if let Some(rel) = leader_rel {
            m.neighbours[0] = Neighbour {
                rel_position_m: rel,
                ..Default::default()
            };
            m.neighbours_len = 1;
            m.flags |= MEAS_HAS_LEADER;
        }
        m
    }

    fn broadcast(k: u64, v: [f64; 2]) -> AgentState {
        AgentState {
            header: Header::new(k, k + 1, 0, 0),
            velocity_mps: v,
            ..Default::default()
        }
    }

    /// `m` carrying the leader's broadcast `b`, as the plant relays it.
    fn relaying(mut m: Measurement, b: AgentState) -> Measurement {
        m.leader_state = b;
        m.flags |= MEAS_HAS_LEADER_STATE;
        m
    }

    #[test]
    fn tick_k_sees_the_leader_broadcast_of_an_earlier_tick_only() {
        let s = scenario();
        let mut a = node(&s, 1);
        a.tick(&relaying(
            measurement(4, Some([1.0, 0.0])),
            broadcast(3, [1.0, 0.0]),
        ));
        // A plant that relayed the leader's answer to this very tick (ours
        // never does) is not believed: tick 5 uses the newest before it.
        let out = a.tick(&relaying(
            measurement(5, Some([1.0, 0.0])),
            broadcast(5, [2.0, 0.0]),
        ));
        assert_eq!(
            a.controller().seen[1].leader.velocity_mps,
            DVec2::new(1.0, 0.0)
        );
        assert_eq!(out.setpoint.header.tick, 5);
        assert_eq!(out.setpoint.answers_ns, 1005);
        assert_eq!(out.setpoint.broadcast.header, out.setpoint.header);
    }

    #[test]
    fn the_relayed_broadcast_reaches_the_law_and_a_master_has_none() {
        let s = scenario();
        let mut f = node(&s, 1);
        f.tick(&relaying(
            measurement(7, Some([1.0, 0.0])),
            broadcast(6, [0.3, 0.1]),
        ));
        assert_eq!(
            f.controller().seen[0].leader.velocity_mps,
            DVec2::new(0.3, 0.1)
        );
        // No broadcast relayed: the follower sees none (zero velocity).
        let mut g = node(&s, 1);
        g.tick(&measurement(7, Some([1.0, 0.0])));
        assert_eq!(g.controller().seen[0].leader.velocity_mps, DVec2::ZERO);
        // A master ignores one.
        let mut master = node(&s, 0);
        master.tick(&relaying(measurement(7, None), broadcast(6, [0.3, 0.1])));
        assert_eq!(master.controller().seen[0].leader.velocity_mps, DVec2::ZERO);
    }

    #[test]
    fn a_tick_answered_or_not_finite_is_refused() {
        let s = scenario();
        let mut a = node(&s, 0);
        let m = measurement(3, None);
        assert!(a.accepts(&m));
        a.tick(&m);
        assert!(!a.accepts(&m), "tick 3 was answered");
        // A restarted plant resumes at a tick already answered, with its
        // sequence numbers starting again: that tick is answered again.
        let mut again = measurement(3, None);
        again.header.seq = 1;
        assert!(a.accepts(&again));
        let mut bad = measurement(4, None);
        bad.velocity_mps[0] = f64::NAN;
        assert!(!a.accepts(&bad));
        assert!(!a.offer_leader(&broadcast(3, [f64::INFINITY, 0.0])));
    }

    #[test]
    fn a_restarted_agent_resumes_from_the_echoed_slot_once() {
        let s = scenario();
        let mut a = node(&s, 1);
        let mut m = measurement(40, Some([1.0, 0.0]));
        m.slot.valid = 1;
        m.slot.waypoint = 3;
        a.offer_leader(&broadcast(39, [0.0, 0.0]));
        let out = a.tick(&m);
        assert_eq!(a.controller().resumed.map(|s| s.waypoint), Some(3));
        assert!(matches!(out.news, Some(News::Resumed { tick: 40, .. })));
        let mut next = measurement(41, Some([1.0, 0.0]));
        next.slot.waypoint = 9;
        a.offer_leader(&broadcast(40, [0.0, 0.0]));
        assert!(a.tick(&next).news.is_none());
        assert_eq!(a.controller().resumed.map(|s| s.waypoint), Some(3));
    }

    #[test]
    fn a_silent_leader_makes_the_follower_hold_and_its_return_is_news() {
        let s = scenario();
        let stale = (s.hold_s / s.dt_s).ceil() as u64 + 1;
        let mut a = node(&s, 1);
        a.offer_leader(&broadcast(0, [1.0, 0.0]));
        assert_eq!(a.tick(&measurement(1, Some([1.0, 0.0]))).news, None);
        let k = stale + 5;
        let out = a.tick(&measurement(k, Some([1.0, 0.0])));
        assert_eq!(out.news, Some(News::LeaderLost { tick: k }));
        assert_eq!(out.setpoint.slot.mode, Mode::HoldNoLeader as u32);
        // Lost: the stale broadcast is not shown to the law.
        assert_eq!(
            a.controller().seen.last().unwrap().leader.velocity_mps,
            DVec2::ZERO
        );
        a.offer_leader(&broadcast(k, [1.0, 0.0]));
        let back = a.tick(&measurement(k + 1, Some([1.0, 0.0])));
        assert_eq!(back.news, Some(News::LeaderBack { tick: k + 1 }));
    }

    #[test]
    fn a_law_that_answers_nan_brakes_instead() {
        let s = scenario();
        let mut a = AgentNode::new(
            &s,
            0,
            Probe {
                answer: DVec2::new(f64::NAN, 1.0),
                ..Default::default()
            },
            SensorFaults::new(&[], 0, 0),
        );
        let out = a.tick(&measurement(0, None));
        assert_eq!(out.setpoint.velocity_mps, [0.0, 0.0]);
        assert!(out.setpoint.is_finite());
    }

    /// A user's law gets the safety layer too: driving at a robot close
    /// ahead is corrected; driving away from it passes bit for bit.
    #[test]
    fn a_guarded_law_is_kept_clear_of_a_robot_ahead_and_untouched_otherwise() {
        let s = scenario();
        let toward = DVec2::new(0.4, 0.0);
        let mut law = crate::controller::Guarded::new(
            Probe {
                answer: toward,
                ..Default::default()
            },
            &s,
            1,
        );
        let mut obs = Observation {
            velocity_mps: toward,
            ..Default::default()
        };
        obs.nearby[0] = protocol::wire::Nearby {
            rel_position_m: [0.40, 0.0],
            rel_velocity_mps: [-0.4, 0.0],
            radius_m: s.agents[0].radius_m,
            ..Default::default()
        };
        obs.nearby_len = 1;
        let cmd = law.step(&obs);
        assert!(
            cmd.velocity_mps.x < toward.x - 1e-3,
            "{:?}",
            cmd.velocity_mps
        );
        assert!(cmd.filter_correction_mps > 0.0);
        let away = DVec2::new(-0.4, 0.0);
        let mut free = crate::controller::Guarded::new(
            Probe {
                answer: away,
                ..Default::default()
            },
            &s,
            1,
        );
        obs.velocity_mps = away;
        obs.nearby[0].rel_velocity_mps = [0.4, 0.0];
        let cmd = free.step(&obs);
        assert_eq!(cmd.velocity_mps, away);
        assert_eq!(cmd.filter_correction_mps, 0.0);
    }

    #[test]
    fn the_earlier_buffer_keeps_the_newest_four_and_serves_the_newest_before_k() {
        let mut b = EarlierBuffer::<AgentState>::default();
        for k in [3, 1, 7, 5, 6] {
            b.push(broadcast(k, [k as f64, 0.0]));
        }
        assert_eq!(b.before(7).map(|s| s.header.tick), Some(6));
        assert_eq!(b.before(5).map(|s| s.header.tick), Some(3));
        assert_eq!(b.before(1), None, "tick 1 was the oldest and went");
    }
}
