//! Starting and stopping the processes of a run.
//!
//! Every child is started from `current_exe()` (or the `--agent-exe`
//! override, or a user's `agents[].program`) with a role subcommand, and
//! whatever it is:
//! - it inherits no descriptor ≥ 3 (iceoryx2 opens its own without
//!   close-on-exec, and a child holding the orchestrator's shared-memory
//!   descriptors would keep them alive after the orchestrator is gone);
//! - it gets SIGKILL when the orchestrator dies (`PR_SET_PDEATHSIG`), so a
//!   SIGKILLed orchestrator leaves no agent behind;
//! - it gets its own process group, so a Ctrl-C at the terminal reaches only
//!   the orchestrator, which then stops the run in order.
//!
//! This executable's own roles are started with `posix_spawn` (a vfork:
//! nothing of the orchestrator is copied, whatever its size) and do the
//! hygiene themselves, first thing in `main` ([`child_hygiene`]): the
//! orchestrator marks its descriptors close-on-exec right before each spawn,
//! and the child closes any ≥ 3 that got through, asks for `PR_SET_PDEATHSIG`
//! and checks that its parent is still the orchestrator that started it
//! ([`PARENT_PID`]). A fork with a `pre_exec` hook, as before, cost ~11 ms
//! per child at swarm sizes (copying the page tables of a large process,
//! then copy-on-write faults in it), one child after the other. Other
//! programs (a user's agent, `--agent-exe`), which cannot run that code,
//! are still forked with the hook, which does the same between fork and exec.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};

pub use protocol::role::Role;

/// A running child, killed on drop if still alive: a child of this
/// process, or an agent another host's daemon started for this run
/// (`crate::hosts`).
#[derive(Debug)]
pub struct Proc {
    pub role: Role,
    pub exited: Option<ExitStatus>,
    how: How,
}

#[derive(Debug)]
enum How {
    Local(Child),
    Remote(crate::hosts::Remote),
}

impl Proc {
    pub fn remote(role: Role, r: crate::hosts::Remote) -> Self {
        Self {
            role,
            exited: None,
            how: How::Remote(r),
        }
    }

    /// Its pid (on its own host; 0 while a remote start is on its way).
    pub fn pid(&self) -> i32 {
        match &self.how {
            How::Local(c) => c.id() as i32,
            How::Remote(r) => r.pid().unwrap_or(0),
        }
    }

    pub fn is_remote(&self) -> bool {
        matches!(self.how, How::Remote(_))
    }

    /// Reap without blocking; `Some` once it has exited.
    pub fn poll(&mut self) -> Option<ExitStatus> {
        if self.exited.is_none() {
            self.exited = match &mut self.how {
                How::Local(c) => c.try_wait().ok().flatten(),
                How::Remote(r) => r.exit_status(),
            };
        }
        self.exited
    }

    /// Signal it, and every process of its process group: a child leads a
    /// group of its own (see [`spawn`]), so a user's program that started
    /// helpers — a shell wrapper that runs the real agent as its child, a
    /// launcher — is stopped or killed with them, not left running after
    /// the run. Only while it is unreaped: after that its pid, and so the
    /// group's id, may belong to another process.
    pub fn signal(&self, sig: i32) {
        if self.exited.is_none() {
            match &self.how {
                // SAFETY: kill of a process group this process made (its
                // leader is our unreaped child); at worst ESRCH.
                How::Local(c) => unsafe {
                    libc::kill(-(c.id() as i32), sig);
                },
                How::Remote(r) => r.signal(sig),
            }
        }
    }

