//! Supervision: the orchestrator's loop over its children while a swarm runs.
//!
//! Every ~millisecond it reaps children (a death is seen at once: they are
//! its children), reads the plant's status (who answered which tick), the
//! detector's progress and the newest world state, carries out the faults
//! that are due, and restarts what died by its kind's policy — after
//! removing the dead node's iceoryx2 resources, with exponential backoff for
//! a process that keeps dying young, and within a restart budget. A process
//! that is alive but silent past the hang timeout is killed and restarted
//! like a dead one. Every fault is recorded with when it was detected, when
//! the process was restarted and when it answered again.
//!
//! Restarted processes find their state on the bus: an agent its slot in
//! the measurement the plant echoes, the plant the last world state, which
//! this loop keeps and republishes on `plant/resume` for it.

use std::collections::VecDeque;
use std::io::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use formica_node::services::{Ipc, RunSpec};
use formica_node::signals;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use protocol::chaos::{self, Fault, FaultKind};
use protocol::scenario::{Policy, Restart, Scenario};
use protocol::wire::{LiveStatus, NEVER, PlantStatus, WorldState};

use crate::hygiene;
use crate::metrics::{FaultRecord, Incident, Origin};
use crate::spawn::{self, Proc, Role};

/// What a supervised run reports.
#[derive(Debug, Clone, Default)]
pub struct Supervised {
    pub faults: Vec<FaultRecord>,
    pub restarts: u32,
    /// Counter totals of plant processes that died (the last one writes
    /// its own into `plant.json`).
    pub dead_plant_counters: [u64; 4],
}

struct Child {
    role: Role,
    proc: Option<Proc>,
    started: Instant,
    policy: Policy,
    restarts: VecDeque<Instant>,
    young_deaths: u32,
    restart_at: Option<Instant>,
    /// SIGSTOPped on purpose until then (not a hang).
    stopped_until: Option<Instant>,
    /// Wall time of this process's last sign of life.
    last_progress: Instant,
    /// Whether it has shown life since it (re)started.
    alive_seen: bool,
    /// SIGKILLed by this loop and not reaped yet.
    doomed: bool,
    /// ... on purpose (a chaos kill): its death is not a crash loop, so it
    /// neither counts toward backoff nor waits for it.
    killed_on_purpose: bool,
    /// Restarts of this process so far.
    restarted: u32,
    /// Its host is lost: restarted when the host is back.
    awaiting_host: bool,
    /// Not blamed for silence until then (its host is cut off on purpose).
    excused_until: Option<Instant>,
}

/// How a child is started.
#[allow(missing_debug_implementations)] // two closures
pub struct Launch {
    pub exe: PathBuf,
    pub agent_exe: PathBuf,
    pub plant_args: Vec<String>,
    pub sense_args: Option<Vec<String>>,
    pub agent_args: Box<dyn Fn(usize) -> Vec<String>>,
    /// Per agent: the user's own program (`agents[].program`) started
    /// instead of `agent_exe agent_args`.
    pub agent_programs: Vec<Option<crate::validate::UserProgram>>,
    /// The user's own plant and detector (`programs.plant`, `.sense`),
    /// started instead of `exe plant_args` / `exe sense_args`, with those
    /// arguments (less the subcommand) appended to their own.
    pub plant_program: Option<crate::validate::UserProgram>,
    pub sense_program: Option<crate::validate::UserProgram>,
    /// The run's identity for agent `i` (`formica_node::identity`), set for
    /// every agent process.
    pub agent_env: Box<dyn Fn(usize) -> Vec<(&'static str, String)>>,
    pub placement: spawn::Placement,
    /// How long the plant's start-up barrier waits (a process that has not
    /// answered yet is not hung before that).
    pub startup_timeout: Duration,
    /// SCHED_FIFO priority for the plant and detector (agents stay normal:
    /// hundreds of real-time processes on two cores would starve the rest).
    pub rt_priority: Option<i32>,
    /// The run directory (named when a process finds its disk full).
    pub out: PathBuf,
    /// Agents on other hosts (`--hosts`), reached through the home gateway.
    pub hosts: Option<std::rc::Rc<crate::hosts::HostLink>>,
}

/// The supervised swarm.
#[allow(missing_debug_implementations)] // its Launch
pub struct Swarm<'a> {
    s: &'a Scenario,
    spec: &'a RunSpec,
    launch: Launch,
    children: Vec<Child>,
    /// Faults to carry out, in time order, with where they came from.
    schedule: VecDeque<(Fault, Origin)>,
    /// Faults on whole hosts (`kill host b`, `partition host b`), in time order.
    host_schedule: VecDeque<(chaos::HostFault, Origin)>,
    status: iceoryx2::port::subscriber::Subscriber<Ipc, PlantStatus, ()>,
    world: iceoryx2::port::subscriber::Subscriber<Ipc, WorldState, ()>,
    sense_done: Option<iceoryx2::port::subscriber::Subscriber<Ipc, protocol::wire::SenseDone, ()>>,
    chaos_in: iceoryx2::port::subscriber::Subscriber<Ipc, protocol::wire::ChaosRequest, ()>,
    chaos_out: iceoryx2::port::publisher::Publisher<Ipc, protocol::wire::ChaosReply, ()>,
    resume: iceoryx2::port::publisher::Publisher<Ipc, WorldState, ()>,
    /// Lockstep: tells the plant the faults due through a tick are carried out.
    applied: iceoryx2::port::publisher::Publisher<Ipc, protocol::wire::ChaosApplied, ()>,
    last_world: Box<WorldState>,
    last_status: Box<PlantStatus>,
    tick: u64,
    /// Newest tick the plant reported stepped (`None` before the first).
    stepped: Option<u64>,
    /// When the plant last came back from a silence on purpose or a restart
    /// (SIGCONT, a new process): agents waiting for it were not hung. (A
    /// plant waiting out a deadline for one agent reports the others'
    /// answers when it ticks, which refreshes them.)
    plant_back: Instant,
    sense_tick: Option<u64>,
    outcome: Supervised,
    /// SIGCONTs due: child index and when.
    resumes: Vec<(usize, Instant)>,
    progress: Progress,
    live_in: iceoryx2::port::subscriber::Subscriber<Ipc, LiveStatus, ()>,
    /// The wake-up event of each agent that is a user's program: whether it
    /// listens tells one that never connected from one that is slow.
    program_wakes: Vec<(usize, formica_node::services::Event)>,
    live_out: iceoryx2::port::publisher::Publisher<Ipc, LiveStatus, ()>,
    /// The plant's newest live view, completed by this loop.
    live: Box<LiveStatus>,
    live_due: Instant,
    started: Instant,
}

