//! The raw iceoryx2 floor: what one hop costs on this machine before formica
//! adds anything of its own.
//!
//! formica's hop (plant publishes a measurement, wakes the agent, the agent
//! answers with a set point and wakes the plant) is built from exactly two
//! iceoryx2 primitives: a publish-subscribe sample and an event notification
//! that a blocked WaitSet wakes on. The figures here time those primitives
//! alone, between two threads ping-ponging a fixed `Payload` of
//! [`PAYLOAD_BYTES`] bytes, so that a formica latency can be read as "floor
//! plus overhead" instead of as an absolute number that says as much about the
//! machine as about the code:
//!
//! - `pubsub_busy_one_way_us`: both ends spin on `receive()`, pinned to
//!   different CPUs. Half of a round trip; no syscall and no scheduler is on
//!   the path, so this is the shared-memory cost itself and the lowest any
//!   hop could go.
//! - `event_round_trip_same_core_us`: sample plus `notify()`, the receiver
//!   blocked in a WaitSet, both ends pinned to one CPU. Every hop is a wake-up
//!   and a context switch, which is what a swarm with more processes than
//!   cores pays.
//! - `event_round_trip_cross_core_us`: the same with the ends on two CPUs: a
//!   cross-CPU wake-up instead of a context switch. NaN (`null` in JSON), with
//!   a note, when the process may use only one CPU.
//! - `uds_round_trip_us`: a blocking Unix-domain-socket ping-pong of the same
//!   bytes, pinned like the cross-core figure (one CPU if that is all there
//!   is). It is the price of the plain kernel IPC that zero-copy is meant to
//!   beat; an event round trip near it says the wake-up, not the copy,
//!   dominates.
//!
//! Every figure is a median over `iterations` round trips after a warm-up of
//! `iterations / 10`, with the p99 beside it; one-way is round trip / 2, since
//! the two ends share no clock that could time one direction alone.
//!
//! Each call lives in its own iceoryx2 world (file prefix `fm_<run_prefix>_`,
//! services `formica/<run_prefix>/floor/...`), so it can run beside a live
//! formation or a parallel test, and leaves nothing in `/dev/shm` behind.
//! Every wait is bounded: a peer that stops answering turns into an error
//! within [`PEER_TIMEOUT`], never a hung bench.

use std::hint;
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail, ensure};
use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

type Ipc = ipc::Service;

/// Medians of the floor, and how they were measured. Times in µs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Floor {
    /// Size of the sample every figure moves ([`PAYLOAD_BYTES`]).
    pub payload_bytes: usize,
    /// Median one-way latency (round trip / 2), both ends busy polling.
    pub pubsub_busy_one_way_us: f64,
    /// Median round trip, sample + event, WaitSet receivers on one CPU.
    pub event_round_trip_same_core_us: f64,
    /// Median round trip, sample + event, WaitSet receivers on two CPUs;
    /// NaN if only one CPU is available.
    pub event_round_trip_cross_core_us: f64,
    /// Median round trip of a blocking Unix-domain-socket ping-pong.
    pub uds_round_trip_us: f64,
    /// Timed round trips per figure (warm-up excluded).
    pub samples: usize,
    /// The same four figures at the 99th percentile.
    pub p99: FloorP99,
    /// Where the measurement had to deviate from the plan (CPU pinning), so a
    /// reader knows which figures are not what their names promise.
    pub notes: Vec<String>,
}

/// The p99 of each [`Floor`] figure. Times in µs.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FloorP99 {
    pub pubsub_busy_one_way_us: f64,
    pub event_round_trip_same_core_us: f64,
    pub event_round_trip_cross_core_us: f64,
    pub uds_round_trip_us: f64,
}

/// The bench sample: 88 bytes, between formica's 64-byte set point and its
/// larger measurements, so the floor moves a message of formica's size.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
struct Payload {
    /// `header[0]` is the sequence number the echo must carry back.
    header: [u64; 4],
    body: [u8; 56],
}

/// Bytes moved per message in every figure.
pub const PAYLOAD_BYTES: usize = core::mem::size_of::<Payload>();
const _: () = assert!(PAYLOAD_BYTES == 88);

