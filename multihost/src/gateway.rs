//! `formica gateway`: a run's iceoryx2 services bridged between hosts.
//!
//! Each host of a run has one gateway. Towards its own host's processes a
//! gateway stands in for what is on the other side: the **home** gateway
//! (on the plant's host) holds the ports of every agent that flies
//! elsewhere — a measurement subscriber, a set-point publisher, a wake-up
//! listener, a notifier on the plant's wake-up — so the plant cannot tell
//! a remote agent from a local one; an **away** gateway holds the plant's
//! side of its own agents' services. Only those services cross, and they
//! cross once per tick: everything one host owes the other at a wake-up
//! goes out as one Zenoh message ([`crate::batch`]).
//!
//! Each gateway runs two threads, one per direction, because iceoryx2 ports
//! are `!Send` and a Zenoh subscriber delivers on Zenoh's threads: the
//! *outbound* thread waits on its host's wake-ups and sends batches; the
//! *inbound* thread takes batches (and control) from a channel that Zenoh's
//! callbacks feed, and publishes them here. Events cross as well as
//! samples: a published sample is followed by the wake-up it would have
//! had, and an agent's hello on the far side (its ports exist) becomes the
//! hello the plant's start-up barrier waits for.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use formica_node::bell::Bells as Doorbells;
use formica_node::clock::monotonic_ns;
use formica_node::latency::{LatencyBook, Link};
use formica_node::services::{self, Ipc, RunSpec, WAKE_AGENT_BASE, WAKE_HELLO};
use formica_node::signals;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{EventId, PortFactory};
use protocol::hosts::Placement;
use protocol::wire::{self, HostEvent, HostRequest, Measurement, Obstacles, Setpoint};
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

use crate::batch::{self, Packer, Record};
use crate::bells::Bells;
use crate::control::{self, Control, Report};
use crate::resend::{self, Forwarded};
use crate::zconf::{self, Mode, key};

/// How long the home gateway waits for a host's daemon to answer at all.
const HOST_ANSWER: Duration = Duration::from_secs(10);

/// How long a gateway holds a partial batch for the rest of a tick.
pub const DEFAULT_FLUSH_US: u64 = 500;

/// The last 64 ticks' times (send or arrival) on one host, by tick.
#[derive(Debug, Clone)]
struct TickTimes([(u64, u64); 64]);

impl TickTimes {
    fn new() -> Self {
        Self([(u64::MAX, 0); 64])
    }

    /// Keeps the first time of each tick.
    fn note(&mut self, tick: u64, ns: u64) {
        let slot = &mut self.0[(tick % 64) as usize];
        if slot.0 != tick {
            *slot = (tick, ns);
        }
    }

    fn of(&self, tick: u64) -> Option<u64> {
        let (t, ns) = self.0[(tick % 64) as usize];
        (t == tick).then_some(ns)
    }
}

fn z_err(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

fn ctx(what: &str) -> String {
    format!("gateway: {what}")
}

/// A publisher of batches on `key`: never dropped under congestion (a lost
/// batch stalls lockstep until it is sent again), and sent at once, not
/// held for Zenoh's own batching (ours is a tick).
fn batches_to(z: &zenoh::Session, key: String) -> Result<zenoh::pubsub::Publisher<'static>> {
    z.declare_publisher(key)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(z_err)
}

// ---------------------------------------------------------------- home --

/// What the home gateway needs to know.
#[derive(Debug, Clone)]
pub struct Home {
    pub run: String,
    /// The run directory (its latency files are collected there).
    pub out: std::path::PathBuf,
    /// The run copy of the scenario, sent to every host.
    pub scenario: std::path::PathBuf,
    pub placement: Placement,
    pub chaos: Option<String>,
    pub flush: Duration,
}

/// Zenoh → the home gateway's inbound thread.
enum HomeIn {
    Up(usize, Vec<u8>),
    Report(usize, Report),
    Alive(usize, bool),
}

/// What the two threads of the home gateway share.
struct HomeShared {
    /// Per host: traffic dropped until then (`partition host H for D`).
    cut_until: Mutex<Vec<Option<Instant>>>,
    /// Per host: traffic was dropped since the outbound thread last looked
    /// (a resend after a partition is expected, one without is news).
    cut_seen: Mutex<Vec<bool>>,
    /// Per host: when each tick's batch went down.
    sent: Mutex<Vec<TickTimes>>,
    /// Per agent: the newest tick whose set point came home (remote agents
    /// only), which tells the outbound thread who still owes an answer.
    answered: Mutex<Vec<Option<u64>>>,
}

impl HomeShared {
    fn is_cut(&self, h: usize) -> bool {
        let mut cut = self.cut_until.lock().expect("not poisoned");
        match cut[h] {
            Some(t) if Instant::now() < t => {
                self.cut_seen.lock().expect("not poisoned")[h] = true;
                true
            }
            Some(_) => {
                cut[h] = None;
                false
            }
            None => false,
        }
    }
}