/// What a person sees on a terminal while a run flies: for lockstep a
/// progress bar (ticks, simulated and wall time); for realtime a live status
/// line (agents alive, restarts, loop p99, worst formation error). Nothing
/// at all when stderr is not a terminal or with `-q`.
#[derive(Debug)]
pub struct Progress {
    on: bool,
    shown: bool,
}

impl Progress {
    pub fn new(quiet: bool) -> Self {
        use std::io::IsTerminal;
        Self {
            on: !quiet && std::io::stderr().is_terminal(),
            shown: false,
        }
    }

    fn show(&mut self, l: &LiveStatus, dt_s: f64) {
        if self.on {
            self.shown = true;
            // A line that wraps can no longer be redrawn in place.
            let width = terminal_columns().saturating_sub(1);
            let line: String = status_line(l, dt_s).chars().take(width).collect();
            // A closed stderr must not stop the swarm: the write may fail.
            let _ = write!(std::io::stderr(), "\r{line:<width$}");
        }
    }

    fn finish(&self) {
        if self.on && self.shown {
            // Clear the line for the summary.
            let width = terminal_columns().saturating_sub(1);
            let _ = write!(std::io::stderr(), "\r{:width$}\r", "");
        }
    }
}

/// Columns of the terminal on stderr (80 if it does not say).
fn terminal_columns() -> usize {
    // SAFETY: a zeroed winsize is valid, and TIOCGWINSZ only writes into it.
    let cols = unsafe {
        let mut ws: libc::winsize = std::mem::zeroed();
        (libc::ioctl(libc::STDERR_FILENO, libc::TIOCGWINSZ, &mut ws) == 0).then_some(ws.ws_col)
    };
    cols.filter(|c| *c > 0).map_or(80, usize::from)
}

/// The one line [`Progress`] shows (pure, for the tests).
pub fn status_line(l: &LiveStatus, dt_s: f64) -> String {
    let total = l.ticks_total.max(1);
    let tick = l.header.tick.min(total);
    let sim = l.sim_time_s;
    let total_s = total as f64 * dt_s;
    let worst = l
        .worst_error()
        .map_or_else(|| "—".to_string(), |(i, e)| format!("{e:.3} m (#{i})"));
    let p99 = if l.loop_p99_us.is_finite() {
        format!("{:.0} µs", l.loop_p99_us)
    } else {
        "—".to_string()
    };
    if l.clock == 0 {
        const WIDTH: usize = 24;
        let done = (WIDTH as u64 * tick / total) as usize;
        format!(
            "  [{}{}] {:3.0} %  tick {tick}/{total}  {sim:.1} s simulated in {:.1} s ({:.0}× real time)  restarts {}",
            "#".repeat(done),
            ".".repeat(WIDTH - done),
            100.0 * tick as f64 / total as f64,
            l.wall_s,
            if l.wall_s > 0.0 { sim / l.wall_s } else { 0.0 },
            l.restarts,
        )
    } else {
        format!(
            "  t {sim:.1}/{total_s:.1} s  alive {}/{}  restarts {}  loop p99 {p99}  worst error {worst}  misses {}",
            l.alive, l.len, l.restarts, l.deadline_misses,
        )
    }
}

fn index_of(s: &Scenario, t: Role) -> Option<usize> {
    match t {
        Role::Plant => Some(0),
        Role::Sense => (!s.obstacles.is_empty()).then_some(1),
        Role::Agent(i) => Some(2 + i),
    }
}

