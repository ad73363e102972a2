//! Agents on other hosts, as the supervisor sees them (`formica run
//! --hosts`).
//!
//! The orchestrator speaks no Zenoh: it asks its host's gateway
//! (`formica-multihost gateway --home`, started before the swarm) over two
//! iceoryx2 services — `hosts/requests` (start, signal, partition, kill a
//! host) and `hosts/events` (started, exited, failed, host lost, host back)
//! — and the gateway carries them to the daemons. A remote agent is a
//! [`crate::spawn::Proc`] like any other: the supervisor polls, signals and
//! restarts it the same way, and its exit arrives as an event with the
//! status its host's `waitpid` gave.

use std::cell::RefCell;
use std::collections::HashMap;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::rc::Rc;

use anyhow::{Context, Result};
use formica_node::services::{Ipc, RunSpec};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{Node, PortFactory};
use protocol::hosts::Placement;
use protocol::wire::{self, HostEvent, HostRequest};

/// What became of a whole host.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HostNews {
    Lost(usize),
    Back(usize),
}

#[derive(Debug, Default)]
struct Started {
    agent: usize,
    pid: Option<i32>,
    /// Raw wait status.
    exited: Option<i32>,
}

#[derive(Debug, Default)]
struct State {
    seq: u64,
    procs: HashMap<u64, Started>,
    down: Vec<bool>,
    news: Vec<HostNews>,
    /// Starts that failed, with why: errors for the supervisor.
    failures: Vec<(usize, String)>,
    /// A remote process ended since the supervisor last looked.
    unreaped: bool,
}

/// The orchestrator's line to its host gateway.
pub struct HostLink {
    pub placement: Placement,
    requests: Publisher<Ipc, HostRequest, ()>,
    subscribers_of_requests: formica_node::services::PubSub<HostRequest>,
    events: Subscriber<Ipc, HostEvent, ()>,
    state: RefCell<State>,
}

impl std::fmt::Debug for HostLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HostLink")
            .field("placement", &self.placement)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

/// A remote agent's process, as [`crate::spawn::Proc`] holds it: which
/// start it was. Its state is the link's, which lives on the supervisor's
/// thread ([`HostLink::install`]): iceoryx2 ports are `!Send`, and a
/// `Proc` must be `Send` (local ones are spawned from helper threads).
#[derive(Debug)]
pub struct Remote {
    seq: u64,
    agent: usize,
}

thread_local! {
    static LINK: RefCell<Option<Rc<HostLink>>> = const { RefCell::new(None) };
}

fn with_link<T>(f: impl FnOnce(&HostLink) -> T) -> Option<T> {
    LINK.with(|l| l.borrow().as_ref().map(|l| f(l)))
}

impl Remote {
    pub fn pid(&self) -> Option<i32> {
        with_link(|link| {
            link.pump();
            link.state.borrow().procs.get(&self.seq).and_then(|s| s.pid)
        })
        .flatten()
    }

    /// Its exit status once its host reported it (a lost link: killed).
    pub fn exit_status(&self) -> Option<ExitStatus> {
        with_link(|link| {
            link.pump();
            let st = link.state.borrow();
            st.procs
                .get(&self.seq)
                .and_then(|s| s.exited)
                .map(ExitStatus::from_raw)
        })
        .unwrap_or(Some(ExitStatus::from_raw(libc::SIGKILL)))
    }

    pub fn signal(&self, sig: i32) {
        with_link(|link| {
            link.request(HostRequest {
                op: wire::HOST_SIGNAL,
                agent: self.agent as u32,
                arg: sig,
                ..HostRequest::default()
            })
        });
    }
}

impl HostLink {
    pub fn open(spec: &RunSpec, node: &Node<Ipc>, placement: Placement) -> Result<Rc<Self>> {
        let service = spec.host_requests(node)?;
        let requests = service
            .publisher_builder()
            .create()
            .context("orchestrator: hosts/requests publisher")?;
        let events = spec
            .host_events(node)?
            .subscriber_builder()
            .create()
            .context("orchestrator: hosts/events subscriber")?;
        let down = vec![false; placement.hosts.len()];
        Ok(Rc::new(Self {
            placement,
            requests,
            subscribers_of_requests: service,
            events,
            state: RefCell::new(State {
                down,
                ..State::default()
            }),
        }))
    }

    /// Make this the link remote processes of this thread use; undone
    /// when the guard drops.
    pub fn install(self: &Rc<Self>) -> Installed {
        LINK.with(|l| *l.borrow_mut() = Some(self.clone()));
        Installed(())
    }

