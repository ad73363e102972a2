//! `formica bench`: everything measured in one run on one machine, so the
//! figures can be compared with each other — the raw iceoryx2 floor and a
//! Unix-socket baseline ([`floor`]), formica's own hop and loop on the same
//! payload, realtime swarms of growing size, and lockstep speed against the
//! in-process run of the same scenarios.
//!
//! Speed goals live here and in the README, never in timed tests: the test
//! suite runs `--quick` and checks only that every figure is there.

pub mod floor;
pub mod safety;

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde::Serialize;

use crate::hygiene::LiveMarker;
use crate::metrics::Metrics;
use crate::run::{self, RunArgs};
use crate::spawn::Placement;

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Swarm sizes to run in realtime (default 8,32,128,256,512 at --rate,
    /// and 1024 at 20 Hz).
    #[arg(long, value_delimiter = ',')]
    pub agents: Option<Vec<usize>>,
    /// Tick rate of the swarms, Hz.
    #[arg(long, default_value_t = 100.0)]
    pub rate: f64,
    /// Seconds each realtime swarm runs.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Where processes run (see `formica run --placement`).
    #[arg(long, value_enum, default_value_t = Placement::Auto)]
    pub placement: Placement,
    /// SCHED_FIFO priority for the plant, where permitted.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub rt_priority: Option<i32>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// A tiny run of every part, for the test suite (figures are not
    /// meaningful).
    #[arg(long, hide = true)]
    pub quick: bool,
    /// Only this: fly N scenarios of the seeded generator in memory (the
    /// property test's kind) and print how many were clean and the
    /// distribution of minimum clearance and separation.
    #[arg(long, value_name = "N")]
    pub safety: Option<u64>,
    /// First seed of `--safety` (seeds run from it upwards).
    #[arg(long, default_value_t = 0, requires = "safety")]
    pub seed: u64,
    /// Swarm sizes of the start-up table (default 64,256,1024): each a
    /// realtime grid swarm flown for one second, timed to tick 0.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub startup_agents: Option<Vec<usize>>,
    /// Only the start-up table.
    #[arg(long)]
    pub startup_only: bool,
    /// Only the floor, formica's hop and the realtime swarms: no lockstep
    /// rows, no start-up table (what the peer benchmark's `bench.py` reads,
    /// in a fraction of the time).
    #[arg(long, conflicts_with = "startup_only")]
    pub swarms_only: bool,
    /// Only the cross-host hop of a run next to Zenoh's own ping-pong, on
    /// two network namespaces made for it (root; formica-multihost).
    #[arg(long, conflicts_with_all = ["startup_only", "swarms_only", "safety"])]
    pub across_hosts: bool,
}

#[derive(Debug, Serialize)]
struct Percentiles {
    p50: f64,
    p99: f64,
}

#[derive(Debug, Serialize)]
struct FormicaLatency {
    /// Plant → agent measurement, one way (µs).
    hop_us: Percentiles,
    /// Measurement published → its set point received by the plant (µs).
    loop_us: Percentiles,
    /// formica's loop p50 over the raw event round trip with the same
    /// placement (same core): what formica adds to a wake-up round trip.
    ratio_to_floor: f64,
    /// The hop p50 over half that round trip (a one-way wake-up).
    hop_ratio_to_floor: f64,
    agents: usize,
    placement: &'static str,
}

#[derive(Debug, Serialize)]
struct Loop {
    p50: f64,
    p99: f64,
    max: f64,
}

#[derive(Debug, Serialize)]
struct SwarmResult {
    agents: usize,
    rate_hz: f64,
    loop_us: Loop,
    /// Set points that missed their tick / (ticks × agents).
    miss_rate: f64,
    cpu_per_agent_pct: f64,
    plant_cpu_pct: f64,
    ticks: u64,
}

#[derive(Debug, Serialize)]
struct LockstepResult {
    scenario: String,
    ticks_per_s: f64,
    realtime_factor: f64,
    in_process_ticks_per_s: f64,
}