impl<'a> Swarm<'a> {
    pub fn new(
        s: &'a Scenario,
        spec: &'a RunSpec,
        node: &'a Node<Ipc>,
        launch: Launch,
        plan: &chaos::ChaosPlan,
        progress: Progress,
    ) -> Result<Self> {
        let sub = |what: &str| format!("orchestrator: {what}");
        let status = spec
            .plant_status(node)?
            .subscriber_builder()
            .create()
            .with_context(|| sub("plant/status subscriber"))?;
        let world = spec
            .world(node)?
            .subscriber_builder()
            .create()
            .with_context(|| sub("world subscriber"))?;
        let sense_done = if s.obstacles.is_empty() {
            None
        } else {
            Some(
                spec.sense_done(node)?
                    .subscriber_builder()
                    .create()
                    .with_context(|| sub("sense/done subscriber"))?,
            )
        };
        let chaos_in = spec
            .chaos_requests(node)?
            .subscriber_builder()
            .create()
            .with_context(|| sub("chaos subscriber"))?;
        let chaos_out = spec
            .chaos_replies(node)?
            .publisher_builder()
            .create()
            .with_context(|| sub("chaos/reply publisher"))?;
        let resume = spec
            .plant_resume(node)?
            .publisher_builder()
            .create()
            .with_context(|| sub("plant/resume publisher"))?;
        let applied = spec
            .chaos_applied(node)?
            .publisher_builder()
            .create()
            .with_context(|| sub("chaos/applied publisher"))?;
        let live_in = spec
            .plant_live(node)?
            .subscriber_builder()
            .create()
            .with_context(|| sub("plant/live subscriber"))?;
        let live_out = spec
            .swarm_status(node)?
            .publisher_builder()
            .create()
            .with_context(|| sub("swarm/status publisher"))?;
        let mut program_wakes = Vec::new();
        for (i, p) in launch.agent_programs.iter().enumerate() {
            if p.is_some() {
                program_wakes.push((i, spec.agent_wake(node, i)?));
            }
        }
        let sup = &s.supervision;
        let now = Instant::now();
        let child = |role: Role, policy: Policy| Child {
            role,
            proc: None,
            started: now,
            policy,
            restarts: VecDeque::new(),
            young_deaths: 0,
            restart_at: None,
            stopped_until: None,
            last_progress: now,
            alive_seen: false,
            doomed: false,
            killed_on_purpose: false,
            restarted: 0,
            awaiting_host: false,
            excused_until: None,
        };
        let mut children = vec![child(Role::Plant, sup.plant), child(Role::Sense, sup.sense)];
        children.extend((0..s.n_agents()).map(|i| child(Role::Agent(i), sup.agents)));
        Ok(Self {
            s,
            spec,
            launch,
            children,
            schedule: plan
                .schedule(s.n_agents(), s.duration_s)
                .into_iter()
                .filter(|f| !matches!(f.kind, FaultKind::Sensor { .. }))
                .map(|f| (f, Origin::Scheduled))
                .collect(),
            host_schedule: plan
                .host_schedule()
                .into_iter()
                .map(|f| (f, Origin::Scheduled))
                .collect(),
            status,
            world,
            sense_done,
            chaos_in,
            chaos_out,
            resume,
            applied,
            last_world: Box::default(),
            last_status: Box::default(),
            tick: 0,
            stepped: None,
            plant_back: now,
            sense_tick: None,
            outcome: Supervised::default(),
            resumes: Vec::new(),
            progress,
            live_in,
            program_wakes,
            live_out,
            live: {
                let mut l = Box::new(LiveStatus {
                    len: s.n_agents() as u32,
                    clock: u32::from(s.clock == protocol::scenario::Clock::Realtime),
                    ticks_total: s.ticks(),
                    ..LiveStatus::default()
                });
                // Nothing measured yet.
                for a in &mut l.agents[..s.n_agents()] {
                    (a.formation_error_m, a.loop_us) = (f32::NAN, f32::NAN);
                }
                l
            },
            live_due: now,
            started: now,
        })
    }

    fn has_sense(&self) -> bool {
        !self.s.obstacles.is_empty()
    }

    fn exec_of(&self, idx: usize, resume: bool) -> spawn::Exec {
        let own = |exe: &PathBuf, args: Vec<String>| spawn::Exec {
            exe: exe.clone(),
            args,
            ..Default::default()
        };
        // A user's plant or detector gets the role's arguments after its own.
        let role = |program: &Option<crate::validate::UserProgram>, args: Vec<String>| match program
        {
            Some(p) => spawn::Exec {
                exe: p.exe.clone(),
                args: p
                    .args
                    .iter()
                    .cloned()
                    .chain(args.into_iter().skip(1))
                    .collect(),
                env: Vec::new(),
                cwd: Some(p.cwd.clone()),
            },
            None => own(&self.launch.exe, args),
        };
        match self.children[idx].role {
            Role::Plant => {
                let mut a = self.launch.plant_args.clone();
                if resume {
                    a.push("--resume".into());
                }
                role(&self.launch.plant_program, a)
            }
            Role::Sense => role(
                &self.launch.sense_program,
                self.launch.sense_args.clone().unwrap_or_default(),
            ),
            Role::Agent(i) => {
                let env = (self.launch.agent_env)(i);
                match self.launch.agent_programs.get(i).and_then(Option::as_ref) {
                    Some(p) => spawn::Exec {
                        exe: p.exe.clone(),
                        args: p.args.clone(),
                        env,
                        cwd: Some(p.cwd.clone()),
                    },
                    None => spawn::Exec {
                        env,
                        ..own(&self.launch.agent_exe, (self.launch.agent_args)(i))
                    },
                }
            }
        }
    }

    /// `agent 2`, or `agent 2 (program ["python3", "a.py"])` for a user's
    /// program: what messages about a child call it.
    fn name_of(&self, role: Role) -> String {
        let program = match role {
            Role::Agent(i) => self.launch.agent_programs.get(i).and_then(Option::as_ref),
            Role::Plant => self.launch.plant_program.as_ref(),
            Role::Sense => self.launch.sense_program.as_ref(),
        };
        match program {
            Some(p) => format!("{role} (program {:?})", p.written),
            None => role.to_string(),
        }
    }

    /// What child `idx` is started as: its role, command and placing.
    fn job_of(&self, idx: usize, resume: bool) -> (Role, spawn::Exec, spawn::Placing) {
        let exec = self.exec_of(idx, resume);
        let role = self.children[idx].role;
        let placing = spawn::Placing {
            cpu: self.launch.placement.cpu_of(role, self.s.n_agents()),
            rt_priority: match role {
                Role::Plant | Role::Sense => self.launch.rt_priority,
                Role::Agent(_) => None,
            },
        };
        (role, exec, placing)
    }

    /// The link to agent `role`'s host, if it flies on another one.
    fn remote_link(&self, role: Role) -> Option<&std::rc::Rc<crate::hosts::HostLink>> {
        match role {
            Role::Agent(i) => self.launch.hosts.as_ref().filter(|h| h.is_remote(i)),
            _ => None,
        }
    }

    fn start(&mut self, idx: usize, resume: bool) -> Result<()> {
        let role = self.children[idx].role;
        if let (Some(link), Role::Agent(i)) = (self.remote_link(role), role) {
            let p = Proc::remote(role, link.start(i, resume));
            self.started(idx, p);
            return Ok(());
        }
        let (role, exec, placing) = self.job_of(idx, resume);
        let p = spawn::spawn(role, &exec, placing)?;
        self.started(idx, p);
        Ok(())
    }

    fn started(&mut self, idx: usize, p: Proc) {
        let role = self.children[idx].role;
        if role == Role::Plant {
            self.plant_back = Instant::now();
        }
        let c = &mut self.children[idx];
        c.proc = Some(p);
        c.started = Instant::now();
        c.last_progress = c.started;
        c.alive_seen = false;
        c.doomed = false;
        c.killed_on_purpose = false;
        c.restart_at = None;
        c.awaiting_host = false;
    }

