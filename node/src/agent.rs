//! The `formica agent --id I` process: one robot's controller.
//!
//! Loop: wait on the WaitSet for the plant's wake-up; take the newest
//! measurement; read the leader's broadcast and the camera's obstacles of an
//! *earlier* tick (in lockstep both of tick k−1 are always there when tick k
//! starts — the plant waits for them — so this is deterministic, and it is
//! the one-tick delay a real radio link and camera have); step the
//! controller; broadcast own state, then the set point, and wake the plant.
//!
//! On its first measurement it resumes from the slot the plant echoes in it
//! (waypoint, lap, phase, tracked offset of its last set point before a
//! crash): a restarted agent gets its slot back from the bus, not from a
//! file, and the plant — which outlives it — is the holder.

use std::time::Duration;

use anyhow::{Context, Result};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use crate::clock::monotonic_ns;
use crate::latency::{Checkpoints, LatencyBook, Link};
use protocol::scenario::Scenario;
use crate::services::{self, Ipc, RunSpec};
use crate::signals;
use protocol::wire::{AgentState, Freshness, Header, Measurement, Mode, Obstacles};

use agents::controller::{Controller, Observation};
use agents::faults::SensorFaults;

/// What one agent process is asked to do.
#[derive(Debug, Clone)]
pub struct AgentConfig {
    pub run_id: String,
    pub scenario: Scenario,
    pub id: usize,
    /// `--chaos` specs beyond the scenario's `[[chaos]]`.
    pub chaos: Option<String>,
    /// A misbehaviour on purpose, for the supervision tests.
    pub fixture: Option<Fixture>,
    /// The run directory: the latency histograms go to its `latency/`.
    pub out_dir: Option<std::path::PathBuf>,
}

/// Test fixtures: an agent that misbehaves in a way supervision must handle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fixture {
    /// Exit with status 101 (as a panicking process does) on the first
    /// measurement — every time, so the restart budget runs out.
    CrashOnFirstSample,
    /// Ignore SIGTERM: the orchestrator must fall back to SIGKILL.
    IgnoreSigterm,
    /// Stop answering (alive, silent) at this tick — only a process that
    /// sees that tick, so a restarted one carries on.
    HangAtTick(u64),
}

impl std::str::FromStr for Fixture {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "crash-on-first-sample" => Ok(Self::CrashOnFirstSample),
            "ignore-sigterm" => Ok(Self::IgnoreSigterm),
            other => match other.strip_prefix("hang-at-tick:").map(str::parse) {
                Some(Ok(k)) => Ok(Self::HangAtTick(k)),
                _ => Err(format!(
                    "unknown fixture {other:?}: crash-on-first-sample, ignore-sigterm or hang-at-tick:K"
                )),
            },
        }
    }
}

/// A sample with the tick it belongs to.
trait Ticked: Copy {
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
#[derive(Debug)]
struct EarlierBuffer<T> {
    slots: [Option<T>; 4],
}

impl<T: Copy> Default for EarlierBuffer<T> {
    fn default() -> Self {
        Self { slots: [None; 4] }
    }
}

impl<T: Ticked> EarlierBuffer<T> {
    fn push(&mut self, s: T) {
        // Replace the oldest (or an empty) slot.
        let idx = (0..self.slots.len())
            .min_by_key(|&i| self.slots[i].map_or(0, |x| x.tick() + 1))
            .expect("slots");
        self.slots[idx] = Some(s);
    }

