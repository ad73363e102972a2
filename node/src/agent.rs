//! The `formica agent --id I` process, and a user's own agent binary
//! ([`crate::run_agent`]): one robot's controller on the bus.
//!
//! Transport only. Wait (one futex wait without a timeout, see
//! [`crate::bell`]) for the plant's wake-up; drain the measurement (which
//! carries the leader's broadcast, relayed by the plant) and the camera's
//! obstacles into the [`AgentNode`], which decides what counts and steps the
//! control law (see `agents::node`: one-tick-late peers, resume from the
//! plant's slot echo, leader loss, sensor faults); stamp and send the set
//! point (with this agent's own broadcast inside), and wake the plant.

use std::time::Duration;

use agents::faults::SensorFaults;

use crate::run_dir::RunDir;
use agents::node::News;
use agents::{AgentNode, Controller};
use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use protocol::scenario::Scenario;
use protocol::wire::{Measurement, Mode, Obstacles, Setpoint};

use crate::bell::Bells;
use crate::clock::monotonic_ns;
use crate::latency::{Checkpoints, LatencyBook, Link};
use crate::services::{self, Ipc, RunSpec};
use crate::signals;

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
    pub out_dir: Option<RunDir>,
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

/// An agent's ports, opened in the order the plant's start-up barrier
/// relies on: the wake-up listener last. Its leader's broadcast arrives
/// inside the measurement (the plant relays it from the leader's set
/// point), so an agent holds no port to another agent.
struct Ports {
    measurements: Subscriber<Ipc, Measurement, ()>,
    setpoints: Publisher<Ipc, Setpoint, ()>,
    obstacles: Option<Subscriber<Ipc, Obstacles, ()>>,
    wake_plant: Notifier<Ipc>,
    /// Held, not waited on: its existence is what the plant's start-up
    /// barrier counts. The plant wakes this agent through `bells`.
    _listener: Listener<Ipc>,
    bells: Bells,
}

impl Ports {
    fn open(spec: &RunSpec, node: &Node<Ipc>, s: &Scenario, id: usize) -> Result<Self> {
        let ctx = |what: &str| format!("agent {id}: {what}");
        let obstacles = match s.obstacles.is_empty() {
            true => None,
            false => Some(
                spec.obstacles(node, id)?
                    .subscriber_builder()
                    .create()
                    .with_context(|| ctx("obstacles subscriber"))?,
            ),
        };
        let measurements = spec
            .measurement(node, id)?
            .subscriber_builder()
            .create()
            .with_context(|| ctx("measurement subscriber"))?;
        let setpoints = spec
            .setpoint(node, id)?
            .publisher_builder()
            .create()
            .with_context(|| ctx("setpoint publisher"))?;
        let wake_plant = spec
            .plant_wake(node)?
            .notifier_builder()
            .create()
            .with_context(|| ctx("plant/wake notifier"))?;
        Ok(Self {
            measurements,
            setpoints,
            obstacles,
            wake_plant,
            bells: Bells::open(spec).with_context(|| ctx("doorbell"))?,
            _listener: spec
                .agent_wake(node, id)?
                .listener_builder()
                .create()
                .with_context(|| ctx("wake listener"))?,
        })
    }

    /// The links this agent records: the measurement always, the camera's
    /// obstacles if it has a camera.
    fn links(&self) -> Vec<Link> {
        let mut links = vec![Link::Measurement];
        links.extend(self.obstacles.as_ref().map(|_| Link::Obstacles));
        links
    }

    /// Everything that arrived since the last pass into `node` (camera
    /// frames are kept for later ticks); the newest measurement worth
    /// answering, held in the plant's shared memory.
    ///
    /// Held, not copied: a measurement is 936 bytes, mostly neighbour and
    /// nearby slots that are empty, and an agent reads it cold each tick
    /// (see `Cargo.toml`'s release profile), so copying it out would fetch
    /// every line where the law reads only the filled ones.
    fn drain<C: Controller>(
        &self,
        node: &mut AgentNode<C>,
        book: &mut LatencyBook,
    ) -> Result<Option<Sample<Ipc, Measurement, ()>>> {
        let mut newest = None;
        while let Some(sample) = self.measurements.receive().context("receive measurement")? {
            book.record(Link::Measurement, sample.header.publish_ns, monotonic_ns());
            // Newest only: an older one is already answered too late (and
            // its chunk goes back to the plant here).
            if node.accepts(sample.payload()) {
                newest = Some(sample);
            }
        }
        if let Some(os) = &self.obstacles {
            while let Some(sample) = os.receive().context("receive obstacles")? {
                if node.offer_obstacles(sample.payload()) {
                    book.record(Link::Obstacles, sample.header.publish_ns, monotonic_ns());
                }
            }
        }
        Ok(newest)
    }
}

