//! Service names, limits and QoS: one builder per service, used by both ends,
//! so that a publisher and its subscribers can never disagree.
//!
//! Every run has its own id. It scopes the service names
//! (`formica/<run>/agent/3/setpoint`) and the iceoryx2 file prefix
//! (`fm_<run>_`), so two runs, or two tests in parallel, never see each other,
//! and everything a run left in `/dev/shm` (its segments, and its node and
//! service files under [`iceoryx2_root`]) can be found and removed by prefix.
//!
//! Limits are sized for the swarm: iceoryx2's defaults (8 subscribers,
//! 2 publishers, 20 nodes, 16 notifiers) break at swarm sizes, and an opener
//! must not ask for more than the creator made, so both ends compute the
//! limits here from the same [`RunSpec`].

use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::port::EventActivation;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::{EventCreateError, EventOpenError, EventOpenOrCreateError};
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use protocol::wire::{
    ChaosApplied, ChaosReply, ChaosRequest, HostEvent, HostRequest, LiveStatus, Measurement,
    Obstacles, PlantStatus, SenseDone, Setpoint, WorldState,
};

/// The iceoryx2 service flavour formica uses: inter-process, `!Send` ports.
pub type Ipc = ipc::Service;
pub type PubSub<T> = publish_subscribe::PortFactory<Ipc, T, ()>;
pub type Event = event::PortFactory<Ipc>;

/// Prefix of every file iceoryx2 creates for formica (in `/dev/shm` and under
/// its runtime directory). `formica clean` looks for exactly this.
pub const FILE_PREFIX: &str = "fm_";

/// Event ids on an agent's wake-up event.
pub const WAKE_MEASUREMENT: usize = 1;
pub const WAKE_OBSTACLES: usize = 2;
/// Sent to every agent when the run ends (in addition to SIGTERM).
pub const WAKE_STOP: usize = 3;
/// On the plant's wake-up event: an agent has opened all of its ports.
pub const WAKE_HELLO: usize = 4;
/// On the plant's wake-up event: the detector answered a tick.
pub const WAKE_SENSE_DONE: usize = 5;
/// On the plant's wake-up event: agent `i` published a set point, id
/// `WAKE_AGENT_BASE + i` — so the plant drains only the agents that
/// answered, not all N on every wake-up (which is O(N²) a tick).
pub const WAKE_AGENT_BASE: usize = 16;

/// Headroom for restarts: a dead port's slot is only freed once its node is
/// cleaned up, so a restarted process briefly needs a second one.
const RESTART_SLACK: usize = 2;

/// `formica top` viewers of one run at once (the service's subscribers).
pub const SWARM_STATUS_VIEWERS: usize = 10;

/// Errors opening a service: the message names the service.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("invalid run id {0:?}: use 1-24 characters from [A-Za-z0-9_-]")]
    RunId(String),
    #[error("open {name}: {reason}")]
    Open { name: String, reason: String },
    #[error("{0}")]
    UserDir(String),
}

fn open_err(name: &str, e: impl core::fmt::Debug) -> ServiceError {
    let raw = format!("{e:?}");
    // iceoryx2 says `InternalFailure` or `InsufficientResources` when a
    // shared-memory segment or a lock file cannot be opened; with the
    // descriptor limit reached that is all it says.
    let reason = match (descriptors_exhausted(), shm_free_bytes()) {
        (Some(limit), _) => format!(
            "{raw}: this process has used all {limit} file descriptors it may open; raise the limit (`ulimit -n`) or fly fewer agents"
        ),
        (None, Some(free)) if free < SHM_LOW_BYTES => format!(
            "{raw}: /dev/shm is full ({} kB free); remove leftovers (`formica clean`) or enlarge it",
            free >> 10
        ),
        (None, _) => match hint(&raw) {
            Some(h) => format!("{h} (iceoryx2: {raw})"),
            None => raw,
        },
    };
    ServiceError::Open {
        name: name.to_string(),
        reason,
    }
}

/// Below this much free space in /dev/shm no segment can be created.
const SHM_LOW_BYTES: u64 = 1 << 20;

/// Free bytes in /dev/shm, where iceoryx2 keeps its segments.
fn shm_free_bytes() -> Option<u64> {
    // SAFETY: statvfs writes into the zeroed struct it is given; the path
    // is a NUL-terminated literal.
    unsafe {
        let mut st: libc::statvfs = std::mem::zeroed();
        (libc::statvfs(c"/dev/shm".as_ptr(), &mut st) == 0)
            .then(|| st.f_bavail as u64 * st.f_frsize as u64)
    }
}