/// How long one end waits for the other before giving up on the figure.
pub const PEER_TIMEOUT: Duration = Duration::from_secs(1);

/// How long one end waits for the other to open its ports: generous, as
/// creating shared memory on a loaded machine is slow and happens once.
const STARTUP_TIMEOUT: Duration = Duration::from_secs(10);

/// How often a blocked WaitSet looks up to see whether its peer has failed;
/// short, so a failure ends the measurement well before [`PEER_TIMEOUT`].
const WAIT_SLICE: Duration = Duration::from_millis(100);

/// Busy spins between two looks at the clock: reading it on every spin would
/// add its own cost to the figure being measured.
const SPINS_PER_CHECK: u32 = 1024;

/// Measures the floor: `iterations` timed round trips per figure after a
/// warm-up of `iterations / 10`, in iceoryx2 files and services scoped by
/// `run_prefix` (which must be valid in a file name).
pub fn measure(iterations: usize, run_prefix: &str) -> Result<Floor> {
    ensure!(iterations > 0, "floor: iterations must be > 0, got 0");
    let mut config = Config::default();
    // The user's own iceoryx2 root, as every run's (see formica_node::services).
    let root = format!("{}/", formica_node::services::iceoryx2_root()?.display());
    config.global.set_root_path(
        &iceoryx2::prelude::Path::new(root.as_bytes())
            .map_err(|e| anyhow!("floor: iceoryx2 root {root}: {e:?}"))?,
    );
    config.global.prefix = FileName::new(format!("fm_{run_prefix}_").as_bytes())
        .map_err(|e| anyhow!("floor: run prefix {run_prefix:?} is not a valid file name: {e:?}"))?;
    let world = World {
        config,
        run_prefix: run_prefix.to_string(),
        warmup: iterations / 10,
        iterations,
    };

    let floor = world.measure();
    // The node counter segment outlives every node by design (it keeps node
    // ids unique for the life of a domain), so the domain this call owns
    // would otherwise leave it in /dev/shm for good.
    // SAFETY: every node of this domain lived on a thread of `world.measure`,
    // all joined by now, and the domain is this call's own (its prefix is
    // the caller's unique `run_prefix`), so no other node can be using it.
    let removed = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&world.config) };
    let mut floor = floor.context("floor")?;
    if let Err(e) = removed {
        floor.notes.push(format!(
            "could not remove the node counter segment of fm_{run_prefix}_: {e:?}"
        ));
    }
    Ok(floor)
}

/// How a receiver learns that the next sample is there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wake {
    /// Spin on `receive()`.
    Spin,
    /// Block in a WaitSet on the sender's notification.
    Event,
}

/// What both ends of every figure share.
#[derive(Debug)]
struct World {
    config: Config,
    run_prefix: String,
    warmup: usize,
    iterations: usize,
}

