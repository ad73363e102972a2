//! `formica top RUN`: each agent of a running swarm, live — mode, formation
//! error, loop time, restarts — from the orchestrator's `swarm/status`
//! service (the plant's live view completed with who is alive). Refreshes
//! twice a second until the run ends or Ctrl-C; `--once` prints one table.

use std::io::IsTerminal;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Result;
use formica_node::services::RunSpec;
use formica_node::signals;
use protocol::wire::{LiveStatus, Mode};

use formica_node::exit;

#[derive(Debug, Clone, clap::Args)]
pub struct TopArgs {
    /// The run id (`formica ps`, or the run directory's `run_id`).
    pub run: String,
    /// Print one table and exit.
    #[arg(long)]
    pub once: bool,
    /// Rows at most: with more agents, the ones farthest from their place.
    #[arg(long, default_value_t = 30, value_parser = clap::value_parser!(u32).range(1..))]
    pub rows: u32,
}

/// How long to wait for the first status (an orchestrator publishes five a second).
const FIRST_WAIT: Duration = Duration::from_secs(3);

pub fn run(a: &TopArgs) -> Result<ExitCode> {
    let pid = crate::roles::live_pid(&a.run)?;
    let rs = RunSpec::new(&a.run, 0).map_err(|e| exit::bad_input(format!("RUN: {e}")))?;
    // A viewer killed earlier still holds a subscriber slot of the status
    // service until its dead node is cleaned up.
    crate::hygiene::cleanup_dead_nodes(&rs);
    let node = rs.node(&format!("top-{}", std::process::id()))?;
    let sub = rs
        .swarm_status(&node)?
        .subscriber_builder()
        .create()
        .map_err(|e| {
            anyhow::anyhow!(
                "run {}: cannot watch it ({e:?}): at most {} viewers at once",
                a.run,
                formica_node::services::SWARM_STATUS_VIEWERS
            )
        })?;
    let tty = std::io::stdout().is_terminal();
    let asked = Instant::now();
    let mut shown = false;
    loop {
        let mut newest = None;
        while let Some(sample) = sub.receive()? {
            newest = Some(*sample.payload());
        }
        if let Some(l) = newest {
            if tty && !a.once {
                // Home and clear: redraw in place.
                print!("\x1b[H\x1b[2J");
            }
            print!("{}", table(&a.run, &l, a.rows as usize));
            shown = true;
            if a.once {
                return Ok(ExitCode::SUCCESS);
            }
        } else if !shown && asked.elapsed() > FIRST_WAIT {
            anyhow::bail!(
                "run {}: no status within {} s (is it still starting?)",
                a.run,
                FIRST_WAIT.as_secs()
            );
        }
        // SAFETY: kill(pid, 0) only checks that the process exists.
        if unsafe { libc::kill(pid, 0) } != 0 {
            println!("run {} ended", a.run);
            return Ok(ExitCode::SUCCESS);
        }
        if signals::terminated() {
            return Ok(ExitCode::SUCCESS);
        }
        std::thread::sleep(Duration::from_millis(if shown { 500 } else { 50 }));
    }
}

fn opt(v: f32, unit: &str, digits: usize) -> String {
    if v.is_finite() {
        format!("{v:.digits$} {unit}")
    } else {
        "—".to_string()
    }
}

/// The table `formica top` prints (pure, for the tests).
pub fn table(run: &str, l: &LiveStatus, rows: usize) -> String {
    let clock = if l.clock == 0 { "lockstep" } else { "realtime" };
    let mut out = format!(
        "run {run}  {clock}  t {:.1} s (tick {}/{})  wall {:.1} s  agents {}/{} alive  restarts {}  loop p50 {} p99 {}  deadline misses {}\n",
        l.sim_time_s,
        l.header.tick,
        l.ticks_total,
        l.wall_s,
        l.alive,
        l.len,
        l.restarts,
        opt(l.loop_p50_us as f32, "µs", 0),
        opt(l.loop_p99_us as f32, "µs", 0),
        l.deadline_misses,
    );
    out.push_str(&format!(
        "{:>6}  {:<5}  {:<16}  {:>15}  {:>12}  {:>8}\n",
        "AGENT", "ALIVE", "MODE", "FORMATION ERR", "LOOP (MAX)", "RESTARTS"
    ));
    let agents = l.agents();
    let mut order: Vec<usize> = (0..agents.len()).collect();
    if agents.len() > rows {
        // The ones farthest from their place first; masters (no error) last.
        order.sort_by(|&a, &b| {
            let e = |i: usize| {
                let e = agents[i].formation_error_m;
                if e.is_finite() { e } else { f32::NEG_INFINITY }
            };
            e(b).total_cmp(&e(a)).then(a.cmp(&b))
        });
        order.truncate(rows);
    }
    for i in &order {
        let a = &agents[*i];
        let mode = Mode::try_from(u32::from(a.mode)).map_or("?", Mode::name);
        out.push_str(&format!(
            "{:>6}  {:<5}  {:<16}  {:>15}  {:>12}  {:>8}\n",
            i,
            if a.alive != 0 { "yes" } else { "NO" },
            mode,
            opt(a.formation_error_m, "m", 3),
            opt(a.loop_us, "µs", 0),
            a.restarts,
        ));
    }
    if agents.len() > order.len() {
        out.push_str(&format!(
            "… {} more agents (--rows N shows more)\n",
            agents.len() - order.len()
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::wire::AgentLive;

    fn live(n: usize) -> LiveStatus {
        let mut l = LiveStatus {
            len: n as u32,
            clock: 1,
            ticks_total: 1000,
            sim_time_s: 1.5,
            loop_p50_us: 100.0,
            loop_p99_us: 250.0,
            alive: n as u32 - 1,
            restarts: 2,
            ..LiveStatus::default()
        };
        l.header.tick = 150;
        for i in 0..n {
            l.agents[i] = AgentLive {
                formation_error_m: if i == 0 { f32::NAN } else { 0.01 * i as f32 },
                loop_us: 120.0,
                restarts: u16::from(i == 2),
                mode: 0,
                alive: u8::from(i != 2),
            };
        }
        l
    }

    #[test]
    fn a_small_swarm_shows_every_agent_in_order() {
        let t = table("r1", &live(3), 30);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 2 + 3, "{t}");
        assert!(lines[0].contains("agents 2/3 alive") && lines[0].contains("p99 250 µs"));
        assert!(lines[2].trim_start().starts_with("0 ") && lines[2].contains('—'));
        assert!(
            lines[4].contains("NO") && lines[4].contains("0.020 m"),
            "{t}"
        );
    }

    #[test]
    fn a_large_swarm_shows_the_worst_first_and_says_how_many_are_left_out() {
        let t = table("r1", &live(100), 5);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 2 + 5 + 1, "{t}");
        assert!(lines[2].trim_start().starts_with("99 "), "{t}");
        assert!(lines[7].contains("95 more agents"), "{t}");
    }
}