/// The soft descriptor limit, if this process has reached it (no new
/// descriptor can be opened).
pub fn descriptors_exhausted() -> Option<u64> {
    // SAFETY: dup of stdin only allocates a descriptor, closed at once;
    // getrlimit writes into the struct it is given.
    unsafe {
        let fd = libc::dup(0);
        if fd >= 0 {
            libc::close(fd);
            return None;
        }
        if std::io::Error::last_os_error().raw_os_error() != Some(libc::EMFILE) {
            return None;
        }
        let mut lim: libc::rlimit = std::mem::zeroed();
        (libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) == 0).then_some(lim.rlim_cur)
    }
}

/// What to do about an iceoryx2 error, in a sentence: its names alone
/// (`InsufficientResources`) tell a user nothing.
pub fn hint(raw: &str) -> Option<&'static str> {
    const HINTS: &[(&str, &str)] = &[
        (
            "ExceedsMax",
            "busy: every port of this service is taken (other clients, or a swarm at its limits); retry in a moment",
        ),
        (
            "InsufficientResources",
            "out of system resources (file descriptors: raise `ulimit -n`; shared memory: free space in /dev/shm); run `formica clean`, then retry",
        ),
        (
            "UnableToGenerateUniqueNodeId",
            "too many iceoryx2 nodes at once; run `formica clean` to remove dead ones, then retry",
        ),
        (
            "InsufficientPermissions",
            "not permitted: the run belongs to another user",
        ),
        (
            "InternalFailure",
            "iceoryx2 could not set it up (often a dead run's leftovers or exhausted resources); run `formica clean`, then retry",
        ),
        (
            "IncompatibleTypes",
            "this run was started by another formica version; use the binary that started it",
        ),
        ("DoesNotExist", "the run is not running (see `formica ps`)"),
    ];
    HINTS
        .iter()
        .find(|(name, _)| raw.contains(name))
        .map(|(_, h)| *h)
}

/// formica's directory of this user (`/tmp/formica-<uid>`): the live
/// markers go there, not into a directory shared with every user (whoever
/// made `/tmp/iceoryx2` first owned every later user's files). Created 0700;
/// refused unless it is a directory of this user that no one else may enter.
pub fn user_dir() -> Result<std::path::PathBuf, ServiceError> {
    // SAFETY: geteuid has no preconditions.
    private_dir(format!("/tmp/formica-{}", unsafe { libc::geteuid() }).into())
}

/// `dir`, created 0700 if missing; refused unless it is a directory of this
/// user that no one else may enter.
fn private_dir(dir: std::path::PathBuf) -> Result<std::path::PathBuf, ServiceError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt};
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    let shown = dir.display();
    match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(ServiceError::UserDir(format!("cannot create {shown}: {e}"))),
    }
    let m = std::fs::symlink_metadata(&dir)
        .map_err(|e| ServiceError::UserDir(format!("{shown}: {e}")))?;
    if !m.is_dir() || m.uid() != uid || m.mode() & 0o077 != 0 {
        return Err(ServiceError::UserDir(format!(
            "{shown} is not a private directory of yours (uid {}, mode {:o}{}): someone else may have made it; remove it and run again",
            m.uid(),
            m.mode() & 0o7777,
            if m.is_symlink() { ", a link" } else { "" }
        )));
    }
    Ok(dir)
}

/// iceoryx2's root for formica's runs: `/dev/shm/formica-<uid>/iceoryx2/`
/// (the directory private like [`user_dir`]). In memory, not on `/tmp`'s
/// disk: iceoryx2 fsyncs every file it writes there (each service's
/// configuration and each port's tag, about 24 files per agent), which cost
/// milliseconds each on disk — tens of seconds for a 1024-agent swarm's
/// start-up — and nothing on tmpfs. Nothing in it outlives a reboot, and
/// neither does a run.
pub fn iceoryx2_root() -> Result<std::path::PathBuf, ServiceError> {
    // SAFETY: geteuid has no preconditions.
    let dir = private_dir(format!("/dev/shm/formica-{}", unsafe { libc::geteuid() }).into())?;
    Ok(dir.join("iceoryx2"))
}

/// How long an opener waits for a service another process is still
/// creating. At swarm sizes the plant creates thousands of services while
/// hundreds of agents open theirs; iceoryx2 reports "hangs in creation" to
/// an opener that comes too early, which is a reason to wait, not to fail —
/// and, when its own open-or-create loop gives up after a second of a
/// creator that is not scheduled (agents started many at a time on a busy
/// machine), "does not exist", "already exists" or "in flux": the same.
const CREATION_WAIT: std::time::Duration = std::time::Duration::from_secs(30);

