//! The plant node: everything the plant decides in a tick, with no
//! transport. The `formica plant` process (`formica_node::plant`) and the
//! in-process runner both step it.
//!
//! A tick: [`PlantNode::begin`] takes every robot's true state of tick k;
//! the transport sends each agent its [`PlantNode::measurement`] (with the
//! echo of its last set point's slot, from which a restarted agent resumes)
//! and offers back what it receives ([`PlantNode::offer`]); then
//! [`PlantNode::end`] decides what each robot is driven by — its answer to
//! tick k, or by [`held`] the last one, or a brake — and [`PlantNode::step`]
//! moves the world.
//!
//! Pure: no IPC, no clock (receive times arrive as arguments).

use protocol::scenario::{Clock, Scenario};
use protocol::wire::{
    AgentState, Header, MEAS_HAS_LEADER_STATE, Measurement, NEARBY_STALE, RobotState, Setpoint,
    WorldState,
};
use serde::Serialize;

use crate::record::{Applied, FLAG_BRAKED, FLAG_NO_ECHO, FLAG_STALE};
use crate::world::{World, WorldError};

/// Counters the plant reports in `plant.json`.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct PlantStats {
    pub ticks: u64,
    pub wall_s: f64,
    /// Lockstep: ticks whose deadline passed with agents missing.
    /// Realtime: set points that had not arrived when their tick ended.
    pub deadline_misses: u64,
    /// Ticks × robots driven by a held or braking set point.
    pub stale_setpoints: u64,
    /// Samples rejected as non-finite.
    pub rejected_samples: u64,
    /// Realtime: ticks the plant itself started late by more than dt/2.
    pub late_ticks: u64,
    /// When this plant's start-up reached each step (CLOCK_MONOTONIC ns, the
    /// orchestrator's clock too): `metrics.json`'s `startup_s` is made of it.
    pub startup: Startup,
}

/// The plant's start-up, in CLOCK_MONOTONIC ns (the transport stamps it).
#[derive(Debug, Clone, Copy, Default, Serialize, serde::Deserialize, PartialEq, Eq)]
pub struct Startup {
    /// Entered `run` (the process is exec'd and has loaded the scenario).
    pub begin_ns: u64,
    /// Its node and every port of the swarm it holds are open.
    pub ports_ns: u64,
    /// The first agent was seen listening.
    pub first_agent_ns: u64,
    /// Every agent (and the detector) listens: tick 0 is published next.
    pub ticking_ns: u64,
}

/// An agent's newest set point, as the plant holds it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Latest {
    pub setpoint: Option<Setpoint>,
    /// Tick of the set point held.
    pub tick: u64,
    /// When it was received (CLOCK_MONOTONIC ns); `None` in one process,
    /// where no sample travels.
    pub received_ns: Option<u64>,
}

/// What became of a set point offered to the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    /// Kept: the newest answer of its agent.
    Taken,
    /// Not finite: refused and counted.
    Rejected,
    /// Older than the one held: ignored.
    Old,
}

/// The set point robot `l` is driven by at tick `k`, with its recording
/// flags: its answer to tick k; else the last one held (lockstep always —
/// the plant waited its deadline; realtime for `hold_ticks`); else a brake
/// to zero velocity, as a real vehicle's failsafe does.
pub fn held(l: &Latest, k: u64, hold_ticks: u64, clock: Clock) -> (Setpoint, u32) {
    match l.setpoint {
        Some(sp) if l.tick == k => (sp, 0),
        Some(sp) if k - l.tick <= hold_ticks || clock == Clock::Lockstep => (sp, FLAG_STALE),
        Some(sp) => (
            Setpoint {
                velocity_mps: [0.0; 2],
                yaw_rate_radps: 0.0,
                ..sp
            },
            FLAG_STALE | FLAG_BRAKED,
        ),
        None => (Setpoint::default(), FLAG_STALE | FLAG_BRAKED),
    }
}

/// Every robot's dynamics and what drives them.
#[derive(Debug)]
pub struct PlantNode {
    world: World,
    clock: Clock,
    hold_ticks: u64,
    latest: Vec<Latest>,
    states: Vec<RobotState>,
    applied: Vec<Applied>,
    commands: Vec<[f64; 3]>,
    /// Whether tick k's measurement echoed a slot (for the recording).
    echoed: Vec<bool>,
    /// Each agent's leader (`None`: the master).
    leader: Vec<Option<usize>>,
    /// Each agent's broadcast as tick k began (from its newest set point):
    /// what its followers' tick-k measurements relay. Taken once at
    /// [`Self::begin`], so an answer to tick k that arrives while tick k's
    /// measurements go out is never relayed early.
    relayed: Vec<Option<AgentState>>,
    answered: usize,
    k: u64,
    pub stats: PlantStats,
}