    /// Spawn everything: plant, detector, then the agents several at a time
    /// (`spawn::spawn_many`); the first error, if any, once all were tried.
    pub fn start_all(&mut self) -> Result<()> {
        self.start(0, false)?;
        if self.has_sense() {
            self.start(1, false)?;
        }
        let n = self.s.n_agents();
        let (remote, local): (Vec<usize>, Vec<usize>) =
            (0..n).partition(|&i| self.remote_link(Role::Agent(i)).is_some());
        for i in remote {
            self.start(2 + i, false)?;
        }
        let jobs = local.iter().map(|&i| self.job_of(2 + i, false)).collect();
        let mut first_error = None;
        for (&i, p) in local.iter().zip(spawn::spawn_many(jobs)) {
            match p {
                Ok(p) => self.started(2 + i, p),
                Err(e) => {
                    first_error.get_or_insert(e);
                }
            }
        }
        first_error.map_or(Ok(()), Err)
    }

    fn sim_s(&self) -> f64 {
        self.tick as f64 * self.s.dt_s
    }

    /// Run until the plant has done its ticks (Ok), a restart budget runs
    /// out or a process may not be restarted (Err), or a termination request.
    pub fn run(&mut self) -> Result<()> {
        let result = self.supervise();
        self.progress.finish();
        result
    }