/// How long a service may hang in creation, on top of iceoryx2's own
/// second, before its static config is taken for a dead creator's (see
/// [`RunSpec::remove_abandoned`]).
const ABANDONED_AFTER: std::time::Duration = std::time::Duration::from_secs(3);

fn retry_in_creation<T, E: core::fmt::Debug>(
    name: &str,
    mut open: impl FnMut() -> Result<T, E>,
    transient: impl Fn(&E) -> bool,
    hangs: impl Fn(&E) -> bool,
    remove_abandoned: impl Fn(),
) -> Result<T, ServiceError> {
    let start = std::time::Instant::now();
    let mut hanging_since = None;
    loop {
        let tried = open();
        match &tried {
            Err(e) if hangs(e) => {
                let since = *hanging_since.get_or_insert_with(std::time::Instant::now);
                if since.elapsed() >= ABANDONED_AFTER {
                    remove_abandoned();
                    hanging_since = None;
                }
            }
            _ => hanging_since = None,
        }
        match tried {
            Ok(t) => return Ok(t),
            // Out of descriptors is not transient: waiting only hangs.
            Err(e)
                if transient(&e)
                    && start.elapsed() < CREATION_WAIT
                    && descriptors_exhausted().is_none()
                    && shm_free_bytes().is_none_or(|b| b >= SHM_LOW_BYTES) =>
            {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            Err(e) => return Err(open_err(name, e)),
        }
    }
}

/// What both ends of every service need to agree on: the run id and the
/// swarm's size.
#[derive(Debug, Clone)]
pub struct RunSpec {
    run_id: String,
    /// Number of agents.
    agents: usize,
    config: Config,
}

impl RunSpec {
    /// The services of run `run_id`, a swarm of `agents`.
    pub fn new(run_id: &str, agents: usize) -> Result<Self, ServiceError> {
        let valid = !run_id.is_empty()
            && run_id.len() <= 24
            && run_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !valid {
            return Err(ServiceError::RunId(run_id.to_string()));
        }
        let mut config = Config::default();
        let root = iceoryx2_root()?;
        let root = format!("{}/", root.display());
        config.global.set_root_path(
            &Path::new(root.as_bytes())
                .map_err(|e| ServiceError::UserDir(format!("{root}: {e:?}")))?,
        );
        let prefix = format!("{FILE_PREFIX}{run_id}_");
        config.global.prefix = FileName::new(prefix.as_bytes())
            .map_err(|_| ServiceError::RunId(run_id.to_string()))?;
        // No process of a run looks for dead nodes by itself: iceoryx2 would
        // list every node of the run when a node is created or dropped, and
        // every node registered with a service when it is opened — each a
        // few file opens per node, so a swarm of N paid O(N²) at start-up
        // and again at exit (1024 agents took about 80 s to reach tick 0).
        // The orchestrator, which sees every death first (they are its
        // children), removes a dead node's resources before it restarts
        // anything (`hygiene::cleanup_dead_nodes`), and `formica clean`
        // removes what a dead run left.
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        config.global.service.cleanup_dead_nodes_on_open = false;
        // A subscriber keeps room for connections of publishers that went
        // away while it still borrowed their samples: 128 by default, each
        // allocated and zeroed when it is created and freed when dropped —
        // the largest single cost of the plant's start-up (it subscribes to
        // every agent). formica borrows a sample only while copying it (at
        // most 2, iceoryx2's default), and a publisher goes away only when
        // its process dies: a few are plenty.
        config
            .defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer = 4;
        Ok(Self {
            run_id: run_id.to_string(),
            agents,
            config,
        })
    }

    pub fn run_id(&self) -> &str {
        &self.run_id
    }

    pub fn agents(&self) -> usize {
        self.agents
    }

    /// The iceoryx2 configuration of this run (its file prefix).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A node of this run. Signals are left to [`crate::signals`].
    pub fn node(&self, name: &str) -> Result<Node<Ipc>, ServiceError> {
        let node_name = NodeName::new(name).map_err(|e| open_err(name, e))?;
        // iceoryx2 sizes its segments with `ftruncate` and then writes them
        // through the mapping: on a full /dev/shm the first write is a
        // SIGBUS, not an error (measured: the orchestrator died of it making
        // its first node). Refuse here, where it can still be said.
        if let Some(free) = shm_free_bytes().filter(|&b| b < SHM_LOW_BYTES) {
            return Err(ServiceError::Open {
                name: format!("node {name}"),
                reason: format!(
                    "/dev/shm has only {} kB free (at least {} kB needed); remove leftovers (`formica clean`) or enlarge it",
                    free >> 10,
                    SHM_LOW_BYTES >> 10
                ),
            });
        }
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            // formica's own handler (crate::signals) decides when to stop.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| open_err(&format!("node {name}"), e))
    }

    pub fn service_name(&self, suffix: &str) -> String {
        format!("formica/{}/{}", self.run_id, suffix)
    }

    fn pubsub<T: core::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        node: &Node<Ipc>,
        suffix: &str,
        q: Qos,
    ) -> Result<PubSub<T>, ServiceError> {
        let name = self.service_name(suffix);
        let service_name = ServiceName::new(&name).map_err(|e| open_err(&name, e))?;
        let open = || {
            node.service_builder(&service_name)
                .publish_subscribe::<T>()
                .max_publishers(q.publishers + RESTART_SLACK)
                .max_subscribers(q.subscribers + RESTART_SLACK)
                .max_nodes(q.publishers + q.subscribers + 2 * RESTART_SLACK + 1)
                .history_size(q.history)
                .subscriber_max_buffer_size(q.buffer)
                .enable_safe_overflow(true)
                .open_or_create()
        };
        let hangs = |e: &PublishSubscribeOpenOrCreateError| {
            matches!(
                e,
                PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::HangsInCreation
                )
            )
        };
        let abandoned = || self.remove_abandoned(&service_name, MessagingPattern::PublishSubscribe);
        let transient = |e: &PublishSubscribeOpenOrCreateError| {
            matches!(
                e,
                PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                    PublishSubscribeOpenError::HangsInCreation
                        | PublishSubscribeOpenError::InternalFailure
                        | PublishSubscribeOpenError::DoesNotExist
                ) | PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(
                    PublishSubscribeCreateError::AlreadyExists
                        | PublishSubscribeCreateError::IsBeingCreatedByAnotherInstance
                ) | PublishSubscribeOpenOrCreateError::SystemInFlux
            )
        };
        retry_in_creation(&name, open, transient, hangs, abandoned)
    }

    fn event(
        &self,
        node: &Node<Ipc>,
        suffix: &str,
        notifiers: usize,
        listeners: usize,
        max_event_id: usize,
    ) -> Result<Event, ServiceError> {
        let name = self.service_name(suffix);
        let service_name = ServiceName::new(&name).map_err(|e| open_err(&name, e))?;
        let open = || {
            node.service_builder(&service_name)
                .event()
                .max_notifiers(notifiers + RESTART_SLACK)
                .max_listeners(listeners + RESTART_SLACK)
                .max_nodes(notifiers + listeners + 2 * RESTART_SLACK + 1)
                .event_id_max_value(max_event_id)
                .open_or_create()
        };
        let hangs = |e: &EventOpenOrCreateError| {
            matches!(
                e,
                EventOpenOrCreateError::EventOpenError(EventOpenError::HangsInCreation)
            )
        };
        let abandoned = || self.remove_abandoned(&service_name, MessagingPattern::Event);
        let transient = |e: &EventOpenOrCreateError| {
            matches!(
                e,
                EventOpenOrCreateError::EventOpenError(
                    EventOpenError::HangsInCreation
                        | EventOpenError::InternalFailure
                        | EventOpenError::DoesNotExist
                ) | EventOpenOrCreateError::EventCreateError(
                    EventCreateError::AlreadyExists
                        | EventCreateError::IsBeingCreatedByAnotherInstance
                ) | EventOpenOrCreateError::SystemInFlux
            )
        };
        retry_in_creation(&name, open, transient, hangs, abandoned)
    }

    /// A process SIGKILLed while it created a service (a plant killed at
    /// start-up, on purpose or not) leaves its static config behind without
    /// the dynamic one: every later open of that service "hangs in
    /// creation", for good, and the run with it. Once it has hung for
    /// [`ABANDONED_AFTER`] beyond iceoryx2's own wait, and the static config
    /// is at least that old, it is taken for abandoned and removed, so the
    /// next attempt creates the service afresh. (A live creator writes its
    /// dynamic config microseconds after its static one.)
    fn remove_abandoned(&self, name: &ServiceName, pattern: MessagingPattern) {
        // iceoryx2's own name for the file (its `testing` module is where
        // it makes the service hash public; nothing else exposes it).
        let hash = iceoryx2::testing::generate_service_hash::<Ipc>(name, pattern);
        let Ok(root) = iceoryx2_root() else { return };
        let path = root.join("services").join(format!(
            "{FILE_PREFIX}{}_{}.service",
            self.run_id,
            hash.as_str()
        ));
        let old = std::fs::symlink_metadata(&path)
            .ok()
            .filter(|m| m.is_file())
            .and_then(|m| m.modified().ok())
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age >= ABANDONED_AFTER);
        if old && std::fs::remove_file(&path).is_ok() {
            tracing::warn!(
                "{name}: abandoned in creation by a process that died; removed its static config to create it again"
            );
        }
    }

    /// True poses of every robot, per tick. Plant → detector, recorder, and the
    /// plant itself after a restart (history 1: the latest value).
    pub fn world(&self, node: &Node<Ipc>) -> Result<PubSub<WorldState>, ServiceError> {
        self.pubsub(
            node,
            "world",
            Qos {
                publishers: 1,
                subscribers: 4,
                history: 1,
                buffer: 4,
            },
        )
    }

    /// Plant → agent `i`: its own measurement of tick k.
    pub fn measurement(
        &self,
        node: &Node<Ipc>,
        agent: usize,
    ) -> Result<PubSub<Measurement>, ServiceError> {
        self.pubsub(
            node,
            &format!("agent/{agent}/measurement"),
            Qos {
                publishers: 1,
                subscribers: 2,
                history: 1,
                buffer: 4,
            },
        )
    }

    /// Agent `i` → plant: its velocity set point for tick k.
    pub fn setpoint(
        &self,
        node: &Node<Ipc>,
        agent: usize,
    ) -> Result<PubSub<Setpoint>, ServiceError> {
        self.pubsub(
            node,
            &format!("agent/{agent}/setpoint"),
            Qos {
                publishers: 1,
                subscribers: 2,
                history: 0,
                buffer: 8,
            },
        )
    }

    /// Detector → agent `i`: the virtual circles its camera sees.
    pub fn obstacles(
        &self,
        node: &Node<Ipc>,
        agent: usize,
    ) -> Result<PubSub<Obstacles>, ServiceError> {
        self.pubsub(
            node,
            &format!("agent/{agent}/obstacles"),
            Qos {
                publishers: 1,
                subscribers: 2,
                history: 1,
                buffer: 4,
            },
        )
    }

    /// Plant → orchestrator (supervision, live status): after every tick.
    pub fn plant_status(&self, node: &Node<Ipc>) -> Result<PubSub<PlantStatus>, ServiceError> {
        self.pubsub(
            node,
            "plant/status",
            Qos {
                publishers: 1,
                subscribers: 4,
                history: 1,
                buffer: 4,
            },
        )
    }

    /// Plant → orchestrator: the live view, a few times a second.
    pub fn plant_live(&self, node: &Node<Ipc>) -> Result<PubSub<LiveStatus>, ServiceError> {
        self.pubsub(
            node,
            "plant/live",
            Qos {
                publishers: 1,
                subscribers: 1,
                history: 1,
                buffer: 2,
            },
        )
    }

    /// Orchestrator → `formica top` (up to [`SWARM_STATUS_VIEWERS`] at
    /// once): the swarm's live view; history 1, so a viewer that joins gets
    /// the newest at once.
    pub fn swarm_status(&self, node: &Node<Ipc>) -> Result<PubSub<LiveStatus>, ServiceError> {
        self.pubsub(
            node,
            "swarm/status",
            Qos {
                publishers: 1,
                subscribers: SWARM_STATUS_VIEWERS - RESTART_SLACK,
                history: 1,
                buffer: 2,
            },
        )
    }

    /// Orchestrator → a restarted plant: the last world state the dead plant
    /// published, to resume from without teleporting robots (history 1).
    pub fn plant_resume(&self, node: &Node<Ipc>) -> Result<PubSub<WorldState>, ServiceError> {
        self.pubsub(
            node,
            "plant/resume",
            Qos {
                publishers: 1,
                subscribers: 1,
                history: 1,
                buffer: 1,
            },
        )
    }

    /// `formica chaos` → orchestrator: faults injected by hand.
    pub fn chaos_requests(&self, node: &Node<Ipc>) -> Result<PubSub<ChaosRequest>, ServiceError> {
        self.pubsub(
            node,
            "chaos",
            Qos {
                publishers: 4,
                subscribers: 1,
                history: 0,
                buffer: 16,
            },
        )
    }

    /// Orchestrator → `formica chaos` clients: each request's answer, so a
    /// refused request is an error to its client, not a line in a log.
    pub fn chaos_replies(&self, node: &Node<Ipc>) -> Result<PubSub<ChaosReply>, ServiceError> {
        self.pubsub(
            node,
            "chaos/reply",
            Qos {
                publishers: 1,
                subscribers: 4,
                history: 0,
                buffer: 16,
            },
        )
    }

    /// Orchestrator → plant (lockstep): faults due through a tick are
    /// carried out (history 1: a restarted plant reads the newest at once).
    pub fn chaos_applied(&self, node: &Node<Ipc>) -> Result<PubSub<ChaosApplied>, ServiceError> {
        self.pubsub(
            node,
            "chaos/applied",
            Qos {
                publishers: 1,
                subscribers: 1,
                history: 1,
                buffer: 4,
            },
        )
    }

    /// Detector → plant: obstacles of a tick are all published.
    pub fn sense_done(&self, node: &Node<Ipc>) -> Result<PubSub<SenseDone>, ServiceError> {
        self.pubsub(
            node,
            "sense/done",
            Qos {
                publishers: 1,
                subscribers: 2,
                history: 1,
                buffer: 8,
            },
        )
    }

    /// Orchestrator → its host gateway: start or signal a process on
    /// another host, cut a host off (README *Across hosts*).
    pub fn host_requests(&self, node: &Node<Ipc>) -> Result<PubSub<HostRequest>, ServiceError> {
        self.pubsub(
            node,
            "hosts/requests",
            Qos {
                publishers: 1,
                subscribers: 1,
                history: 0,
                // A restart of every remote agent at once fits.
                buffer: self.agents + 16,
            },
        )
    }

    /// Host gateway → orchestrator: starts, exits, lost and returned hosts.
    pub fn host_events(&self, node: &Node<Ipc>) -> Result<PubSub<HostEvent>, ServiceError> {
        self.pubsub(
            node,
            "hosts/events",
            Qos {
                publishers: 1,
                subscribers: 1,
                history: 0,
                buffer: 2 * self.agents + 16,
            },
        )
    }

    /// Wakes a gateway's outbound thread: its inbound thread has news for
    /// it (an agent there became ready). `host` names the gateway.
    pub fn gateway_wake(&self, node: &Node<Ipc>, host: &str) -> Result<Event, ServiceError> {
        self.event(node, &format!("gateway/{host}/wake"), 2, 1, 16)
    }

    /// Wakes agent `i`: plant (measurement ready), detector (obstacles ready),
    /// orchestrator (stop).
    pub fn agent_wake(&self, node: &Node<Ipc>, agent: usize) -> Result<Event, ServiceError> {
        self.event(node, &format!("agent/{agent}/wake"), 3, 1, 16)
    }

    /// Wakes the plant: an agent published a set point.
    pub fn plant_wake(&self, node: &Node<Ipc>) -> Result<Event, ServiceError> {
        self.event(
            node,
            "plant/wake",
            self.agents + 2,
            1,
            WAKE_AGENT_BASE + self.agents,
        )
    }

    /// Wakes the detector: the plant published a world state.
    pub fn sense_wake(&self, node: &Node<Ipc>) -> Result<Event, ServiceError> {
        self.event(node, "sense/wake", 2, 1, 16)
    }
}

