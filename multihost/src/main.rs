//! `formica-multihost`: formica across hosts, over Zenoh. `formica gateway`
//! and `formica host` run this program (it is built on its own, so that
//! Zenoh's large dependency tree stays out of the `formica` binary).

mod batch;
mod bells;
mod bench;
mod control;
mod gateway;
mod host;
mod resend;
mod zconf;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "formica-multihost",
    version,
    about = "formica across hosts (Zenoh)"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Bridge a run's services between this host and the others (started
    /// by `formica run` at home and by `formica host` elsewhere).
    Gateway {
        /// The home gateway (on the plant's host).
        #[arg(long, conflicts_with = "away")]
        home: bool,
        /// A gateway on another host.
        #[arg(long)]
        away: bool,
        #[arg(long)]
        run: String,
        /// The run copy of the scenario.
        #[arg(long)]
        scenario: PathBuf,
        /// The run directory (away: the daemon's copy of it).
        #[arg(long, required_if_eq("home", "true"))]
        out: Option<PathBuf>,
        /// Home: the placement (`formica run --hosts`).
        #[arg(long, required_if_eq("home", "true"))]
        hosts: Option<PathBuf>,
        /// Home: the chaos spec agents get.
        #[arg(long)]
        chaos: Option<String>,
        /// Away: this host's name.
        #[arg(long, required_if_eq("away", "true"))]
        host: Option<String>,
        /// Away: the agents flying here (`2,5,7-9`).
        #[arg(long, required_if_eq("away", "true"))]
        agents: Option<String>,
        /// Away: the daemon's endpoint.
        #[arg(long, required_if_eq("away", "true"))]
        connect: Option<String>,
        /// How long a partial batch waits for the rest of its tick, in µs.
        #[arg(long, default_value_t = gateway::DEFAULT_FLUSH_US)]
        flush_us: u64,
    },
    /// The cross-host hop of a realtime run next to Zenoh's own ping-pong,
    /// on two network namespaces made for it (`formica bench --across-hosts`).
    Bench {
        /// The scenario flown (agent 2 goes to the other host).
        #[arg(long, default_value = "scenarios/paper-test1.toml")]
        scenario: PathBuf,
        /// Seconds of realtime flight.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// The `formica` executable (default: beside this one).
        #[arg(long)]
        formica: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// (bench) Zenoh ping-pong: ping an echo, print one-way p50/p99 (µs).
    #[command(hide = true)]
    Ping {
        #[arg(long)]
        connect: String,
        #[arg(long, default_value_t = 5000)]
        count: usize,
        /// About one gateway batch of one agent's measurement.
        #[arg(long, default_value_t = 1000)]
        bytes: usize,
    },
    /// (bench) Zenoh echo for `ping`.
    #[command(hide = true)]
    PingEcho {
        #[arg(long)]
        listen: String,
    },
    /// The daemon of one host: starts the agents placed on it.
    Host {
        /// This host's name (as `--hosts` files call it).
        #[arg(long)]
        name: String,
        /// The one endpoint to listen on, `tcp/ADDRESS:PORT`.
        #[arg(long)]
        listen: String,
        /// The `formica` executable (default: beside this one).
        #[arg(long)]
        formica: Option<PathBuf>,
        #[arg(long, default_value_t = gateway::DEFAULT_FLUSH_US)]
        flush_us: u64,
    },
}

fn main() -> ExitCode {
    formica::spawn::child_hygiene();
    formica_node::services::quiet_iceoryx2();
    formica_node::signals::install();
    init_log();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() {
                ExitCode::from(formica_node::exit::BAD_INPUT)
            } else {
                ExitCode::SUCCESS
            };
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_log() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("FORMICA_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,zenoh=error"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let me = std::env::current_exe()?;
    match cli.cmd {
        Cmd::Gateway {
            home,
            away: _,
            run,
            scenario,
            out,
            hosts,
            chaos,
            host,
            agents,
            connect,
            flush_us,
        } => {
            let flush = Duration::from_micros(flush_us.clamp(1, 1_000_000));
            if home {
                let hosts = hosts.expect("required with --home");
                let n = protocol::scenario::Scenario::load_as_run(&scenario)
                    .map_err(|e| anyhow::anyhow!("{e}"))?
                    .n_agents();
                let text = std::fs::read_to_string(&hosts)
                    .map_err(|e| anyhow::anyhow!("--hosts {}: {e}", hosts.display()))?;
                let placement =
                    protocol::hosts::Placement::parse(&text, &hosts.display().to_string(), n)
                        .map_err(|e| anyhow::anyhow!("{e}"))?;
                gateway::run_home(gateway::Home {
                    run,
                    out: out.expect("required with --home"),
                    scenario,
                    placement,
                    chaos,
                    flush,
                })
            } else {
                let host = host.expect("required with --away");
                protocol::hosts::check_name(&host).map_err(|e| anyhow::anyhow!("--host: {e}"))?;
                let n = protocol::scenario::Scenario::load_as_run(&scenario)
                    .map_err(|e| anyhow::anyhow!("{e}"))?
                    .n_agents();
                let agents = protocol::hosts::parse_ids(&agents.expect("required with --away"), n)
                    .map_err(|e| anyhow::anyhow!("--agents: {e}"))?;
                gateway::run_away(gateway::Away {
                    run,
                    host,
                    out: out.unwrap_or_else(|| {
                        scenario.parent().map(PathBuf::from).unwrap_or_default()
                    }),
                    scenario,
                    agents,
                    connect: connect.expect("required with --away"),
                    flush,
                })
            }
        }
        Cmd::Bench {
            scenario,
            seconds,
            formica,
            json,
        } => {
            anyhow::ensure!(
                seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0,
                "--seconds: give 0 < seconds <= 3600"
            );
            let formica = formica.unwrap_or_else(|| bench::formica_beside(&me));
            let r = bench::run(&formica, &scenario, seconds)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "across hosts (two network namespaces, veth; agent 2 of {} on the other host, realtime {seconds} s):",
                    scenario.display()
                );
                println!(
                    "  zenoh ping-pong ({} B), one way   p50 {:>8.1} µs  p99 {:>8.1} µs",
                    r.zenoh_ping_bytes, r.zenoh_ping_us.p50, r.zenoh_ping_us.p99
                );
                println!(
                    "  formica gateway hop, one way     p50 {:>8.1} µs  p99 {:>8.1} µs",
                    r.gateway_hop_us.p50, r.gateway_hop_us.p99
                );
                println!(
                    "  the run's loop                   p50 {:>8.1} µs  p99 {:>8.1} µs",
                    r.loop_us.p50, r.loop_us.p99
                );
            }
            Ok(())
        }
        Cmd::Ping {
            connect,
            count,
            bytes,
        } => bench::ping(
            &connect,
            count.clamp(10, 1_000_000),
            bytes.clamp(1, 1 << 20),
        ),
        Cmd::PingEcho { listen } => bench::echo(&listen),
        Cmd::Host {
            name,
            listen,
            formica,
            flush_us,
        } => {
            let formica = formica.unwrap_or_else(|| me.with_file_name("formica"));
            anyhow::ensure!(
                formica.is_file(),
                "--formica: {} does not exist (build it: cargo build --release -p formica)",
                formica.display()
            );
            host::run(host::HostArgs {
                name,
                listen,
                formica,
                gateway_exe: me,
                flush_us,
            })
        }
    }
}