impl World {
    /// All four figures, with a note wherever pinning fell short.
    fn measure(&self) -> Result<Floor> {
        let mut notes = Vec::new();
        let cpus = allowed_cpus().context("read CPU affinity")?;
        let first = cpus[0];
        let second = cpus.get(1).copied();
        let apart = match second {
            Some(second) => (first, second),
            None => {
                notes.push(format!(
                    "only CPU {first} is available: busy polling and the socket ping-pong \
                     shared it, the cross-core event figure was skipped"
                ));
                (first, first)
            }
        };

        // A figure that times out on a loaded machine is tried once more,
        // then reported as failed (NaN, with a note): one bad figure must
        // not throw away the rest of the bench.
        let mut figure = |what: &str, measure: &dyn Fn(u32) -> Result<Vec<u64>>| {
            let mut last = None;
            for attempt in 1..=2 {
                match measure(attempt) {
                    Ok(v) => return Some(v),
                    Err(e) => last = Some(format!("{e:#}")),
                }
            }
            notes.push(format!(
                "{what}: failed twice ({}); reported as NaN",
                last.unwrap_or_default()
            ));
            None
        };
        let busy = figure("busy pub/sub", &|n| {
            self.iceoryx2(&format!("busy-{n}"), apart, Wake::Spin)
        });
        let same = figure("event, same core", &|n| {
            self.iceoryx2(&format!("event-same-{n}"), (first, first), Wake::Event)
        });
        let cross = match second {
            Some(_) => figure("event, cross core", &|n| {
                self.iceoryx2(&format!("event-cross-{n}"), apart, Wake::Event)
            }),
            None => None,
        };
        let uds = figure("unix socket", &|_| self.uds(apart));

        let round_trip = |sorted: &Option<Vec<u64>>, p: f64| {
            sorted.as_deref().map_or(f64::NAN, |s| us(percentile(s, p)))
        };
        Ok(Floor {
            payload_bytes: PAYLOAD_BYTES,
            pubsub_busy_one_way_us: round_trip(&busy, 0.5) / 2.0,
            event_round_trip_same_core_us: round_trip(&same, 0.5),
            event_round_trip_cross_core_us: round_trip(&cross, 0.5),
            uds_round_trip_us: round_trip(&uds, 0.5),
            samples: self.iterations,
            p99: FloorP99 {
                pubsub_busy_one_way_us: round_trip(&busy, 0.99) / 2.0,
                event_round_trip_same_core_us: round_trip(&same, 0.99),
                event_round_trip_cross_core_us: round_trip(&cross, 0.99),
                uds_round_trip_us: round_trip(&uds, 0.99),
            },
            notes,
        })
    }

    fn total(&self) -> usize {
        self.warmup + self.iterations
    }

    fn service(&self, figure: &str, leg: &str) -> Result<ServiceName> {
        let name = format!("formica/{}/floor/{figure}/{leg}", self.run_prefix);
        ServiceName::new(&name).map_err(|e| anyhow!("service name {name:?}: {e:?}"))
    }

    fn node(&self, name: &str) -> Result<Node<Ipc>> {
        NodeBuilder::new()
            .name(&NodeName::new(name).map_err(|e| anyhow!("node name {name:?}: {e:?}"))?)
            .config(&self.config)
            // The bench runs inside `formica`, whose own handler owns SIGINT
            // and SIGTERM; iceoryx2's would swallow them.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .with_context(|| format!("create node {name}"))
    }

    /// Sorted round trips (ns) of an iceoryx2 ping-pong, ends pinned to
    /// `cpus`.
    fn iceoryx2(&self, figure: &str, cpus: (usize, usize), wake: Wake) -> Result<Vec<u64>> {
        let share_cpu = cpus.0 == cpus.1;
        pair(
            cpus,
            |link| self.ping(figure, wake, share_cpu, link),
            |link| self.pong(figure, wake, share_cpu, link),
        )
    }

    /// The timing end: creates every service (so the two threads never race
    /// to create the same one), publishes, and times until the echo is back.
    fn ping(&self, figure: &str, wake: Wake, share_cpu: bool, link: &Link) -> Result<Vec<u64>> {
        let node = self.node("floor-ping")?;
        let services = self.services(&node, figure)?;
        let ends = Ends::new(&services, Side::Ping)?;
        let waitset = waitset()?;
        let _guard = waitset
            .attach_notification(&ends.listener)
            .context("attach pong listener")?;
        link.reach(Stage::ServicesUp);
        link.await_stage(Stage::PeerReady, "pong end to open its ports")?;

        let mut round_trips = Vec::with_capacity(self.iterations);
        let mut payload = Payload {
            header: [0; 4],
            body: [0xa5; 56],
        };
        for i in 0..self.total() {
            let seq = i as u64;
            payload.header[0] = seq;
            let t0 = Instant::now();
            ends.send(payload, wake)?;
            let echo = |s: &Subscriber<Ipc, Payload, ()>| -> Result<Option<()>> {
                Ok(s.receive()
                    .context("receive pong")?
                    .filter(|sample| sample.payload().header[0] == seq)
                    .map(|_| ()))
            };
            ends.receive(wake, share_cpu, &waitset, link, "pong", echo)?;
            let dt = t0.elapsed();
            if i >= self.warmup {
                round_trips.push(u64::try_from(dt.as_nanos()).unwrap_or(u64::MAX));
            }
        }
        round_trips.sort_unstable();
        Ok(round_trips)
    }

