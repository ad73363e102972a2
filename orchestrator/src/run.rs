//! `formica run SCENARIO`: spawn the plant, the detector (when there are
//! obstacles) and one process per agent,
//! supervise them, stop them in order, clean up, and write the run directory
//! (the scenario as run, the trajectory recording, `metrics.json`).

use formica_node::run_dir::RunDir;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use formica_node::identity;
use formica_node::services::{RunSpec, new_run_id};
use formica_node::signals;
use plant_sim::record::Recording;
use protocol::chaos::ChaosPlan;
use protocol::scenario::{Clock, Scenario};

use crate::hygiene;
use crate::metrics::Outcome;
use crate::metrics::{self, Counters, Metrics};
use crate::rundir::{self, Sharing};
use crate::spawn::{self, Role};
use crate::supervise::{Launch, Swarm};

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Clock: lockstep (deterministic, as fast as possible) or realtime.
    #[arg(long)]
    pub clock: Option<Clock>,
    /// Simulated duration in seconds (overrides the scenario's duration_s).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Run directory (default: a new folder under runs/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Step everything in this one process (the determinism reference).
    #[arg(long)]
    pub in_process: bool,
    /// Run even if `formica check` finds a loop unstable, and replace the
    /// earlier run an existing --out holds.
    #[arg(long)]
    pub force: bool,
    /// Let other users read the run directory (0755 directories, 0644
    /// files); without it the run's files are the user's alone (0700/0600).
    #[arg(long)]
    pub share: bool,
    /// Start agents from this executable instead of formica itself (tests
    /// and fault fixtures).
    #[arg(long, hide = true)]
    pub agent_exe: Option<PathBuf>,
    /// Faults on purpose, added to the scenario's `[[chaos]]`: e.g.
    /// "kill agent 2 at 10s; random 0.5/s seed 7 agents".
    #[arg(long)]
    pub chaos: Option<String>,
    /// Where processes run: same-core (one CPU, cheapest wake-ups), spread
    /// (agents over every CPU) or auto (same core up to 8 agents).
    #[arg(long, value_enum, default_value_t = spawn::Placement::Auto)]
    pub placement: spawn::Placement,
    /// Run the plant and detector at this SCHED_FIFO priority (1–99) where
    /// permitted.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,
    /// A misbehaving agent for the supervision tests: `ID:FIXTURE` with
    /// FIXTURE crash-on-first-sample, ignore-sigterm or hang-at-tick:K.
    #[arg(long, hide = true)]
    pub agent_fixture: Option<String>,
    /// Fly some agents on other hosts: a placement file naming each host's
    /// `formica host` endpoint and its agents (README *Across hosts*).
    #[arg(long)]
    pub hosts: Option<PathBuf>,
    /// How long tick 0 waits for every agent to start (s).
    #[arg(long, default_value_t = 60.0, hide = true)]
    pub startup_timeout: f64,
    /// Leave out run.mcap and report.html (`formica bench`: its swarms are
    /// measurements, and 512 robots' samples would be hundreds of MB).
    #[arg(skip)]
    pub metrics_only: bool,
}