/// One row of the start-up table: a swarm of `agents` from `formica run`
/// until tick 0, in wall-clock seconds (see `metrics.json`'s `startup_s`).
#[derive(Debug, Serialize)]
struct StartupResult {
    agents: usize,
    startup_s: crate::metrics::Startup,
    /// `total` over the previous row's, and the agents' ratio beside it:
    /// linear cost has the two equal.
    growth: Option<f64>,
    agents_ratio: Option<f64>,
    /// The whole `formica run`, start to exit (one simulated second flown).
    run_wall_s: f64,
}

#[derive(Debug, Serialize)]
struct StartupReport {
    machine: String,
    startup: Vec<StartupResult>,
}

#[derive(Debug, Serialize)]
struct Report {
    machine: String,
    startup: Vec<StartupResult>,
    floor: floor::Floor,
    formica: FormicaLatency,
    uds_round_trip_us: f64,
    swarms: Vec<SwarmResult>,
    lockstep: Vec<LockstepResult>,
}

/// A swarm scenario: a wedge of `n` UGVs on a rectangle, realtime.
fn swarm_scenario(n: usize, rate_hz: f64, seconds: f64) -> String {
    let head = format!(
        "name = \"bench-{n}\"\ndescription = \"formica bench: {n} agents at {rate_hz} Hz\""
    );
    realtime_swarm(&head, n, "wedge", 1.0 / rate_hz, seconds)
}

/// A realtime swarm of `n` UGVs in `shape` on a rectangle: the one body
/// every bench scenario shares (`head` holds its name and description).
fn realtime_swarm(head: &str, n: usize, shape: &str, dt_s: f64, seconds: f64) -> String {
    format!(
        r#"{head}
dt_s = {dt_s}
duration_s = {seconds}
clock = "realtime"
settle_s = 0.5

[swarm]
count = {n}
shape = "{shape}"
spacing_m = 0.8
kind = "ugv"
start_m = [0.0, 0.0]
max_speed_mps = 0.3
radius_m = 0.16

[gains]
k_r = [-0.28, -0.28]
k_c = [-0.69, -0.69]

[yaw]
enabled = false

[path]
waypoints_m = [[0.0, 0.0], [20.0, 0.0], [20.0, 12.0], [0.0, 12.0]]
tolerance_m = 0.1
"#
    )
}

fn run_args(scenario: PathBuf, out: PathBuf, b: &BenchArgs) -> RunArgs {
    RunArgs {
        scenario,
        clock: None,
        duration: None,
        out: Some(out),
        in_process: false,
        force: false,
        share: false,
        agent_exe: None,
        chaos: None,
        placement: b.placement,
        rt_priority: b.rt_priority,
        agent_fixture: None,
        hosts: None,
        startup_timeout: 120.0,
        metrics_only: true,
    }
}

fn machine() -> String {
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let mem_gib = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .next()
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(0.0, |kb| kb / 1024.0 / 1024.0);
    format!("{cpus} CPUs ({model}), {mem_gib:.0} GiB")
}

fn swarm(n: usize, rate: f64, b: &BenchArgs, dir: &Path) -> Result<(SwarmResult, Metrics)> {
    let seconds = if b.quick { 0.5 } else { b.seconds };
    let path = dir.join(format!("swarm-{n}.toml"));
    std::fs::write(&path, swarm_scenario(n, rate, seconds))?;
    let mut args = run_args(path, dir.join(format!("swarm-{n}")), b);
    // Starting processes slows down with the swarm (iceoryx2 registers each
    // node and port): about a second per agent at 1024 on this machine.
    args.startup_timeout = 120.0 + 1.5 * n as f64;
    let m = run::run(&args, true).with_context(|| format!("bench: {n} agents at {rate} Hz"))?;
    let l = m.latency_us.get("loop").copied();
    let ticks = m.ticks.max(1);
    Ok((
        SwarmResult {
            agents: n,
            rate_hz: rate,
            loop_us: Loop {
                p50: l.map_or(f64::NAN, |l| l.p50),
                p99: l.map_or(f64::NAN, |l| l.p99),
                max: l.map_or(f64::NAN, |l| l.max),
            },
            miss_rate: m.deadline_misses as f64 / (ticks as f64 * n as f64),
            cpu_per_agent_pct: m.cpu.per_agent_pct,
            plant_cpu_pct: 100.0 * m.cpu.plant_s / m.wall_s.max(1e-9),
            ticks: m.ticks,
        },
        m,
    ))
}