    /// The echo end: sends back whatever arrives.
    fn pong(&self, figure: &str, wake: Wake, share_cpu: bool, link: &Link) -> Result<()> {
        link.await_stage(Stage::ServicesUp, "ping end to create the services")?;
        let node = self.node("floor-pong")?;
        let services = self.services(&node, figure)?;
        let ends = Ends::new(&services, Side::Pong)?;
        let waitset = waitset()?;
        let _guard = waitset
            .attach_notification(&ends.listener)
            .context("attach ping listener")?;
        link.reach(Stage::PeerReady);

        for _ in 0..self.total() {
            let any = |s: &Subscriber<Ipc, Payload, ()>| -> Result<Option<Payload>> {
                Ok(s.receive()
                    .context("receive ping")?
                    .map(|sample| *sample.payload()))
            };
            let payload = ends.receive(wake, share_cpu, &waitset, link, "ping", any)?;
            ends.send(payload, wake)?;
        }
        Ok(())
    }

    fn services(&self, node: &Node<Ipc>, figure: &str) -> Result<Services> {
        let pubsub = |leg: &str| -> Result<PubSub> {
            node.service_builder(&self.service(figure, leg)?)
                .publish_subscribe::<Payload>()
                .open_or_create()
                .with_context(|| format!("open {leg} service"))
        };
        let event = |leg: &str| -> Result<event::PortFactory<Ipc>> {
            node.service_builder(&self.service(figure, leg)?)
                .event()
                .open_or_create()
                .with_context(|| format!("open {leg} service"))
        };
        Ok(Services {
            ping: pubsub("ping")?,
            pong: pubsub("pong")?,
            ping_wake: event("ping-wake")?,
            pong_wake: event("pong-wake")?,
        })
    }

    /// Sorted round trips (ns) of a blocking socket ping-pong.
    fn uds(&self, cpus: (usize, usize)) -> Result<Vec<u64>> {
        let (a, b) = UnixStream::pair().context("socketpair")?;
        for s in [&a, &b] {
            // A peer that died closes its end (EOF); one that hangs is
            // caught by the timeout.
            s.set_read_timeout(Some(PEER_TIMEOUT))
                .context("set socket timeout")?;
        }
        let total = self.total();
        pair(
            cpus,
            move |_| {
                let mut a = a;
                let mut buf = [0xa5u8; PAYLOAD_BYTES];
                let mut round_trips = Vec::with_capacity(self.iterations);
                for i in 0..total {
                    buf[..8].copy_from_slice(&(i as u64).to_ne_bytes());
                    let t0 = Instant::now();
                    a.write_all(&buf).context("write ping")?;
                    a.read_exact(&mut buf).context("read pong")?;
                    let dt = t0.elapsed();
                    ensure!(
                        buf[..8] == (i as u64).to_ne_bytes(),
                        "pong carried the wrong sequence number"
                    );
                    if i >= self.warmup {
                        round_trips.push(u64::try_from(dt.as_nanos()).unwrap_or(u64::MAX));
                    }
                }
                round_trips.sort_unstable();
                Ok(round_trips)
            },
            move |_| {
                let mut b = b;
                let mut buf = [0u8; PAYLOAD_BYTES];
                for _ in 0..total {
                    b.read_exact(&mut buf).context("read ping")?;
                    b.write_all(&buf).context("write pong")?;
                }
                Ok(())
            },
        )
    }
}

type PubSub = publish_subscribe::PortFactory<Ipc, Payload, ()>;

/// One figure's four services, seen from one node.
#[derive(Debug)]
struct Services {
    ping: PubSub,
    pong: PubSub,
    ping_wake: event::PortFactory<Ipc>,
    pong_wake: event::PortFactory<Ipc>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Ping,
    Pong,
}

/// One thread's ports: it sends on its own leg and listens on the other.
/// The event ports exist in the busy figure too, unused, so both figures
/// open the same services and differ only in how the receiver waits.
#[derive(Debug)]
struct Ends {
    publisher: Publisher<Ipc, Payload, ()>,
    subscriber: Subscriber<Ipc, Payload, ()>,
    notifier: Notifier<Ipc>,
    listener: Listener<Ipc>,
}

