//! `formica`: the orchestrator and, by subcommand, every process role.
//!
//! `formica run` spawns `formica plant`, `formica sense` (when the scenario
//! has obstacles) and one `formica agent --id I` per robot from this same
//! executable; each role's logic lives in its own crate's library
//! (`formica_node::plant`, `formica_node::sense`, `formica_node::agent`), this
//! binary only parses arguments and dispatches.

use formica::{bench, check, exit, generate, hygiene, layout, report, roles, run, spawn, top};

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "formica",
    version,
    about = "Zero-copy multiprocess runtime for NI consensus formation control"
)]
struct Cli {
    #[command(flatten)]
    loud: Loudness,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, clap::Args)]
struct Loudness {
    /// Print less (errors only).
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    /// Log more: -v info (restarts, faults, files), -vv debug, -vvv trace.
    /// `RUST_LOG` (tracing's filter syntax) overrides both.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
}

/// The command line of the processes `formica run` starts one per robot:
/// the same `plant` and `agent` subcommands as [`Cli`]'s, parsed without
/// building every other subcommand's parser (that was ~0.2 ms of CPU in
/// each agent's start-up, measured with the process CPU clock).
#[derive(Debug, Parser)]
#[command(name = "formica")]
struct RoleCli {
    #[command(flatten)]
    loud: Loudness,
    #[command(subcommand)]
    command: RoleCommand,
}

#[derive(Debug, Subcommand)]
enum RoleCommand {
    Plant(roles::PlantArgs),
    Agent(roles::AgentArgs),
}

