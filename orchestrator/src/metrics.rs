//! `metrics.json`: what a run did, computed from its recording alone, so a
//! multi-process run and the in-process run of the same scenario are judged
//! by the same code.

use formica_node::run_dir::RunDir;
use plant_sim::record::Recording;
use protocol::chaos::{FaultKind, SensorFault};
use protocol::role::Role;
use protocol::scenario::{Clock, Kind, Route, Scenario};
use protocol::wire::Mode;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ErrorStats {
    pub max: f64,
    pub rms: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AgentMetrics {
    pub id: usize,
    pub kind: Kind,
    pub role: Rank,
    pub leader: Option<usize>,
    pub restarts: u32,
    /// Slaves only: |y − y_leader − f| over the whole run after
    /// `settle_s`, f the scenario's offset, avoidance windows included.
    pub formation_error_m: Option<ErrorStats>,
    /// Slaves only: the same outside avoidance windows (a window lasts
    /// until the formation is restored, see [`AvoidanceWindow`]; one never
    /// restored lasts to the end of the run).
    pub formation_error_outside_avoidance_m: Option<ErrorStats>,
    /// Slaves only: |y − y_leader − f_tracked| after `settle_s`, f_tracked the
    /// offset the agent tracked (avoidance included): the controller's lag.
    pub tracking_error_m: Option<ErrorStats>,
    /// With obstacles: the smallest distance from this robot's circle to a
    /// true obstacle footprint (negative: a collision).
    pub min_clearance_m: Option<f64>,
    /// Distance travelled (m).
    pub distance_m: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Metrics {
    pub scenario: String,
    /// How the run ended: `completed`, `interrupted` (a signal stopped it) or
    /// `failed: <why>`; the numbers below are of what was flown.
    pub outcome: Outcome,
    /// The run's id: its services are `formica/<run_id>/…`, its files `fm_<run_id>_…`.
    pub run_id: Option<String>,
    pub clock: Clock,
    pub in_process: bool,
    pub ticks: u64,
    pub dt_s: f64,
    pub sim_s: f64,
    pub wall_s: f64,
    pub realtime_factor: f64,
    pub trajectory_sha256: String,
    pub agents: Vec<AgentMetrics>,
    /// Path routes: time the master finished its laps.
    pub lap_time_s: Option<f64>,
    /// Goal routes: time the master reached the goal.
    pub goal_time_s: Option<f64>,
    pub goal_reached: bool,
    /// `"goal"` or `"path"`: what `goal_reached` means (goal reached, or
    /// every lap done).
    pub route: RouteKind,
    /// `--duration` ended the run before the scenario's `duration_s`: the
    /// route's completion is then not judged (contacts and overlaps are).
    pub cut_short: bool,
    /// Why the run failed its task (empty: it did not); see
    /// [`Metrics::task_failures`].
    pub task_failures: Vec<String>,
    /// Smallest gap between two robots' circles (negative: they overlapped).
    pub min_separation_m: Option<f64>,
    /// With obstacles: the smallest robot-to-obstacle clearance of the run.
    pub min_clearance_m: Option<f64>,
    /// Run-wide: contacts, overlaps, smallest clearance and separation.
    pub safety: crate::safety::Safety,
    /// Stretches of time when some agent avoided an obstacle.
    pub avoidances: Vec<AvoidanceWindow>,
    /// Every fault, on purpose or not, and how the swarm recovered.
    pub faults: Vec<FaultRecord>,
    /// Process restarts in total.
    pub restarts: u32,
    /// Faults after which the formation error never got back under tolerance.
    pub unrecovered: u32,
    /// Files of this run left in /dev/shm and iceoryx2's directory after it.
    pub shm_leftovers: usize,
    /// Per link (`measurement`, `obstacles`, `leader`, `setpoint`) and the
    /// plant's `loop`: hop latency percentiles in µs, over every process
    /// that exited cleanly (a killed process takes its histograms along).
    pub latency_us: std::collections::BTreeMap<String, formica_node::latency::LinkSummary>,
    /// CPU time by process kind (s), and per agent as % of the run's wall time.
    pub cpu: CpuStats,
    /// Wall-clock start-up until tick 0 (multi-process runs whose plant was
    /// not restarted).
    pub startup_s: Option<Startup>,
    pub deadline_misses: u64,
    pub stale_setpoints: u64,
    pub rejected_samples: u64,
    /// Mode changes per agent: (tick, mode name).
    pub mode_changes: Vec<ModeChange>,
}

impl Metrics {
    /// The verdict on the run's task, one phrase per failure (e.g. `3
    /// contact ticks`, `goal not reached`): any contact with an obstacle,
    /// any overlap of two robots, the goal not reached or the laps not done
    /// (unless `--duration` cut the run short), a fault the formation never
    /// recovered from. `formica run` exits [`formica_node::exit::TASK_FAILED`]
    /// when it is not empty.
    pub fn task_failures(&self) -> Vec<String> {
        let mut why = Vec::new();
        let ticks =
            |n: u64, what: &str| format!("{n} {what} tick{}", if n == 1 { "" } else { "s" });
        if self.safety.contacts > 0 {
            why.push(ticks(self.safety.contacts, "contact"));
        }
        if self.safety.overlaps > 0 {
            why.push(ticks(self.safety.overlaps, "overlap"));
        }
        if !self.goal_reached && !self.cut_short {
            why.push(if self.route == RouteKind::Goal {
                "goal not reached".to_string()
            } else {
                "laps not done".to_string()
            });
        }
        if self.unrecovered > 0 {
            why.push(format!(
                "{} of {} faults never recovered from (the formation error stayed over tolerance)",
                self.unrecovered,
                self.faults.len()
            ));
        }
        why
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModeChange {
    pub agent: usize,
    pub tick: u64,
    pub t_s: f64,
    /// `None` (JSON `null`): a code no mode has (a user's program sent it).
    pub mode: Option<Mode>,
}

/// A robot's place in the formation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rank {
    Master,
    Slave,
}

impl std::fmt::Display for Rank {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Rank::Master => "master",
            Rank::Slave => "slave",
        })
    }
}

