//! The `formica plant` process: carries the plant node's tick over the bus.
//!
//! One tick, both clocks (the decisions are `plant_sim::node::PlantNode`'s):
//! 1. publish each agent's measurement of tick k and wake it;
//! 2. publish the world state of tick k and wake the detector;
//! 3. collect set points answering tick k — lockstep: until every agent has
//!    answered or the deadline passed; realtime: until the next tick is due;
//! 4. record what drives each robot (its answer, a held one, or a brake)
//!    and step the world.

use std::time::Duration;

use crate::bell::Bells;
use crate::clock::{monotonic_ns, sleep_until_ns};
use crate::latency::{Checkpoints, LatencyBook, Link};
use crate::plain;
use crate::run_dir::RunDir;
use crate::services::{self, Event, Ipc, RunSpec, WAKE_AGENT_BASE, WAKE_HELLO};
use crate::signals;
use anyhow::{Context, Result};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::PortFactory;
use protocol::scenario::{Clock, Scenario};
use protocol::wire::{
    Header, LiveStatus, Measurement, NEVER, PUBLISHER_PLANT, PlantStatus, SenseDone, Setpoint,
    WorldState,
};

use plant_sim::node::PlantNode;
pub use plant_sim::node::{PlantStats, Startup};
use plant_sim::record::Recorder;
use plant_sim::world::formation_error_m;

/// What the plant is asked to do.
#[derive(Debug, Clone)]
pub struct PlantConfig {
    pub run_id: String,
    pub scenario: Scenario,
    pub clock: Clock,
    pub ticks: u64,
    pub out_dir: RunDir,
    /// How long tick 0 waits for every agent to come up.
    pub startup_timeout: Duration,
    /// A restart: resume from the world state the orchestrator republishes
    /// on `plant/resume` (the dead plant's last), appending to the recording.
    pub resume: bool,
    /// Lockstep: ticks a scheduled process fault is due on (sorted). Each is
    /// held, before it is published, until the orchestrator says the fault
    /// was carried out, so the fault lands on the same tick in every run.
    pub hold_ticks: Vec<u64>,
    /// The agents are pinned to the plant's CPU: after waking each, the
    /// plant yields it, so the agent answers while the others are still
    /// being woken and its answer is taken at once. Otherwise the plant,
    /// which owes the scheduler the time it spent publishing, only gets
    /// the CPU back after every agent ran, and each answer waits for the
    /// slowest of the swarm.
    pub share_cpu: bool,
}

struct Ports {
    world: Publisher<Ipc, WorldState, ()>,
    measurements: Vec<Publisher<Ipc, Measurement, ()>>,
    setpoints: Vec<Subscriber<Ipc, Setpoint, ()>>,
    /// Each agent's iceoryx2 wake-up, for one that does not wait on its
    /// doorbell (`bells`).
    wake_agents: Vec<Notifier<Ipc>>,
    bells: Bells,
    /// The agents' wake-up services, to see who is listening (start-up).
    agent_wake_services: Vec<Event>,
    wake_sense: Notifier<Ipc>,
    /// Present when the scenario has obstacles (a detector runs).
    sense: Option<SensePorts>,
    /// Waited on with its own `timed_wait`, not a `poll` of its socket:
    /// with N notifiers its state can say "notified" with no datagram left
    /// (a notifier that finds it notified sends none, and a drain racing
    /// two can take the second's), which only the listener's own wait sees.
    wake_me: Listener<Ipc>,
    status: Publisher<Ipc, PlantStatus, ()>,
    live: Publisher<Ipc, LiveStatus, ()>,
    /// Agents whose set point service to drain on the next pass.
    ready: Vec<bool>,
    /// This tick's measurements, computed before any is sent.
    outbox: Vec<Measurement>,
}

struct SensePorts {
    wake: Event,
    done: Subscriber<Ipc, SenseDone, ()>,
    /// Newest tick the detector has answered.
    answered: Option<u64>,
}

/// What the plant measures of its loop: the run's histograms (written to
/// `latency/` at exit) and the live window.
struct Meters {
    book: LatencyBook,
    live: LiveWindow,
    checkpoints: Checkpoints,
}