    /// Wait for a local child to end (a remote one is taken for ended: its
    /// host reaps it).
    pub fn wait(&mut self) {
        if self.exited.is_none() {
            self.exited = Some(match &mut self.how {
                How::Local(c) => match c.wait() {
                    Ok(st) => st,
                    Err(_) => ExitStatus::from_raw(libc::SIGKILL),
                },
                How::Remote(_) => ExitStatus::from_raw(libc::SIGKILL),
            });
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.poll().is_none() {
            self.signal(libc::SIGKILL);
            self.wait();
        }
    }
}

/// Whether some child of this process has exited and waits to be reaped,
/// without reaping it (`waitid` with `WNOWAIT`): one system call, so a
/// supervisor polling every millisecond need not call `waitpid` on each of
/// N children (at 1024 agents that was a core's worth of system calls
/// while the swarm was starting). True when it cannot tell.
pub fn a_child_exited() -> bool {
    // SAFETY: a zeroed siginfo_t is valid; waitid only writes into it and
    // with WNOWAIT leaves the child waitable.
    unsafe {
        let mut info: libc::siginfo_t = std::mem::zeroed();
        let r = libc::waitid(
            libc::P_ALL,
            0,
            &mut info,
            libc::WEXITED | libc::WNOHANG | libc::WNOWAIT,
        );
        r != 0 || info.si_pid() != 0
    }
}

/// Describe an exit status in words.
pub fn describe(st: ExitStatus) -> String {
    match (st.code(), st.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(s)) => format!("was killed by signal {s} ({})", signal_name(s)),
        _ => "ended".to_string(),
    }
}

fn signal_name(s: i32) -> &'static str {
    match s {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGINT => "SIGINT",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGSTOP => "SIGSTOP",
        _ => "signal",
    }
}

/// Where children run and at what priority.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Placement {
    /// Every process on CPU 0: a wake-up stays on one core (~8 µs here,
    /// against ~80 µs across cores), but one core does all the work (the
    /// plant yields it to each agent it wakes).
    SameCore,
    /// The plant and detector on CPU 0, agents round-robin over the others
    /// and CPU 0: all cores work, every wake-up crosses cores.
    Spread,
    /// Same core up to 8 agents, else the kernel's own placement.
    #[default]
    Auto,
}

/// How one child is started: CPU and real-time priority.
#[derive(Debug, Clone, Copy, Default)]
pub struct Placing {
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority (1–99), if any.
    pub rt_priority: Option<i32>,
}

impl Placement {
    /// Where child `index` (plant 0, sense 1, agents from 2) of a run with
    /// `agents` agents goes.
    pub fn cpu_of(self, role: Role, agents: usize) -> Option<usize> {
        match self {
            Placement::SameCore => Some(0),
            Placement::Auto if agents <= 8 => Some(0),
            Placement::Auto => None,
            Placement::Spread => match role {
                Role::Plant | Role::Sense => Some(0),
                // Asked only here: it reads the affinity mask and cgroup
                // files, once per child otherwise.
                Role::Agent(i) => Some((i + 1) % online_cpus().max(1)),
            },
        }
    }

    /// Whether every agent of an `agents`-agent run is pinned to the
    /// plant's CPU (then the plant hands it to each agent it wakes).
    pub fn plant_shares_cpu(self, agents: usize) -> bool {
        let plant = self.cpu_of(Role::Plant, agents);
        plant.is_some() && (0..agents).all(|i| self.cpu_of(Role::Agent(i), agents) == plant)
    }
}