/// What a route's completion means: the goal reached, or every lap done.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RouteKind {
    Goal,
    Path,
}

/// How a run ended, as `metrics.json`'s `outcome` says it: `completed`,
/// `interrupted`, or `failed: <why>`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Flown to its end.
    Completed,
    /// Stopped early by a signal (Ctrl-C, SIGTERM, SIGHUP, SIGUSR1), or
    /// with its orchestrator gone (`why` says so).
    Interrupted(Option<String>),
    /// Stopped by a failure (a restart budget exhausted, a full disk…).
    Failed(String),
}

impl Outcome {
    pub fn of(failure: Option<&anyhow::Error>, terminated: bool) -> Outcome {
        match (failure, terminated) {
            (Some(e), _) => Outcome::Failed(format!("{e:#}").replace('\n', " ")),
            (None, true) => Outcome::Interrupted(None),
            (None, false) => Outcome::Completed,
        }
    }
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Outcome::Completed => f.write_str("completed"),
            Outcome::Interrupted(None) => f.write_str("interrupted"),
            Outcome::Interrupted(Some(why)) => write!(f, "interrupted: {why}"),
            Outcome::Failed(why) => write!(f, "failed: {why}"),
        }
    }
}

impl std::str::FromStr for Outcome {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "completed" => Ok(Outcome::Completed),
            "interrupted" => Ok(Outcome::Interrupted(None)),
            _ => {
                if let Some(why) = s.strip_prefix("interrupted: ") {
                    Ok(Outcome::Interrupted(Some(why.to_string())))
                } else if let Some(why) = s.strip_prefix("failed: ") {
                    Ok(Outcome::Failed(why.to_string()))
                } else {
                    Err(format!(
                        "{s:?} is not an outcome (completed, interrupted, failed: …)"
                    ))
                }
            }
        }
    }
}