/// Loop times since the last live publication (for people, not control:
/// the histograms in `latency/` are the record).
struct LiveWindow {
    loops_us: Vec<f32>,
    agent_max_us: Vec<f32>,
    next_ns: u64,
}

/// Live publications per second.
const LIVE_HZ: u64 = 10;

impl LiveWindow {
    fn new(n: usize) -> Self {
        Self {
            loops_us: Vec::with_capacity(4096),
            agent_max_us: vec![f32::NAN; n],
            next_ns: 0,
        }
    }

    fn record(&mut self, agent: usize, answers_ns: u64, now_ns: u64) {
        let us = now_ns.saturating_sub(answers_ns) as f32 / 1e3;
        // Bounded: a window never holds more than a few seconds of answers.
        if self.loops_us.len() < 1 << 20 {
            self.loops_us.push(us);
        }
        let m = &mut self.agent_max_us[agent];
        if m.is_nan() || us > *m {
            *m = us;
        }
    }

    /// The percentile `q` of the window (it reorders the window).
    fn quantile(&mut self, q: f64) -> f64 {
        if self.loops_us.is_empty() {
            return f64::NAN;
        }
        let k = ((self.loops_us.len() - 1) as f64 * q).round() as usize;
        let (_, v, _) = self.loops_us.select_nth_unstable_by(k, f32::total_cmp);
        f64::from(*v)
    }
}

/// Publish the live view of tick `k` (every 1/LIVE_HZ s of wall time, and
/// at the end) and start a new window.
fn publish_live(
    ports: &Ports,
    window: &mut LiveWindow,
    cfg: &PlantConfig,
    plant: &PlantNode,
    k: u64,
    seq: &mut u64,
) -> Result<()> {
    let (s, clock, total) = (&cfg.scenario, cfg.clock, cfg.ticks);
    let (states, applied, stats) = (plant.states(), plant.applied(), &plant.stats);
    let mut sample = ports.live.loan().context("plant: loan live sample")?;
    let l = sample.payload_mut();
    *seq += 1;
    l.header = Header::new(k, *seq, PUBLISHER_PLANT, monotonic_ns());
    l.len = states.len() as u32;
    l.clock = u32::from(clock == Clock::Realtime);
    l.ticks_total = total;
    l.sim_time_s = k as f64 * s.dt_s;
    l.loop_p50_us = window.quantile(0.5);
    l.loop_p99_us = window.quantile(0.99);
    l.deadline_misses = stats.deadline_misses;
    for (i, a) in l.agents[..states.len()].iter_mut().enumerate() {
        a.formation_error_m = s.leader[i].map_or(f32::NAN, |ld| {
            formation_error_m(&states[i], &states[ld], applied[i].offset_m) as f32
        });
        a.loop_us = window.agent_max_us[i];
        a.mode = applied[i].slot.mode.min(u8::MAX as u32) as u8;
    }
    sample.send().context("plant: publish live")?;
    window.loops_us.clear();
    window.agent_max_us.fill(f32::NAN);
    window.next_ns = monotonic_ns() + 1_000_000_000 / LIVE_HZ;
    Ok(())
}