/// Run agent `cfg.id` flying `controller` until a termination request.
pub fn run<C: Controller>(cfg: AgentConfig, controller: C) -> Result<()> {
    let (s, id) = (&cfg.scenario, cfg.id);
    anyhow::ensure!(
        id < s.n_agents(),
        "agent {id}: no such agent (the scenario has {})",
        s.n_agents()
    );
    let spec = RunSpec::new(&cfg.run_id, s.n_agents())?;
    let bus = spec.node(&format!("agent-{id}"))?;
    let ports = Ports::open(&spec, &bus, s, id)?;
    // From here on the plant rings the doorbell; what it rang before is in
    // the first drain. A stop signal rings it too, so the wait below needs
    // no timeout.
    let mut seen = ports.bells.listen(id);
    ports.bells.ring_on_stop(id);
    // Every port exists now: tell the plant, whose start-up barrier waits
    // for each agent's wake-up listener before it publishes tick 0.
    let _ = ports
        .wake_plant
        .notify_with_custom_event_id(EventId::new(services::WAKE_HELLO));
    let mut node = AgentNode::new(s, id, controller, sensor_faults(&cfg)?);
    if cfg.fixture == Some(Fixture::IgnoreSigterm) {
        signals::ignore_termination();
    }
    let mut book = LatencyBook::for_flight(&ports.links());
    let mut checkpoints = cfg.out_dir.as_ref().map(|dir| {
        let share = id as f64 / s.n_agents() as f64;
        let every = Checkpoints::interval_s(s.n_agents());
        Checkpoints::new(
            &dir.latency_dir(),
            &format!("agent-{id}"),
            every,
            share,
            monotonic_ns(),
        )
    });
    while !signals::terminated() {
        let newest = ports
            .drain(&mut node, &mut book)
            .with_context(|| format!("agent {id}"))?;
        if let Some(sample) = newest {
            let m = sample.payload();
            let k = m.header.tick;
            misbehave(cfg.fixture, k);
            let mut answer = node.tick(m);
            drop(sample);
            if let Some(news) = answer.news {
                tell(id, news);
            }
            let now = monotonic_ns();
            answer.setpoint.header.publish_ns = now;
            ports
                .setpoints
                .send_copy(answer.setpoint)
                .with_context(|| format!("agent {id}: publish setpoint"))?;
            // A plant still busy finds the answer in the ready set; only a
            // sleeping one is woken.
            if ports.bells.answered(id) {
                let wake = EventId::new(services::WAKE_AGENT_BASE + id);
                let _ = ports.wake_plant.notify_with_custom_event_id(wake);
            }
            if let Some(c) = checkpoints.as_mut() {
                c.maybe_write(&book, now)
                    .with_context(|| format!("agent {id}: checkpoint latency histograms"))?;
            }
        }
        // Wait for the next wake-up (and consume it): the plant's ring, or a
        // stop signal's (which rings even if it came before the wait).
        ports.bells.wait(id, &mut seen, None);
    }
    // Off the bus before the latency file: the CPU time it records then
    // includes iceoryx2's teardown of this process's ports and node, as a
    // parent's `wait4` would (all but the kernel's own exit).
    drop(ports);
    drop(bus);
    if let Some(dir) = &cfg.out_dir {
        book.write(&dir.latency_dir(), &format!("agent-{id}"))
            .with_context(|| format!("agent {id}: write latency histograms"))?;
    }
    Ok(())
}

/// The sensor faults the run's chaos plan puts on this agent.
fn sensor_faults(cfg: &AgentConfig) -> Result<SensorFaults> {
    let s = &cfg.scenario;
    let mut plan = s.chaos.clone();
    if let Some(spec) = &cfg.chaos {
        plan.extend(protocol::chaos::parse(spec, s.n_agents())?);
    }
    Ok(SensorFaults::new(
        &plan.sensor_faults(cfg.id),
        s.seed,
        cfg.id,
    ))
}

/// A test fixture's misbehaviour on tick `k`, if it has one.
fn misbehave(fixture: Option<Fixture>, k: u64) {
    match fixture {
        Some(Fixture::CrashOnFirstSample) => std::process::exit(101),
        Some(Fixture::HangAtTick(h)) if h == k => loop {
            std::thread::sleep(Duration::from_secs(3600));
        },
        _ => {}
    }
}

fn tell(id: usize, news: News) {
    match news {
        News::Resumed { tick, slot } => tracing::info!(
            "agent {id}: resumed at tick {tick} from the echoed slot (waypoint {}, lap {}, mode {})",
            slot.waypoint,
            slot.lap,
            Mode::try_from(slot.mode).map_or("?", |m| m.name())
        ),
        News::LeaderLost { tick } => {
            tracing::warn!("agent {id}: leader silent at tick {tick}: holding the formation")
        }
        News::LeaderBack { tick } => tracing::info!("agent {id}: leader back at tick {tick}"),
    }
}
