//! `formica host`: the daemon on each other host of a swarm.
//!
//! It listens on one Zenoh endpoint (a router: the run's traffic to this
//! host goes through it), announces itself with a liveliness token, and
//! does what the home gateway asks for a run: set it up (a private run
//! directory with the scenario, and the run's gateway here), start and
//! signal agents, and end it. Every process it starts gets the same
//! hygiene the orchestrator gives its own (`formica::spawn`: no inherited
//! descriptors, SIGKILL when the daemon dies). It reports every start and
//! exit, and cleans the dead nodes of a run after a death, as the
//! orchestrator does at home. A run whose home gateway disappears is ended
//! here: nothing of it is left behind.

use std::collections::HashMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use formica::hygiene;
use formica::spawn::{self, Exec, Placing, Proc, Role};
use formica_node::services::RunSpec;
use formica_node::signals;
use zenoh::Wait;
use zenoh::sample::SampleKind;

use crate::control::{self, Control, Report};
use crate::zconf::{self, Mode, key};

#[derive(Debug, Clone)]
pub struct HostArgs {
    pub name: String,
    pub listen: String,
    /// The `formica` executable agents are started from.
    pub formica: PathBuf,
    /// The `formica-multihost` executable (this one) for the run's gateway.
    pub gateway_exe: PathBuf,
    pub flush_us: u64,
}

enum Msg {
    Control(Control),
    HomeGone(String),
}

struct RunHere {
    dir: PathBuf,
    scenario: PathBuf,
    spec: RunSpec,
    chaos: Option<String>,
    agents: Vec<usize>,
    gateway: Option<Proc>,
    procs: HashMap<usize, (u64, Proc)>,
    events: zenoh::pubsub::Publisher<'static>,
    _home: zenoh::pubsub::Subscriber<()>,
    /// Registered here (another host); `None` when the home orchestrator
    /// on this very machine keeps the run's marker, and its files.
    _marker: Option<hygiene::LiveMarker>,
    ended: bool,
}