impl Serialize for Outcome {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Outcome {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

/// One fault and what became of it. Times: `*_s` simulated (the plant's
/// clock), `*_ms` wall-clock latencies measured by this loop.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FaultRecord {
    pub target: Role,
    pub kind: Incident,
    /// Scheduled, chaos request, or noticed (a crash or hang nobody asked for).
    pub origin: Origin,
    pub at_s: f64,
    pub detected_s: Option<f64>,
    pub restarted_s: Option<f64>,
    pub rejoined_s: Option<f64>,
    /// From the fault to the death being seen.
    pub detection_ms: Option<f64>,
    /// From the death being seen to the first answer of the new process.
    pub rejoin_ms: Option<f64>,
    /// Filled from the recording by `metrics`.
    pub recovered_s: Option<f64>,
    pub peak_error_m: Option<f64>,
    pub min_separation_m: Option<f64>,
    #[serde(skip)]
    pub(crate) at_wall: Option<std::time::Instant>,
    #[serde(skip)]
    pub(crate) detected_wall: Option<std::time::Instant>,
    /// Tick the new process must answer beyond to count as rejoined.
    #[serde(skip)]
    pub(crate) rejoin_after_tick: Option<u64>,
    #[serde(skip)]
    pub(crate) open: bool,
}

impl FaultRecord {
    /// A fault just carried out or noticed, at simulated time `at_s`.
    pub fn new(target: Role, kind: Incident, origin: Origin, at_s: f64) -> Self {
        Self {
            target,
            kind,
            origin,
            at_s,
            detected_s: None,
            restarted_s: None,
            rejoined_s: None,
            detection_ms: None,
            rejoin_ms: None,
            recovered_s: None,
            peak_error_m: None,
            min_separation_m: None,
            at_wall: None,
            detected_wall: None,
            rejoin_after_tick: None,
            open: true,
        }
    }
}

/// What happened to a process: a fault asked for (as the chaos language
/// names it) or one nobody asked for (`hang`, `crash`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Incident {
    Kill,
    Stop,
    Noise,
    Dropout,
    Stuck,
    Delay,
    /// Silent past its limit: the supervisor killed it.
    Hang,
    /// Died without being asked to.
    Crash,
    /// Its host was cut off (`partition host H for D`).
    Partition,
}

impl Incident {
    pub fn of(k: &FaultKind) -> Self {
        match k {
            FaultKind::Kill => Incident::Kill,
            FaultKind::Stop { .. } => Incident::Stop,
            FaultKind::Sensor { fault, .. } => match fault {
                SensorFault::Noise { .. } => Incident::Noise,
                SensorFault::Dropout { .. } => Incident::Dropout,
                SensorFault::Stuck => Incident::Stuck,
                SensorFault::Delay { .. } => Incident::Delay,
            },
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Incident::Kill => "kill",
            Incident::Stop => "stop",
            Incident::Noise => "noise",
            Incident::Dropout => "dropout",
            Incident::Stuck => "stuck",
            Incident::Delay => "delay",
            Incident::Hang => "hang",
            Incident::Crash => "crash",
            Incident::Partition => "partition",
        }
    }
}