impl PlantNode {
    pub fn new(s: &Scenario, clock: Clock) -> Result<Self, WorldError> {
        let n = s.n_agents();
        Ok(Self {
            world: World::new(s)?,
            clock,
            hold_ticks: (s.hold_s / s.dt_s).ceil() as u64,
            latest: vec![Latest::default(); n],
            states: vec![RobotState::default(); n],
            applied: vec![Applied::default(); n],
            commands: vec![[0.0; 3]; n],
            echoed: vec![false; n],
            leader: s.leader.clone(),
            relayed: vec![None; n],
            answered: 0,
            k: 0,
            stats: PlantStats::default(),
        })
    }

    pub fn len(&self) -> usize {
        self.latest.len()
    }

    pub fn is_empty(&self) -> bool {
        self.latest.is_empty()
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    /// A restarted plant: put every robot where the dead plant left it.
    pub fn resume(&mut self, tick: u64, robots: &[RobotState]) {
        self.world.resume(tick, robots);
    }

    /// Start tick `k`: every robot's true state of it.
    pub fn begin(&mut self, k: u64) -> &[RobotState] {
        self.k = k;
        for (i, st) in self.states.iter_mut().enumerate() {
            *st = self.world.state(i);
        }
        for ((e, r), l) in self
            .echoed
            .iter_mut()
            .zip(&mut self.relayed)
            .zip(&self.latest)
        {
            *e = l.setpoint.is_some();
            *r = l.setpoint.map(|sp| sp.broadcast);
        }
        self.answered = self
            .latest
            .iter()
            .filter(|l| l.tick == k && l.setpoint.is_some())
            .count();
        &self.states
    }

    /// Agent `i`'s measurement of this tick, echoing its last slot and
    /// relaying its leader's newest broadcast (of an earlier tick: the
    /// one-tick delay of a radio link).
    pub fn measurement(&self, i: usize, header: Header) -> Measurement {
        let mut m = self.world.measurement(i, header);
        m.slot = self.latest[i]
            .setpoint
            .map(|sp| sp.slot)
            .unwrap_or_default();
        if let Some(b) = self.leader[i].and_then(|l| self.relayed[l]) {
            m.leader_state = b;
            m.flags |= MEAS_HAS_LEADER_STATE;
        }
        // A robot driven on a stale set point last tick has no controller
        // to give way with: the master must not count on it.
        let len = (m.nearby_len as usize).min(m.nearby.len());
        for nb in &mut m.nearby[..len] {
            if self
                .applied
                .get(nb.agent as usize)
                .is_some_and(|a| a.flags & FLAG_STALE != 0)
            {
                nb.flags |= NEARBY_STALE;
            }
        }
        m
    }

    /// The world state of this tick, for the detector and the recording.
    pub fn world_state(&self, header: Header, out: &mut WorldState) {
        out.header = header;
        out.sim_time_s = self.world.sim_time_s();
        out.len = self.states.len() as u32;
        out.robots[..self.states.len()].copy_from_slice(&self.states);
    }

    /// Agent `i` answered with `sp`, received at `received_ns`.
    pub fn offer(&mut self, i: usize, sp: &Setpoint, received_ns: Option<u64>) -> Offer {
        if !sp.is_finite() {
            self.stats.rejected_samples += 1;
            return Offer::Rejected;
        }
        let l = &mut self.latest[i];
        // Older answers never replace newer ones.
        if l.setpoint.is_some() && sp.header.tick < l.tick {
            return Offer::Old;
        }
        let had = l.tick == self.k && l.setpoint.is_some();
        *l = Latest {
            setpoint: Some(*sp),
            tick: sp.header.tick,
            received_ns,
        };
        if !had && sp.header.tick == self.k {
            self.answered += 1;
        }
        Offer::Taken
    }

    /// Every agent has answered this tick.
    pub fn all_answered(&self) -> bool {
        self.answered >= self.latest.len()
    }

    /// The newest tick each agent answered (`None`: never), for status.
    pub fn last_answers(&self) -> impl Iterator<Item = Option<u64>> + '_ {
        self.latest
            .iter()
            .map(|l| l.setpoint.is_some().then_some(l.tick))
    }