/// Run the plant until the last tick or a termination request.
pub fn run(cfg: PlantConfig) -> Result<PlantStats> {
    let begin_ns = monotonic_ns();
    let s = &cfg.scenario;
    let spec = RunSpec::new(&cfg.run_id, s.n_agents())?;
    let node = spec.node("plant")?;
    let mut ports = open_ports(&spec, &node, s.n_agents(), !s.obstacles.is_empty())?;
    let ports_ns = monotonic_ns();
    let mut plant = PlantNode::new(s, cfg.clock)?;
    plant.stats.startup.begin_ns = begin_ns;
    plant.stats.startup.ports_ns = ports_ns;
    let first_tick = match cfg.resume {
        true => resume(&spec, &node, &mut plant, cfg.startup_timeout)?,
        false => 0,
    };
    let mut recorder = open_recorder(&cfg, first_tick)?;
    let mut meters = Meters::new(&cfg.out_dir, s.n_agents());
    let mut seq = 0u64;
    let dt_ns = (s.dt_s * 1e9) as u64;
    let deadline = Duration::from_secs_f64(s.deadline_ms / 1e3);
    let Some(first_agent_ns) = wait_for_agents(&ports, cfg.startup_timeout)? else {
        // Stopped before the swarm was up (e.g. an agent could not start):
        // a clean stop, not an error of the plant's.
        return Ok(plant.stats);
    };
    plant.stats.startup.first_agent_ns = first_agent_ns;
    plant.stats.startup.ticking_ns = monotonic_ns();
    tracing::debug!("plant: every agent is listening; ticking from {first_tick}");
    let started = monotonic_ns();
    let faults_applied = fault_reports(&cfg, &spec, &node)?;
    let mut faults_done: Option<u64> = None;
    for k in first_tick..cfg.ticks {
        if signals::terminated() {
            break;
        }
        if let Some(sub) = &faults_applied
            && cfg.hold_ticks.binary_search(&k).is_ok()
        {
            hold_for_faults(sub, k, &mut faults_done, deadline);
        }
        let until = match cfg.clock {
            Clock::Realtime => {
                let due = started + (k - first_tick) * dt_ns;
                sleep_until_ns(due);
                if monotonic_ns() > due + dt_ns / 2 {
                    plant.stats.late_ticks += 1;
                }
                due + dt_ns
            }
            Clock::Lockstep if k == 0 => monotonic_ns() + cfg.startup_timeout.as_nanos() as u64,
            Clock::Lockstep => monotonic_ns() + deadline.as_nanos() as u64,
        };
        plant.begin(k);
        publish_tick(
            &mut ports,
            &mut plant,
            k,
            &mut seq,
            cfg.share_cpu,
            &mut meters,
        )?;
        let complete = collect(&mut ports, &mut plant, k, until, cfg.clock, &mut meters);
        let (states, applied) = plant.end(complete);
        recorder
            .write(k, states, applied)
            .context("plant: write trajectory")?;
        plant.step(first_tick);
        publish_status(&ports, &plant, k, &mut seq)?;
        let now = monotonic_ns();
        meters
            .checkpoints
            .maybe_write(&meters.book, now)
            .context("plant: checkpoint latency histograms")?;
        if now >= meters.live.next_ns || k + 1 == cfg.ticks {
            publish_live(&ports, &mut meters.live, &cfg, &plant, k, &mut seq)?;
        }
    }
    finish(&cfg, recorder, &meters, plant.stats, started)
}

/// Lockstep with process faults due: the orchestrator's word that a tick's
/// faults were carried out.
fn fault_reports(
    cfg: &PlantConfig,
    spec: &RunSpec,
    node: &iceoryx2::node::Node<Ipc>,
) -> Result<Option<Subscriber<Ipc, protocol::wire::ChaosApplied, ()>>> {
    if cfg.clock != Clock::Lockstep || cfg.hold_ticks.is_empty() {
        return Ok(None);
    }
    let sub = spec.chaos_applied(node)?.subscriber_builder().create();
    Ok(Some(sub.context("plant: chaos/applied subscriber")?))
}

/// The run's end, however it came: the journal flushed, the latency
/// histograms and `plant.json` written.
fn finish(
    cfg: &PlantConfig,
    recorder: Recorder,
    meters: &Meters,
    mut stats: PlantStats,
    started_ns: u64,
) -> Result<PlantStats> {
    recorder.finish().context("plant: flush trajectory")?;
    meters
        .book
        .write(&cfg.out_dir.latency_dir(), "plant")
        .context("plant: write latency histograms")?;
    stats.wall_s = (monotonic_ns() - started_ns) as f64 * 1e-9;
    let json = serde_json::to_string_pretty(&stats).expect("stats serialise");
    std::fs::write(cfg.out_dir.plant_stats(), json).context("plant: write plant.json")?;
    Ok(stats)
}

/// The trajectory journal: new, or appended to after a restart.
fn open_recorder(cfg: &PlantConfig, first_tick: u64) -> Result<Recorder> {
    let path = cfg.out_dir.trajectory();
    let (n, dt) = (cfg.scenario.n_agents(), cfg.scenario.dt_s);
    match cfg.resume {
        true => Recorder::append(&path, n, dt, first_tick),
        false => Recorder::create(&path, n, dt),
    }
    .with_context(|| format!("plant: open {}", path.display()))
}