#[derive(Debug, Clone, Copy)]
struct Qos {
    publishers: usize,
    subscribers: usize,
    history: usize,
    buffer: usize,
}

/// Silence iceoryx2's own logging below errors: its "no config file" and
/// similar warnings are not for formica's users. Call first thing in every
/// process.
pub fn quiet_iceoryx2() {
    set_log_level(LogLevel::Error);
}

/// A WaitSet that leaves signals to [`crate::signals`].
pub fn waitset() -> Result<WaitSet<Ipc>, ServiceError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| open_err("waitset", e))
}

/// Wait on `listener` for at most `timeout`, handing each event to
/// `on_event`; a timeout under a microsecond only looks.
///
/// iceoryx2 0.10 passes the timeout to `SO_RCVTIMEO` as a timeval, where
/// zero means *block forever*, and truncates to whole microseconds. A wait
/// computed as "until the deadline" is zero (or under 1 µs) exactly when
/// the deadline is due: `Listener::timed_wait` then sleeps until some
/// notifier happens to ring, which in lockstep may be never. Every bounded
/// wait on a listener goes through here.
pub fn wait_at_most(
    listener: &Listener<Ipc>,
    timeout: Duration,
    on_event: impl FnMut(EventActivation),
) {
    let _ = if timeout < Duration::from_micros(1) {
        listener.try_wait(on_event)
    } else {
        listener.timed_wait(on_event, timeout)
    };
}