    fn supervise(&mut self) -> Result<()> {
        loop {
            if signals::terminated() {
                return Ok(());
            }
            self.read_bus();
            if Instant::now() >= self.live_due {
                self.publish_live();
            }
            self.take_requests();
            self.carry_out_faults();
            self.check_hangs();
            if let Some(done) = self.reap()? {
                return done;
            }
            self.restart_due()?;
            self.hear_hosts()?;
            // The resume state reaches a restarted plant only when this
            // publisher looks for new subscribers.
            let _ = self.resume.update_connections();
            // A millisecond: deaths are seen within about that, and the swarm
            // keeps its cores (this loop is the one poller of the run).
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    fn read_bus(&mut self) {
        let now = Instant::now();
        while let Ok(Some(sample)) = self.status.receive() {
            let st = sample.payload();
            self.tick = st.header.tick;
            self.stepped = Some(st.header.tick);
            let plant = &mut self.children[0];
            plant.last_progress = now;
            plant.alive_seen = true;
            for i in 0..(st.len as usize).min(self.s.n_agents()) {
                let t = st.last_answer_tick[i];
                if t != NEVER && t != self.last_status.last_answer_tick[i] {
                    let c = &mut self.children[2 + i];
                    c.last_progress = now;
                    c.alive_seen = true;
                    for f in self.outcome.faults.iter_mut().filter(|f| f.open) {
                        if f.target == Role::Agent(i)
                            && f.rejoin_after_tick.is_some_and(|k| t >= k)
                            && f.rejoined_s.is_none()
                        {
                            f.rejoined_s = Some(t as f64 * self.s.dt_s);
                            f.rejoin_ms = f.detected_wall.map(|d| ms(now - d));
                            f.open = false;
                        }
                    }
                }
            }
            // Plant faults rejoin when a new plant reports a tick.
            for f in self
                .outcome
                .faults
                .iter_mut()
                .filter(|f| f.open && f.target == Role::Plant)
            {
                // A restarted plant, or a stopped one that ticks again.
                let stopped_back = f.kind == Incident::Stop
                    && f.rejoin_after_tick.is_some_and(|k| st.header.tick >= k);
                if (f.restarted_s.is_some() && self.children[0].alive_seen) || stopped_back {
                    f.rejoined_s = Some(st.header.tick as f64 * self.s.dt_s);
                    f.rejoin_ms = f.detected_wall.map(|d| ms(now - d));
                    f.open = false;
                }
            }
            *self.last_status = *st;
        }
        while let Ok(Some(sample)) = self.live_in.receive() {
            let p = sample.payload();
            let l = &mut *self.live;
            let n = (p.len as usize).min(self.s.n_agents());
            l.header = p.header;
            l.sim_time_s = p.sim_time_s;
            l.loop_p50_us = p.loop_p50_us;
            l.loop_p99_us = p.loop_p99_us;
            l.deadline_misses = p.deadline_misses;
            for (a, b) in l.agents[..n].iter_mut().zip(&p.agents[..n]) {
                (a.formation_error_m, a.loop_us, a.mode) = (b.formation_error_m, b.loop_us, b.mode);
            }
        }
        while let Ok(Some(sample)) = self.world.receive() {
            let w = sample.payload();
            let n = (w.len as usize).min(w.robots.len());
            self.last_world.header = w.header;
            self.last_world.sim_time_s = w.sim_time_s;
            self.last_world.len = w.len;
            self.last_world.robots[..n].copy_from_slice(&w.robots[..n]);
        }
        if let Some(sd) = &self.sense_done {
            while let Ok(Some(sample)) = sd.receive() {
                self.sense_tick = Some(sample.payload().header.tick);
                let c = &mut self.children[1];
                c.last_progress = now;
                c.alive_seen = true;
                for f in self
                    .outcome
                    .faults
                    .iter_mut()
                    .filter(|f| f.open && f.target == Role::Sense)
                {
                    let tick = sample.payload().header.tick;
                    let stopped_back =
                        f.kind == Incident::Stop && f.rejoin_after_tick.is_some_and(|k| tick >= k);
                    if f.restarted_s.is_some() || stopped_back {
                        f.rejoined_s = Some(tick as f64 * self.s.dt_s);
                        f.rejoin_ms = f.detected_wall.map(|d| ms(now - d));
                        f.open = false;
                    }
                }
            }
        }
    }

    /// Complete the plant's live view with who is alive and restarts,
    /// publish it for `formica top` and show it on the terminal.
    fn publish_live(&mut self) {
        self.live_due = Instant::now() + Duration::from_millis(200);
        let l = &mut *self.live;
        l.wall_s = self.started.elapsed().as_secs_f64();
        // The newest tick (plant/status is per tick; plant/live, 10 Hz).
        l.header.tick = l.header.tick.max(self.tick);
        l.sim_time_s = l.header.tick as f64 * self.s.dt_s;
        l.restarts = self.outcome.restarts;
        let n = self.s.n_agents();
        l.len = n as u32;
        l.alive = 0;
        for (i, a) in l.agents[..n].iter_mut().enumerate() {
            let c = &self.children[2 + i];
            a.alive = u8::from(c.proc.is_some() && c.alive_seen && !c.doomed);
            a.restarts = c.restarted.min(u16::MAX as u32) as u16;
            l.alive += u32::from(a.alive);
        }
        if let Ok(sample) = self.live_out.loan_uninit() {
            let _ = sample.write_payload(*l).send();
        }
        self.progress.show(l, self.s.dt_s);
    }

    /// Faults injected by hand with `formica chaos`; each request is
    /// answered (accepted or refused, and why) to the client that sent it.
    fn take_requests(&mut self) {
        while let Ok(Some(sample)) = self.chaos_in.receive() {
            let asked = sample.payload().header.seq;
            let Some(text) = sample.payload().text().map(str::to_string) else {
                self.answer(asked, Err("the request is not UTF-8 text".into()));
                continue;
            };
            drop(sample);
            let answer = self.schedule_request(&text);
            match &answer {
                Ok(_) => tracing::info!("chaos request accepted: {text}"),
                Err(e) => tracing::warn!("chaos request {text:?} refused: {e}"),
            }
            self.answer(asked, answer);
        }
    }

    /// Schedule a request's faults, all or none.
    fn schedule_request(&mut self, text: &str) -> Result<String, String> {
        let n = self.s.n_agents();
        let plan = chaos::parse(text, n).map_err(|e| e.to_string())?;
        let faults = plan.schedule(n, self.s.duration_s);
        if faults
            .iter()
            .any(|f| matches!(f.kind, FaultKind::Sensor { .. }))
        {
            return Err(
                "sensor faults are set when a run starts (`formica run --chaos`), not on a running swarm"
                    .into(),
            );
        }
        if faults.is_empty() && plan.hosts.is_empty() {
            return Err("no fault falls within the run".into());
        }
        let count = faults.len() + plan.hosts.len();
        if let Some(f) = plan.hosts.iter().find(|f| {
            self.launch
                .hosts
                .as_ref()
                .is_none_or(|l| l.placement.find(&f.host).is_none())
        }) {
            return Err(format!(
                "no host {:?} in this run (its --hosts file names them)",
                f.host
            ));
        }
        for f in plan.host_schedule() {
            self.host_schedule.push_back((f, Origin::Request));
        }
        let mut v: Vec<_> = self.host_schedule.drain(..).collect();
        v.sort_by(|a, b| a.0.at_s.unwrap_or(0.0).total_cmp(&b.0.at_s.unwrap_or(0.0)));
        self.host_schedule = v.into();
        for f in faults {
            self.schedule.push_front((f, Origin::Request));
        }
        let mut v: Vec<(Fault, Origin)> = self.schedule.drain(..).collect();
        v.sort_by(|a, b| a.0.at_s.unwrap_or(0.0).total_cmp(&b.0.at_s.unwrap_or(0.0)));
        self.schedule = v.into();
        Ok(format!("{count} fault(s) scheduled"))
    }

    fn answer(&mut self, asked: u64, answer: Result<String, String>) {
        let header = protocol::wire::Header::new(
            self.tick,
            asked,
            protocol::wire::PUBLISHER_TOOL,
            formica_node::clock::monotonic_ns(),
        );
        let (ok, text) = match &answer {
            Ok(t) => (true, t.as_str()),
            Err(t) => (false, t.as_str()),
        };
        let reply = protocol::wire::ChaosReply::new(header, asked, ok, text);
        // A client that just subscribed is seen once connections are updated.
        let _ = self.chaos_out.update_connections();
        if let Err(e) = self.chaos_out.send_copy(reply) {
            tracing::warn!("chaos: cannot answer a request: {e:?}");
        }
    }

    fn carry_out_faults(&mut self) {
        let now_s = self.sim_s();
        let now = Instant::now();
        for (idx, at) in std::mem::take(&mut self.resumes) {
            if now >= at {
                if let Some(p) = &self.children[idx].proc {
                    p.signal(libc::SIGCONT);
                }
                let c = &mut self.children[idx];
                c.stopped_until = None;
                c.last_progress = now;
                if idx == 0 {
                    self.plant_back = now;
                }
            } else {
                self.resumes.push((idx, at));
            }
        }
        // Lockstep: a fault lands on the first tick at its time, carried out
        // while the plant holds that tick (it has reported the one before),
        // so every run hits the same tick. Realtime: when simulated time
        // (the plant's newest tick) has reached it.
        let lockstep = self.s.clock == protocol::scenario::Clock::Lockstep;
        let next = self.stepped.map_or(0, |t| t + 1);
        let now_s = if lockstep {
            next as f64 * self.s.dt_s
        } else {
            now_s
        };
        let dt_s = self.s.dt_s;
        let due = |f: &Fault| match (f.at_s, lockstep) {
            (None, _) => true,
            (Some(t), true) => chaos::fault_tick(t, dt_s) <= next,
            (Some(t), false) => t <= now_s,
        };
        let mut carried = false;
        while self.schedule.front().is_some_and(|(f, _)| due(f)) {
            carried = true;
            let (f, origin) = self.schedule.pop_front().expect("checked");
            let Some(idx) = index_of(self.s, f.target) else {
                continue;
            };
            let mut rec = FaultRecord::new(f.target, Incident::of(&f.kind), origin, now_s);
            rec.at_wall = Some(now);
            let alive = self.children[idx]
                .proc
                .as_mut()
                .is_some_and(|p| p.poll().is_none());
            if !alive || self.children[idx].doomed {
                // Already down (being restarted): nothing to do to it.
                continue;
            }
            let p = self.children[idx].proc.as_ref().expect("alive");
            tracing::info!(
                "fault at {now_s:.2} s ({origin}): {} {}",
                f.kind.name(),
                f.target
            );
            match f.kind {
                FaultKind::Kill => {
                    p.signal(libc::SIGKILL);
                    self.children[idx].doomed = true;
                    self.children[idx].killed_on_purpose = true;
                }
                FaultKind::Stop { for_s } => {
                    // The parser bounds `for`; a time that still does not fit
                    // an Instant is refused here rather than panicking the
                    // orchestrator (and losing the swarm).
                    let Some(until) = Duration::try_from_secs_f64(for_s)
                        .ok()
                        .and_then(|d| now.checked_add(d))
                    else {
                        tracing::warn!(
                            "fault refused: stop {} for {for_s} s is too long",
                            f.target
                        );
                        continue;
                    };
                    p.signal(libc::SIGSTOP);
                    self.children[idx].stopped_until = Some(until);
                    self.resumes.push((idx, until));
                    rec.detected_s = Some(now_s);
                    rec.detection_ms = Some(0.0);
                    rec.detected_wall = Some(now);
                    rec.rejoin_after_tick = Some(self.tick + 1);
                }
                FaultKind::Sensor { .. } => continue,
            }
            self.outcome.faults.push(rec);
        }
        while self
            .host_schedule
            .front()
            .is_some_and(|(f, _)| match (f.at_s, lockstep) {
                (None, _) => true,
                (Some(t), true) => chaos::fault_tick(t, dt_s) <= next,
                (Some(t), false) => t <= now_s,
            })
        {
            carried = true;
            let (f, origin) = self.host_schedule.pop_front().expect("checked");
            self.carry_out_host_fault(&f, origin, now_s, now);
        }
        if carried && lockstep {
            let header = protocol::wire::Header::new(
                next,
                next,
                protocol::wire::PUBLISHER_TOOL,
                formica_node::clock::monotonic_ns(),
            );
            if let Ok(sample) = self.applied.loan_uninit() {
                let _ = sample
                    .write_payload(protocol::wire::ChaosApplied { header })
                    .send();
            }
        }
        let _ = self.applied.update_connections();
    }

    /// Alive but silent past the hang timeout: kill it, the death path
    /// restarts it.
    fn check_hangs(&mut self) {
        let now = Instant::now();
        let hang = hang_timeout(self.s);
        // Grace for a process still starting: its first answer waits on the
        // start-up barrier of everyone else, which for a big swarm takes as
        // long as the plant is told to wait for it.
        let grace = hang.max(self.launch.startup_timeout);
        let plant_limit = hang + Duration::from_secs_f64(self.s.deadline_ms / 1e3);
        let now_s = self.sim_s();
        let plant_progressing = now - self.children[0].last_progress < hang;
        for idx in 0..self.children.len() {
            let c = &self.children[idx];
            let Some(p) = &c.proc else { continue };
            if p.exited.is_some() || c.stopped_until.is_some() || c.doomed {
                continue;
            }
            if c.excused_until.is_some_and(|t| now < t) {
                continue;
            }
            let silent = now - c.last_progress;
            // Waiting for a plant that was silent (stopped, restarting) is
            // not a hang: silence counts from when the plant came back.
            let waiting = now - c.last_progress.max(self.plant_back);
            let hung = match c.role {
                // Only blame an agent while the plant is ticking.
                Role::Agent(_) => {
                    plant_progressing && waiting > if c.alive_seen { hang } else { grace }
                }
                // In lockstep the plant waits for the detector: it is hung
                // when the plant is ahead of it and it stays silent.
                Role::Sense => {
                    self.sense_tick.is_some_and(|t| t < self.tick)
                        && waiting > if c.alive_seen { hang } else { grace }
                }
                Role::Plant => {
                    silent
                        > if c.alive_seen {
                            plant_limit
                        } else {
                            grace + plant_limit
                        }
                }
            };
            if hung {
                p.signal(libc::SIGKILL);
                let role = c.role;
                tracing::warn!(
                    "{role} silent for {:.0} ms: hung, killed (it will be restarted by its policy)",
                    silent.as_secs_f64() * 1e3
                );
                self.children[idx].doomed = true;
                let mut rec = FaultRecord::new(role, Incident::Hang, Origin::Noticed, now_s);
                rec.at_wall = Some(now);
                self.outcome.faults.push(rec);
            }
        }
    }

    /// Reap dead children. `Some(Ok)` when the plant finished its ticks.
    fn reap(&mut self) -> Result<Option<Result<()>>> {
        // Nobody died (the usual case): skip asking each child. A child
        // reaped elsewhere (a fault's liveness check) is still handled here.
        let remote_exits = self
            .launch
            .hosts
            .as_ref()
            .is_some_and(|h| h.exits_pending());
        if !spawn::a_child_exited()
            && !remote_exits
            && !self
                .children
                .iter()
                .any(|c| c.proc.as_ref().is_some_and(|p| p.exited.is_some()))
        {
            return Ok(None);
        }
        let now = Instant::now();
        let now_s = self.sim_s();
        let mut died = false;
        for idx in 0..self.children.len() {
            let Some(p) = self.children[idx].proc.as_mut() else {
                continue;
            };
            let Some(st) = p.poll() else { continue };
            let role = self.children[idx].role;
            if role == Role::Plant && st.success() {
                return Ok(Some(Ok(())));
            }
            died = true;
            self.children[idx].proc = None;
            // Find the fault this death answers, or record it as noticed.
            let pos = self
                .outcome
                .faults
                .iter()
                .rposition(|f| f.open && f.target == role && f.detected_s.is_none());
            let rec = match pos {
                Some(k) => &mut self.outcome.faults[k],
                None => {
                    let mut r = FaultRecord::new(role, Incident::Crash, Origin::Noticed, now_s);
                    r.at_wall = Some(now);
                    self.outcome.faults.push(r);
                    self.outcome.faults.last_mut().expect("pushed")
                }
            };
            rec.detected_s = Some(now_s);
            rec.detected_wall = Some(now);
            rec.detection_ms = rec.at_wall.map(|a| ms(now - a));
            if let (Some(link), Role::Agent(i)) = (self.remote_link(role), role)
                && link.host_down(i)
            {
                // Its whole host is gone: it comes back with the host, not
                // by its restart policy (nor against its budget).
                tracing::warn!("{role} lost with its host at {now_s:.2} s");
                self.children[idx].awaiting_host = true;
                self.children[idx].restart_at = None;
                continue;
            }
            if role == Role::Plant {
                let st = &self.last_status;
                self.outcome.dead_plant_counters[0] += st.deadline_misses;
                self.outcome.dead_plant_counters[1] += st.stale_setpoints;
                self.outcome.dead_plant_counters[2] += st.rejected_samples;
                self.outcome.dead_plant_counters[3] += st.late_ticks;
            }
            if role == Role::Plant && self.stepped.is_none() && !st.success() {
                // The plant's start-up barrier gave up: a user's program that
                // never opened its ports is the likely reason, and restarting
                // the plant would only wait for it again.
                let silent: Vec<String> = self
                    .program_wakes
                    .iter()
                    .filter(|(_, w)| w.dynamic_config().number_of_listeners() == 0)
                    .map(|(i, _)| self.name_of(Role::Agent(*i)))
                    .collect();
                if !silent.is_empty() {
                    bail!(
                        "{} never connected within the start-up timeout ({:.1} s): an agent program must open its ports and say hello on the plant's wake-up event (README *Bring your own agent*); the run was stopped",
                        silent.join(", "),
                        self.launch.startup_timeout.as_secs_f64()
                    );
                }
            }
            if st.code() == Some(i32::from(formica_node::exit::NO_SPACE)) {
                // A restarted process could not write either; stopping now
                // keeps what was written and frees the swarm's cores.
                bail!(
                    "no space left on {}: {role} could not write its part of the record; free some space, then `formica report {}` rebuilds the report from what was kept",
                    self.launch.out.display(),
                    self.launch.out.display()
                );
            }
            let who = self.name_of(role);
            let c = &mut self.children[idx];
            let restart = match c.policy.restart {
                Restart::Never => false,
                Restart::OnFailure => !st.success(),
                Restart::Always => true,
            };
            if !restart {
                bail!(
                    "{who} {} after {:.1} s and its restart policy is {:?}; the run was stopped",
                    spawn::describe(st),
                    now_s,
                    c.policy.restart
                );
            }
            if !budget_left(&c.policy, &mut c.restarts, now) {
                bail!(
                    "{who} {} and was restarted {} times within {:.0} s: restart budget exhausted, the run was stopped",
                    spawn::describe(st),
                    c.restarts.len(),
                    c.policy.window_s
                );
            }
            let (delay, young) = backoff(
                &c.policy,
                (now - c.started).as_secs_f64(),
                c.young_deaths,
                c.killed_on_purpose,
            );
            c.young_deaths = young;
            tracing::info!(
                "{role} {} at {now_s:.2} s; restart in {:.0} ms",
                spawn::describe(st),
                delay.as_secs_f64() * 1e3
            );
            c.restart_at = Some(now + delay);
            c.restarts.push_back(now);
            c.stopped_until = None;
        }
        if died {
            // The dead nodes' ports are freed here, outside every control
            // loop, and live peers get the notifier-dead event.
            hygiene::cleanup_dead_nodes(self.spec);
        }
        Ok(None)
    }

    /// `kill host H`, `partition host H for D`: through the home gateway.
    /// Each of the host's agents gets a fault record: a kill's are detected
    /// when the host is found lost, a partition's is over when it ends.
    fn carry_out_host_fault(
        &mut self,
        f: &chaos::HostFault,
        origin: Origin,
        now_s: f64,
        now: Instant,
    ) {
        let Some(link) = self.launch.hosts.clone() else {
            tracing::warn!("fault refused: {f:?} needs a run across hosts (--hosts)");
            return;
        };
        let Some(h) = link.placement.find(&f.host) else {
            tracing::warn!("fault refused: no host {:?} in this run", f.host);
            return;
        };
        tracing::info!(
            "fault at {now_s:.2} s ({origin}): {:?} on host {}",
            f.kind,
            f.host
        );
        let agents = link.placement.hosts[h].agents.clone();
        match f.kind {
            chaos::HostFaultKind::Kill => {
                link.kill_host(h);
                for i in agents {
                    let mut rec = FaultRecord::new(Role::Agent(i), Incident::Kill, origin, now_s);
                    rec.at_wall = Some(now);
                    self.outcome.faults.push(rec);
                }
            }
            chaos::HostFaultKind::Partition { for_s } => {
                let d = Duration::from_secs_f64(for_s);
                link.partition(h, d.as_millis() as u64);
                // Silent on purpose: not hung while cut off, nor for a hang
                // timeout after (their next answers are on their way).
                let excused = now + d + hang_timeout(self.s);
                for i in agents {
                    self.children[2 + i].excused_until = Some(excused);
                    let mut rec =
                        FaultRecord::new(Role::Agent(i), Incident::Partition, origin, now_s);
                    rec.at_wall = Some(now);
                    rec.detected_s = Some(now_s);
                    rec.detection_ms = Some(0.0);
                    rec.detected_wall = Some(now);
                    rec.rejoin_after_tick =
                        Some(self.tick + (for_s / self.s.dt_s).ceil() as u64 + 1);
                    self.outcome.faults.push(rec);
                }
            }
        }
    }

    /// Hosts lost and back: a host that is back gets its agents again,
    /// resuming their slots from the bus as any restarted agent does.
    fn hear_hosts(&mut self) -> Result<()> {
        let Some(link) = self.launch.hosts.clone() else {
            return Ok(());
        };
        for (agent, why) in link.take_failures() {
            if agent == usize::MAX {
                // About a whole host: the run cannot fly as placed.
                bail!("{why}; the run was stopped");
            }
            tracing::error!("host could not start agent {agent}: {why}");
        }
        let now = Instant::now();
        for news in link.take_news() {
            match news {
                crate::hosts::HostNews::Lost(h) => {
                    tracing::warn!("host {} lost", link.placement.hosts[h].name);
                }
                crate::hosts::HostNews::Back(h) => {
                    tracing::info!("host {} back", link.placement.hosts[h].name);
                    for c in &mut self.children {
                        if let Role::Agent(i) = c.role
                            && c.awaiting_host
                            && link.placement.host_of[i] == Some(h)
                        {
                            c.awaiting_host = false;
                            c.restart_at = Some(now);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    fn restart_due(&mut self) -> Result<()> {
        let now = Instant::now();
        for idx in 0..self.children.len() {
            if self.children[idx].restart_at.is_some_and(|t| now >= t) {
                // A plant killed before it published any state (`kill plant
                // at 0s`) starts afresh from the scenario's start poses.
                let plant = self.children[idx].role == Role::Plant && self.last_world.len > 0;
                if plant {
                    // The new plant resumes from the dead one's last state.
                    let mut sample = self.resume.loan().context("orchestrator: loan resume")?;
                    *sample.payload_mut() = *self.last_world;
                    sample
                        .send()
                        .context("orchestrator: publish resume state")?;
                }
                self.start(idx, plant)?;
                tracing::info!("restarted {}", self.children[idx].role);
                self.outcome.restarts += 1;
                self.children[idx].restarted += 1;
                let now_s = self.sim_s();
                let role = self.children[idx].role;
                if let Some(f) = self
                    .outcome
                    .faults
                    .iter_mut()
                    .rev()
                    .find(|f| f.open && f.target == role)
                {
                    f.restarted_s = Some(now_s);
                    f.rejoin_after_tick = Some(self.tick);
                }
            }
        }
        Ok(())
    }

    /// Stop everything: plant first (it flushes its recording), then the rest.
    pub fn stop(&mut self, grace: Duration) -> Vec<Role> {
        for idx in &[0usize] {
            if let Some(p) = self.children[*idx].proc.as_mut() {
                p.signal(libc::SIGCONT);
                p.signal(libc::SIGTERM);
                let t = Instant::now();
                while p.poll().is_none() && t.elapsed() < grace {
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
        }
        let mut procs: Vec<Proc> = self
            .children
            .iter_mut()
            .filter_map(|c| c.proc.take())
            .collect();
        spawn::stop_all(&mut procs, grace)
    }

    pub fn into_outcome(self) -> Supervised {
        let mut o = self.outcome;
        for f in &mut o.faults {
            f.open = false;
        }
        o
    }
}

/// `supervision.hang_timeout_ms` as a Duration (bounded by the loader).
fn hang_timeout(s: &Scenario) -> Duration {
    Duration::try_from_secs_f64(s.supervision.hang_timeout_ms / 1e3).unwrap_or(Duration::MAX)
}

/// Whether a restart fits the budget: fewer than `max_restarts` within the
/// last `window_s` (older restarts are forgotten here).
fn budget_left(policy: &Policy, restarts: &mut VecDeque<Instant>, now: Instant) -> bool {
    let window = Duration::from_secs_f64(policy.window_s);
    while restarts.front().is_some_and(|t| now - *t > window) {
        restarts.pop_front();
    }
    (restarts.len() as u32) < policy.max_restarts
}

/// The wait before restarting a process that died after `uptime_s`, and the
/// new count of deaths in a row younger than `min_uptime_s`. A process that
/// keeps dying young is a crash loop: `backoff_ms · 2^(k−1)`, capped at
/// `backoff_max_ms`. One that ran longer, or that was killed on purpose,
/// restarts at once and resets the count.
fn backoff(policy: &Policy, uptime_s: f64, young: u32, on_purpose: bool) -> (Duration, u32) {
    if on_purpose || uptime_s >= policy.min_uptime_s {
        return (Duration::ZERO, 0);
    }
    let k = young + 1;
    let ms = (policy.backoff_ms * 2f64.powi(k as i32 - 1)).min(policy.backoff_max_ms);
    (Duration::from_secs_f64(ms / 1e3), k)
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> Policy {
        Policy {
            restart: Restart::Always,
            max_restarts: 3,
            window_s: 10.0,
            backoff_ms: 10.0,
            backoff_max_ms: 50.0,
            min_uptime_s: 1.0,
        }
    }

    #[test]
    fn backoff_doubles_for_a_crash_loop_and_is_capped() {
        let p = policy();
        let mut young = 0;
        let mut delays = Vec::new();
        for _ in 0..5 {
            let (d, y) = backoff(&p, 0.1, young, false);
            young = y;
            delays.push(d.as_millis());
        }
        assert_eq!(delays, [10, 20, 40, 50, 50]);
        // A process that ran for a while restarts at once and resets.
        assert_eq!(backoff(&p, 5.0, young, false), (Duration::ZERO, 0));
        // A kill on purpose is not a crash loop.
        assert_eq!(backoff(&p, 0.1, 4, true), (Duration::ZERO, 0));
    }

    #[test]
    fn the_budget_counts_restarts_within_the_window_only() {
        let p = policy();
        let t0 = Instant::now();
        let mut r: VecDeque<Instant> = VecDeque::new();
        for k in 0..3 {
            assert!(budget_left(&p, &mut r, t0 + Duration::from_secs(k)));
            r.push_back(t0 + Duration::from_secs(k));
        }
        // Three within 10 s: the fourth is refused …
        assert!(!budget_left(&p, &mut r, t0 + Duration::from_secs(3)));
        // … until the first has left the window.
        assert!(budget_left(&p, &mut r, t0 + Duration::from_secs(11)));
        assert_eq!(r.len(), 2);
    }
}