impl Meters {
    fn new(out_dir: &RunDir, n: usize) -> Self {
        let dir = out_dir.latency_dir();
        Self {
            book: LatencyBook::for_flight(&[Link::Setpoint, Link::Loop]),
            live: LiveWindow::new(n),
            checkpoints: Checkpoints::new(&dir, "plant", 1.0, 0.5, monotonic_ns()),
        }
    }
}

/// Hold tick `k` until the orchestrator reports the faults due on it carried
/// out (it reads tick k−1's status, applies them, then says so). Polled at a
/// millisecond: a hold lasts one fault, a few times a run. Never a hang: a
/// plant without an orchestrator (started by hand) goes on after `limit`.
fn hold_for_faults(
    sub: &Subscriber<Ipc, protocol::wire::ChaosApplied, ()>,
    k: u64,
    done: &mut Option<u64>,
    limit: Duration,
) {
    let until = monotonic_ns() + limit.as_nanos() as u64;
    loop {
        while let Ok(Some(sample)) = sub.receive() {
            *done = Some(sample.payload().header.tick);
        }
        if done.is_some_and(|t| t >= k) || signals::terminated() {
            return;
        }
        if monotonic_ns() >= until {
            tracing::warn!("plant: tick {k}: no word that its faults were carried out; going on");
            return;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn open_ports(
    spec: &RunSpec,
    node: &iceoryx2::node::Node<Ipc>,
    n: usize,
    with_sense: bool,
) -> Result<Ports> {
    let world = spec
        .world(node)?
        .publisher_builder()
        .create()
        .context("plant: world publisher")?;
    let mut measurements = Vec::with_capacity(n);
    let mut setpoints = Vec::with_capacity(n);
    let mut wake_agents = Vec::with_capacity(n);
    let mut agent_wake_services = Vec::with_capacity(n);
    for i in 0..n {
        measurements.push(
            spec.measurement(node, i)?
                .publisher_builder()
                .create()
                .with_context(|| format!("plant: agent/{i}/measurement publisher"))?,
        );
        setpoints.push(
            spec.setpoint(node, i)?
                .subscriber_builder()
                .create()
                .with_context(|| format!("plant: agent/{i}/setpoint subscriber"))?,
        );
        let wake = spec.agent_wake(node, i)?;
        wake_agents.push(
            wake.notifier_builder()
                .create()
                .with_context(|| format!("plant: agent/{i}/wake notifier"))?,
        );
        agent_wake_services.push(wake);
    }
    let sense_wake = spec.sense_wake(node)?;
    let wake_sense = sense_wake
        .notifier_builder()
        .create()
        .context("plant: sense/wake notifier")?;
    let sense = if with_sense {
        Some(SensePorts {
            wake: sense_wake,
            done: spec
                .sense_done(node)?
                .subscriber_builder()
                .create()
                .context("plant: sense/done subscriber")?,
            answered: None,
        })
    } else {
        None
    };
    let wake_me = spec
        .plant_wake(node)?
        .listener_builder()
        .create()
        .context("plant: plant/wake listener")?;
    let status = spec
        .plant_status(node)?
        .publisher_builder()
        .create()
        .context("plant: plant/status publisher")?;
    let live = spec
        .plant_live(node)?
        .publisher_builder()
        .create()
        .context("plant: plant/live publisher")?;
    Ok(Ports {
        ready: vec![true; n],
        outbox: Vec::with_capacity(n),
        status,
        live,
        world,
        measurements,
        setpoints,
        wake_agents,
        bells: Bells::open(spec).context("plant: doorbells")?,
        agent_wake_services,
        wake_sense,
        sense,
        wake_me,
    })
}

/// The start-up barrier: tick 0 is published only once every agent (and the
/// detector, if there is one) listens.
///
/// An agent opens its wake-up listener last, after every publisher and
/// subscriber it uses, and then says hello on the plant's wake-up event. So
/// once every agent listens, every port of the swarm exists, and each
/// publisher's first send connects to all of its subscribers. Without this, a
/// follower that subscribes to its leader after the leader's first broadcast
/// only receives it (from history) on the leader's *next* send, and lockstep
/// runs stop being deterministic.
///
/// Each agent is looked at until it is seen listening (not all N on each
/// of the N hellos), and once all were seen, all are looked at once more: an
/// agent that died and was restarted meanwhile is waited for again.
/// Returns when the first agent was seen listening (CLOCK_MONOTONIC ns), or
/// None if a termination request came first.
fn wait_for_agents(ports: &Ports, timeout: Duration) -> Result<Option<u64>> {
    let until = monotonic_ns() + timeout.as_nanos() as u64;
    let services = &ports.agent_wake_services;
    let listening = |i: usize| services[i].dynamic_config().number_of_listeners() > 0;
    let mut missing: Vec<usize> = (0..services.len()).collect();
    let mut first_ns = None;
    loop {
        let before = missing.len();
        missing.retain(|&i| !listening(i));
        if missing.len() < before {
            first_ns.get_or_insert_with(monotonic_ns);
        }
        if missing.is_empty() {
            missing = (0..services.len()).filter(|&i| !listening(i)).collect();
        }
        let sense_missing = ports
            .sense
            .as_ref()
            .is_some_and(|p| p.wake.dynamic_config().number_of_listeners() == 0);
        if missing.is_empty() && !sense_missing {
            return Ok(Some(first_ns.unwrap_or_else(monotonic_ns)));
        }
        let now = monotonic_ns();
        if signals::terminated() {
            return Ok(None);
        }
        if now >= until {
            let who = if missing.is_empty() {
                "the detector".to_string()
            } else {
                format!("agents {missing:?}")
            };
            anyhow::bail!(
                "plant: {who} did not start within {:.1} s (raise --startup-timeout)",
                timeout.as_secs_f64()
            );
        }
        // Woken by each agent's hello; the bound only covers a lost one.
        let wait = Duration::from_nanos(until - now).min(Duration::from_millis(50));
        services::wait_at_most(&ports.wake_me, wait, |_| {});
    }
}

/// A restarted agent or detector said hello: connect the publishers to its
/// new subscribers now (iceoryx2 does it on the next send, which in lockstep
/// would wait for the very answer we are waiting for), which hands it the
/// latest sample from history, and wake everyone to look.
fn reconnect(ports: &Ports) {
    for p in &ports.measurements {
        let _ = p.update_connections();
    }
    let _ = ports.world.update_connections();
    let _ = ports.status.update_connections();
    for (i, w) in ports.wake_agents.iter().enumerate() {
        ports.bells.ring(i, w);
    }
    let _ = ports.wake_sense.notify();
}

/// Resume after a restart: wait for the orchestrator's copy of the dead
/// plant's last world state and put every robot where it was. Returns the
/// tick to continue with (that state's tick: it may not have been recorded).
fn resume(
    spec: &RunSpec,
    node: &iceoryx2::node::Node<Ipc>,
    plant: &mut PlantNode,
    timeout: Duration,
) -> Result<u64> {
    let sub = spec
        .plant_resume(node)?
        .subscriber_builder()
        .create()
        .context("plant: plant/resume subscriber")?;
    let until = monotonic_ns() + timeout.as_nanos() as u64;
    loop {
        if let Some(sample) = sub.receive().context("plant: receive resume state")? {
            let w = sample.payload();
            anyhow::ensure!(
                w.len as usize == plant.len() && w.as_slice().iter().all(|r| r.is_finite()),
                "plant: the resume state does not fit this scenario ({} robots, expected {})",
                w.len,
                plant.len()
            );
            plant.resume(w.header.tick, w.as_slice());
            tracing::info!("plant: resuming at tick {}", w.header.tick);
            return Ok(w.header.tick);
        }
        if monotonic_ns() >= until || signals::terminated() {
            anyhow::bail!(
                "plant: no resume state within {:.1} s",
                timeout.as_secs_f64()
            );
        }
        // The orchestrator refreshes its connections every few ms.
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn publish_status(ports: &Ports, plant: &PlantNode, k: u64, seq: &mut u64) -> Result<()> {
    let stats = &plant.stats;
    let mut sample = plain::loan(&ports.status).context("plant: loan status sample")?;
    let st = sample.payload_mut();
    *seq += 1;
    st.header = Header::new(k, *seq, PUBLISHER_PLANT, monotonic_ns());
    st.len = plant.len() as u32;
    st.ticks = stats.ticks;
    st.deadline_misses = stats.deadline_misses;
    st.stale_setpoints = stats.stale_setpoints;
    st.rejected_samples = stats.rejected_samples;
    st.late_ticks = stats.late_ticks;
    for (slot, last) in st.last_answer_tick.iter_mut().zip(plant.last_answers()) {
        *slot = last.unwrap_or(NEVER);
    }
    sample.send().context("plant: publish status")?;
    Ok(())
}

fn publish_tick(
    ports: &mut Ports,
    plant: &mut PlantNode,
    k: u64,
    seq: &mut u64,
    share_cpu: bool,
    meters: &mut Meters,
) -> Result<()> {
    // Every measurement first, then send them back to back: what an agent
    // waits for between its wake-up and the plant's collection of its
    // answer is the sending of the others, so that loop does nothing else.
    ports.outbox.clear();
    for i in 0..ports.measurements.len() {
        *seq += 1;
        let m = plant.measurement(i, Header::new(k, *seq, PUBLISHER_PLANT, 0));
        ports.outbox.push(m);
    }
    for i in 0..ports.outbox.len() {
        let m = &mut ports.outbox[i];
        m.header.publish_ns = monotonic_ns();
        ports.measurements[i]
            .send_copy(*m)
            .with_context(|| format!("plant: publish agent/{i}/measurement"))?;
        ports.bells.ring(i, &ports.wake_agents[i]);
        if share_cpu {
            // SAFETY: sched_yield has no preconditions.
            unsafe { libc::sched_yield() };
            // Whoever answered meanwhile is in the ready set (it did not
            // notify: we were not waiting); only those are looked at.
            let setpoints = &ports.setpoints;
            ports
                .bells
                .take_answers(|j| take_setpoints(&setpoints[j], j, plant, meters));
        }
    }
    let mut sample = plain::loan(&ports.world).context("plant: loan world sample")?;
    *seq += 1;
    plant.world_state(
        Header::new(k, *seq, PUBLISHER_PLANT, monotonic_ns()),
        sample.payload_mut(),
    );
    sample.send().context("plant: publish world")?;
    let _ = ports.wake_sense.notify();
    Ok(())
}

/// Take the set points of every agent marked ready (by its doorbell's
/// ready bit, a notify's event id, or a look at everyone), and unmark it.
fn drain_ready(ports: &mut Ports, plant: &mut PlantNode, meters: &mut Meters) {
    let ready = &mut ports.ready;
    ports.bells.take_answers(|i| ready[i] = true);
    for (i, sub) in ports.setpoints.iter().enumerate() {
        if std::mem::take(&mut ports.ready[i]) {
            take_setpoints(sub, i, plant, meters);
        }
    }
}

/// Every set point agent `i` has sent since the last look, offered to the
/// plant and timed.
fn take_setpoints(
    sub: &Subscriber<Ipc, Setpoint, ()>,
    i: usize,
    plant: &mut PlantNode,
    meters: &mut Meters,
) {
    while let Ok(Some(sample)) = sub.receive() {
        let sp = sample.payload();
        let now = monotonic_ns();
        meters
            .book
            .record(Link::Setpoint, sp.header.publish_ns, now);
        meters.book.record(Link::Loop, sp.answers_ns, now);
        meters.live.record(i, sp.answers_ns, now);
        plant.offer(i, sp, Some(now));
    }
}

/// How many agents have answered tick `k`.
fn answered_now(plant: &PlantNode, k: u64) -> usize {
    plant.last_answers().filter(|t| *t == Some(k)).count()
}

/// The agents that have not answered tick `k`, as "agents [3, 40..=63]".
fn unanswered(plant: &PlantNode, k: u64) -> String {
    let late: Vec<usize> = plant
        .last_answers()
        .enumerate()
        .filter(|(_, t)| *t != Some(k))
        .map(|(i, _)| i)
        .collect();
    format!("agents [{}]", id_runs(&late))
}

/// Sorted ids as runs: `[1, 2, 3, 5]` → "1..=3, 5"; past 16 runs, a count
/// of the rest.
fn id_runs(ids: &[usize]) -> String {
    let mut runs: Vec<String> = Vec::new();
    let mut i = 0;
    while i < ids.len() {
        let mut j = i;
        while j + 1 < ids.len() && ids[j + 1] == ids[j] + 1 {
            j += 1;
        }
        runs.push(match j > i {
            true => format!("{}..={}", ids[i], ids[j]),
            false => ids[i].to_string(),
        });
        i = j + 1;
    }
    let more = runs.len().saturating_sub(16);
    runs.truncate(16);
    match more {
        0 => runs.join(", "),
        m => format!("{} and {m} more", runs.join(", ")),
    }
}

/// Drain set points until every agent answered tick `k` (in lockstep, and
/// the detector too) or `until_ns`. Returns whether every agent answered.
fn collect(
    ports: &mut Ports,
    plant: &mut PlantNode,
    k: u64,
    until_ns: u64,
    clock: Clock,
    meters: &mut Meters,
) -> bool {
    // The first pass looks at everyone; later ones only at who answered
    // (marked in the doorbells' ready set, or a notify's event id); at the
    // deadline everyone is looked at once more.
    ports.ready.iter_mut().for_each(|r| *r = true);
    let mut last_look: Option<usize> = None;
    // A wait that runs long says whose answers it still lacks (after 1 s,
    // then 2, 4, … s): a lost answer is then traced to its agent or host.
    let started_ns = monotonic_ns();
    let mut tell_after_ns = 1_000_000_000u64;
    loop {
        drain_ready(ports, plant, meters);
        let sense_ok = match &mut ports.sense {
            None => true,
            Some(p) => {
                while let Ok(Some(sample)) = p.done.receive() {
                    let t = sample.payload().header.tick;
                    p.answered = Some(p.answered.map_or(t, |a| a.max(t)));
                }
                // Realtime does not wait for the camera: it lags as it lags.
                clock == Clock::Realtime || p.answered.is_some_and(|a| a >= k)
            }
        };
        if let Some(before) = last_look {
            // Every answer is announced (ready bit or event id) right after
            // it is sent, so this look rarely finds one: an agent caught
            // between the two, or a lost wake-up (a bug).
            let late = answered_now(plant, k) - before;
            if late > 0 {
                tracing::debug!("plant: tick {k}: {late} answer(s) found by the deadline's look");
            }
            return plant.all_answered() && sense_ok;
        }
        if plant.all_answered() && sense_ok {
            return true;
        }
        let now = monotonic_ns();
        if now >= until_ns || signals::terminated() {
            last_look = Some(answered_now(plant, k));
            ports.ready.iter_mut().for_each(|r| *r = true);
            continue;
        }
        if now - started_ns >= tell_after_ns {
            tracing::warn!(
                "plant: tick {k}: still waiting after {:.0} s for {}{}",
                (now - started_ns) as f64 * 1e-9,
                unanswered(plant, k),
                if sense_ok { "" } else { " and the detector" }
            );
            while now - started_ns >= tell_after_ns {
                tell_after_ns *= 2;
            }
        }
        // Sleep until an agent wakes us (or the deadline); drain the events.
        // Agents notify only while we say we wait: one that answered after
        // the drain but before the flag went up is in the ready set.
        let ready = &mut ports.ready;
        ports.bells.plant_waiting(true);
        if ports.bells.take_answers(|i| ready[i] = true) {
            ports.bells.plant_waiting(false);
            continue;
        }
        let mut hello = false;
        let wait_ns = (until_ns - now).min(started_ns + tell_after_ns - now);
        services::wait_at_most(&ports.wake_me, Duration::from_nanos(wait_ns), |e| {
            let id = e.id.as_value();
            hello |= id == WAKE_HELLO;
            if let Some(r) = id
                .checked_sub(WAKE_AGENT_BASE)
                .and_then(|i| ready.get_mut(i))
            {
                *r = true;
            }
        });
        ports.bells.plant_waiting(false);
        if hello {
            reconnect(ports);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn whose_answers_are_missing_reads_as_runs() {
        assert_eq!(id_runs(&[]), "");
        assert_eq!(id_runs(&[1, 2, 3, 5]), "1..=3, 5");
        let every_other: Vec<usize> = (0..40).step_by(2).collect();
        let said = id_runs(&every_other);
        assert!(said.ends_with(", 30 and 4 more"), "{said}");
    }
}