/// A grid of `n` UGVs (⌈√n⌉ chains), realtime at 50 Hz for one second: how
/// long a swarm of that size takes to reach tick 0.
fn startup_scenario(n: usize) -> String {
    let head =
        format!("name = \"startup-{n}\"\ndescription = \"formica bench: start-up of {n} agents\"");
    realtime_swarm(&head, n, "grid", 0.02, 1.0)
}

fn startup_sizes(b: &BenchArgs) -> Vec<usize> {
    match (&b.startup_agents, b.quick) {
        (Some(list), _) => list.clone(),
        (None, true) => vec![4, 8],
        (None, false) => vec![64, 256, 1024],
    }
}

/// The start-up table: each size flown once, in order.
fn startup(b: &BenchArgs, dir: &Path, progress: &dyn Fn(&str)) -> Result<Vec<StartupResult>> {
    let mut rows: Vec<StartupResult> = Vec::new();
    for n in startup_sizes(b) {
        progress(&format!("start-up of {n} agents"));
        let path = dir.join(format!("startup-{n}.toml"));
        std::fs::write(&path, startup_scenario(n))?;
        let mut args = run_args(path, dir.join(format!("startup-{n}")), b);
        args.startup_timeout = 120.0 + 1.5 * n as f64;
        let t = std::time::Instant::now();
        let m = run::run(&args, true).with_context(|| format!("bench: start-up of {n} agents"))?;
        let run_wall_s = t.elapsed().as_secs_f64();
        let st = m.startup_s.with_context(|| {
            format!("bench: start-up of {n} agents: the run reported no start-up phases")
        })?;
        let prev = rows.last();
        rows.push(StartupResult {
            agents: n,
            startup_s: st,
            growth: prev.map(|p| st.total / p.startup_s.total.max(1e-9)),
            agents_ratio: prev.map(|p| n as f64 / p.agents as f64),
            run_wall_s,
        });
    }
    Ok(rows)
}

fn lockstep(scenario: &str, b: &BenchArgs, dir: &Path) -> Result<LockstepResult> {
    let name = Path::new(scenario)
        .file_stem()
        .map_or("scenario".into(), |s| s.to_string_lossy().to_string());
    let mut args = run_args(
        PathBuf::from(scenario),
        dir.join(format!("{name}-lockstep")),
        b,
    );
    args.clock = Some(protocol::scenario::Clock::Lockstep);
    if b.quick {
        args.duration = Some(1.0);
    }
    let m = run::run(&args, true).with_context(|| format!("bench: lockstep {scenario}"))?;
    args.in_process = true;
    args.out = Some(dir.join(format!("{name}-in-process")));
    let ip = run::run(&args, true).with_context(|| format!("bench: in-process {scenario}"))?;
    Ok(LockstepResult {
        scenario: name,
        ticks_per_s: m.ticks as f64 / m.wall_s.max(1e-9),
        realtime_factor: m.realtime_factor,
        in_process_ticks_per_s: ip.ticks as f64 / ip.wall_s.max(1e-9),
    })
}