pub fn run(a: HostArgs) -> Result<()> {
    protocol::hosts::check_name(&a.name).map_err(|e| anyhow::anyhow!("--name: {e}"))?;
    protocol::hosts::check_endpoint(&a.listen).map_err(|e| anyhow::anyhow!("--listen: {e}"))?;
    let z = zconf::open(Mode::Router, std::slice::from_ref(&a.listen), &[])?;
    let (tx, rx) = mpsc::channel::<Msg>();
    let t = tx.clone();
    let _control = z
        .declare_subscriber(key::control(&a.name))
        .callback(move |s| {
            let bytes = s.payload().to_bytes();
            if bytes.len() > control::MAX_CONTROL_BYTES {
                tracing::warn!(
                    "host: a control message of {} bytes was dropped",
                    bytes.len()
                );
                return;
            }
            match serde_json::from_slice::<Control>(&bytes) {
                Ok(c) => {
                    let _ = t.send(Msg::Control(c));
                }
                Err(e) => tracing::warn!("host: an unreadable control message: {e}"),
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let _alive = z
        .liveliness()
        .declare_token(key::alive(&a.name))
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    eprintln!("formica host {}: listening on {}", a.name, a.listen);
    let mut runs: HashMap<String, RunHere> = HashMap::new();
    let mut die = false;
    while !signals::terminated() && !die {
        match rx.recv_timeout(Duration::from_millis(2)) {
            Ok(Msg::Control(c)) => die = handle(&a, &z, &tx, &mut runs, c),
            Ok(Msg::HomeGone(run)) => {
                if let Some(r) = runs.get_mut(&run) {
                    tracing::info!("host: run {run}'s home is gone; ending it here");
                    end(r, false);
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        for r in runs.values_mut() {
            reap(&a, r);
        }
        runs.retain(|_, r| !r.ended);
    }
    for r in runs.values_mut() {
        end(r, !die);
    }
    let _ = z.close().wait();
    if die {
        // `kill host`: gone as a host that lost power is (its processes
        // went with it above).
        std::process::exit(137);
    }
    Ok(())
}

/// Carry out one control message; true for `Die`.
fn handle(
    a: &HostArgs,
    z: &zenoh::Session,
    tx: &mpsc::Sender<Msg>,
    runs: &mut HashMap<String, RunHere>,
    c: Control,
) -> bool {
    let id = c.run().to_string();
    if id.is_empty()
        || id.len() > 64
        || !id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
    {
        tracing::warn!("host: a control message for run {id:?}, which is not a run id");
        return false;
    }
    match c {
        Control::Run {
            run,
            scenario,
            agents,
            chaos,
        } => {
            if let Some(r) = runs.get(&run) {
                say(&r.events, &Report::Ready);
                return false;
            }
            match set_up(a, z, tx, &run, &scenario, agents, chaos) {
                Ok(r) => {
                    say(&r.events, &Report::Ready);
                    runs.insert(run, r);
                }
                Err(e) => {
                    tracing::error!("host: cannot take part in run {run}: {e:#}");
                    if let Ok(p) = z.declare_publisher(key::events(&run, &a.name)).wait() {
                        say(
                            &p,
                            &Report::Failed {
                                seq: 0,
                                agent: 0,
                                why: format!("{e:#}"),
                            },
                        );
                    }
                }
            }
        }
        Control::Start {
            run,
            seq,
            agent,
            resume,
        } => {
            let Some(r) = runs.get_mut(&run) else {
                return false;
            };
            if !r.agents.contains(&agent) {
                say(
                    &r.events,
                    &Report::Failed {
                        seq,
                        agent,
                        why: format!("agent {agent} is not placed on host {}", a.name),
                    },
                );
                return false;
            }
            // A start replaces whatever of that agent still runs here.
            if let Some((_, mut old)) = r.procs.remove(&agent) {
                old.signal(libc::SIGKILL);
                old.wait();
                hygiene::cleanup_dead_nodes(&r.spec);
            }
            let mut args = vec![
                "agent".to_string(),
                "--run".into(),
                run.clone(),
                "--scenario".into(),
                r.scenario.display().to_string(),
                "--out".into(),
                r.dir.display().to_string(),
                "--id".into(),
                agent.to_string(),
            ];
            if let Some(c) = &r.chaos {
                args.extend(["--chaos".into(), c.clone()]);
            }
            let _ = resume; // an agent resumes from its measurement either way
            let exec = Exec {
                exe: a.formica.clone(),
                args,
                ..Exec::default()
            };
            match spawn::spawn(Role::Agent(agent), &exec, Placing::default()) {
                Ok(p) => {
                    say(
                        &r.events,
                        &Report::Started {
                            seq,
                            agent,
                            pid: p.pid(),
                        },
                    );
                    r.procs.insert(agent, (seq, p));
                }
                Err(e) => say(
                    &r.events,
                    &Report::Failed {
                        seq,
                        agent,
                        why: format!("{e:#}"),
                    },
                ),
            }
        }
        Control::Signal { run, agent, signal } => {
            if let Some(r) = runs.get(&run)
                && let Some((_, p)) = r.procs.get(&agent)
                && matches!(
                    signal,
                    libc::SIGKILL | libc::SIGTERM | libc::SIGSTOP | libc::SIGCONT | libc::SIGINT
                )
            {
                p.signal(signal);
            }
        }
        Control::End { run } => {
            if let Some(r) = runs.get_mut(&run) {
                end(r, true);
            }
        }
        Control::Die { run } => {
            tracing::warn!("host {}: killed on purpose (run {run})", a.name);
            for r in runs.values_mut() {
                for (_, (_, p)) in r.procs.iter_mut() {
                    p.signal(libc::SIGKILL);
                }
                if let Some(g) = &r.gateway {
                    g.signal(libc::SIGKILL);
                }
            }
            return true;
        }
    }
    false
}

fn set_up(
    a: &HostArgs,
    z: &zenoh::Session,
    tx: &mpsc::Sender<Msg>,
    run: &str,
    scenario_text: &str,
    agents: Vec<usize>,
    chaos: Option<String>,
) -> Result<RunHere> {
    use std::os::unix::fs::DirBuilderExt;
    let root = formica_node::services::user_dir()?.join("hosts");
    let _ = std::fs::DirBuilder::new().mode(0o700).create(&root);
    let here = root.join(&a.name);
    let _ = std::fs::DirBuilder::new().mode(0o700).create(&here);
    let dir = here.join(run);
    std::fs::DirBuilder::new()
        .mode(0o700)
        .recursive(true)
        .create(dir.join("latency"))
        .with_context(|| format!("create {}", dir.display()))?;
    let scenario = dir.join("scenario.toml");
    std::fs::write(&scenario, scenario_text)
        .with_context(|| format!("write {}", scenario.display()))?;
    let s =
        protocol::scenario::Scenario::load_as_run(&scenario).map_err(|e| anyhow::anyhow!("{e}"))?;
    if let Some(&bad) = agents.iter().find(|&&i| i >= s.n_agents()) {
        anyhow::bail!(
            "agent {bad} is not in the scenario ({} agents)",
            s.n_agents()
        );
    }
    // On a host of its own the daemon keeps the run alive for formica's
    // sweeps; on the orchestrator's own machine the orchestrator does.
    let marker = match hygiene::live_pid(run) {
        Some(_) => None,
        None => Some(hygiene::LiveMarker::register(run)?),
    };
    let spec = RunSpec::new(run, s.n_agents())?;
    let events = z
        .declare_publisher(key::events(run, &a.name))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let t = tx.clone();
    let id = run.to_string();
    let home = z
        .liveliness()
        .declare_subscriber(key::home_alive(run))
        .callback(move |s| {
            if s.kind() == SampleKind::Delete {
                let _ = t.send(Msg::HomeGone(id.clone()));
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut r = RunHere {
        dir,
        scenario,
        spec,
        chaos,
        agents,
        gateway: None,
        procs: HashMap::new(),
        events,
        _home: home,
        _marker: marker,
        ended: false,
    };
    start_gateway(a, run, &mut r)?;
    Ok(r)
}

fn start_gateway(a: &HostArgs, run: &str, r: &mut RunHere) -> Result<()> {
    let ids: Vec<String> = r.agents.iter().map(usize::to_string).collect();
    let exec = Exec {
        exe: a.gateway_exe.clone(),
        args: vec![
            "gateway".into(),
            "--away".into(),
            "--run".into(),
            run.to_string(),
            "--host".into(),
            a.name.clone(),
            "--scenario".into(),
            r.scenario.display().to_string(),
            "--out".into(),
            r.dir.display().to_string(),
            "--agents".into(),
            ids.join(","),
            "--connect".into(),
            a.listen.clone(),
            "--flush-us".into(),
            a.flush_us.to_string(),
        ],
        ..Exec::default()
    };
    // Role: the gateway is none of a run's roles; it is named in messages
    // as the plant's stand-in on this host.
    r.gateway = Some(
        spawn::spawn(Role::Plant, &exec, Placing::default()).context("start the run's gateway")?,
    );
    Ok(())
}

/// Report and clean up what exited; restart a gateway that died.
fn reap(a: &HostArgs, r: &mut RunHere) {
    let mut died = false;
    let mut gone = Vec::new();
    for (&agent, (seq, p)) in r.procs.iter_mut() {
        if let Some(st) = p.poll() {
            say(
                &r.events,
                &Report::Exited {
                    seq: *seq,
                    agent,
                    status: st.into_raw(),
                },
            );
            gone.push(agent);
            died = true;
        }
    }
    for agent in gone {
        r.procs.remove(&agent);
    }
    if let Some(g) = r.gateway.as_mut()
        && g.poll().is_some()
    {
        tracing::warn!("host {}: the run's gateway exited; restarting it", a.name);
        died = true;
        r.gateway = None;
        let run = r.spec.run_id().to_string();
        if let Err(e) = start_gateway(a, &run, r) {
            tracing::error!("host {}: {e:#}", a.name);
        }
    }
    if died {
        hygiene::cleanup_dead_nodes(&r.spec);
    }
}

/// Stop the run's processes here (SIGTERM, then SIGKILL after a grace),
/// send their latency files home if `report`, and remove what is left.
fn end(r: &mut RunHere, report: bool) {
    let mut procs: Vec<Proc> = r.procs.drain().map(|(_, (_, p))| p).collect();
    let grace = Duration::from_secs(2) + Duration::from_millis(10) * procs.len() as u32;
    spawn::stop_all(&mut procs, grace);
    if let Some(g) = r.gateway.take() {
        let mut g = vec![g];
        spawn::stop_all(&mut g, Duration::from_secs(2));
    }
    if report {
        send_files(&r.events, &r.dir.join("latency"));
        say(&r.events, &Report::Ended);
    }
    hygiene::cleanup_dead_nodes(&r.spec);
    // What is left of the run here (its management segment) goes too,
    // unless this host shares its shared memory with the run's home (a
    // daemon on the orchestrator's own machine without a /dev/shm of its
    // own): then the home's nodes are still listed, and home sweeps.
    if hygiene::live_nodes(&r.spec) == 0 {
        hygiene::sweep(Some(r.spec.run_id()));
    }
    let _ = std::fs::remove_dir_all(&r.dir);
    r.ended = true;
}

fn send_files(events: &zenoh::pubsub::Publisher<'static>, dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let started = Instant::now();
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if !control::is_safe_file_name(&name) || !formica_node::latency::is_latency_file(&path) {
            continue;
        }
        match std::fs::read_to_string(&path) {
            Ok(text) if text.len() <= control::MAX_FILE_BYTES => {
                say(events, &Report::File { name, text });
            }
            _ => {}
        }
        if started.elapsed() > Duration::from_secs(5) {
            break;
        }
    }
}

fn say(p: &zenoh::pubsub::Publisher<'static>, r: &Report) {
    let text = serde_json::to_vec(r).expect("serialises");
    if let Err(e) = p.put(text).wait() {
        tracing::warn!("host: cannot report: {e}");
    }
}