impl Ends {
    fn new(s: &Services, side: Side) -> Result<Self> {
        let (out, into, out_wake, into_wake) = match side {
            Side::Ping => (&s.ping, &s.pong, &s.ping_wake, &s.pong_wake),
            Side::Pong => (&s.pong, &s.ping, &s.pong_wake, &s.ping_wake),
        };
        Ok(Self {
            publisher: out.publisher_builder().create().context("publisher")?,
            subscriber: into.subscriber_builder().create().context("subscriber")?,
            notifier: out_wake.notifier_builder().create().context("notifier")?,
            listener: into_wake.listener_builder().create().context("listener")?,
        })
    }

    fn send(&self, payload: Payload, wake: Wake) -> Result<()> {
        self.publisher.send_copy(payload).context("publish")?;
        if wake == Wake::Event {
            self.notifier.notify().context("notify")?;
        }
        Ok(())
    }

    /// Waits, the way `wake` says, until `take` yields; errors when the peer
    /// failed or stayed silent for [`PEER_TIMEOUT`].
    fn receive<T>(
        &self,
        wake: Wake,
        share_cpu: bool,
        waitset: &WaitSet<Ipc>,
        link: &Link,
        what: &str,
        take: impl Fn(&Subscriber<Ipc, Payload, ()>) -> Result<Option<T>>,
    ) -> Result<T> {
        // The clock is read only once the first attempt missed, so the fast
        // path times the primitives and not the timeout bookkeeping.
        let mut since: Option<Instant> = None;
        let mut spins = 0u32;
        loop {
            match wake {
                Wake::Spin => {
                    if let Some(v) = take(&self.subscriber)? {
                        return Ok(v);
                    }
                    if share_cpu {
                        // Spinning on the peer's only CPU would starve it
                        // until the scheduler's tick.
                        thread::yield_now();
                    } else {
                        hint::spin_loop();
                    }
                    spins += 1;
                    if spins < SPINS_PER_CHECK {
                        continue;
                    }
                    spins = 0;
                }
                Wake::Event => {
                    waitset
                        .wait_and_process_once_with_timeout(
                            |_| CallbackProgression::Continue,
                            WAIT_SLICE,
                        )
                        .with_context(|| format!("wait for {what}"))?;
                    // Consume the notification, or the next wait would return
                    // at once and the figure would turn into busy polling.
                    self.listener
                        .try_wait(|_| {})
                        .with_context(|| format!("drain {what} listener"))?;
                    if let Some(v) = take(&self.subscriber)? {
                        return Ok(v);
                    }
                }
            }
            let since = *since.get_or_insert_with(Instant::now);
            link.check(since, PEER_TIMEOUT, what)?;
        }
    }
}

fn waitset() -> Result<WaitSet<Ipc>> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .context("create waitset")
}

/// Start-up order between the two threads, and who failed first.
#[derive(Debug, Default)]
struct Link {
    stage: AtomicUsize,
    /// 0: nobody; otherwise the [`Side`] that failed first, whose error is
    /// the one worth reporting (the other only saw its peer vanish).
    failed: AtomicU8,
}

#[derive(Debug, Clone, Copy)]
enum Stage {
    /// The ping end created every service: the pong end may open them.
    ServicesUp = 1,
    /// The pong end's ports exist: a sample sent now is not lost.
    PeerReady = 2,
}

impl Link {
    fn reach(&self, stage: Stage) {
        self.stage.store(stage as usize, Ordering::Release);
    }

    fn await_stage(&self, stage: Stage, what: &str) -> Result<()> {
        let since = Instant::now();
        while self.stage.load(Ordering::Acquire) < stage as usize {
            self.check(since, STARTUP_TIMEOUT, what)?;
            thread::sleep(Duration::from_micros(100));
        }
        Ok(())
    }

    fn check(&self, since: Instant, timeout: Duration, what: &str) -> Result<()> {
        if self.failed.load(Ordering::Acquire) != 0 {
            bail!("gave up waiting for {what}: the peer thread failed");
        }
        if since.elapsed() > timeout {
            bail!("no {what} within {timeout:?}: the peer stopped answering");
        }
        Ok(())
    }