fn online_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// How a child is started: the executable, its arguments, extra
/// environment variables (the run's identity, see
/// `formica_node::identity`) and, for a user's program, its directory.
#[derive(Debug, Clone, Default)]
pub struct Exec {
    pub exe: PathBuf,
    pub args: Vec<String>,
    pub env: Vec<(&'static str, String)>,
    pub cwd: Option<PathBuf>,
}

/// Set by the orchestrator for a child started from this executable: the
/// orchestrator's pid, which [`child_hygiene`] compares with its parent.
pub const PARENT_PID: &str = "FORMICA_PARENT_PID";

/// Whether `exe` is this executable, which applies [`child_hygiene`] itself.
fn is_self(exe: &std::path::Path) -> bool {
    static SELF: std::sync::OnceLock<Option<PathBuf>> = std::sync::OnceLock::new();
    let me = SELF.get_or_init(|| std::env::current_exe().ok());
    me.as_deref() == Some(exe)
}

/// Start `exe args...` as a child of this process.
pub fn spawn(role: Role, exec: &Exec, placing: Placing) -> Result<Proc> {
    let parent = std::process::id() as i32;
    let exe = &exec.exe;
    let mut cmd = Command::new(exe);
    cmd.args(&exec.args);
    if !exec.env.is_empty() {
        // The run's identity, exactly: nothing of an enclosing run's (a
        // FORMICA_CHAOS this run does not have) leaks through.
        for k in formica_node::identity::ALL {
            cmd.env_remove(k);
        }
        cmd.envs(exec.env.iter().map(|(k, v)| (k, v)));
    }
    if let Some(dir) = &exec.cwd {
        cmd.current_dir(dir);
    }
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .process_group(0);
    let own = is_self(exe);
    if own {
        // No hook: std starts it with posix_spawn. The descriptors this
        // process has now are not inherited; the child closes whatever
        // another thread opened meanwhile, and asks for PDEATHSIG itself.
        mark_fds_cloexec();
        cmd.env(PARENT_PID, parent.to_string());
    } else {
        cmd.env_remove(PARENT_PID);
        // SAFETY: only async-signal-safe calls (syscall, fcntl, prctl,
        // getppid, _exit) between fork and exec; no allocation.
        unsafe {
            cmd.pre_exec(move || {
                mark_fds_cloexec();
                libc::prctl(
                    libc::PR_SET_PDEATHSIG,
                    libc::SIGKILL as libc::c_ulong,
                    0,
                    0,
                    0,
                );
                if libc::getppid() != parent {
                    // The orchestrator died between fork and prctl.
                    libc::_exit(1);
                }
                Ok(())
            });
        }
    }
    let child = cmd.spawn().with_context(|| {
        format!(
            "cannot start {role}: {} could not be executed",
            exe.display()
        )
    })?;
    // Placed from here (the child has just exec'd; it has done nothing of
    // its run yet).
    place(child.id() as i32, placing);
    tracing::debug!(
        "spawned {role}: pid {} (cpu {:?}, rt {:?}, {})",
        child.id(),
        placing.cpu,
        placing.rt_priority,
        if own { "posix_spawn" } else { "fork" }
    );
    Ok(Proc {
        role,
        exited: None,
        how: How::Local(child),
    })
}

/// Threads [`spawn_many`] starts children from.
const SPAWNERS: usize = 8;

type Job = Box<dyn FnOnce() + Send>;

/// The spawner threads: started once, they live as long as this process.
/// They must: a child's `PR_SET_PDEATHSIG` fires when the *thread* that
/// started it ends, not only when the process does.
fn spawners() -> &'static std::sync::Mutex<std::sync::mpsc::Sender<Job>> {
    static POOL: std::sync::OnceLock<std::sync::Mutex<std::sync::mpsc::Sender<Job>>> =
        std::sync::OnceLock::new();
    POOL.get_or_init(|| {
        let (tx, rx) = std::sync::mpsc::channel::<Job>();
        let rx = std::sync::Arc::new(std::sync::Mutex::new(rx));
        for k in 0..SPAWNERS {
            let rx = rx.clone();
            let started = std::thread::Builder::new()
                .name(format!("spawner-{k}"))
                .spawn(move || {
                    loop {
                        // The lock is held only while taking a job.
                        let job = rx
                            .lock()
                            .map_err(|_| ())
                            .and_then(|r| r.recv().map_err(|_| ()));
                        match job {
                            Ok(job) => job(),
                            Err(()) => return,
                        }
                    }
                });
            if started.is_err() {
                // Fewer spawners (or none: spawn_many then starts them
                // from this thread).
                break;
            }
        }
        std::sync::Mutex::new(tx)
    })
}

/// Start many children at once, from [`SPAWNERS`] threads: each spawn
/// waits until its child has exec'd, which on a busy machine is mostly
/// waiting to be scheduled (one after the other, ~11–17 ms per child at
/// 1024 agents here, the whole start-up's critical path). Results in the
/// order given.
pub fn spawn_many(jobs: Vec<(Role, Exec, Placing)>) -> Vec<Result<Proc>> {
    let n = jobs.len();
    let (rtx, rrx) = std::sync::mpsc::channel::<(usize, Result<Proc>)>();
    {
        let pool = spawners().lock().ok();
        for (k, (role, exec, placing)) in jobs.into_iter().enumerate() {
            let rtx = rtx.clone();
            let job: Job = Box::new(move || {
                let _ = rtx.send((k, spawn(role, &exec, placing)));
            });
            // Without spawner threads, from this one.
            match &pool {
                Some(p) => {
                    if let Err(std::sync::mpsc::SendError(job)) = p.send(job) {
                        job();
                    }
                }
                None => job(),
            }
        }
    }
    drop(rtx);
    let mut out: Vec<Option<Result<Proc>>> = (0..n).map(|_| None).collect();
    for (k, r) in rrx {
        out[k] = Some(r);
    }
    out.into_iter()
        .map(|r| r.unwrap_or_else(|| Err(anyhow::anyhow!("a spawner thread was lost"))))
        .collect()
}