    /// End the tick: what drives each robot, as the recording keeps it.
    /// `complete`: whether the transport collected every answer (and the
    /// camera's, in lockstep) before the deadline.
    pub fn end(&mut self, complete: bool) -> (&[RobotState], &[Applied]) {
        let k = self.k;
        if !complete && self.clock == Clock::Lockstep {
            self.stats.deadline_misses += 1;
        }
        for i in 0..self.latest.len() {
            let l = &self.latest[i];
            let (cmd, mut flags) = held(l, k, self.hold_ticks, self.clock);
            if flags & FLAG_STALE != 0 {
                self.stats.stale_setpoints += 1;
            }
            if self.clock == Clock::Realtime && l.tick != k {
                self.stats.deadline_misses += 1;
            }
            if !self.echoed[i] {
                flags |= FLAG_NO_ECHO;
            }
            self.commands[i] = [cmd.velocity_mps[0], cmd.velocity_mps[1], cmd.yaw_rate_radps];
            self.applied[i] = Applied::of(self.commands[i], &cmd, flags);
            if l.tick == k
                && l.setpoint.is_some()
                && let Some(at) = l.received_ns
            {
                // This tick's answer: its loop and hop, per sample.
                self.applied[i].loop_ns = Some(at.saturating_sub(cmd.answers_ns));
                self.applied[i].hop_ns = Some(at.saturating_sub(cmd.header.publish_ns));
            }
        }
        (&self.states, &self.applied)
    }

    /// Move the world by one tick with what [`Self::end`] decided.
    pub fn step(&mut self, first_tick: u64) {
        self.world.step(&self.commands);
        self.stats.ticks = self.k + 1 - first_tick;
    }

    pub fn states(&self) -> &[RobotState] {
        &self.states
    }