    fn fail(&self, side: Side) {
        let code = match side {
            Side::Ping => 1,
            Side::Pong => 2,
        };
        let _ = self
            .failed
            .compare_exchange(0, code, Ordering::AcqRel, Ordering::Acquire);
    }
}

/// Runs `ping` and `pong` on two threads pinned to `cpus` and returns what
/// `ping` measured, or the error of the side that failed first.
fn pair<P, Q>(cpus: (usize, usize), ping: P, pong: Q) -> Result<Vec<u64>>
where
    P: FnOnce(&Link) -> Result<Vec<u64>> + Send,
    Q: FnOnce(&Link) -> Result<()> + Send,
{
    let link = &Link::default();
    let (ping_result, pong_result) = thread::scope(|scope| {
        let ping_thread = thread::Builder::new()
            .name("floor-ping".into())
            .spawn_scoped(scope, move || guarded(link, Side::Ping, cpus.0, ping));
        let pong_thread = thread::Builder::new()
            .name("floor-pong".into())
            .spawn_scoped(scope, move || guarded(link, Side::Pong, cpus.1, pong));
        (join(ping_thread), join(pong_thread))
    });
    match (ping_result, pong_result) {
        (Ok(v), Ok(())) => Ok(v),
        (Err(e), Ok(())) => Err(e.context("ping end")),
        (Ok(_), Err(e)) => Err(e.context("pong end")),
        (Err(ping), Err(pong)) => Err(if link.failed.load(Ordering::Acquire) == 2 {
            pong.context("pong end")
        } else {
            ping.context("ping end")
        }),
    }
}

/// One end's thread body: pinned first, and on failure it tells the peer,
/// which would otherwise wait out its timeout.
fn guarded<T>(
    link: &Link,
    side: Side,
    cpu: usize,
    body: impl FnOnce(&Link) -> Result<T>,
) -> Result<T> {
    let r = pin_current_thread(cpu).and_then(|()| body(link));
    if r.is_err() {
        link.fail(side);
    }
    r
}

fn join<T>(spawned: std::io::Result<thread::ScopedJoinHandle<'_, Result<T>>>) -> Result<T> {
    spawned
        .context("spawn thread")?
        .join()
        .map_err(|_| anyhow!("thread panicked"))?
}

/// The CPUs this thread may run on, lowest first; never empty.
fn allowed_cpus() -> Result<Vec<usize>> {
    // SAFETY: cpu_set_t is a plain bit array, for which all-zero is the
    // empty set.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    // SAFETY: pid 0 is the calling thread; the size passed is the size of
    // the set the kernel writes into.
    let rc =
        unsafe { libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(std::io::Error::last_os_error().into());
    }
    let cpus: Vec<usize> = (0..libc::CPU_SETSIZE as usize)
        // SAFETY: every index is below CPU_SETSIZE, inside the set.
        .filter(|&cpu| unsafe { libc::CPU_ISSET(cpu, &set) })
        .collect();
    ensure!(!cpus.is_empty(), "the affinity mask allows no CPU");
    Ok(cpus)
}