pub fn run(args: &RunArgs, quiet: bool) -> Result<Metrics> {
    let mut scenario = crate::validate::load(&args.scenario)?;
    if let Some(c) = args.clock {
        scenario.clock = c;
    }
    let declared_duration_s = scenario.duration_s;
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(formica_node::exit::bad_input(format!(
                "--duration: must be a positive number of seconds, got {d}"
            )));
        }
        scenario.duration_s = d;
    }
    // The flags are bounded like the keys they override (a --duration of
    // 1e300 ran "for ever"; --clock realtime with a tiny dt_s missed every tick).
    let realtime = scenario.clock == Clock::Realtime;
    let duration_field = if args.duration.is_some() {
        "--duration"
    } else {
        "duration_s"
    };
    protocol::limits::run_length(scenario.dt_s, scenario.duration_s, realtime, duration_field)
        .map_err(|(field, m)| {
            formica_node::exit::bad_input(format!("{}: {field}: {m}", args.scenario.display()))
        })?;
    if !(args.startup_timeout.is_finite()
        && args.startup_timeout > 0.0
        && args.startup_timeout <= protocol::limits::MAX_TIME_S)
    {
        return Err(formica_node::exit::bad_input(format!(
            "--startup-timeout: must be positive and at most {} s",
            protocol::limits::MAX_TIME_S
        )));
    }
    if !args.force {
        let verdict = crate::certify::certify(&scenario);
        if !verdict.stable {
            return Err(formica_node::exit::unstable(format!(
                "{}: `formica check` finds this scenario unstable ({}); run with --force to fly it anyway",
                args.scenario.display(),
                verdict.summary
            )));
        }
    }
    let mut plan = scenario.chaos.clone();
    if let Some(spec) = &args.chaos {
        let extra = protocol::chaos::parse(spec, scenario.n_agents())
            .map_err(|e| formica_node::exit::bad_input(format!("--chaos: {e}")))?;
        plan.extend(extra);
    }
    if args.in_process && !(plan.faults.is_empty() && plan.random.is_empty()) {
        return Err(formica_node::exit::bad_input(
            "--in-process: faults need processes to kill; drop --in-process or the chaos"
                .to_string(),
        ));
    }
    if let Some(a) = scenario.agents.iter().find(|a| a.program.is_some())
        && args.in_process
    {
        return Err(formica_node::exit::bad_input(format!(
            "--in-process: agents[{}].program is a process of its own; drop --in-process",
            a.id
        )));
    }
    let placement = match &args.hosts {
        None => None,
        Some(path) => {
            let shown = path.display().to_string();
            if args.in_process {
                return Err(formica_node::exit::bad_input(
                    "--in-process: --hosts places agents on other hosts' processes; drop one of them"
                        .to_string(),
                ));
            }
            let text = std::fs::read_to_string(path)
                .map_err(|e| formica_node::exit::bad_input(format!("--hosts {shown}: {e}")))?;
            let p = protocol::hosts::Placement::parse(&text, &shown, scenario.n_agents())
                .map_err(formica_node::exit::bad_input)?;
            if let Some(a) = scenario
                .agents
                .iter()
                .find(|a| a.program.is_some() && p.is_remote(a.id))
            {
                return Err(formica_node::exit::bad_input(format!(
                    "{shown}: agent {} is a user's program (agents[{}].program), which only flies on this host",
                    a.id, a.id
                )));
            }
            if args.agent_exe.is_some() || args.agent_fixture.is_some() {
                return Err(formica_node::exit::bad_input(
                    "--hosts: --agent-exe and --agent-fixture apply to this host's agents only; drop them".to_string(),
                ));
            }
            Some(p)
        }
    };
    if let Some(f) = plan
        .hosts
        .iter()
        .find(|f| placement.as_ref().is_none_or(|p| p.find(&f.host).is_none()))
    {
        return Err(formica_node::exit::bad_input(format!(
            "chaos: host {:?} is not one of this run's hosts (--hosts names them)",
            f.host
        )));
    }
    let run_id = new_run_id();
    let sharing = if args.share {
        Sharing::Readable
    } else {
        Sharing::Private
    };
    // Every file the run's processes create gets the run's permissions.
    // SAFETY: umask has no preconditions.
    unsafe { libc::umask(sharing.umask() as libc::mode_t) };
    let (out, given) = match &args.out {
        Some(d) => (d.clone(), true),
        None => (
            PathBuf::from("runs").join(format!("{}-{}", scenario.name, run_id)),
            false,
        ),
    };
    // Held until the run's files are all written: a second run with the
    // same --out is refused (exit 2) instead of mixing its files in.
    let dir = rundir::Claimed::claim(&out, given, args.force, sharing, &run_id)?;
    // The run id, for `formica chaos RUN` from another terminal.
    let path = dir.files().run_id();
    rundir::create_new(&path, sharing)
        .and_then(|mut f| f.write_all(format!("{run_id}\n").as_bytes()))
        .map_err(|e| rundir::io_error(&path, e))?;
    let scenario_copy = dir.files().scenario();
    let text = std::fs::read(&args.scenario)
        .with_context(|| format!("read {}", args.scenario.display()))?;
    rundir::create_new(&scenario_copy, sharing)
        .and_then(|mut f| f.write_all(&text))
        .map_err(|e| rundir::io_error(&scenario_copy, e))?;
    let ticks = scenario.ticks();
    let clock = scenario.clock;

    let flown = if args.in_process {
        crate::inprocess::run(&scenario, ticks, &out).map(|c| (c, None))
    } else {
        run_processes(
            &scenario,
            &plan,
            &scenario_copy,
            &run_id,
            &out,
            args,
            placement,
            quiet,
        )
    };
    let recorded = dir.files().trajectory();
    let (counters, failure) = match flown {
        Ok(flown) => flown,
        Err(e) => {
            // Nothing flew (the swarm could not be set up), or too little to
            // judge; what the processes recorded is still kept.
            if !args.metrics_only
                && recorded.exists()
                && let Err(e) = crate::recording::write(&out)
            {
                tracing::warn!("no {}: {e:#}", RunDir::RECORDING);
            }
            return Err(e);
        }
    };
    let outcome = Outcome::of(failure.as_ref(), signals::terminated());
    let rec = match Recording::read(&recorded) {
        Ok(rec) => rec,
        // A swarm that failed before its first tick recorded nothing.
        Err(e) => {
            return Err(failure
                .unwrap_or(e.into())
                .context("no trajectory was recorded"));
        }
    };
    let cut_short = scenario.duration_s < declared_duration_s;
    let mut m = metrics::compute(
        &scenario,
        &rec,
        clock,
        args.in_process,
        cut_short,
        &counters,
    );
    m.outcome = outcome.clone();
    m.run_id = (!args.in_process).then(|| run_id.clone());
    m.shm_leftovers = hygiene::files_of(Some(&run_id)).len();
    m.startup_s = counters.startup;
    (m.latency_us, m.cpu) = metrics::latency_from_dir(&out, scenario.n_agents(), m.wall_s);
    let json = serde_json::to_string_pretty(&m).expect("metrics serialise");
    rundir::write_atomic(&dir.files().metrics(), json.as_bytes(), sharing)?;
    if !args.metrics_only {
        let mcap = dir.files().recording();
        let recorded = crate::recording::write(&out)
            .with_context(|| format!("assemble {}", mcap.display()))?;
        tracing::info!("wrote {}", mcap.display());
        // The report is a view of what was kept; failing to draw it loses
        // nothing. Drawn from what was just written, not read back: the
        // round trip is exact (tested), and the file can be large.
        if let Err(e) = crate::report::write_from(&out, &recorded) {
            // A run that never ticked has nothing to draw: its error line
            // already says why; a warning would only repeat it.
            if m.ticks == 0 {
                tracing::info!("no report.html: {e:#}");
            } else {
                tracing::warn!("no report.html: {e:#}");
            }
        }
    }
    drop(dir);
    if !quiet {
        print_summary(&m, &out);
    }
    match outcome {
        // Whether it did its task is judged by the caller
        // (`Metrics::task_failures`, exit 4): `bench` flies swarms that are
        // measurements, not tasks.
        Outcome::Completed => Ok(m),
        Outcome::Interrupted(_) => bail!(
            "interrupted: the run was stopped early; {} holds what was recorded",
            out.display()
        ),
        Outcome::Failed(why) => bail!("{why}; {} holds what was recorded", out.display()),
    }
}