impl Cli {
    fn parse_args() -> Self {
        let first = std::env::args_os().nth(1);
        if !first.is_some_and(|a| a == "agent" || a == "plant") {
            return Self::parse();
        }
        let r = RoleCli::parse();
        Self {
            loud: r.loud,
            command: match r.command {
                RoleCommand::Plant(a) => Command::Plant(a),
                RoleCommand::Agent(a) => Command::Agent(a),
            },
        }
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Fly a scenario: spawn the plant and one process per agent.
    Run(run::RunArgs),
    /// Certify plants, gains or a whole scenario (NI analysis, real closed-loop poles).
    Check(check::CheckArgs),
    /// Remove every leftover iceoryx2 file of formica runs that are no longer
    /// alive, and the half-written `*.<pid>.part` files killed runs left in
    /// their run directories.
    Clean {
        /// Run directories to look in (default: each one under ./runs/).
        dirs: Vec<std::path::PathBuf>,
    },
    /// List the swarms running on this machine (run id, pid, uptime, processes).
    Ps,
    /// Watch a running swarm's agents live: mode, formation error, loop time, restarts.
    Top(top::TopArgs),
    /// Measure: the iceoryx2 floor, formica's hop and loop, swarms, lockstep speed.
    Bench(bench::BenchArgs),
    /// Inject a fault into a running swarm, e.g. `formica chaos r1a2b3c4d "kill agent 2"`.
    Chaos {
        /// The run id (`formica ps`, or the run directory's metrics.json).
        run: String,
        /// Faults in the `--chaos` language; without `at`, now.
        spec: String,
    },
    /// Rebuild DIR/report.html from the run's recording (DIR/run.mcap) alone.
    Report { dir: std::path::PathBuf },
    /// The depth-camera detector; `formica sense probe CASE.json` runs it on one robot.
    Sense(roles::SenseArgs),
    /// Print scenario SEED of the safety property test's generator (TOML), to fly with `formica run`.
    Generate { seed: u64 },
    /// Print the scenario key reference (Markdown), as the README carries it.
    Keys,
    /// Print the wire contract as JSON: every wire type's iceoryx2 type name,
    /// size, alignment and field offsets, and the constants (what a program
    /// in another language must match; the Python package is tested against it).
    Layout,
    /// Run this host's part of swarms across hosts: `formica host --name b
    /// --listen tcp/10.0.0.2:7447` (README *Across hosts*; runs
    /// formica-multihost, built on its own).
    #[command(disable_help_flag = true)]
    Host {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// (role) Bridge a run's services to other hosts (formica-multihost).
    #[command(hide = true, disable_help_flag = true)]
    Gateway {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// (role) The plant process: every robot's dynamics.
    #[command(hide = true)]
    Plant(roles::PlantArgs),
    /// (role) One agent's controller process.
    #[command(hide = true)]
    Agent(roles::AgentArgs),
}

/// `formica host` / `formica gateway`: become formica-multihost (Zenoh
/// stays out of this binary).
fn multihost(cmd: &str, args: &[String]) -> anyhow::Result<ExitCode> {
    use std::os::unix::process::CommandExt;
    let exe = formica::hosts::multihost_exe(&spawn::self_exe()?)?;
    let e = std::process::Command::new(&exe).arg(cmd).args(args).exec();
    Err(anyhow::anyhow!("cannot run {}: {e}", exe.display()))
}

fn main() -> ExitCode {
    formica_node::services::quiet_iceoryx2();
    // Stop signals end a run cleanly; SIGPIPE is ignored (see signals).
    formica_node::signals::install();
    let cli = Cli::parse_args();
    let role = matches!(
        cli.command,
        Command::Plant(_)
            | Command::Agent(_)
            | Command::Sense(roles::SenseArgs { command: None, .. })
    );
    if role {
        // Before anything opens a file: what `formica run` leaves to the
        // children it starts with posix_spawn (see spawn).
        spawn::child_hygiene();
    }
    if matches!(
        cli.command,
        Command::Check(_)
            | Command::Keys
            | Command::Layout
            | Command::Sense(roles::SenseArgs {
                command: Some(_),
                ..
            })
    ) {
        // Pure computations: nothing polls the termination flag, so Ctrl-C
        // must end them at once.
        formica_node::signals::restore_default();
    }
    let verbosity = if cli.loud.quiet {
        -1
    } else {
        cli.loud.verbose.min(3) as i8
    };
    let filter = formica_node::log::init(verbosity);
    // SAFETY: still single-threaded here; the processes this one spawns
    // inherit the filter, so `-v` reaches the whole swarm.
    unsafe { std::env::set_var("RUST_LOG", filter) };
    if !role && !matches!(cli.command, Command::Run(_) | Command::Bench(_)) {
        // A listing cut short (`formica ps | head`) ends quietly instead of
        // panicking in println!; a swarm ignores SIGPIPE, its writes may fail.
        // SAFETY: restoring the default disposition of SIGPIPE has no preconditions.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    if !role && !matches!(cli.command, Command::Clean { .. }) {
        // What a SIGKILLed orchestrator left goes before anything else.
        hygiene::clean_dead_runs();
    }
    let result = match &cli.command {
        Command::Run(args) => run::run(args, cli.loud.quiet).and_then(|m| {
            // The run flew to its end; did it do its task?
            let why = m.task_failures();
            if why.is_empty() {
                Ok(ExitCode::SUCCESS)
            } else {
                Err(exit::task_failed(format!(
                    "task failed: {}",
                    why.join(", ")
                )))
            }
        }),
        Command::Check(args) => return check::run(args),
        Command::Clean { dirs } => roles::clean(dirs),
        Command::Ps => roles::ps(),
        Command::Top(args) => top::run(args),
        Command::Bench(args) => bench::run(args).map(|()| ExitCode::SUCCESS),
        Command::Chaos { run, spec } => roles::chaos(run, spec),
        Command::Report { dir } => report::run(dir),
        Command::Sense(cmd) => roles::sense(cmd),
        Command::Generate { seed } => generate::generate(*seed)
            .map(|g| {
                print!("{}", g.text);
                ExitCode::SUCCESS
            })
            .map_err(anyhow::Error::msg),
        Command::Keys => {
            use std::io::Write;
            std::io::stdout()
                .write_all(protocol::keys::markdown().as_bytes())
                .map(|()| ExitCode::SUCCESS)
                .map_err(|e| anyhow::anyhow!("keys: cannot write to stdout: {e}"))
        }
        Command::Layout => {
            use std::io::Write;
            layout::json().and_then(|text| {
                writeln!(std::io::stdout(), "{text}")
                    .map(|()| ExitCode::SUCCESS)
                    .map_err(|e| anyhow::anyhow!("layout: cannot write to stdout: {e}"))
            })
        }
        Command::Plant(args) => roles::plant(args),
        Command::Agent(args) => roles::agent(args),
        Command::Host { args } => multihost("host", args),
        Command::Gateway { args } => multihost("gateway", args),
    };
    match result {
        Ok(code) => code,
        // The orchestrator tells a full disk from a crash by this code.
        Err(e) if role && exit::is_no_space(&e) => {
            exit::report(&e);
            ExitCode::from(exit::NO_SPACE)
        }
        Err(e) => exit::report(&e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn both_command_lines_are_well_formed() {
        Cli::command().debug_assert();
        RoleCli::command().debug_assert();
    }

    /// `formica agent …` with `--id id`.
    fn agent_argv(id: &str) -> [&str; 9] {
        [
            "formica",
            "agent",
            "--run",
            "r1",
            "--scenario",
            "s.toml",
            "-v",
            "--id",
            id,
        ]
    }

    #[test]
    fn a_role_parses_the_same_on_its_own_command_line() {
        let argv = agent_argv("3");
        let whole = Cli::try_parse_from(argv).expect("the whole CLI");
        let role = RoleCli::try_parse_from(argv).expect("the role CLI");
        let (Command::Agent(a), RoleCommand::Agent(b)) = (whole.command, role.command) else {
            panic!("not parsed as an agent");
        };
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
        assert_eq!(whole.loud.verbose, 1);
        assert_eq!(role.loud.verbose, 1);
        // Bad input is refused by both, naming the argument.
        let bad = agent_argv("x");
        for e in [
            Cli::try_parse_from(bad).map(|_| ()).expect_err("whole"),
            RoleCli::try_parse_from(bad).map(|_| ()).expect_err("role"),
        ] {
            assert!(e.to_string().contains("--id"), "{e}");
        }
    }
}