/// Pins the calling thread to `cpu`, so the same-core and cross-core figures
/// are what their names say rather than whatever the scheduler chose.
fn pin_current_thread(cpu: usize) -> Result<()> {
    ensure!(
        cpu < libc::CPU_SETSIZE as usize,
        "CPU {cpu} is beyond the affinity mask"
    );
    // SAFETY: as in `allowed_cpus`; all-zero is the empty set.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    // SAFETY: `cpu` is below CPU_SETSIZE (checked above).
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: pid 0 is the calling thread; the set outlives the call.
    let rc = unsafe { libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc != 0 {
        return Err(anyhow!(std::io::Error::last_os_error()).context(format!("pin to CPU {cpu}")));
    }
    Ok(())
}

/// Nearest-rank percentile of an ascending, non-empty slice: an observed
/// value, never an interpolation between two.
fn percentile(sorted: &[u64], p: f64) -> u64 {
    let rank = (p * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1_000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_is_nearest_rank() {
        let v: Vec<u64> = (1..=100).collect();
        assert_eq!(percentile(&v, 0.5), 50);
        assert_eq!(percentile(&v, 0.99), 99);
        assert_eq!(percentile(&v, 1.0), 100);
        assert_eq!(percentile(&[7], 0.5), 7);
        assert_eq!(percentile(&[1, 2], 0.0), 1);
    }

    #[test]
    fn every_figure_is_measured_and_nothing_is_left_behind() {
        let prefix = format!("floortest{}", std::process::id());
        let floor = measure(200, &prefix).expect("floor measures");

        assert_eq!(floor.payload_bytes, 88);
        assert_eq!(floor.samples, 200);
        let one_cpu = allowed_cpus().unwrap().len() < 2;
        let figures = [
            (
                "busy",
                floor.pubsub_busy_one_way_us,
                floor.p99.pubsub_busy_one_way_us,
            ),
            (
                "same core",
                floor.event_round_trip_same_core_us,
                floor.p99.event_round_trip_same_core_us,
            ),
            ("uds", floor.uds_round_trip_us, floor.p99.uds_round_trip_us),
        ];
        for (name, median, p99) in figures {
            assert!(median.is_finite() && median > 0.0, "{name}: {median}");
            assert!(p99.is_finite() && p99 >= median, "{name}: {p99} < {median}");
        }
        let (cross, cross_p99) = (
            floor.event_round_trip_cross_core_us,
            floor.p99.event_round_trip_cross_core_us,
        );
        if one_cpu {
            assert!(cross.is_nan() && !floor.notes.is_empty());
        } else {
            assert!(cross.is_finite() && cross > 0.0, "cross core: {cross}");
            assert!(cross_p99.is_finite() && cross_p99 >= cross);
        }

        let marker = format!("fm_{prefix}_");
        let root = formica_node::services::iceoryx2_root().unwrap();
        for dir in [
            std::path::PathBuf::from("/dev/shm"),
            root.join("nodes"),
            root.join("services"),
        ] {
            let left: Vec<_> = std::fs::read_dir(&dir)
                .into_iter()
                .flatten()
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().contains(&marker))
                .map(|e| e.path())
                .collect();
            assert!(
                left.is_empty(),
                "left behind in {}: {left:?}",
                dir.display()
            );
        }
    }

    /// A world of its own, removed again like `measure` removes its own.
    fn world(prefix: &str, iterations: usize) -> World {
        let mut config = Config::default();
        config.global.prefix = FileName::new(format!("fm_{prefix}_").as_bytes()).unwrap();
        World {
            config,
            run_prefix: prefix.to_string(),
            warmup: 0,
            iterations,
        }
    }

    #[test]
    fn a_silent_peer_is_an_error_not_a_hang() {
        let cpu = allowed_cpus().unwrap()[0];
        for (figure, wake) in [("spin", Wake::Spin), ("event", Wake::Event)] {
            let prefix = format!("floorsilent{}{figure}", std::process::id());
            // The echo end stops answering halfway.
            let (long, short) = (world(&prefix, 20), world(&prefix, 10));
            let result = pair(
                (cpu, cpu),
                |link| long.ping(figure, wake, true, link),
                |link| short.pong(figure, wake, true, link),
            );
            // SAFETY: both threads of this world are joined.
            unsafe { iceoryx2::testing::remove_global_mgmt_segment::<Ipc>(&long.config) }.unwrap();
            let e = format!("{:#}", result.expect_err("ping must give up"));
            assert!(e.contains("stopped answering"), "{figure}: {e}");
        }
    }

    #[test]
    fn the_first_failure_is_the_one_reported() {
        let cpu = allowed_cpus().unwrap()[0];
        let result = pair(
            (cpu, cpu),
            |link| {
                link.await_stage(Stage::PeerReady, "pong")?;
                Ok(Vec::new())
            },
            |_| bail!("pong broke"),
        );
        let e = format!("{:#}", result.unwrap_err());
        assert!(e.starts_with("pong end: pong broke"), "{e}");
    }

    #[test]
    fn zero_iterations_is_an_error_not_a_panic() {
        assert!(measure(0, "floorzero").is_err());
    }
}