pub fn run(b: &BenchArgs) -> Result<()> {
    if let Some(n) = b.safety {
        return safety::run(b.seed, n, b.json);
    }
    if b.across_hosts {
        let me = crate::spawn::self_exe()?;
        let mut c = std::process::Command::new(crate::hosts::multihost_exe(&me)?);
        c.args(["bench", "--seconds", &b.seconds.to_string(), "--formica"])
            .arg(&me);
        if b.json {
            c.arg("--json");
        }
        let st = c.status().context("run formica-multihost bench")?;
        anyhow::ensure!(st.success(), "the across-hosts bench failed ({st})");
        return Ok(());
    }
    // Its swarms run on the realtime clock, whose tick is at least 1 ms.
    let max_rate = 1.0 / protocol::limits::MIN_REALTIME_DT_S;
    if !(b.rate.is_finite() && b.rate > 0.0 && b.rate <= max_rate) {
        return Err(formica_node::exit::bad_input(format!(
            "--rate: give a rate in (0, {max_rate}] Hz (the realtime clock ticks at most every millisecond)"
        )));
    }
    if !(b.seconds.is_finite() && b.seconds > 0.0 && b.seconds <= protocol::limits::MAX_TIME_S) {
        return Err(formica_node::exit::bad_input(format!(
            "--seconds: must be positive and at most {} (one day)",
            protocol::limits::MAX_TIME_S
        )));
    }
    for (flag, list) in [
        ("--agents", &b.agents),
        ("--startup-agents", &b.startup_agents),
    ] {
        if let Some(a) = list
            && let Some(bad) = a
                .iter()
                .find(|n| **n == 0 || **n > protocol::wire::MAX_AGENTS)
        {
            return Err(formica_node::exit::bad_input(format!(
                "{flag}: {bad} is not a swarm size (1..={})",
                protocol::wire::MAX_AGENTS
            )));
        }
    }
    let dir = std::env::temp_dir().join(format!("formica-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    if b.startup_only {
        let progress = |what: &str| {
            if !b.json {
                eprintln!("formica bench: {what}");
            }
        };
        let rows = startup(b, &dir, &progress);
        let _ = std::fs::remove_dir_all(&dir);
        let report = StartupReport {
            machine: machine(),
            startup: rows?,
        };
        if b.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&report).expect("serialises")
            );
        } else {
            println!("machine: {}", report.machine);
            println!();
            print_startup(&report.startup);
        }
        return Ok(());
    }
    let result = measure(b, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let report = result?;
    if b.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("serialises")
        );
    } else {
        print_table(&report);
    }
    Ok(())
}

fn measure(b: &BenchArgs, dir: &Path) -> Result<Report> {
    let progress = |what: &str| {
        if !b.json {
            eprintln!("formica bench: {what}");
        }
    };
    progress("raw iceoryx2 floor and Unix-socket baseline");
    let prefix = formica_node::services::new_run_id();
    let floor = {
        let _live = LiveMarker::register(&prefix)?;
        floor::measure(if b.quick { 200 } else { 20_000 }, &prefix)?
    };

    progress("formica's own hop and loop (2 agents, same core, lockstep)");
    // Lockstep runs the loop back to back, as the floor's ping-pong does:
    // the comparison is of the same thing, a hot wake-up round trip. (At a
    // realtime 100 Hz every tick starts from an idle, parked vCPU — the
    // swarm rows below show that cost.)
    let same_core = BenchArgs {
        placement: Placement::SameCore,
        agents: None,
        startup_agents: None,
        ..*b
    };
    let path = dir.join("hop.toml");
    std::fs::write(
        &path,
        swarm_scenario(2, 100.0, if b.quick { 1.0 } else { 60.0 }),
    )?;
    let mut args = run_args(path, dir.join("hop"), &same_core);
    args.clock = Some(protocol::scenario::Clock::Lockstep);
    let m = run::run(&args, true).context("bench: formica hop")?;
    let hop = m.latency_us.get("measurement").copied();
    let lp = m.latency_us.get("loop").copied();
    let loop_p50 = lp.map_or(f64::NAN, |l| l.p50);
    let formica = FormicaLatency {
        hop_us: Percentiles {
            p50: hop.map_or(f64::NAN, |h| h.p50),
            p99: hop.map_or(f64::NAN, |h| h.p99),
        },
        loop_us: Percentiles {
            p50: loop_p50,
            p99: lp.map_or(f64::NAN, |l| l.p99),
        },
        ratio_to_floor: loop_p50 / floor.event_round_trip_same_core_us,
        hop_ratio_to_floor: hop.map_or(f64::NAN, |h| h.p50)
            / (floor.event_round_trip_same_core_us / 2.0),
        agents: 2,
        placement: "same-core",
    };

    let sizes: Vec<(usize, f64)> = match (&b.agents, b.quick) {
        (Some(list), _) => list.iter().map(|n| (*n, b.rate)).collect(),
        (None, true) => vec![(4, b.rate)],
        (None, false) => {
            let mut v: Vec<(usize, f64)> = [8, 32, 128, 256, 512]
                .iter()
                .map(|n| (*n, b.rate))
                .collect();
            v.push((1024, 20.0));
            v
        }
    };
    let mut swarms = Vec::new();
    for (n, rate) in sizes {
        progress(&format!("realtime swarm of {n} at {rate} Hz"));
        swarms.push(swarm(n, rate, b, dir)?.0);
    }

    let mut lock = Vec::new();
    let mut startup_rows = Vec::new();
    if !b.swarms_only {
        for sc in ["scenarios/paper-test1.toml", "scenarios/swarm-64.toml"] {
            progress(&format!("lockstep {sc}"));
            lock.push(lockstep(sc, b, dir)?);
        }
        startup_rows = startup(b, dir, &progress)?;
    }
    Ok(Report {
        machine: machine(),
        startup: startup_rows,
        uds_round_trip_us: floor.uds_round_trip_us,
        floor,
        formica,
        swarms,
        lockstep: lock,
    })
}