// Each argument is one thing the run was given; bundling them would only
// rename them.
#[allow(clippy::too_many_arguments)]
fn run_processes(
    s: &Scenario,
    plan: &ChaosPlan,
    scenario_path: &Path,
    run_id: &str,
    out: &Path,
    args: &RunArgs,
    placement: Option<protocol::hosts::Placement>,
    quiet: bool,
) -> Result<(Counters, Option<anyhow::Error>)> {
    let started_at = Instant::now();
    let begin_ns = formica_node::clock::monotonic_ns();
    // Before the first process: a run that cannot open its ports hangs.
    crate::fds::ensure(s.n_agents())?;
    let spec = RunSpec::new(run_id, s.n_agents())?;
    // The orchestrator's own node: it registers the run with iceoryx2 and
    // holds descriptors without close-on-exec — the reason children mark
    // every inherited descriptor close-on-exec before they exec.
    // The marker first: from the first file on, the run is known to be alive.
    let live = hygiene::LiveMarker::register(run_id)?;
    let node = spec.node("orchestrator")?;
    // iceoryx2 made the run's management segment writable by every user.
    hygiene::make_private(run_id);
    let exe = spawn::self_exe()?;
    let agent_exe = args.agent_exe.clone().unwrap_or_else(|| exe.clone());
    let scenario_arg = scenario_path.display().to_string();
    let common = |role: &str| -> Vec<String> {
        vec![
            role.to_string(),
            "--run".into(),
            run_id.to_string(),
            "--scenario".into(),
            scenario_arg.clone(),
        ]
    };

    let result = (|| -> Result<(Counters, Option<anyhow::Error>)> {
        let mut plant_args = common("plant");
        plant_args.extend([
            "--clock".into(),
            s.clock.name().into(),
            "--duration".into(),
            format!("{}", s.duration_s),
            "--out".into(),
            out.display().to_string(),
            "--startup-timeout".into(),
            format!("{}", args.startup_timeout),
        ]);
        if let Some(c) = &args.chaos {
            // The plant holds the ticks these faults are due on (lockstep).
            plant_args.extend(["--chaos".into(), c.clone()]);
        }
        // formica's own plant only (a user's plant is given the arguments
        // it is documented to take).
        if s.programs.plant.is_none() && args.placement.plant_shares_cpu(s.n_agents()) {
            plant_args.push("--share-cpu".into());
        }
        let mut agent_common = common("agent");
        agent_common.extend(["--out".into(), out.display().to_string()]);
        let chaos_arg = args.chaos.clone();
        let fixture = parse_fixture(args.agent_fixture.as_deref(), s.n_agents())?;
        // Users' own programs (agents, plant, detector), resolved against the scenario file as
        // given (its copy in the run directory has no programs beside it).
        let role_program = |field: &str, argv: &Option<Vec<String>>| {
            argv.as_ref()
                .map(|argv| {
                    crate::validate::UserProgram::resolve(&args.scenario, argv).map_err(|e| {
                        formica_node::exit::bad_input(format!(
                            "{}: {field}: {e}",
                            args.scenario.display()
                        ))
                    })
                })
                .transpose()
        };
        let agent_programs = s
            .agents
            .iter()
            .map(|a| role_program(&format!("agents[{}].program", a.id), &a.program))
            .collect::<Result<Vec<_>>>()?;
        let plant_program = role_program("programs.plant", &s.programs.plant)?;
        let sense_program = role_program("programs.sense", &s.programs.sense)?;
        let identity = identity_env(run_id, &spec, scenario_path, out, args.chaos.as_deref())?;
        // Agents on other hosts: this host's gateway first, listening for
        // the supervisor's requests before the first one is sent.
        let mut gateway = None;
        let mut installed = None;
        let hosts = match placement {
            None => None,
            Some(p) => {
                let link = crate::hosts::HostLink::open(&spec, &node, p)?;
                let hosts_file = args.hosts.as_ref().expect("placement came from --hosts");
                let mut gw_args = vec![
                    "gateway".to_string(),
                    "--home".into(),
                    "--run".into(),
                    run_id.to_string(),
                    "--scenario".into(),
                    scenario_arg.clone(),
                    "--out".into(),
                    out.display().to_string(),
                    "--hosts".into(),
                    std::path::absolute(hosts_file)?.display().to_string(),
                ];
                if let Some(c) = &args.chaos {
                    gw_args.extend(["--chaos".into(), c.clone()]);
                }
                let exec = spawn::Exec {
                    exe: crate::hosts::multihost_exe(&exe)?,
                    args: gw_args,
                    ..Default::default()
                };
                let g = spawn::spawn(Role::Plant, &exec, spawn::Placing::default())
                    .context("start this host's gateway (formica-multihost)")?;
                gateway = Some(g);
                link.await_gateway(gateway.as_mut().expect("just set"), Duration::from_secs(20))?;
                installed = Some(link.install());
                Some(link)
            }
        };
        let launch = Launch {
            exe: exe.clone(),
            agent_exe: agent_exe.clone(),
            plant_args,
            sense_args: (!s.obstacles.is_empty()).then(|| {
                let mut a = common("sense");
                a.extend(["--out".into(), out.display().to_string()]);
                a
            }),
            placement: args.placement,
            startup_timeout: Duration::from_secs_f64(args.startup_timeout),
            rt_priority: args.rt_priority,
            out: out.to_path_buf(),
            agent_args: Box::new(move |i| {
                let mut a = agent_common.clone();
                a.extend(["--id".into(), i.to_string()]);
                if let Some(c) = &chaos_arg {
                    a.extend(["--chaos".into(), c.clone()]);
                }
                if let Some((id, f)) = &fixture
                    && *id == i
                {
                    a.extend(["--fixture".into(), f.clone()]);
                }
                a
            }),
            agent_programs,
            plant_program,
            sense_program,
            agent_env: Box::new(move |i| {
                let mut env = identity.clone();
                env.push((identity::AGENT_ID, i.to_string()));
                env
            }),
            hosts,
        };
        let progress = crate::supervise::Progress::new(quiet);
        let mut swarm = Swarm::new(s, &spec, &node, launch, plan, progress)?;
        let spawn_ns = formica_node::clock::monotonic_ns();
        let started = swarm.start_all();
        let spawned_ns = formica_node::clock::monotonic_ns();
        let outcome = started.and_then(|()| swarm.run());
        // Hundreds of processes leaving at once take a while to unregister.
        let grace = Duration::from_secs(2) + Duration::from_millis(10) * s.n_agents() as u32;
        let killed = swarm.stop(grace);
        if !killed.is_empty() {
            tracing::warn!("stopped with SIGKILL after the grace period: {killed:?}");
        }
        let supervised = swarm.into_outcome();
        if let Some(g) = gateway.take() {
            // It ends the run on the other hosts and brings their agents'
            // latency files home before it goes.
            let mut g = [g];
            spawn::stop_all(&mut g, Duration::from_secs(8));
        }
        drop(installed);
        // A failed run is still measured: the plant's counters when it
        // wrote them, what the dead plants reported otherwise.
        let stats = match metrics::plant_stats(&RunDir::new(out))? {
            Some(stats) => Some(stats),
            None if outcome.is_ok() => bail!("the plant ended without writing plant.json"),
            None => None,
        };
        let dead = supervised.dead_plant_counters;
        // The plant's own ticking time; across a plant restart, the whole run.
        let ticking = stats.as_ref().map(|p| p.wall_s).filter(|_| {
            supervised.dead_plant_counters == [0; 4]
                && !supervised
                    .faults
                    .iter()
                    .any(|f| f.target == protocol::role::Role::Plant)
        });
        // The plant's start-up, unless a restarted plant wrote plant.json.
        let startup = ticking
            .and(stats.as_ref())
            .and_then(|p| metrics::Startup::of(begin_ns, spawn_ns, spawned_ns, &p.startup));
        let p = stats.unwrap_or_default();
        let counters = Counters {
            startup,
            wall_s: ticking.unwrap_or_else(|| started_at.elapsed().as_secs_f64()),
            deadline_misses: p.deadline_misses + dead[0],
            stale_setpoints: p.stale_setpoints + dead[1],
            rejected_samples: p.rejected_samples + dead[2],
            restarts: supervised.restarts,
            faults: supervised.faults,
        };
        Ok((counters, outcome.err()))
    })();

    // Whatever happened, leave nothing behind.
    node.try_cleanup_dead_nodes();
    drop(node);
    hygiene::cleanup_dead_nodes(&spec);
    hygiene::sweep(Some(run_id));
    drop(live);
    result
}