    pub fn applied(&self) -> &[Applied] {
        &self.applied
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sp(tick: u64, v: f64) -> Setpoint {
        Setpoint {
            header: Header::new(tick, tick, 0, 0),
            velocity_mps: [v, 0.0],
            slot: protocol::wire::Slot {
                valid: 1,
                waypoint: 3,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    fn latest(tick: u64, v: f64) -> Latest {
        Latest {
            setpoint: Some(sp(tick, v)),
            tick,
            received_ns: None,
        }
    }

    #[test]
    fn an_answer_to_this_tick_drives_the_robot_as_sent() {
        let (cmd, flags) = held(&latest(7, 0.3), 7, 5, Clock::Realtime);
        assert_eq!((cmd.velocity_mps[0], flags), (0.3, 0));
    }

    #[test]
    fn realtime_holds_for_the_hold_time_then_brakes() {
        let l = latest(10, 0.3);
        let (cmd, flags) = held(&l, 15, 5, Clock::Realtime);
        assert_eq!((cmd.velocity_mps[0], flags), (0.3, FLAG_STALE));
        let (cmd, flags) = held(&l, 16, 5, Clock::Realtime);
        assert_eq!(cmd.velocity_mps, [0.0, 0.0]);
        assert_eq!(flags, FLAG_STALE | FLAG_BRAKED);
        // The slot is still echoed from the braked set point.
        assert_eq!(cmd.header.tick, 10);
    }

    #[test]
    fn lockstep_holds_the_last_answer_however_late() {
        let (cmd, flags) = held(&latest(10, 0.3), 500, 5, Clock::Lockstep);
        assert_eq!((cmd.velocity_mps[0], flags), (0.3, FLAG_STALE));
    }

    #[test]
    fn a_robot_never_answered_brakes() {
        let (cmd, flags) = held(&Latest::default(), 0, 5, Clock::Lockstep);
        assert_eq!(cmd.velocity_mps, [0.0, 0.0]);
        assert_eq!(flags, FLAG_STALE | FLAG_BRAKED);
    }

    fn scenario() -> Scenario {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-test1.toml");
        Scenario::load(&path).unwrap()
    }

    #[test]
    fn a_tick_counts_each_agent_once_and_refuses_nan_and_old_answers() {
        let s = scenario();
        let n = s.n_agents();
        let mut p = PlantNode::new(&s, Clock::Lockstep).unwrap();
        p.begin(0);
        for i in 0..n {
            assert_eq!(p.offer(i, &sp(0, 0.1), Some(5)), Offer::Taken);
            assert_eq!(p.offer(i, &sp(0, 0.1), Some(6)), Offer::Taken, "a repeat");
        }
        assert!(p.all_answered());
        let (_, applied) = p.end(true);
        assert!(
            applied.iter().all(|a| a.flags == FLAG_NO_ECHO),
            "tick 0 has no echo"
        );
        // The repeat's receive time: 6 ns after a publish at 0.
        assert_eq!(applied[0].loop_ns, Some(6));
        p.step(0);
        p.begin(1);
        assert!(!p.all_answered());
        assert_eq!(p.offer(0, &sp(1, f64::NAN), None), Offer::Rejected);
        assert_eq!(p.offer(1, &sp(1, 0.2), None), Offer::Taken);
        assert_eq!(p.offer(1, &sp(0, 0.2), None), Offer::Old);
        assert_eq!(p.stats.rejected_samples, 1);
        // Agent 0 said nothing new: its tick-0 answer is held; the slot
        // echo is there from now on.
        assert_eq!(p.measurement(0, Header::default()).slot.waypoint, 3);
        let (_, applied) = p.end(false);
        assert_eq!(applied[0].flags, FLAG_STALE);
        assert_eq!(applied[0].loop_ns, None);
        assert_eq!(applied[1].flags, 0, "agent 1 answered tick 1");
        assert_eq!(
            (p.stats.deadline_misses, p.stats.stale_setpoints),
            (1, n as u64 - 1)
        );
    }

    /// A robot driven on a stale set point is marked so in the others'
    /// nearby lists the tick after: it has no controller to give way with.
    #[test]
    fn a_robot_on_a_stale_set_point_is_marked_stale_to_its_neighbours() {
        let s = scenario();
        let n = s.n_agents();
        let mut p = PlantNode::new(&s, Clock::Lockstep).unwrap();
        let stale_to = |p: &PlantNode, i: usize| -> Vec<(u32, bool)> {
            let m = p.measurement(i, Header::default());
            m.nearby[..m.nearby_len as usize]
                .iter()
                .map(|nb| (nb.agent, nb.flags & NEARBY_STALE != 0))
                .collect()
        };
        p.begin(0);
        for i in 0..n {
            p.offer(i, &sp(0, 0.0), None);
        }
        p.end(true);
        p.step(0);
        p.begin(1);
        assert!(stale_to(&p, 1).iter().all(|&(_, stale)| !stale));
        // Agent 0 goes quiet in tick 1.
        for i in 1..n {
            p.offer(i, &sp(1, 0.0), None);
        }
        p.end(false);
        p.step(0);
        p.begin(2);
        let seen = stale_to(&p, 1);
        assert!(seen.contains(&(0, true)), "{seen:?}");
        assert!(seen.iter().all(|&(j, stale)| stale == (j == 0)), "{seen:?}");
    }

    /// A follower's tick-k measurement carries its leader's broadcast of
    /// the newest tick before k — never one answered during tick k, even
    /// when the leader's answer comes first.
    #[test]
    fn a_follower_hears_its_leader_through_the_plant_one_tick_late() {
        let s = scenario();
        let (master, follower) = (
            s.master,
            (0..s.n_agents())
                .find(|&i| s.leader[i] == Some(s.master))
                .unwrap(),
        );
        let mut p = PlantNode::new(&s, Clock::Lockstep).unwrap();
        let said = |tick: u64, v: f64| {
            let mut sp = sp(tick, v);
            sp.broadcast.header = Header::new(tick, tick, master as u32, 0);
            sp.broadcast.velocity_mps = [v, 0.0];
            sp
        };
        p.begin(0);
        assert_eq!(
            p.measurement(follower, Header::default()).leader_state(),
            None
        );
        p.offer(master, &said(0, 0.4), None);
        assert_eq!(
            p.measurement(follower, Header::default()).leader_state(),
            None,
            "the leader's answer to tick 0 is not for tick 0"
        );
        p.end(false);
        p.step(0);
        p.begin(1);
        p.offer(master, &said(1, 0.5), None);
        let m = p.measurement(follower, Header::default());
        let b = m.leader_state().expect("relayed");
        assert_eq!((b.header.tick, b.velocity_mps[0]), (0, 0.4));
        assert_eq!(
            p.measurement(master, Header::default()).leader_state(),
            None,
            "the master has no leader"
        );
    }
}