    /// Wait until the gateway listens for requests (a request sent before
    /// would be lost), or fail if it exits or takes longer than `timeout`.
    pub fn await_gateway(
        &self,
        gateway: &mut crate::spawn::Proc,
        timeout: std::time::Duration,
    ) -> Result<()> {
        let until = std::time::Instant::now() + timeout;
        loop {
            if self.requests.update_connections().is_ok() && self.requests_connected() {
                return Ok(());
            }
            if let Some(st) = gateway.poll() {
                anyhow::bail!(
                    "this host's gateway {} before it was ready (its error is above)",
                    crate::spawn::describe(st)
                );
            }
            anyhow::ensure!(
                std::time::Instant::now() < until,
                "this host's gateway did not start within {:.0} s",
                timeout.as_secs_f64()
            );
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
    }

    fn requests_connected(&self) -> bool {
        self.subscribers_of_requests
            .dynamic_config()
            .number_of_subscribers()
            > 0
    }

    pub fn is_remote(&self, agent: usize) -> bool {
        self.placement.is_remote(agent)
    }

    /// Whether agent `agent`'s host is lost (its agents wait for it).
    pub fn host_down(&self, agent: usize) -> bool {
        self.pump();
        self.placement.host_of[agent].is_some_and(|h| self.state.borrow().down[h])
    }

    fn request(&self, r: HostRequest) {
        if let Err(e) = self.requests.send_copy(r) {
            tracing::warn!("orchestrator: to the host gateway: {e:?}");
        }
    }

    /// Ask agent `agent`'s host to start it.
    pub fn start(&self, agent: usize, resume: bool) -> Remote {
        let seq = {
            let mut st = self.state.borrow_mut();
            st.seq += 1;
            let seq = st.seq;
            st.procs.insert(
                seq,
                Started {
                    agent,
                    ..Started::default()
                },
            );
            seq
        };
        self.request(HostRequest {
            seq,
            op: wire::HOST_START,
            agent: agent as u32,
            arg: i32::from(resume),
            ..HostRequest::default()
        });
        Remote { seq, agent }
    }

    /// Drop host `host`'s traffic for `ms` milliseconds.
    pub fn partition(&self, host: usize, ms: u64) {
        self.request(HostRequest {
            op: wire::HOST_PARTITION,
            host: host as u32,
            duration_ms: ms,
            ..HostRequest::default()
        });
    }

    /// Kill host `host` (its daemon and everything of the run there). Its
    /// agents' deaths that follow are its loss: they wait for the host.
    pub fn kill_host(&self, host: usize) {
        if let Some(d) = self.state.borrow_mut().down.get_mut(host) {
            *d = true;
        }
        self.request(HostRequest {
            op: wire::HOST_KILL,
            host: host as u32,
            ..HostRequest::default()
        });
    }

    /// Take in what the gateway said.
    fn pump(&self) {
        let mut st = self.state.borrow_mut();
        while let Ok(Some(sample)) = self.events.receive() {
            let e: HostEvent = *sample.payload();
            match e.kind {
                wire::HOST_EV_STARTED => {
                    if let Some(p) = st.procs.get_mut(&e.seq) {
                        p.pid = Some(e.value);
                    }
                }
                wire::HOST_EV_EXITED => {
                    if let Some(p) = st.procs.get_mut(&e.seq) {
                        p.exited = Some(e.value);
                    }
                    st.unreaped = true;
                }
                wire::HOST_EV_FAILED => {
                    let why = e.text().to_string();
                    let agent = match st.procs.get_mut(&e.seq) {
                        Some(p) => {
                            // Ends as a process that could not exec would.
                            p.exited = Some(127 << 8);
                            p.agent
                        }
                        None => {
                            // About a whole host (it never answered): what
                            // was asked of it will not happen.
                            let h = e.host as usize;
                            if h < st.down.len() {
                                st.down[h] = true;
                                for p in st.procs.values_mut() {
                                    if p.exited.is_none()
                                        && self.placement.host_of[p.agent] == Some(h)
                                    {
                                        p.exited = Some(libc::SIGKILL);
                                    }
                                }
                            }
                            usize::MAX
                        }
                    };
                    st.unreaped = true;
                    st.failures.push((agent, why));
                }
                wire::HOST_EV_LOST => {
                    let h = e.host as usize;
                    if h < st.down.len() {
                        // (Already down when this run killed it.)
                        st.down[h] = true;
                        st.unreaped = true;
                        st.news.push(HostNews::Lost(h));
                        // Everything it ran went with it.
                        for p in st.procs.values_mut() {
                            if p.exited.is_none() && self.placement.host_of[p.agent] == Some(h) {
                                p.exited = Some(libc::SIGKILL);
                            }
                        }
                    }
                }
                wire::HOST_EV_BACK => {
                    let h = e.host as usize;
                    if h < st.down.len() {
                        st.down[h] = false;
                        st.news.push(HostNews::Back(h));
                    }
                }
                _ => {}
            }
        }
    }

    /// Whether a remote process ended since the last call.
    pub fn exits_pending(&self) -> bool {
        self.pump();
        std::mem::take(&mut self.state.borrow_mut().unreaped)
    }

    pub fn take_news(&self) -> Vec<HostNews> {
        self.pump();
        std::mem::take(&mut self.state.borrow_mut().news)
    }

    pub fn take_failures(&self) -> Vec<(usize, String)> {
        self.pump();
        std::mem::take(&mut self.state.borrow_mut().failures)
    }
}

/// Keeps a [`HostLink`] installed for this thread.
#[derive(Debug)]
pub struct Installed(());

impl Drop for Installed {
    fn drop(&mut self) {
        LINK.with(|l| *l.borrow_mut() = None);
    }
}

/// The `formica-multihost` program beside `formica`.
pub fn multihost_exe(formica: &Path) -> Result<PathBuf> {
    let exe = formica.with_file_name("formica-multihost");
    anyhow::ensure!(
        exe.is_file(),
        "{} is missing: formica's Zenoh part is built on its own (cargo build --release -p formica-multihost)",
        exe.display()
    );
    Ok(exe)
}
