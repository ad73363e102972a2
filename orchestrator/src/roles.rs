//! The role subcommands `formica plant`, `formica sense` and `formica agent`,
//! started by `formica run` (never by hand), `formica sense probe` and
//! `formica clean`.

use formica_node::run_dir::RunDir;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use protocol::scenario::{Clock, Scenario};

use formica_node::exit;

#[derive(Debug, clap::Args)]
pub struct PlantArgs {
    #[arg(long)]
    pub run: String,
    #[arg(long)]
    pub scenario: PathBuf,
    #[arg(long)]
    pub clock: Clock,
    #[arg(long)]
    pub duration: f64,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 60.0)]
    pub startup_timeout: f64,
    /// A restart: resume from the state the orchestrator republishes.
    #[arg(long)]
    pub resume: bool,
    /// Faults on purpose (`formica run --chaos`): in lockstep the plant
    /// holds the ticks process faults are due on until they are carried out.
    #[arg(long)]
    pub chaos: Option<String>,
    /// The agents run on the plant's CPU: hand it to each as it is woken.
    #[arg(long)]
    pub share_cpu: bool,
}

#[derive(Debug, clap::Args)]
pub struct AgentArgs {
    #[arg(long)]
    pub run: String,
    #[arg(long)]
    pub scenario: PathBuf,
    #[arg(long)]
    pub id: usize,
    /// Faults on purpose (`formica run --chaos`); the agent applies the
    /// sensor faults on itself.
    #[arg(long)]
    pub chaos: Option<String>,
    /// A misbehaviour on purpose (supervision tests).
    #[arg(long, hide = true)]
    pub fixture: Option<formica_node::agent::Fixture>,
    /// The run directory (latency histograms are written there).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The scenario a role flies: the run directory's copy, which `formica
/// run` checked whole before it started anyone (see
/// [`Scenario::load_as_run`]).
fn load(path: &std::path::Path) -> Result<Scenario> {
    Scenario::load_as_run(path).map_err(|e| exit::bad_input(e.to_string()))
}

pub fn plant(a: &PlantArgs) -> Result<ExitCode> {
    let mut scenario = load(&a.scenario)?;
    scenario.duration_s = a.duration;
    let ticks = scenario.ticks();
    let mut plan = scenario.chaos.clone();
    if let Some(spec) = &a.chaos {
        plan.extend(
            protocol::chaos::parse(spec, scenario.n_agents())
                .map_err(|e| exit::bad_input(format!("--chaos: {e}")))?,
        );
    }
    let hold_ticks = plan.hold_ticks(scenario.n_agents(), scenario.duration_s, scenario.dt_s);
    formica_node::plant::run(formica_node::plant::PlantConfig {
        run_id: a.run.clone(),
        scenario,
        clock: a.clock,
        ticks,
        out_dir: RunDir::new(&a.out),
        startup_timeout: Duration::try_from_secs_f64(a.startup_timeout)
            .map_err(|e| exit::bad_input(format!("--startup-timeout: {e}")))?,
        resume: a.resume,
        hold_ticks,
        share_cpu: a.share_cpu,
    })?;
    Ok(ExitCode::SUCCESS)
}

pub fn agent(a: &AgentArgs) -> Result<ExitCode> {
    let scenario = load(&a.scenario)?;
    if a.id >= scenario.n_agents() {
        return Err(exit::bad_input(format!(
            "--id {}: no such agent (the scenario has {})",
            a.id,
            scenario.n_agents()
        )));
    }
    let law = agents::NiController::from_scenario(&scenario, a.id);
    let cfg = formica_node::agent::AgentConfig {
        run_id: a.run.clone(),
        scenario,
        id: a.id,
        chaos: a.chaos.clone(),
        fixture: a.fixture,
        out_dir: a.out.as_ref().map(RunDir::new),
    };
    formica_node::agent::run(cfg, law)?;
    Ok(ExitCode::SUCCESS)
}

/// `formica sense`: the detector process (started by `formica run`), or
/// `formica sense probe CASE.json`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SenseArgs {
    #[command(subcommand)]
    pub command: Option<SenseCommand>,
    /// (role) The run to join.
    #[arg(long)]
    pub run: Option<String>,
    /// (role) The scenario as run.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// (role) The run directory (`obstacles.bin` goes there).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, clap::Subcommand)]
pub enum SenseCommand {
    /// Run the detector on one robot described in a JSON case; print JSON (world frame).
    Probe {
        /// The case: robot, fov, obstacles, robot_diameter_m (SI units, radians).
        case: PathBuf,
    },
}

pub fn sense(a: &SenseArgs) -> Result<ExitCode> {
    match &a.command {
        None => {
            let (Some(run), Some(path), Some(out)) = (&a.run, &a.scenario, &a.out) else {
                return Err(exit::bad_input(
                    "formica sense: --run, --scenario and --out are given by `formica run`; to try the detector on one robot use `formica sense probe CASE.json`",
                ));
            };
            let scenario = load(path)?;
            formica_node::sense::run(formica_node::sense::SenseConfig {
                run_id: run.clone(),
                scenario,
                out_dir: RunDir::new(out),
            })?;
            Ok(ExitCode::SUCCESS)
        }
        Some(SenseCommand::Probe { case }) => {
            // Bounded like a scenario file (`/dev/zero` never ends).
            let mut text = String::new();
            let max = protocol::limits::MAX_SCENARIO_BYTES;
            std::fs::File::open(case)
                .and_then(|f| {
                    std::io::Read::read_to_string(&mut std::io::Read::take(f, max + 1), &mut text)
                })
                .map_err(|e| {
                    exit::bad_input(format!("{}: cannot read the case: {e}", case.display()))
                })?;
            if text.len() as u64 > max {
                return Err(exit::bad_input(format!(
                    "{}: larger than {} MiB",
                    case.display(),
                    max >> 20
                )));
            }
            let out = sensing::probe::probe(&text)
                .map_err(|e| exit::bad_input(format!("{}: {e}", case.display())))?;
            println!("{out}");
            Ok(ExitCode::SUCCESS)
        }
    }
}

pub fn clean(dirs: &[PathBuf]) -> Result<ExitCode> {
    let live = crate::hygiene::live_dir()?;
    let dead = crate::hygiene::dead_runs();
    let mut total = 0;
    for run in &dead {
        for f in crate::hygiene::sweep(Some(run)) {
            println!("removed {}", f.display());
            total += 1;
        }
        std::fs::remove_file(live.join(run)).ok();
    }
    for d in crate::hygiene::remove_empty_node_dirs() {
        println!("removed {}", d.display());
    }
    println!(
        "formica clean: removed {total} files of {} dead runs",
        dead.len()
    );
    let dirs = if dirs.is_empty() {
        std::fs::read_dir("runs")
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect()
    } else {
        dirs.to_vec()
    };
    for dir in &dirs {
        for f in crate::rundir::remove_stale_parts(dir) {
            println!("removed {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `formica chaos RUN SPEC`: hand a fault to a running swarm's orchestrator.
pub fn chaos(run: &str, spec: &str) -> Result<ExitCode> {
    // Check the words here; the orchestrator checks the agent ids.
    protocol::chaos::parse(spec, protocol::wire::MAX_AGENTS)
        .map_err(|e| exit::bad_input(e.to_string()))?;
    live_pid(run)?;
    let rs = formica_node::services::RunSpec::new(run, 0)
        .map_err(|e| exit::bad_input(format!("RUN: {e}")))?;
    let node = rs.node(&format!("chaos-{}", std::process::id()))?;
    let busy = |e: &dyn std::fmt::Debug| {
        let raw = format!("{e:?}");
        let what = formica_node::services::hint(&raw)
            .unwrap_or("cannot reach the orchestrator; retry in a moment");
        anyhow::anyhow!("chaos: {run}: {what} (iceoryx2: {raw})")
    };
    // Subscribed before asking, so the answer cannot come too early.
    let replies = rs
        .chaos_replies(&node)
        .map_err(|e| busy(&e))?
        .subscriber_builder()
        .create()
        .map_err(|e| busy(&e))?;
    let publisher = rs
        .chaos_requests(&node)
        .map_err(|e| busy(&e))?
        .publisher_builder()
        .create()
        .map_err(|e| busy(&e))?;
    // This client's id: the orchestrator's answer carries it back.
    let id = u64::from(std::process::id());
    let header = protocol::wire::Header::new(
        0,
        id,
        protocol::wire::PUBLISHER_TOOL,
        formica_node::clock::monotonic_ns(),
    );
    let req = protocol::wire::ChaosRequest::new(header, spec)
        .ok_or_else(|| exit::bad_input("SPEC: longer than 216 bytes; send it in parts"))?;
    publisher.send_copy(req).map_err(|e| busy(&e))?;
    // The orchestrator polls every millisecond; a sample lives in its
    // publisher's memory, so this client stays until it is answered.
    let t = std::time::Instant::now();
    while t.elapsed() < CHAOS_ANSWER_WAIT {
        while let Ok(Some(s)) = replies.receive() {
            let r = s.payload();
            if r.answers != id {
                continue;
            }
            if r.accepted == 0 {
                return Err(exit::bad_input(format!(
                    "chaos: {run} refused {spec:?}: {}",
                    r.text()
                )));
            }
            println!("sent to {run}: {spec} ({})", r.text());
            return Ok(ExitCode::SUCCESS);
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    Err(anyhow::anyhow!(
        "chaos: {run} did not answer within {} s (its orchestrator may be stuck or ending); `formica ps` shows whether it runs",
        CHAOS_ANSWER_WAIT.as_secs()
    ))
}

/// How long `formica chaos` waits for the orchestrator's answer.
const CHAOS_ANSWER_WAIT: std::time::Duration = std::time::Duration::from_secs(5);

/// The orchestrator pid of running swarm `run`, or a bad-input error.
/// Alive means its orchestrator holds the lock on its live marker (not that
/// some process has its pid: pids are reused, and another PID namespace
/// sees other ones).
pub fn live_pid(run: &str) -> Result<i32> {
    crate::hygiene::live_pid(run)
        .ok_or_else(|| exit::bad_input(format!("RUN: no running swarm {run:?} (see `formica ps`)")))
}

/// `formica ps`: the swarms running on this machine.
pub fn ps() -> Result<ExitCode> {
    let mut rows = Vec::new();
    for (run, pid) in crate::hygiene::live_runs() {
        let cmdline: Vec<String> = std::fs::read(format!("/proc/{pid}/cmdline"))
            .map(|b| {
                b.split(|c| *c == 0)
                    .map(|s| String::from_utf8_lossy(s).to_string())
                    .collect()
            })
            .unwrap_or_default();
        // The orchestrator's own command: `formica run SCENARIO …` or `formica bench …`.
        let what = match cmdline.iter().position(|a| a == "run") {
            Some(i) => cmdline[i + 1..]
                .iter()
                .find(|a| !a.starts_with('-'))
                .cloned()
                .unwrap_or_default(),
            None => cmdline.get(1).cloned().unwrap_or_default(),
        };
        let needle = format!("--run\0{run}\0");
        let processes = std::fs::read_dir("/proc")
            .into_iter()
            .flatten()
            .flatten()
            .filter(|p| {
                std::fs::read(p.path().join("cmdline"))
                    .map(|c| c.windows(needle.len()).any(|w| w == needle.as_bytes()))
                    .unwrap_or(false)
            })
            .count();
        rows.push((run, pid, uptime_s(pid), processes, what));
    }
    rows.sort_by(|a, b| a.0.cmp(&b.0));
    println!(
        "{:<12} {:>8} {:>9} {:>10}  SCENARIO",
        "RUN", "PID", "UPTIME", "PROCESSES"
    );
    for (run, pid, up, n, what) in rows {
        let up = up.map_or("?".into(), |s| format!("{:.0} s", s));
        println!("{run:<12} {pid:>8} {up:>9} {n:>10}  {what}");
    }
    Ok(ExitCode::SUCCESS)
}

/// Seconds since process `pid` started (from /proc).
fn uptime_s(pid: i32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) start at ')'.
    let rest = &stat[stat.rfind(')')? + 2..];
    let start_ticks: f64 = rest.split_whitespace().nth(19)?.parse().ok()?;
    let boot_s: f64 = std::fs::read_to_string("/proc/uptime")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(boot_s - start_ticks / hz)
}