/// The run's identity as every agent process gets it (all but its own id,
/// `FORMICA_AGENT_ID`); paths absolute, since a user's program runs in its
/// scenario's directory.
fn identity_env(
    run_id: &str,
    spec: &RunSpec,
    scenario: &Path,
    out: &Path,
    chaos: Option<&str>,
) -> Result<Vec<(&'static str, String)>> {
    let abs = |p: &Path| {
        std::path::absolute(p)
            .map(|p| p.display().to_string())
            .with_context(|| format!("resolve {}", p.display()))
    };
    use iceoryx2::prelude::SemanticString;
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    let mut env = vec![
        (identity::RUN_ID, run_id.to_string()),
        (identity::SCENARIO, abs(scenario)?),
        (identity::RUN_DIR, abs(out)?),
        (
            identity::IPC_ROOT,
            text(spec.config().global.root_path().as_bytes()),
        ),
        (
            identity::IPC_PREFIX,
            text(spec.config().global.prefix.as_bytes()),
        ),
    ];
    if let Some(c) = chaos {
        env.push((identity::CHAOS, c.to_string()));
    }
    Ok(env)
}

fn parse_fixture(arg: Option<&str>, n: usize) -> Result<Option<(usize, String)>> {
    let Some(arg) = arg else { return Ok(None) };
    let (id, f) = arg
        .split_once(':')
        .ok_or_else(|| formica_node::exit::bad_input("--agent-fixture: give ID:FIXTURE"))?;
    let id: usize = id.parse().ok().filter(|i| *i < n).ok_or_else(|| {
        formica_node::exit::bad_input(format!("--agent-fixture: no agent {id:?}"))
    })?;
    f.parse::<formica_node::agent::Fixture>()
        .map_err(|e| formica_node::exit::bad_input(format!("--agent-fixture: {e}")))?;
    Ok(Some((id, f.to_string())))
}

