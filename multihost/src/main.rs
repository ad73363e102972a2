//! `formica-multihost`: formica across hosts, over Zenoh. `formica gateway`
//! and `formica host` run this program (it is built on its own, so that
//! Zenoh's large dependency tree stays out of the `formica` binary).

mod batch;
mod bells;
mod control;
mod gateway;
mod host;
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
        /// Home: the run directory.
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
                    scenario,
                    agents,
                    connect: connect.expect("required with --away"),
                    flush,
                })
            }
        }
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