/// A fresh run id: time and pid based, short, valid as a file prefix.
pub fn new_run_id() -> String {
    let ns = crate::clock::monotonic_ns();
    let pid = std::process::id() as u64;
    let mut rng = protocol::rng::Rng::new(ns ^ (pid << 32));
    format!("r{:08x}", rng.next_u64() as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_validated() {
        assert!(RunSpec::new("r1234abcd", 2).is_ok());
        assert!(RunSpec::new("", 0).is_err());
        assert!(RunSpec::new("bad/id", 0).is_err());
        assert!(RunSpec::new(&"x".repeat(25), 0).is_err());
    }

    #[test]
    fn names_are_scoped_by_run() {
        let spec = RunSpec::new("rtest", 2).unwrap();
        assert_eq!(
            spec.service_name("agent/1/setpoint"),
            "formica/rtest/agent/1/setpoint"
        );
        assert_eq!(spec.config().global.prefix.as_bytes(), b"fm_rtest_");
        // SAFETY: geteuid has no preconditions.
        let uid = unsafe { libc::geteuid() };
        assert_eq!(
            spec.config().global.root_path().as_bytes(),
            format!("/dev/shm/formica-{uid}/iceoryx2/").as_bytes()
        );
    }

    #[test]
    fn the_user_directories_are_private() {
        use std::os::unix::fs::MetadataExt;
        for dir in [user_dir().unwrap(), iceoryx2_root().unwrap()] {
            let dir = if dir.ends_with("iceoryx2") {
                dir.parent().unwrap().to_path_buf()
            } else {
                dir
            };
            let m = std::fs::symlink_metadata(&dir).unwrap();
            assert!(m.is_dir() && m.mode() & 0o077 == 0, "{:o}", m.mode());
        }
    }

    #[test]
    fn iceoryx2_errors_come_with_what_to_do() {
        for raw in [
            "ExceedsMaxSupportedPublishers",
            "InsufficientResources",
            "InternalFailure",
            "UnableToGenerateUniqueNodeId",
        ] {
            let e = open_err("formica/r1/chaos", raw).to_string();
            assert!(e.contains("retry") && e.contains(raw), "{e}");
        }
    }

    /// A wait whose deadline is due returns: iceoryx2 alone would block
    /// until the next notify (a zero `SO_RCVTIMEO` is "forever"), which
    /// once stalled a lockstep swarm across hosts until its deadline.
    #[test]
    fn a_wait_with_no_time_left_returns_at_once() {
        quiet_iceoryx2();
        let id = format!("w{}", std::process::id());
        let (tx, rx) = std::sync::mpsc::channel();
        let waiter = {
            let id = id.clone();
            std::thread::spawn(move || {
                let spec = RunSpec::new(&id, 1).unwrap();
                let node = spec.node("wait-test").unwrap();
                let wake = spec.plant_wake(&node).unwrap();
                let listener = wake.listener_builder().create().unwrap();
                let notifier = wake.notifier_builder().create().unwrap();
                for timeout in [Duration::ZERO, Duration::from_nanos(500)] {
                    wait_at_most(&listener, timeout, |_| panic!("nothing was sent"));
                    tx.send(timeout).unwrap();
                }
                // What was sent is still handed over when there is no time.
                notifier
                    .notify_with_custom_event_id(EventId::new(WAKE_HELLO))
                    .unwrap();
                let mut got = Vec::new();
                wait_at_most(&listener, Duration::ZERO, |e| got.push(e.id.as_value()));
                assert_eq!(got, [WAKE_HELLO]);
                tx.send(Duration::MAX).unwrap();
            })
        };
        // A hang shows as the first missing step (the rest are not waited for).
        let outcome: Vec<_> = (0..3)
            .map_while(|_| rx.recv_timeout(Duration::from_secs(30)).ok())
            .collect();
        let finished = waiter.is_finished();
        if finished {
            waiter.join().expect("the waiting thread");
        }
        for root in [
            std::path::PathBuf::from("/dev/shm"),
            iceoryx2_root().unwrap(),
        ] {
            remove_prefixed(&root, &format!("{FILE_PREFIX}{id}_"));
        }
        assert_eq!(outcome.len(), 3, "a wait hung after {outcome:?}");
    }

    /// Headers survive the trip through shared memory: what the receiver
    /// reads is what the publisher stamped, and the stamp is a CLOCK_MONOTONIC
    /// time before the receive (so hop latencies are never negative).
    #[test]
    fn headers_survive_a_round_trip_through_shared_memory() {
        quiet_iceoryx2();
        let id = format!("u{}", std::process::id());
        let spec = RunSpec::new(&id, 1).unwrap();
        {
            let node = spec.node("header-test").unwrap();
            let service = spec.setpoint(&node, 0).unwrap();
            let sub = service.subscriber_builder().create().unwrap();
            let publisher = service.publisher_builder().create().unwrap();
            let sent = Setpoint {
                header: protocol::wire::Header::new(42, 7, 3, crate::clock::monotonic_ns()),
                answers_ns: 123,
                ..Default::default()
            };
            publisher.send_copy(sent).unwrap();
            let got = *sub.receive().unwrap().expect("a sample").payload();
            assert_eq!(got.header, sent.header);
            assert_eq!(got.answers_ns, 123);
            assert!(got.header.publish_ns <= crate::clock::monotonic_ns());
        }
        // Leave nothing behind (iceoryx2 keeps a per-prefix file on purpose).
        for root in [
            std::path::PathBuf::from("/dev/shm"),
            iceoryx2_root().unwrap(),
        ] {
            remove_prefixed(&root, &format!("{FILE_PREFIX}{id}_"));
        }
    }

    /// A creator SIGKILLed between its static and its dynamic config left
    /// every later open hanging; now the service is created again.
    #[test]
    fn a_service_abandoned_in_creation_is_created_again() {
        quiet_iceoryx2();
        let id = format!("a{}", std::process::id());
        let prefix = format!("{FILE_PREFIX}{id}_");
        struct Sweep(String);
        impl Drop for Sweep {
            fn drop(&mut self) {
                for root in [
                    std::path::PathBuf::from("/dev/shm"),
                    iceoryx2_root().unwrap(),
                ] {
                    remove_prefixed(&root, &self.0);
                }
            }
        }
        let _sweep = Sweep(prefix.clone());
        let spec = RunSpec::new(&id, 1).unwrap();
        // The creator "dies": nothing of it is dropped, and its dynamic
        // config is gone as if it never got that far.
        let creator = spec.node("creator").unwrap();
        let service = spec.plant_status(&creator).unwrap();
        std::mem::forget(service);
        std::mem::forget(creator);
        let mut removed = 0;
        for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if n.starts_with(&prefix) && n.ends_with(".dynamic") {
                std::fs::remove_file(e.path()).unwrap();
                removed += 1;
            }
        }
        assert_eq!(removed, 1, "the service's dynamic config");
        // Its static config is old (a live creator's is microseconds old).
        let services = iceoryx2_root().unwrap().join("services");
        for e in std::fs::read_dir(&services).unwrap().flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let then = libc::timespec {
                    tv_sec: 1_000_000_000,
                    tv_nsec: 0,
                };
                let times = [then, then];
                let c = std::ffi::CString::new(e.path().as_os_str().as_encoded_bytes()).unwrap();
                // SAFETY: a valid path and two valid timespecs.
                assert_eq!(
                    unsafe { libc::utimensat(libc::AT_FDCWD, c.as_ptr(), times.as_ptr(), 0) },
                    0
                );
            }
        }
        let t = std::time::Instant::now();
        let node = spec.node("successor").unwrap();
        let service = spec.plant_status(&node).expect("created again");
        let publisher = service.publisher_builder().create().unwrap();
        drop(publisher);
        assert!(t.elapsed() < CREATION_WAIT, "{:?}", t.elapsed());
    }

    /// Remove everything under `dir` named with `prefix`, and each node
    /// directory that this left empty (a "dead" node's directory is named by
    /// its id, not the prefix, and would stay behind in the shared root).
    /// Whether anything was removed.
    fn remove_prefixed(dir: &std::path::Path, prefix: &str) -> bool {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return false;
        };
        let mut removed = false;
        for e in rd.flatten() {
            let p = e.path();
            if e.file_name().to_string_lossy().starts_with(prefix) {
                removed |= std::fs::remove_file(&p)
                    .or_else(|_| std::fs::remove_dir_all(&p))
                    .is_ok();
            } else if p.is_dir() && remove_prefixed(&p, prefix) {
                removed = true;
                // Not `nodes/` itself, which other tests' nodes need; and
                // only if nothing of anyone else's is in it.
                if dir.file_name().is_some_and(|n| n == "nodes") {
                    let _ = std::fs::remove_dir(&p);
                }
            }
        }
        removed
    }

    #[test]
    fn new_run_ids_are_valid_and_differ() {
        let a = new_run_id();
        let b = new_run_id();
        assert!(RunSpec::new(&a, 0).is_ok());
        assert_ne!(a, b);
    }
}