/// `println!` that cannot panic: a closed stdout (`formica run … | head`)
/// loses the summary, never the run's record.
macro_rules! say {
    ($($t:tt)*) => {{
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

fn print_summary(m: &Metrics, out: &Path) {
    say!(
        "{}: {} ticks ({:.1} s simulated) in {:.2} s wall ({:.0}× real time), clock {}{}",
        m.scenario,
        m.ticks,
        m.sim_s,
        m.wall_s,
        m.realtime_factor,
        m.clock.name(),
        if m.in_process { ", in-process" } else { "" }
    );
    // A swarm's agents summarised beyond the first few.
    const LISTED: usize = 8;
    if m.agents.len() > LISTED {
        let worst = m
            .agents
            .iter()
            .filter_map(|a| a.formation_error_m.as_ref().map(|e| (a.id, e.max)))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((id, e)) = worst {
            say!(
                "  {} agents; worst formation error max {e:.4} m (agent {id}); first {LISTED}:",
                m.agents.len()
            );
        }
    }
    for a in m.agents.iter().take(LISTED) {
        if let Some(e) = &a.formation_error_m {
            say!(
                "  agent {} ({}, {}): formation error max {:.4} m, rms {:.4} m",
                a.id,
                a.kind.name(),
                a.role,
                e.max,
                e.rms
            );
        } else {
            say!("  agent {} ({}, {})", a.id, a.kind.name(), a.role);
        }
    }
    let fmt = |v: Option<f64>| v.map_or("not reached".to_string(), |t| format!("{t:.2} s"));
    if m.lap_time_s.is_some() || m.goal_time_s.is_none() {
        say!("  lap time: {}", fmt(m.lap_time_s));
    }
    if m.goal_time_s.is_some() {
        say!("  goal time: {}", fmt(m.goal_time_s));
    }
    say!(
        "  min separation {:.3} m, deadline misses {}, stale set points {}, rejected samples {}",
        m.min_separation_m.unwrap_or(f64::NAN),
        m.deadline_misses,
        m.stale_setpoints,
        m.rejected_samples
    );
    if !m.faults.is_empty() {
        let med = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            (v.get(v.len() / 2).copied(), v.last().copied())
        };
        let (dm, dx) = med(m.faults.iter().filter_map(|f| f.detection_ms).collect());
        let (rm, rx) = med(m.faults.iter().filter_map(|f| f.rejoin_ms).collect());
        let f = |v: Option<f64>| v.map_or("—".into(), |x| format!("{x:.1}"));
        say!(
            "  faults {}: restarts {}, unrecovered {}, detection median {} ms (max {}), rejoin median {} ms (max {}), shm leftovers {}",
            m.faults.len(),
            m.restarts,
            m.unrecovered,
            f(dm),
            f(dx),
            f(rm),
            f(rx),
            m.shm_leftovers
        );
    }
    if let Some(st) = &m.startup_s {
        say!(
            "  start-up {:.2} s to tick 0: setup {:.2} s, plant ports {:.2} s, barrier {:.2} s (spawning all processes {:.2} s alongside)",
            st.total,
            st.setup,
            st.plant_connect,
            st.barrier,
            st.spawn
        );
    }
    if let Some(l) = m.latency_us.get("loop") {
        let hop = m.latency_us.get("measurement");
        say!(
            "  latency: loop p50 {:.1} µs p99 {:.1} µs max {:.0} µs; measurement hop p50 {:.1} µs p99 {:.1} µs; CPU {:.1} % per agent",
            l.p50,
            l.p99,
            l.max,
            hop.map_or(f64::NAN, |h| h.p50),
            hop.map_or(f64::NAN, |h| h.p99),
            m.cpu.per_agent_pct
        );
    }
    if let Some(c) = m.min_clearance_m {
        say!(
            "  min clearance to obstacles {c:.3} m, contact ticks {}, overlap ticks {}",
            m.safety.contacts,
            m.safety.overlaps
        );
    } else if m.safety.overlaps > 0 {
        say!("  overlap ticks {}", m.safety.overlaps);
    }
    for w in &m.avoidances {
        let restored = w
            .restored_after_s
            .map_or("formation not restored within the run".to_string(), |r| {
                format!("restored {r:.2} s later")
            });
        say!(
            "  avoidance {:.2}–{:.2} s ({}): {restored}, slaves off their slots {:.2} s after it",
            w.start_s,
            w.end_s,
            w.modes
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(", "),
            w.off_slot_s
        );
    }
    let why = m.task_failures();
    if why.is_empty() {
        say!(
            "  task done: no contact, no overlap{}",
            if m.cut_short {
                ", route not judged (--duration cut the run short)"
            } else if m.route == metrics::RouteKind::Goal {
                ", goal reached"
            } else {
                ", laps done"
            }
        );
    } else {
        say!("  task failed: {}", why.join(", "));
    }
    say!("  trajectory sha256 {}", m.trajectory_sha256);
    say!("  run directory {}", out.display());
}