/// Pin process `pid` to a CPU and give it a real-time priority, as asked.
fn place(pid: i32, placing: Placing) {
    if let Some(cpu) = placing.cpu {
        // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET and
        // sched_setaffinity only touch it and that process.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(pid, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
    if let Some(prio) = placing.rt_priority {
        // Where not permitted this fails and the child runs as usual;
        // `formica bench` reports what it got.
        let param = libc::sched_param {
            sched_priority: prio,
        };
        // SAFETY: sched_setscheduler reads the struct given.
        unsafe { libc::sched_setscheduler(pid, libc::SCHED_FIFO, &param) };
    }
}

/// The hygiene of a child started from this executable by [`spawn`], first
/// thing in its `main` (before anything opens a file): close every
/// descriptor ≥ 3, die with the orchestrator (`PR_SET_PDEATHSIG`), and end
/// at once if it is already gone (its parent is no longer the pid in
/// [`PARENT_PID`]). Nothing when this process was not started that way.
pub fn child_hygiene() {
    let Some(parent) = std::env::var(PARENT_PID)
        .ok()
        .and_then(|v| v.parse::<i32>().ok())
    else {
        return;
    };
    // SAFETY: close_range only closes descriptors, none of which this
    // process has opened yet; prctl and getppid have no preconditions.
    unsafe {
        if libc::syscall(libc::SYS_close_range, 3u32, u32::MAX, 0u32) != 0 {
            // Kernels before 5.11: a bounded range.
            for fd in 3..4096 {
                libc::close(fd);
            }
        }
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        );
        if libc::getppid() != parent {
            // The orchestrator died before the prctl.
            libc::_exit(1);
        }
        // SAFETY: still single-threaded; nothing this process starts needs it.
        std::env::remove_var(PARENT_PID);
    }
}

/// Mark every descriptor ≥ 3 of this process close-on-exec (the exec-error
/// pipe of `Command` is already close-on-exec, so error reporting keeps
/// working). One system call; called in a forked child, or in the
/// orchestrator itself before a `posix_spawn` (it never execs itself).
fn mark_fds_cloexec() {
    const CLOSE_RANGE_CLOEXEC: libc::c_uint = 1 << 2;
    // SAFETY: close_range only changes descriptor flags.
    let r = unsafe { libc::syscall(libc::SYS_close_range, 3u32, u32::MAX, CLOSE_RANGE_CLOEXEC) };
    if r != 0 {
        // Kernels before 5.11: walk a bounded range.
        for fd in 3..4096 {
            // SAFETY: fcntl on a possibly closed fd returns EBADF, harmless.
            unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
        }
    }
}

/// SIGTERM every live process, wait up to `grace`, then SIGKILL the rest.
/// Returns the roles that had to be killed.
pub fn stop_all(procs: &mut [Proc], grace: Duration) -> Vec<Role> {
    for p in procs.iter_mut() {
        if p.poll().is_none() {
            p.signal(libc::SIGCONT); // a stopped process cannot handle SIGTERM
            p.signal(libc::SIGTERM);
        }
    }
    let start = Instant::now();
    while start.elapsed() < grace && procs.iter_mut().any(|p| p.poll().is_none()) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut killed = Vec::new();
    for p in procs.iter_mut() {
        if p.poll().is_none() {
            p.signal(libc::SIGKILL);
            p.wait();
            killed.push(p.role);
        }
    }
    killed
}

/// The executable children are started from.
pub fn self_exe() -> Result<PathBuf> {
    std::env::current_exe().context("cannot find the formica executable (current_exe)")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plant_shares_its_cpu_only_when_every_agent_is_pinned_to_it() {
        assert!(Placement::SameCore.plant_shares_cpu(64));
        assert!(Placement::Auto.plant_shares_cpu(8));
        // Left to the kernel: nobody is pinned, nothing is shared.
        assert!(!Placement::Auto.plant_shares_cpu(9));
        // Spread puts agent 0 on another CPU, where there is one.
        assert_eq!(Placement::Spread.plant_shares_cpu(3), online_cpus() == 1);
    }
}