fn print_table(r: &Report) {
    println!("machine: {}", r.machine);
    println!();
    println!(
        "floor ({} B payload, median / p99, µs)",
        r.floor.payload_bytes
    );
    let f = &r.floor;
    println!(
        "  iceoryx2 pub/sub busy one way     {:>9.2} / {:>9.2}",
        f.pubsub_busy_one_way_us, f.p99.pubsub_busy_one_way_us
    );
    println!(
        "  event round trip, same core       {:>9.2} / {:>9.2}",
        f.event_round_trip_same_core_us, f.p99.event_round_trip_same_core_us
    );
    println!(
        "  event round trip, across cores    {:>9.2} / {:>9.2}",
        f.event_round_trip_cross_core_us, f.p99.event_round_trip_cross_core_us
    );
    println!(
        "  Unix socket round trip            {:>9.2} / {:>9.2}",
        f.uds_round_trip_us, f.p99.uds_round_trip_us
    );
    for n in &f.notes {
        println!("  note: {n}");
    }
    println!();
    let x = &r.formica;
    println!(
        "formica ({} agents, {}, lockstep): hop p50 {:.1} µs p99 {:.1} µs; loop p50 {:.1} µs p99 {:.1} µs",
        x.agents, x.placement, x.hop_us.p50, x.hop_us.p99, x.loop_us.p50, x.loop_us.p99
    );
    println!(
        "  loop / event round trip = {:.2}; hop / half the round trip = {:.2}",
        x.ratio_to_floor, x.hop_ratio_to_floor
    );
    println!();
    println!("realtime swarms");
    println!(
        "  agents   rate   loop p50   loop p99   loop max    miss rate   CPU/agent   plant CPU"
    );
    for s in &r.swarms {
        println!(
            "  {:>6} {:>4.0} Hz {:>7.0} µs {:>7.0} µs {:>7.0} µs {:>10.4} % {:>9.2} % {:>9.1} %",
            s.agents,
            s.rate_hz,
            s.loop_us.p50,
            s.loop_us.p99,
            s.loop_us.max,
            100.0 * s.miss_rate,
            s.cpu_per_agent_pct,
            s.plant_cpu_pct
        );
    }
    println!();
    print_startup(&r.startup);
    println!();
    println!("lockstep");
    println!("  scenario          ticks/s   × real time   in-process ticks/s");
    for l in &r.lockstep {
        println!(
            "  {:<16} {:>8.0} {:>12.1} {:>20.0}",
            l.scenario, l.ticks_per_s, l.realtime_factor, l.in_process_ticks_per_s
        );
    }
}

fn print_startup(rows: &[StartupResult]) {
    println!(
        "start-up to tick 0 (realtime grid swarms, wall-clock s; spawn runs alongside plant ports and barrier)"
    );
    println!(
        "  agents    total    setup    spawn  plant ports  barrier  growth (agents ×)   whole run"
    );
    for r in rows {
        let st = &r.startup_s;
        let growth = match (r.growth, r.agents_ratio) {
            (Some(g), Some(a)) => format!("{g:>6.2}× ({a:.0}×)"),
            _ => "—".to_string(),
        };
        println!(
            "  {:>6} {:>8.2} {:>8.2} {:>8.2} {:>12.2} {:>8.2} {:>18} {:>11.2}",
            r.agents,
            st.total,
            st.setup,
            st.spawn,
            st.plant_connect,
            st.barrier,
            growth,
            r.run_wall_s
        );
    }
}