pub fn run_home(h: Home) -> Result<()> {
    let s = protocol::scenario::Scenario::load_as_run(&h.scenario)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = s.n_agents();
    anyhow::ensure!(
        h.placement.host_of.len() == n,
        "gateway: the placement is for {} agents, the scenario has {n}",
        h.placement.host_of.len()
    );
    let text = std::fs::read_to_string(&h.scenario)
        .with_context(|| format!("read {}", h.scenario.display()))?;
    let endpoints: Vec<String> = h
        .placement
        .hosts
        .iter()
        .map(|x| x.endpoint.clone())
        .collect();
    let z = zconf::open(Mode::Peer, &[], &endpoints)?;
    let _home_alive = z
        .liveliness()
        .declare_token(key::home_alive(&h.run))
        .wait()
        .map_err(z_err)?;
    let (tx, rx) = mpsc::channel::<HomeIn>();
    let mut keep = Vec::new();
    let mut keep_alive = Vec::new();
    for (k, host) in h.placement.hosts.iter().enumerate() {
        let t = tx.clone();
        keep.push(
            z.declare_subscriber(key::up(&h.run, &host.name))
                .callback(move |s| {
                    let _ = t.send(HomeIn::Up(k, s.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(z_err)?,
        );
        let t = tx.clone();
        keep.push(
            z.declare_subscriber(key::events(&h.run, &host.name))
                .callback(move |s| {
                    let bytes = s.payload().to_bytes();
                    if bytes.len() > control::MAX_CONTROL_BYTES {
                        return;
                    }
                    match serde_json::from_slice::<Report>(&bytes) {
                        Ok(r) => {
                            let _ = t.send(HomeIn::Report(k, r));
                        }
                        Err(e) => tracing::warn!("gateway: a host's event is unreadable: {e}"),
                    }
                })
                .wait()
                .map_err(z_err)?,
        );
        let t = tx.clone();
        keep_alive.push(
            z.liveliness()
                .declare_subscriber(key::alive(&host.name))
                .history(true)
                .callback(move |s| {
                    let _ = t.send(HomeIn::Alive(k, s.kind() == SampleKind::Put));
                })
                .wait()
                .map_err(z_err)?,
        );
    }
    drop(tx);
    let shared = Arc::new(HomeShared {
        cut_until: Mutex::new(vec![None; h.placement.hosts.len()]),
        cut_seen: Mutex::new(vec![false; h.placement.hosts.len()]),
        sent: Mutex::new(vec![TickTimes::new(); h.placement.hosts.len()]),
        answered: Mutex::new(vec![None; n]),
    });
    let (ready_tx, ready_rx) = mpsc::channel::<usize>();
    let out = {
        let (h, z, shared) = (h.clone(), z.clone(), shared.clone());
        let obstacles = !s.obstacles.is_empty();
        std::thread::Builder::new()
            .name("gateway-out".into())
            .spawn(move || home_out(&h, n, obstacles, &z, &shared, ready_rx))
            .context("start the gateway's outbound thread")?
    };
    let result = home_in(&h, n, &text, &z, &shared, rx, ready_tx);
    signals::request_termination();
    let out = out
        .join()
        .unwrap_or_else(|_| Err(anyhow::anyhow!("outbound thread panicked")));
    drop(keep);
    drop(keep_alive);
    let _ = z.close().wait();
    result.and(out)
}

/// Home, host → here: set points and hellos from the far side, the hosts'
/// reports, and the orchestrator's requests for them.
fn home_in(
    h: &Home,
    n: usize,
    scenario_text: &str,
    z: &zenoh::Session,
    shared: &HomeShared,
    rx: Receiver<HomeIn>,
    ready_tx: Sender<usize>,
) -> Result<()> {
    let spec = RunSpec::new(&h.run, n)?;
    let node = spec.node("gateway-home-in")?;
    let remote: Vec<usize> = (0..n).filter(|&i| h.placement.is_remote(i)).collect();
    let mut setpoints: Vec<Option<Publisher<Ipc, Setpoint, ()>>> = (0..n).map(|_| None).collect();
    for &i in &remote {
        setpoints[i] = Some(
            spec.setpoint(&node, i)?
                .publisher_builder()
                .create()
                .with_context(|| ctx(&format!("agent/{i}/setpoint publisher")))?,
        );
    }
    let wake_plant = spec
        .plant_wake(&node)?
        .notifier_builder()
        .create()
        .with_context(|| ctx("plant/wake notifier"))?;
    let wake_out = spec
        .gateway_wake(&node, protocol::hosts::HOME)?
        .notifier_builder()
        .create()
        .with_context(|| ctx("gateway wake notifier"))?;
    let events = spec
        .host_events(&node)?
        .publisher_builder()
        .create()
        .with_context(|| ctx("hosts/events publisher"))?;
    let requests = spec
        .host_requests(&node)?
        .subscriber_builder()
        .create()
        .with_context(|| ctx("hosts/requests subscriber"))?;
    let hosts = &h.placement.hosts;
    let mut controls = Vec::new();
    for host in hosts {
        controls.push(
            z.declare_publisher(key::control(&host.name))
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(z_err)?,
        );
    }
    #[derive(Default)]
    struct HostState {
        alive: bool,
        set_up: bool,
        lost: bool,
        ended: bool,
        queued: Vec<Control>,
    }
    let mut state: Vec<HostState> = hosts.iter().map(|_| HostState::default()).collect();
    let mut ready = vec![false; n];
    let mut book = LatencyBook::for_flight(&[Link::Hop]);
    let send = |k: usize, c: &Control| {
        let text = serde_json::to_vec(c).expect("serialises");
        if let Err(e) = controls[k].put(text).wait() {
            tracing::warn!("gateway: to host {}: {e}", hosts[k].name);
        }
    };
    let setup = |k: usize| Control::Run {
        run: h.run.clone(),
        scenario: scenario_text.to_string(),
        agents: hosts[k].agents.clone(),
        chaos: h.chaos.clone(),
    };
    let publish = |e: HostEvent| {
        let _ = events.send_copy(e);
    };
    let mut ending: Option<Instant> = None;
    // A host that never answers is an error the orchestrator reports (not a
    // start-up barrier that times out a minute later).
    let started = Instant::now();
    let mut never_seen_reported = false;
    loop {
        if !never_seen_reported && started.elapsed() > HOST_ANSWER {
            never_seen_reported = true;
            for (k, st) in state.iter().enumerate() {
                if !st.alive && !st.lost {
                    publish(
                        HostEvent {
                            kind: wire::HOST_EV_FAILED,
                            host: k as u32,
                            ..HostEvent::default()
                        }
                        .with_text(&format!(
                            "host {} ({}) did not answer within {} s: is `formica host --name {}` running there?",
                            hosts[k].name,
                            hosts[k].endpoint,
                            HOST_ANSWER.as_secs(),
                            hosts[k].name
                        )),
                    );
                }
            }
        }
        if ending.is_none() && signals::terminated() {
            // The orchestrator is done with the hosts' agents: collect
            // their latency files, then go.
            ending = Some(Instant::now() + Duration::from_secs(5));
            for (k, st) in state.iter_mut().enumerate() {
                if st.alive {
                    send(k, &Control::End { run: h.run.clone() });
                } else {
                    st.ended = true;
                }
            }
        }
        if let Some(t) = ending
            && (Instant::now() >= t || state.iter().all(|s| s.ended))
        {
            break;
        }
        match rx.recv_timeout(Duration::from_millis(2)) {
            Ok(HomeIn::Up(k, bytes)) => {
                if shared.is_cut(k) {
                    continue;
                }
                let b = match batch::unpack(&bytes, n) {
                    Ok(b) => b,
                    Err(e) => {
                        tracing::warn!("gateway: from host {}: {e}", hosts[k].name);
                        continue;
                    }
                };
                let now = monotonic_ns();
                let mut answered = false;
                let mut newest = shared.answered.lock().expect("not poisoned");
                for (agent, r) in b.records {
                    let i = agent as usize;
                    if h.placement.host_of[i] != Some(k) {
                        continue; // not this host's agent
                    }
                    match r {
                        Record::Setpoint(mut sp) => {
                            answered = true;
                            let t = sp.header.tick;
                            // The home host's clock from here on (the agent's
                            // publish time is in its host's).
                            sp.header.publish_ns = monotonic_ns();
                            let Some(p) = &setpoints[i] else { continue };
                            match p.send_copy(sp) {
                                // Owed until the plant can have it: one not
                                // published is asked for again.
                                Ok(_) => newest[i] = Some(newest[i].map_or(t, |a| a.max(t))),
                                Err(e) => tracing::warn!(
                                    "gateway: agent {i}'s set point of tick {t} not published here (it is asked for again): {e}"
                                ),
                            }
                            let _ = wake_plant
                                .notify_with_custom_event_id(EventId::new(WAKE_AGENT_BASE + i));
                        }
                        Record::Hello if !ready[i] => {
                            ready[i] = true;
                            let _ = ready_tx.send(i);
                            let _ = wake_out.notify();
                        }
                        _ => {}
                    }
                }
                drop(newest);
                if answered && b.residence_ns != batch::REPLAYED {
                    let sent = shared.sent.lock().expect("not poisoned")[k].of(b.tick);
                    if let Some(sent) = sent {
                        let rtt = now.saturating_sub(sent);
                        let one_way = rtt.saturating_sub(b.residence_ns) / 2;
                        book.record(Link::Hop, 0, one_way);
                    }
                }
            }
            Ok(HomeIn::Report(k, r)) => {
                let host = k as u32;
                match r {
                    Report::Ready => {
                        let st = &mut state[k];
                        st.set_up = true;
                        if std::mem::take(&mut st.lost) {
                            publish(HostEvent {
                                kind: wire::HOST_EV_BACK,
                                host,
                                ..HostEvent::default()
                            });
                        }
                        for c in std::mem::take(&mut st.queued) {
                            send(k, &c);
                        }
                    }
                    Report::Started { seq, agent, pid } => publish(HostEvent {
                        seq,
                        kind: wire::HOST_EV_STARTED,
                        agent: agent as u32,
                        host,
                        value: pid,
                        ..HostEvent::default()
                    }),
                    Report::Exited { seq, agent, status } => publish(HostEvent {
                        seq,
                        kind: wire::HOST_EV_EXITED,
                        agent: agent as u32,
                        host,
                        value: status,
                        ..HostEvent::default()
                    }),
                    Report::Failed { seq, agent, why } => publish(
                        HostEvent {
                            seq,
                            kind: wire::HOST_EV_FAILED,
                            agent: agent as u32,
                            host,
                            ..HostEvent::default()
                        }
                        .with_text(&why),
                    ),
                    Report::File { name, text } => {
                        if control::is_safe_file_name(&name)
                            && text.len() <= control::MAX_FILE_BYTES
                        {
                            let dir = h.out.join("latency");
                            let _ = std::fs::create_dir_all(&dir);
                            let name = format!("{}-{name}", hosts[k].name);
                            if let Err(e) = std::fs::write(dir.join(&name), text) {
                                tracing::warn!("gateway: cannot keep {name}: {e}");
                            }
                        }
                    }
                    Report::Ended => state[k].ended = true,
                }
            }
            Ok(HomeIn::Alive(k, true)) => {
                let st = &mut state[k];
                if !st.alive {
                    st.alive = true;
                    st.set_up = false;
                    send(k, &setup(k));
                }
            }
            Ok(HomeIn::Alive(k, false)) => {
                let st = &mut state[k];
                if st.alive {
                    (st.alive, st.set_up, st.lost) = (false, false, true);
                    st.queued.clear();
                    st.ended = true;
                    for &i in &hosts[k].agents {
                        ready[i] = false;
                    }
                    publish(HostEvent {
                        kind: wire::HOST_EV_LOST,
                        host: k as u32,
                        ..HostEvent::default()
                    });
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        while let Ok(Some(sample)) = requests.receive() {
            let r: HostRequest = *sample.payload();
            let k = r.host as usize;
            let agent = r.agent as usize;
            let Some(target) = (match r.op {
                wire::HOST_START | wire::HOST_SIGNAL => {
                    h.placement.host_of.get(agent).copied().flatten()
                }
                _ => (k < hosts.len()).then_some(k),
            }) else {
                tracing::warn!(
                    "gateway: a request for agent {agent} / host {k}, which is not remote"
                );
                continue;
            };
            let run = h.run.clone();
            let c = match r.op {
                wire::HOST_START => Control::Start {
                    run,
                    seq: r.seq,
                    agent,
                    resume: r.arg != 0,
                },
                wire::HOST_SIGNAL => Control::Signal {
                    run,
                    agent,
                    signal: r.arg,
                },
                wire::HOST_KILL => Control::Die { run },
                wire::HOST_PARTITION => {
                    shared.cut_until.lock().expect("not poisoned")[target] =
                        Some(Instant::now() + Duration::from_millis(r.duration_ms));
                    continue;
                }
                other => {
                    tracing::warn!("gateway: unknown request {other}");
                    continue;
                }
            };
            let st = &mut state[target];
            if st.set_up {
                send(target, &c);
            } else if matches!(c, Control::Start { .. }) {
                // Sent once the host has the run (in order).
                st.queued.push(c);
            }
        }
    }
    let dir = h.out.join("latency");
    book.write(&dir, "gateway")
        .with_context(|| ctx("write latency histograms"))?;
    Ok(())
}

/// Home, here → hosts: every remote agent's measurement and camera frame,
/// one batch per host per tick.
fn home_out(
    h: &Home,
    n: usize,
    obstacles: bool,
    z: &zenoh::Session,
    shared: &HomeShared,
    ready_rx: Receiver<usize>,
) -> Result<()> {
    let spec = RunSpec::new(&h.run, n)?;
    let node = spec.node("gateway-home-out")?;
    let hosts = &h.placement.hosts;
    struct Remote {
        agent: usize,
        host: usize,
        measurements: Subscriber<Ipc, Measurement, ()>,
        obstacles: Option<Subscriber<Ipc, Obstacles, ()>>,
        wake: services::Event,
        /// The newest measurement tick in the pending batch.
        tick: Option<u64>,
        /// The newest measurement and camera frame (as packed), sent again
        /// while the agent owes the answer (`crate::resend`).
        last: Option<Measurement>,
        last_frame: Option<Record>,
    }
    let mut remote = Vec::new();
    for i in 0..n {
        let Some(host) = h.placement.host_of[i] else {
            continue;
        };
        remote.push(Remote {
            agent: i,
            host,
            measurements: spec
                .measurement(&node, i)?
                .subscriber_builder()
                .create()
                .with_context(|| ctx(&format!("agent/{i}/measurement subscriber")))?,
            obstacles: match obstacles {
                true => Some(
                    spec.obstacles(&node, i)?
                        .subscriber_builder()
                        .create()
                        .with_context(|| ctx(&format!("agent/{i}/obstacles subscriber")))?,
                ),
                false => None,
            },
            wake: spec.agent_wake(&node, i)?,
            tick: None,
            last: None,
            last_frame: None,
        });
    }
    let wake_plant = spec
        .plant_wake(&node)?
        .notifier_builder()
        .create()
        .with_context(|| ctx("plant/wake notifier"))?;
    let mut bells = Bells::default();
    const INBOX: usize = usize::MAX;
    bells.add(
        INBOX,
        spec.gateway_wake(&node, protocol::hosts::HOME)?
            .listener_builder()
            .create()
            .with_context(|| ctx("gateway wake listener"))?,
    );
    let mut downs = Vec::new();
    for host in hosts {
        downs.push(batches_to(z, key::down(&h.run, &host.name))?);
    }
    let mut packers: Vec<Packer> = hosts.iter().map(|_| Packer::default()).collect();
    let mut pending_since: Vec<Option<Instant>> = vec![None; hosts.len()];
    // Per host: when a batch last went there (a resend counts).
    let mut last_sent: Vec<Instant> = vec![Instant::now(); hosts.len()];
    let mut again = Packer::default();
    let mut measurements: Vec<Measurement> = Vec::with_capacity(4);
    while !signals::terminated() {
        let wait = pending_since
            .iter()
            .flatten()
            .map(|t| h.flush.saturating_sub(t.elapsed()))
            .min()
            .unwrap_or(Duration::from_millis(50));
        bells.wait(wait, |_, _| {});
        // Agents that became ready on their host: listen for them now, which
        // lets the plant's start-up barrier count them, and tell the plant.
        let mut hello = false;
        while let Ok(i) = ready_rx.try_recv() {
            let Some(r) = remote.iter().find(|r| r.agent == i) else {
                continue;
            };
            if !bells.has(i) {
                let l = r
                    .wake
                    .listener_builder()
                    .create()
                    .with_context(|| ctx(&format!("agent/{i}/wake listener")))?;
                bells.add(i, l);
                hello = true;
            }
        }
        if hello {
            let _ = wake_plant.notify_with_custom_event_id(EventId::new(WAKE_HELLO));
        }
        for r in &mut remote {
            // Measurements first, camera frames second, packed the other
            // way round: a frame the detector published before a
            // measurement (in lockstep, frame k-1 before measurement k) is
            // then always in this pass and ahead of it in the batch, even
            // if both arrived between the two receives.
            measurements.clear();
            while let Ok(Some(sample)) = r.measurements.receive() {
                measurements.push(*sample.payload());
            }
            let p = &mut packers[r.host];
            if let Some(os) = &r.obstacles {
                while let Ok(Some(sample)) = os.receive() {
                    let frame = Record::Obstacles(Box::new(*sample.payload()));
                    p.push(r.agent as u32, r.last_frame.insert(frame));
                    pending_since[r.host].get_or_insert_with(Instant::now);
                }
            }
            for m in measurements.drain(..) {
                r.tick = Some(r.tick.map_or(m.header.tick, |t| t.max(m.header.tick)));
                p.push(r.agent as u32, &Record::Measurement(m));
                pending_since[r.host].get_or_insert_with(Instant::now);
                if resend::plant_went_back(r.last.as_ref().map(|l| &l.header), &m.header) {
                    shared.answered.lock().expect("not poisoned")[r.agent] = None;
                }
                r.last = Some(m);
            }
        }
        for (k, p) in packers.iter_mut().enumerate() {
            if p.is_empty() {
                continue;
            }
            let tick = p.tick();
            // Every agent of that host that is ready (listened for) has its
            // measurement of the tick, and there is at least one.
            let mut any = false;
            let complete = remote
                .iter()
                .filter(|r| r.host == k && bells.has(r.agent))
                .all(|r| {
                    any = true;
                    r.tick == Some(tick)
                })
                && any;
            let due = pending_since[k].is_some_and(|t| t.elapsed() >= h.flush);
            if !(complete || due) {
                continue;
            }
            if !shared.is_cut(k) {
                let now = monotonic_ns();
                shared.sent.lock().expect("not poisoned")[k].note(tick, now);
                if let Err(e) = downs[k].put(p.seal(now, 0).to_vec()).wait() {
                    tracing::warn!("gateway: to host {}: {e}", hosts[k].name);
                }
                last_sent[k] = Instant::now();
            }
            p.clear();
            pending_since[k] = None;
            for r in remote.iter_mut().filter(|r| r.host == k) {
                r.tick = None;
            }
        }
        // A host that has had nothing for a while, and owes answers: what
        // it owes them for, again (a batch lost, or cut off by a partition
        // now over; see `crate::resend`).
        for (k, host) in hosts.iter().enumerate() {
            if last_sent[k].elapsed() < resend::RESEND || shared.is_cut(k) {
                continue;
            }
            let answered = shared.answered.lock().expect("not poisoned");
            let mut owing = 0;
            for r in remote.iter().filter(|r| r.host == k && bells.has(r.agent)) {
                let Some(m) = &r.last else { continue };
                if !resend::owes(Some(m.header.tick), answered[r.agent]) {
                    continue;
                }
                if let Some(frame) = &r.last_frame {
                    again.push(r.agent as u32, frame);
                }
                again.push(r.agent as u32, &Record::Measurement(*m));
                owing += 1;
            }
            drop(answered);
            if !again.is_empty() {
                let why = format!(
                    "gateway: {owing} agent(s) on host {} owe answers for tick {} after {} ms: sent again",
                    host.name,
                    again.tick(),
                    resend::RESEND.as_millis()
                );
                // After a partition this is the plan; without one, a batch
                // was lost, a tick is that slow or an agent is down: worth
                // a line.
                let partitioned =
                    std::mem::take(&mut shared.cut_seen.lock().expect("not poisoned")[k]);
                match partitioned {
                    true => tracing::debug!("{why}"),
                    false => tracing::warn!("{why}"),
                }
                if let Err(e) = downs[k].put(again.seal(monotonic_ns(), 0).to_vec()).wait() {
                    tracing::warn!("gateway: to host {}: {e}", host.name);
                }
                again.clear();
            }
            last_sent[k] = Instant::now();
        }
    }
    Ok(())
}

// ---------------------------------------------------------------- away --

/// What a gateway on another host needs to know.
#[derive(Debug, Clone)]
pub struct Away {
    pub run: String,
    pub host: String,
    /// Its run directory there (its CPU time goes home in a latency file).
    pub out: std::path::PathBuf,
    pub scenario: std::path::PathBuf,
    pub agents: Vec<usize>,
    /// Its daemon's endpoint.
    pub connect: String,
    pub flush: Duration,
}

enum AwayIn {
    Down(Vec<u8>),
    /// A local agent said hello: hand every new subscriber the newest
    /// sample and wake them.
    Reconnect,
}

/// What the two threads of an away gateway share.
struct AwayShared {
    /// When each tick's batch arrived.
    arrived: Mutex<TickTimes>,
    /// Per agent: the home host's `publish_ns` of its last measurements,
    /// by tick, put back into the set point's `answers_ns` (the plant
    /// measures its loop on its own clock).
    origin_ns: Mutex<Vec<TickTimes>>,
    /// Per agent: its newest set point, the answer to a repeat of its tick
    /// (`crate::resend`).
    answers: Mutex<Vec<Option<Setpoint>>>,
}

pub fn run_away(a: Away) -> Result<()> {
    let s = protocol::scenario::Scenario::load_as_run(&a.scenario)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let n = s.n_agents();
    if let Some(&bad) = a.agents.iter().find(|&&i| i >= n) {
        bail!("gateway: agent {bad} is not in the scenario ({n} agents)");
    }
    let z = zconf::open(Mode::Client, &[], std::slice::from_ref(&a.connect))?;
    let (tx, rx) = mpsc::channel::<AwayIn>();
    let t = tx.clone();
    let _down = z
        .declare_subscriber(key::down(&a.run, &a.host))
        .callback(move |s| {
            let _ = t.send(AwayIn::Down(s.payload().to_bytes().into_owned()));
        })
        .wait()
        .map_err(z_err)?;
    let shared = Arc::new(AwayShared {
        arrived: Mutex::new(TickTimes::new()),
        origin_ns: Mutex::new(vec![TickTimes::new(); n]),
        answers: Mutex::new(vec![None; n]),
    });
    let out = {
        let (a, z, shared) = (a.clone(), z.clone(), shared.clone());
        std::thread::Builder::new()
            .name("gateway-out".into())
            .spawn(move || away_out(&a, n, &z, &shared, tx))
            .context("start the gateway's outbound thread")?
    };
    let result = away_in(&a, n, !s.obstacles.is_empty(), &z, &shared, rx);
    signals::request_termination();
    let out = out
        .join()
        .unwrap_or_else(|_| Err(anyhow::anyhow!("outbound thread panicked")));
    let _ = z.close().wait();
    // Its CPU time, counted with the home gateway's.
    let written = LatencyBook::for_flight(&[])
        .write(&a.out.join("latency"), "gateway")
        .with_context(|| ctx("write its CPU time"));
    result.and(out).and(written)
}

/// Away, home → here: publish the plant's and the camera's samples to the
/// local agents and wake them.
fn away_in(
    a: &Away,
    n: usize,
    obstacles: bool,
    z: &zenoh::Session,
    shared: &AwayShared,
    rx: Receiver<AwayIn>,
) -> Result<()> {
    let spec = RunSpec::new(&a.run, n)?;
    let node = spec.node(&format!("gateway-{}-in", a.host))?;
    struct Local {
        measurements: Publisher<Ipc, Measurement, ()>,
        obstacles: Option<Publisher<Ipc, Obstacles, ()>>,
        wake: Notifier<Ipc>,
    }
    let mut local: Vec<Option<Local>> = (0..n).map(|_| None).collect();
    for &i in &a.agents {
        local[i] = Some(Local {
            measurements: spec
                .measurement(&node, i)?
                .publisher_builder()
                .create()
                .with_context(|| ctx(&format!("agent/{i}/measurement publisher")))?,
            obstacles: match obstacles {
                true => Some(
                    spec.obstacles(&node, i)?
                        .publisher_builder()
                        .create()
                        .with_context(|| ctx(&format!("agent/{i}/obstacles publisher")))?,
                ),
                false => None,
            },
            wake: spec
                .agent_wake(&node, i)?
                .notifier_builder()
                .create()
                .with_context(|| ctx(&format!("agent/{i}/wake notifier")))?,
        });
    }
    // The local Rust agents wait on their doorbells; the rest on their
    // listeners (`Doorbells::ring` picks).
    let doorbells = Doorbells::open(&spec).with_context(|| ctx("doorbells"))?;
    // No plant here: the outbound half waits on every agent's notify, so
    // the agents must always send it (a plant would rather find their
    // answers in the ready set while it is busy, and say when it sleeps).
    doorbells.plant_waiting(true);
    // Repeats (`crate::resend`): told apart from new samples, answered from
    // here.
    let replies = batches_to(z, key::up(&a.run, &a.host))?;
    let mut replay = Packer::default();
    let (mut measured, mut framed) = (Forwarded::new(n), Forwarded::new(n));
    let mut woken = vec![false; n];
    while !signals::terminated() {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(AwayIn::Down(bytes)) => {
                let b = match batch::unpack(&bytes, n) {
                    Ok(b) => b,
                    Err(e) => {
                        tracing::warn!("gateway: from home: {e}");
                        continue;
                    }
                };
                let now = monotonic_ns();
                shared
                    .arrived
                    .lock()
                    .expect("not poisoned")
                    .note(b.tick, now);
                for (agent, r) in b.records {
                    let i = agent as usize;
                    let Some(l) = &local[i] else { continue };
                    match r {
                        Record::Measurement(mut m) => {
                            let home = m.header;
                            if measured.is_repeat(i, &home) {
                                let answers = shared.answers.lock().expect("not poisoned");
                                if let Some(sp) = resend::replay(answers[i].as_ref(), m.header.tick)
                                {
                                    replay.push(agent, &Record::Setpoint(sp));
                                }
                                continue;
                            }
                            shared.origin_ns.lock().expect("not poisoned")[i]
                                .note(m.header.tick, m.header.publish_ns);
                            // This host's clock: the agent measures its hop
                            // from here.
                            m.header.publish_ns = monotonic_ns();
                            match l.measurements.send_copy(m) {
                                Ok(_) => measured.forwarded(i, &home),
                                Err(e) => tracing::warn!(
                                    "gateway: agent {i}'s measurement of tick {} not published here (it is sent again): {e}",
                                    home.tick
                                ),
                            }
                            woken[i] = true;
                        }
                        Record::Obstacles(mut o) => {
                            let home = o.header;
                            if framed.is_repeat(i, &home) {
                                continue;
                            }
                            if let Some(p) = &l.obstacles {
                                o.header.publish_ns = monotonic_ns();
                                match p.send_copy(*o) {
                                    Ok(_) => framed.forwarded(i, &home),
                                    Err(e) => tracing::warn!(
                                        "gateway: agent {i}'s camera frame of tick {} not published here: {e}",
                                        home.tick
                                    ),
                                }
                                woken[i] = true;
                            }
                        }
                        _ => {}
                    }
                }
                for (i, w) in woken.iter_mut().enumerate() {
                    if std::mem::take(w)
                        && let Some(l) = &local[i]
                    {
                        doorbells.ring(i, &l.wake);
                    }
                }
                if !replay.is_empty() {
                    let bytes = replay.seal(monotonic_ns(), batch::REPLAYED);
                    if let Err(e) = replies.put(bytes.to_vec()).wait() {
                        tracing::warn!("gateway: to home: {e}");
                    }
                    replay.clear();
                }
            }
            Ok(AwayIn::Reconnect) => {
                for (i, l) in local.iter().enumerate() {
                    let Some(l) = l else { continue };
                    let _ = l.measurements.update_connections();
                    if let Some(p) = &l.obstacles {
                        let _ = p.update_connections();
                    }
                    doorbells.ring(i, &l.wake);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
    }
    Ok(())
}

/// Away, here → home: the local agents' set points, one batch per tick,
/// and a hello for every agent that has come up.
fn away_out(
    a: &Away,
    n: usize,
    z: &zenoh::Session,
    shared: &AwayShared,
    to_in: Sender<AwayIn>,
) -> Result<()> {
    let spec = RunSpec::new(&a.run, n)?;
    let node = spec.node(&format!("gateway-{}-out", a.host))?;
    struct Local {
        agent: usize,
        setpoints: Subscriber<Ipc, Setpoint, ()>,
        wake: services::Event,
        announced: bool,
        /// The newest tick answered in the pending batch.
        tick: Option<u64>,
    }
    let mut local = Vec::new();
    for &i in &a.agents {
        local.push(Local {
            agent: i,
            setpoints: spec
                .setpoint(&node, i)?
                .subscriber_builder()
                .create()
                .with_context(|| ctx(&format!("agent/{i}/setpoint subscriber")))?,
            wake: spec.agent_wake(&node, i)?,
            announced: false,
            tick: None,
        });
    }
    let listener = spec
        .plant_wake(&node)?
        .listener_builder()
        .create()
        .with_context(|| ctx("plant/wake listener"))?;
    let up = batches_to(z, key::up(&a.run, &a.host))?;
    let mut p = Packer::default();
    let mut pending_since: Option<Instant> = None;
    let mut look = Instant::now();
    while !signals::terminated() {
        let wait = pending_since
            .map(|t| a.flush.saturating_sub(t.elapsed()))
            .unwrap_or(Duration::from_millis(50));
        let mut hello = false;
        services::wait_at_most(&listener, wait, |e| hello |= e.id.as_value() == WAKE_HELLO);
        // Who is up: after a hello, and now and then (a hello can be lost,
        // and a dead agent stops listening once its node is cleaned up).
        if hello || look.elapsed() >= Duration::from_millis(50) {
            look = Instant::now();
            let mut new = false;
            for l in &mut local {
                let listening = l.wake.dynamic_config().number_of_listeners() > 0;
                if listening && !l.announced {
                    p.push(l.agent as u32, &Record::Hello);
                    pending_since.get_or_insert_with(Instant::now);
                    new = true;
                }
                l.announced = listening;
            }
            if new || hello {
                let _ = to_in.send(AwayIn::Reconnect);
            }
        }
        let origin = shared.origin_ns.lock().expect("not poisoned");
        let mut answers = shared.answers.lock().expect("not poisoned");
        for l in &mut local {
            while let Ok(Some(sample)) = l.setpoints.receive() {
                let mut sp = *sample.payload();
                if let Some(ns) = origin[l.agent].of(sp.header.tick) {
                    sp.answers_ns = ns;
                }
                answers[l.agent] = Some(sp);
                l.tick = Some(l.tick.map_or(sp.header.tick, |t| t.max(sp.header.tick)));
                p.push(l.agent as u32, &Record::Setpoint(sp));
                pending_since.get_or_insert_with(Instant::now);
            }
        }
        drop((origin, answers));
        if p.is_empty() {
            continue;
        }
        let tick = p.tick();
        let complete = local
            .iter()
            .filter(|l| l.announced)
            .all(|l| l.tick == Some(tick));
        let due = pending_since.is_some_and(|t| t.elapsed() >= a.flush);
        if complete || due {
            let now = monotonic_ns();
            let held = shared
                .arrived
                .lock()
                .expect("not poisoned")
                .of(tick)
                .map_or(0, |t| now.saturating_sub(t));
            if let Err(e) = up.put(p.seal(now, held).to_vec()).wait() {
                tracing::warn!("gateway: to home: {e}");
            }
            p.clear();
            pending_since = None;
            for l in &mut local {
                l.tick = None;
            }
        }
    }
    Ok(())
}