    /// The newest sample of a tick before `k`.
    fn before(&self, k: u64) -> Option<T> {
        self.slots
            .iter()
            .flatten()
            .filter(|s| s.tick() < k)
            .max_by_key(|s| s.tick())
            .copied()
    }
}

/// Run the agent until a termination request.
pub fn run(cfg: AgentConfig) -> Result<()> {
    let s = &cfg.scenario;
    let id = cfg.id;
    anyhow::ensure!(
        id < s.n_agents(),
        "agent {id}: no such agent (the scenario has {})",
        s.n_agents()
    );
    let spec = RunSpec::new(&cfg.run_id, s.follower_counts())?;
    let node = spec.node(&format!("agent-{id}"))?;
    let ctx = |what: &str| format!("agent {id}: {what}");

    let measurements = spec
        .measurement(&node, id)?
        .subscriber_builder()
        .create()
        .with_context(|| ctx("measurement subscriber"))?;
    let setpoints = spec
        .setpoint(&node, id)?
        .publisher_builder()
        .create()
        .with_context(|| ctx("setpoint publisher"))?;
    let state_pub = spec
        .agent_state(&node, id)?
        .publisher_builder()
        .create()
        .with_context(|| ctx("state publisher"))?;
    let leader_sub: Option<Subscriber<Ipc, AgentState, ()>> = match s.leader[id] {
        Some(l) => Some(
            spec.agent_state(&node, l)?
                .subscriber_builder()
                .create()
                .with_context(|| ctx("leader state subscriber"))?,
        ),
        None => None,
    };
    let obstacle_sub: Option<Subscriber<Ipc, Obstacles, ()>> = if s.obstacles.is_empty() {
        None
    } else {
        Some(
            spec.obstacles(&node, id)?
                .subscriber_builder()
                .create()
                .with_context(|| ctx("obstacles subscriber"))?,
        )
    };
    let wake_plant = spec
        .plant_wake(&node)?
        .notifier_builder()
        .create()
        .with_context(|| ctx("plant/wake notifier"))?;
    let wake_me = spec
        .agent_wake(&node, id)?
        .listener_builder()
        .create()
        .with_context(|| ctx("wake listener"))?;
    let waitset = services::waitset()?;
    let _guard = waitset
        .attach_notification(&wake_me)
        .with_context(|| ctx("attach wake listener"))?;
    // Every port exists now: tell the plant, whose start-up barrier waits for
    // each agent's wake-up listener before it publishes tick 0.
    let _ = wake_plant.notify_with_custom_event_id(EventId::new(services::WAKE_HELLO));

    let mut plan = s.chaos.clone();
    if let Some(spec) = &cfg.chaos {
        plan.extend(protocol::chaos::parse(spec, s.n_agents())?);
    }
    let mut faults = SensorFaults::new(&plan.sensor_faults(id), s.seed, id);
    // A leader broadcast older than the plant's hold time means the leader
    // is down: hold the formation around where it stopped.
    let stale_ticks = (s.hold_s / s.dt_s).ceil() as u64 + 1;
    let mut controller = Controller::from_scenario(s, id);
    if cfg.fixture == Some(Fixture::IgnoreSigterm) {
        signals::ignore_termination();
    }
    let mut leader = EarlierBuffer::<AgentState>::default();
    let mut seen = EarlierBuffer::<Obstacles>::default();
    let mut fresh = Freshness::default();
    let mut seq = 0u64;
    let mut book = LatencyBook::new();
    let mut checkpoints = cfg.out_dir.as_ref().map(|dir| {
        Checkpoints::new(
            &dir.join("latency"),
            &format!("agent-{id}"),
            Checkpoints::interval_s(s.n_agents()),
            id as f64 / s.n_agents() as f64,
            monotonic_ns(),
        )
    });
    let mut was_leader_lost = false;
    let mut leader_heard = false;

    while !signals::terminated() {
        // Newest measurement only: an older one is already answered too late.
        let mut newest: Option<Measurement> = None;
        while let Some(sample) = measurements
            .receive()
            .with_context(|| ctx("receive measurement"))?
        {
            let m = *sample.payload();
            book.record(Link::Measurement, m.header.publish_ns, monotonic_ns());
            // A restarted plant resumes at a tick maybe already answered.
            if fresh.is_new(&m.header) && m.is_finite() {
                newest = Some(m);
            }
        }
        if let Some(ls) = &leader_sub {
            while let Some(sample) = ls.receive().with_context(|| ctx("receive leader state"))? {
                if sample.payload().is_finite() {
                    book.record(
                        Link::Leader,
                        sample.payload().header.publish_ns,
                        monotonic_ns(),
                    );
                    leader.push(*sample.payload());
                }
            }
        }
        if let Some(os) = &obstacle_sub {
            while let Some(sample) = os.receive().with_context(|| ctx("receive obstacles"))? {
                // The detector never publishes an invalid circle; a sample
                // that has one anyway is dropped whole.
                if sample.payload().is_valid() {
                    book.record(
                        Link::Obstacles,
                        sample.payload().header.publish_ns,
                        monotonic_ns(),
                    );
                    seen.push(*sample.payload());
                }
            }
        }
        if let Some(m) = newest {
            let k = m.header.tick;
            match cfg.fixture {
                Some(Fixture::CrashOnFirstSample) => std::process::exit(101),
                Some(Fixture::HangAtTick(h)) if h == k => loop {
                    std::thread::sleep(Duration::from_secs(3600));
                },
                _ => {}
            }
            let t_s = k as f64 * s.dt_s;
            if fresh.last_tick().is_none() {
                // A restarted agent: the plant still holds the slot of its
                // last set point and echoes it.
                controller.resume(&m.slot, t_s);
                if m.slot.valid != 0 {
                    tracing::info!(
                        "agent {id}: resumed at tick {k} from the echoed slot (waypoint {}, lap {}, mode {})",
                        m.slot.waypoint,
                        m.slot.lap,
                        protocol::wire::Mode::try_from(m.slot.mode).map_or("?", |md| md.name())
                    );
                }
            }
            // A follower that has not heard its leader yet (just started or
            // restarted) waits, bounded, for the leader's broadcast before it
            // answers: the leader published it before the plant sent this
            // tick, and it lies in the service's history. Answering without
            // it would hold the formation for a tick and make the run depend
            // on how fast this process came up (a lockstep run's hash did).
            if let Some(ls) = &leader_sub
                && !leader_heard
                && k > 0
                && leader.before(k).is_none()
            {
                let until = monotonic_ns() + 100_000_000;
                while leader.before(k).is_none() && monotonic_ns() < until && !signals::terminated()
                {
                    std::thread::sleep(Duration::from_millis(1));
                    while let Some(sample) =
                        ls.receive().with_context(|| ctx("receive leader state"))?
                    {
                        if sample.payload().is_finite() {
                            leader.push(*sample.payload());
                        }
                    }
                }
            }
            let leader_state = leader.before(k);
            let leader_lost = s.leader[id].is_some()
                && k > stale_ticks
                && leader_state.is_none_or(|l| k - l.header.tick > stale_ticks);
            // A process that just started has not heard its leader yet:
            // that is no news.
            if leader_lost != was_leader_lost && leader_heard {
                if leader_lost {
                    tracing::warn!("agent {id}: leader silent at tick {k}: holding the formation");
                } else {
                    tracing::info!("agent {id}: leader back at tick {k}");
                }
            }
            was_leader_lost = leader_lost;
            leader_heard |= leader_state.is_some();
            let mut obs = Observation::from_wire(
                &m,
                t_s,
                leader_state.filter(|_| !leader_lost).as_ref(),
                seen.before(k).as_ref(),
            );
            faults.apply(&mut obs);
            let mut cmd = controller.step(&obs);
            if leader_lost {
                cmd.mode = Mode::HoldNoLeader;
            }
            seq += 1;
            let now = monotonic_ns();
            state_pub
                .send_copy(cmd.state(Header::new(k, seq, id as u32, now)))
                .with_context(|| ctx("publish state"))?;
            setpoints
                .send_copy(cmd.setpoint(
                    Header::new(k, seq, id as u32, monotonic_ns()),
                    m.header.publish_ns,
                ))
                .with_context(|| ctx("publish setpoint"))?;
            let _ = wake_plant
                .notify_with_custom_event_id(EventId::new(services::WAKE_AGENT_BASE + id));
            fresh.take(k);
            if let Some(c) = checkpoints.as_mut() {
                c.maybe_write(&book, now)
                    .with_context(|| ctx("checkpoint latency histograms"))?;
            }
        }
        // Wait for the next wake-up; the timeout only bounds how long a
        // termination request can go unnoticed if no signal interrupts us.
        let _ = waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(200),
        );
        // Consume the notifications, or the WaitSet would wake at once again.
        let _ = wake_me.try_wait(|_| {});
    }
    if let Some(dir) = &cfg.out_dir {
        book.write(&dir.join("latency"), &format!("agent-{id}"))
            .with_context(|| ctx("write latency histograms"))?;
    }
    Ok(())
}
