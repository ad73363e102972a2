//! The role subcommands `formica plant`, `formica sense` and `formica agent`,
//! started by `formica run` (never by hand), `formica sense probe` and
//! `formica clean`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Result;
use protocol::scenario::{Clock, Scenario};

use crate::exit;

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
    pub fixture: Option<agents::process::Fixture>,
    /// The run directory (latency histograms are written there).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

fn load(path: &std::path::Path) -> Result<Scenario> {
    Scenario::load(path).map_err(|e| exit::bad_input(e.to_string()))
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
    plant_sim::process::run(plant_sim::process::PlantConfig {
        run_id: a.run.clone(),
        scenario,
        clock: a.clock,
        ticks,
        out_dir: a.out.clone(),
        startup_timeout: Duration::try_from_secs_f64(a.startup_timeout)
            .map_err(|e| exit::bad_input(format!("--startup-timeout: {e}")))?,
        resume: a.resume,
        hold_ticks,
    })?;
    Ok(ExitCode::SUCCESS)
}

pub fn agent(a: &AgentArgs) -> Result<ExitCode> {
    let scenario = load(&a.scenario)?;
    agents::process::run(agents::process::AgentConfig {
        run_id: a.run.clone(),
        scenario,
        id: a.id,
        chaos: a.chaos.clone(),
        fixture: a.fixture,
        out_dir: a.out.clone(),
    })?;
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
            sensing::process::run(sensing::process::SenseConfig {
                run_id: run.clone(),
                scenario,
                out_dir: out.clone(),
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

pub fn clean() -> Result<ExitCode> {
    let dead = crate::hygiene::dead_runs(&crate::run::live_dir());
    let mut total = 0;
    for run in &dead {
        for f in crate::hygiene::sweep(Some(run)) {
            println!("removed {}", f.display());
            total += 1;
        }
        std::fs::remove_file(crate::run::live_dir().join(run)).ok();
    }
    println!(
        "formica clean: removed {total} files of {} dead runs",
        dead.len()
    );
    Ok(ExitCode::SUCCESS)
}

/// `formica chaos RUN SPEC`: hand a fault to a running swarm's orchestrator.
pub fn chaos(run: &str, spec: &str) -> Result<ExitCode> {
    // Check the words here; the orchestrator checks the agent ids.
    protocol::chaos::parse(spec, protocol::wire::MAX_AGENTS)
        .map_err(|e| exit::bad_input(e.to_string()))?;
    live_pid(run)?;
    let rs = protocol::services::RunSpec::new(run, vec![])
        .map_err(|e| exit::bad_input(format!("RUN: {e}")))?;
    let node = rs.node(&format!("chaos-{}", std::process::id()))?;
    let publisher = rs.chaos_requests(&node)?.publisher_builder().create()?;
    let header = protocol::wire::Header::new(
        0,
        1,
        protocol::wire::PUBLISHER_TOOL,
        protocol::clock::monotonic_ns(),
    );
    let req = protocol::wire::ChaosRequest::new(header, spec)
        .ok_or_else(|| exit::bad_input("SPEC: longer than 216 bytes; send it in parts"))?;
    publisher.send_copy(req)?;
    // A sample lives in its publisher's memory: stay until the orchestrator
    // (which polls every millisecond) has surely taken it.
    std::thread::sleep(std::time::Duration::from_millis(100));
    println!("sent to {run}: {spec}");
    Ok(ExitCode::SUCCESS)
}

/// The orchestrator pid of running swarm `run`, or a bad-input error.
pub fn live_pid(run: &str) -> Result<i32> {
    let pid = std::fs::read_to_string(crate::run::live_dir().join(run))
        .ok()
        .and_then(|s| s.trim().parse::<i32>().ok());
    // SAFETY: kill(pid, 0) only checks that the process exists.
    match pid {
        Some(p) if unsafe { libc::kill(p, 0) } == 0 => Ok(p),
        _ => Err(exit::bad_input(format!(
            "RUN: no running swarm {run:?} (see `formica ps`)"
        ))),
    }
}

/// `formica ps`: the swarms running on this machine.
pub fn ps() -> Result<ExitCode> {
    let live = crate::run::live_dir();
    let mut rows = Vec::new();
    for e in std::fs::read_dir(&live).into_iter().flatten().flatten() {
        let run = e.file_name().to_string_lossy().to_string();
        let Some(pid) = std::fs::read_to_string(e.path())
            .ok()
            .and_then(|s| s.trim().parse::<i32>().ok())
        else {
            continue;
        };
        // SAFETY: kill(pid, 0) only checks that the process exists.
        if unsafe { libc::kill(pid, 0) } != 0 {
            continue;
        }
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