impl std::fmt::Display for Incident {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Where a fault came from; written `scheduled`, `request`, `noticed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Origin {
    /// The scenario's `[[chaos]]` or `--chaos`.
    Scheduled,
    /// `formica chaos` while the run flew.
    Request,
    /// Nobody asked: the supervisor saw a crash or a hang.
    Noticed,
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Origin::Scheduled => "scheduled",
            Origin::Request => "request",
            Origin::Noticed => "noticed",
        })
    }
}

/// A run's start-up in wall-clock seconds, from the orchestrator's and the
/// plant's clocks (both CLOCK_MONOTONIC). `total` = `setup` +
/// `plant_connect` + `barrier`; `spawn` runs alongside the last two (the
/// plant is started first and creates its ports while agents are started).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Startup {
    /// The orchestrator before its first spawn: descriptor limit, its
    /// node and ports.
    pub setup: f64,
    /// Fork and exec of every process (plant, detector, agents), one after
    /// the other: from the first spawn until the last child has exec'd.
    pub spawn: f64,
    /// The plant from its spawn until its node and all of its ports (four
    /// services per agent) are open: exec, scenario load, node, services.
    pub plant_connect: f64,
    /// The start-up barrier: from the plant's ports open until every agent
    /// (and the detector) listens — agents' exec, node and ports, as far as
    /// they were not done already.
    pub barrier: f64,
    /// From the plant's ports open until the first agent listened.
    pub first_agent: f64,
    /// What the swarm still needed after the last process was started.
    pub after_spawn: f64,
    /// From the orchestrator's start until tick 0 is published.
    pub total: f64,
}

impl Startup {
    /// From the orchestrator's times (start, first spawn, last spawn done)
    /// and the plant's (`plant.json`'s `startup`), all CLOCK_MONOTONIC ns.
    pub fn of(
        begin_ns: u64,
        spawn_ns: u64,
        spawned_ns: u64,
        plant: &plant_sim::node::Startup,
    ) -> Option<Self> {
        let at = |t: u64| (t > 0).then_some(t);
        let (ports, first, ticking) = (
            at(plant.ports_ns)?,
            at(plant.first_agent_ns)?,
            at(plant.ticking_ns)?,
        );
        let s = |from: u64, to: u64| to.saturating_sub(from) as f64 * 1e-9;
        Some(Self {
            setup: s(begin_ns, spawn_ns),
            spawn: s(spawn_ns, spawned_ns),
            plant_connect: s(spawn_ns, ports),
            barrier: s(ports, ticking),
            first_agent: s(ports, first),
            after_spawn: s(spawned_ns, ticking),
            total: s(begin_ns, ticking),
        })
    }
}

/// CPU time of the run's processes.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct CpuStats {
    pub plant_s: f64,
    pub sense_s: f64,
    pub agents_s: f64,
    pub per_agent_pct: f64,
    /// The gateways of a run across hosts (`--hosts`), every host's.
    #[serde(default)]
    pub gateways_s: f64,
}

/// The plant's counters (`plant.json`); `None` when it wrote none (it
/// was killed, or never started).
pub fn plant_stats(dir: &RunDir) -> anyhow::Result<Option<plant_sim::node::PlantStats>> {
    let path = dir.plant_stats();
    match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(anyhow::anyhow!("{}: {e}", path.display())),
    }
}

/// Merge the latency files the run's processes left in `DIR/latency/`.
pub fn latency_from_dir(
    dir: &std::path::Path,
    agents: usize,
    wall_s: f64,
) -> (
    std::collections::BTreeMap<String, formica_node::latency::LinkSummary>,
    CpuStats,
) {
    use formica_node::latency::{LatencyBook, LatencyFile};
    let mut book = LatencyBook::new();
    let mut cpu = CpuStats::default();
    let entries = std::fs::read_dir(RunDir::new(dir).latency_dir())
        .into_iter()
        .flatten()
        .flatten();
    for e in entries.filter(|e| formica_node::latency::is_latency_file(&e.path())) {
        let Ok(text) = std::fs::read_to_string(e.path()) else {
            continue;
        };
        let Ok(f) = serde_json::from_str::<LatencyFile>(&text) else {
            continue;
        };
        book.merge(&LatencyBook::from_file(&f));
        if f.process == "plant" {
            cpu.plant_s += f.cpu_s;
        } else if f.process == "sense" {
            cpu.sense_s += f.cpu_s;
        } else if f.process == "gateway" {
            cpu.gateways_s += f.cpu_s;
        } else {
            cpu.agents_s += f.cpu_s;
        }
    }
    if agents > 0 && wall_s > 0.0 {
        cpu.per_agent_pct = 100.0 * cpu.agents_s / agents as f64 / wall_s;
    }
    (
        book.summary()
            .into_iter()
            .map(|(link, l)| (link.to_string(), l))
            .collect(),
        cpu,
    )
}

/// A stretch of ticks in which at least one agent was in an avoidance mode.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AvoidanceWindow {
    pub start_s: f64,
    pub end_s: f64,
    /// Every avoidance mode some agent was in.
    pub modes: Vec<Mode>,
    /// Time from `end_s` until every slave's formation error was back under
    /// the scenario's `formation.tolerance_m` and stayed there (until the
    /// next window or the end of the run); `None`: it never did.
    pub restored_after_s: Option<f64>,
    /// Time after `end_s` (until the next window or the end of the run)
    /// during which some slave was off its slot by `formation.tolerance_m`
    /// or more.
    pub off_slot_s: f64,
}

fn is_avoidance(mode: u32) -> bool {
    matches!(
        Mode::try_from(mode),
        Ok(Mode::AvoidSlave | Mode::AvoidMaster | Mode::Pass | Mode::Squeeze | Mode::Queue)
    )
}

/// Counters that come from the processes, not the recording.
#[derive(Debug, Clone, Default)]
pub struct Counters {
    pub wall_s: f64,
    /// Multi-process runs: the start-up's phases.
    pub startup: Option<Startup>,
    pub deadline_misses: u64,
    pub stale_setpoints: u64,
    pub rejected_samples: u64,
    pub restarts: u32,
    pub faults: Vec<FaultRecord>,
}

/// Running max and RMS of an error.
#[derive(Debug, Clone, Copy, Default)]
struct Stats {
    max: f64,
    sum_sq: f64,
    count: u64,
}

impl Stats {
    fn add(&mut self, e: f64) {
        self.max = self.max.max(e);
        self.sum_sq += e * e;
        self.count += 1;
    }

    fn finish(&self) -> Option<ErrorStats> {
        (self.count > 0).then(|| ErrorStats {
            max: self.max,
            rms: (self.sum_sq / self.count as f64).sqrt(),
        })
    }
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

pub fn compute(
    s: &Scenario,
    rec: &Recording,
    clock: Clock,
    in_process: bool,
    cut_short: bool,
    c: &Counters,
) -> Metrics {
    let n = s.n_agents();
    let settle_ticks = (s.settle_s / s.dt_s).round() as u64;
    let mut tracking = vec![Stats::default(); n];
    let mut distance = vec![0.0f64; n];
    let mut done_tick: Option<u64> = None;
    let mut mode_changes = Vec::new();
    let mut last_mode: Vec<Option<u32>> = vec![None; n];
    let mut windows: Vec<AvoidanceWindow> = Vec::new();
    // Frames each window spans: [first, last].
    let mut window_frames: Vec<(usize, usize)> = Vec::new();
    let mut scene = sensing::scene::Scene::new(s)
        .ok()
        .filter(|sc| !sc.is_empty());
    let mut safety = crate::safety::SafetyTally::new(s);
    let frames = rec.frames.len();
    // Per frame: each slave's formation error, the worst of them, the
    // closest pair (for the avoidance and fault windows).
    let mut errors: Vec<Vec<Option<f64>>> = Vec::with_capacity(frames);
    let mut worst_error = Vec::with_capacity(frames);
    let mut closest = Vec::with_capacity(frames);

    for (fi, f) in rec.frames.iter().enumerate() {
        let t_s = f.tick as f64 * s.dt_s;
        let mut avoiding = f
            .applied
            .iter()
            .map(|a| a.slot.mode)
            .filter(|&m| is_avoidance(m))
            .peekable();
        if avoiding.peek().is_some() {
            let open = windows
                .last()
                .is_some_and(|w| w.end_s >= t_s - 1.5 * s.dt_s);
            if !open {
                windows.push(AvoidanceWindow {
                    start_s: t_s,
                    end_s: t_s,
                    modes: Vec::new(),
                    restored_after_s: None,
                    off_slot_s: 0.0,
                });
                window_frames.push((fi, fi));
            }
            let w = windows.last_mut().expect("just pushed");
            w.end_s = t_s;
            window_frames.last_mut().expect("just pushed").1 = fi;
            for m in avoiding.filter_map(|m| Mode::try_from(m).ok()) {
                if !w.modes.contains(&m) {
                    w.modes.push(m);
                }
            }
        }
        let mut row = vec![None; n];
        for i in 0..n {
            let p = f.states[i].position_m;
            if let Some(l) = s.leader[i] {
                let e = |o| plant_sim::world::formation_error_m(&f.states[i], &f.states[l], o);
                row[i] = Some(e(f.applied[i].offset_m));
                if f.tick >= settle_ticks {
                    tracking[i].add(e(f.applied[i].slot.tracked_offset_m));
                }
            }
            if fi > 0 {
                let q = rec.frames[fi - 1].states[i].position_m;
                distance[i] += (p[0] - q[0]).hypot(p[1] - q[1]);
            }
            let m = f.applied[i].slot.mode;
            if last_mode[i] != Some(m) {
                if last_mode[i].is_some() || m != Mode::Formation as u32 {
                    mode_changes.push(ModeChange {
                        agent: i,
                        tick: f.tick,
                        t_s,
                        mode: Mode::try_from(m).ok(),
                    });
                }
                last_mode[i] = Some(m);
            }
        }
        let footprints = scene.as_mut().map_or(&[][..], |sc| sc.at_tick(f.tick));
        let tick = safety.tick(&f.states, footprints, &f.applied);
        if done_tick.is_none() && f.applied[s.master].slot.mode == Mode::Done as u32 {
            done_tick = Some(f.tick);
        }
        worst_error.push(row.iter().flatten().copied().fold(0.0, f64::max));
        errors.push(row);
        closest.push(tick.separation_m);
    }

    // After each avoidance window, until the next one (or the end): how long
    // some slave was off its slot, and from when the formation held.
    let off = |k: usize| worst_error[k] >= s.formation_tolerance_m;
    // Frames counted as disturbed: a window and its tail until restored.
    let mut disturbed = vec![false; frames];
    for (w, (wi, &(first, last))) in windows.iter_mut().zip(window_frames.iter().enumerate()) {
        let until = window_frames.get(wi + 1).map_or(frames, |next| next.0);
        let tail = last + 1..until;
        w.off_slot_s = tail.clone().filter(|&k| off(k)).count() as f64 * s.dt_s;
        let last_off = tail.clone().rev().find(|&k| off(k));
        let restored_at = match last_off {
            _ if tail.is_empty() => None,
            None => Some(last + 1),
            Some(k) if k + 1 < until => Some(k + 1),
            Some(_) => None,
        };
        w.restored_after_s = restored_at.map(|k| rec.frames[k].tick as f64 * s.dt_s - w.end_s);
        disturbed[first..restored_at.unwrap_or(until)].fill(true);
    }
    let mut formation = vec![Stats::default(); n];
    let mut outside = vec![Stats::default(); n];
    for (fi, f) in rec.frames.iter().enumerate() {
        if f.tick < settle_ticks {
            continue;
        }
        for (i, e) in errors[fi].iter().enumerate() {
            if let Some(e) = *e {
                formation[i].add(e);
                if !disturbed[fi] {
                    outside[i].add(e);
                }
            }
        }
    }

    // Each fault: from its time, how bad it got and when the formation was
    // back under tolerance after the process answered again.
    let mut faults = c.faults.clone();
    let mut unrecovered = 0;
    let frame_of = |t_s: f64| ((t_s / s.dt_s).round().max(0.0) as usize).min(frames);
    for f in &mut faults {
        let from = frame_of(f.at_s);
        let recovered = f.rejoined_s.and_then(|r| {
            (frame_of(r)..frames).find(|&k| worst_error[k] < s.formation_tolerance_m)
        });
        let until = recovered.unwrap_or(frames).max(from);
        f.recovered_s = recovered.map(|k| k as f64 * s.dt_s);
        f.peak_error_m = worst_error[from..until].iter().copied().reduce(f64::max);
        f.min_separation_m = closest[from..until].iter().copied().reduce(f64::min);
        if recovered.is_none() {
            unrecovered += 1;
        }
    }

    let agents = (0..n)
        .map(|i| {
            let a = &s.agents[i];
            AgentMetrics {
                id: i,
                kind: a.kind,
                role: if i == s.master {
                    Rank::Master
                } else {
                    Rank::Slave
                },
                leader: s.leader[i],
                restarts: c
                    .faults
                    .iter()
                    .filter(|f| f.restarted_s.is_some() && f.target == Role::Agent(i))
                    .count() as u32,
                formation_error_m: formation[i].finish(),
                formation_error_outside_avoidance_m: outside[i].finish(),
                tracking_error_m: tracking[i].finish(),
                min_clearance_m: safety.clearance(i),
                distance_m: distance[i],
            }
        })
        .collect();
    let done_s = done_tick.map(|t| t as f64 * s.dt_s);
    let ticks = rec.frames.len() as u64;
    let sim_s = ticks as f64 * s.dt_s;
    let safety = safety.finish();
    let mut m = Metrics {
        scenario: s.name.clone(),
        outcome: Outcome::Completed,
        run_id: None,
        clock,
        in_process,
        ticks,
        dt_s: s.dt_s,
        sim_s,
        wall_s: c.wall_s,
        realtime_factor: if c.wall_s > 0.0 {
            sim_s / c.wall_s
        } else {
            0.0
        },
        trajectory_sha256: sha256_hex(&rec.state_bytes()),
        agents,
        lap_time_s: matches!(s.route, Route::Path { .. })
            .then_some(done_s)
            .flatten(),
        goal_time_s: matches!(s.route, Route::Goal { .. })
            .then_some(done_s)
            .flatten(),
        goal_reached: done_s.is_some(),
        route: match s.route {
            Route::Goal { .. } => RouteKind::Goal,
            Route::Path { .. } => RouteKind::Path,
        },
        cut_short,
        task_failures: Vec::new(),
        min_separation_m: safety.min_separation_m,
        min_clearance_m: safety.min_clearance_m,
        safety,
        avoidances: windows,
        faults,
        restarts: c.restarts,
        unrecovered,
        shm_leftovers: 0,
        latency_us: Default::default(),
        cpu: CpuStats::default(),
        startup_s: None,
        deadline_misses: c.deadline_misses,
        stale_setpoints: c.stale_setpoints,
        rejected_samples: c.rejected_samples,
        mode_changes,
    };
    m.task_failures = m.task_failures();
    m
}
