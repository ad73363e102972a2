//! Across hosts, on one machine: two network namespaces joined by a veth
//! pair of the test's own (10.232.N.1 and .2), the second with a private
//! tmpfs on /dev/shm, so that no shared memory is common to the two
//! "hosts" and every sample between them goes through Zenoh. The
//! orchestrator runs in the first, `formica host` in the second.
//!
//! They build formica-multihost (Zenoh: minutes cold), so they run when
//! asked: FORMICA_MULTIHOST=1, or FORMICA_REQUIRE_MULTIHOST=1 (CI), which
//! also makes a machine without root or `ip` a failure instead of a skip.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use crate::util::{self, TempDir};

/// The `formica-multihost` binary, built once.
fn multihost() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let bin = util::formica().with_file_name("formica-multihost");
        let status = Command::new(env!("CARGO"))
            .args(["build", "-q", "-p", "formica-multihost"])
            .current_dir(util::root())
            .status()
            .expect("run cargo build");
        assert!(status.success(), "cargo build -p formica-multihost failed");
        bin
    })
    .clone()
}

fn available() -> bool {
    let required = std::env::var_os("FORMICA_REQUIRE_MULTIHOST").is_some();
    if !required && std::env::var_os("FORMICA_MULTIHOST").is_none() {
        eprintln!(
            "skipped: FORMICA_MULTIHOST=1 runs the multi-host tests (root; builds formica-multihost)"
        );
        return false;
    }
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc::geteuid() } == 0;
    let ip = Command::new("ip")
        .arg("-V")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if root && ip {
        return true;
    }
    assert!(
        !required,
        "FORMICA_REQUIRE_MULTIHOST is set but these tests need root and `ip`"
    );
    eprintln!("skipped: the multi-host tests need root and `ip` (network namespaces)");
    false
}

fn sh(args: &[&str]) {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Two simulated hosts, removed on drop (daemon killed, namespaces and
/// their veth pair deleted).
struct TwoHosts {
    a: String,
    b: String,
    b_ip: String,
    daemon: Option<Child>,
    placement: PathBuf,
    dir: TempDir,
}

impl TwoHosts {
    /// `agents`: which agents fly on host b (`"2"`, `"32-63"`).
    fn new(tag: &str, agents: &str) -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::SeqCst);
        let id = format!("{}{n}", std::process::id() % 100_000);
        let (a, b) = (format!("fmt{id}a"), format!("fmt{id}b"));
        let (va, vb) = (format!("fv{id}a"), format!("fv{id}b"));
        let net = 10 + (std::process::id() % 200) as u32 + n;
        let (a_ip, b_ip) = (format!("10.232.{net}.1"), format!("10.232.{net}.2"));
        let dir = TempDir::new(tag);
        let placement = dir.join("hosts.toml");
        std::fs::write(
            &placement,
            format!(
                "[[host]]\nname = \"b\"\nendpoint = \"tcp/{b_ip}:7447\"\nagents = \"{agents}\"\n"
            ),
        )
        .expect("write hosts.toml");
        let hosts = Self {
            a: a.clone(),
            b: b.clone(),
            b_ip: b_ip.clone(),
            daemon: None,
            placement,
            dir,
        };
        sh(&["ip", "netns", "add", &a]);
        sh(&["ip", "netns", "add", &b]);
        sh(&[
            "ip", "link", "add", &va, "type", "veth", "peer", "name", &vb,
        ]);
        sh(&["ip", "link", "set", &va, "netns", &a]);
        sh(&["ip", "link", "set", &vb, "netns", &b]);
        sh(&[
            "ip",
            "-n",
            &a,
            "addr",
            "add",
            &format!("{a_ip}/24"),
            "dev",
            &va,
        ]);
        sh(&[
            "ip",
            "-n",
            &b,
            "addr",
            "add",
            &format!("{b_ip}/24"),
            "dev",
            &vb,
        ]);
        for (ns, v) in [(&a, &va), (&b, &vb)] {
            sh(&["ip", "-n", ns, "link", "set", "lo", "up"]);
            sh(&["ip", "-n", ns, "link", "set", v, "up"]);
        }
        hosts
    }

    /// Start (or start again) host b's daemon, in its own mount namespace
    /// with a private /dev/shm.
    fn start_daemon(&mut self) {
        let cmd = format!(
            "mount -t tmpfs -o mode=1777 tmpfs /dev/shm && exec {} host --name b --listen tcp/{}:7447",
            multihost().display(),
            self.b_ip
        );
        let child = Command::new("ip")
            .args(["netns", "exec", &self.b, "unshare", "-m", "sh", "-c", &cmd])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start formica host");
        self.daemon = Some(child);
        // Until it listens: in a whole test run on two cores a debug daemon
        // (Zenoh unoptimised) can take longer to start than the 10 s the
        // gateway gives a host to answer, and the run would fail on the
        // test's own race, not on formica.
        let t = Instant::now();
        while !self.listening() {
            assert!(self.daemon_alive(), "formica host exited at start");
            assert!(
                t.elapsed() < Duration::from_secs(120),
                "formica host never listened on {}:7447",
                self.b_ip
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Whether host b's daemon accepts connections yet.
    fn listening(&self) -> bool {
        Command::new("ip")
            .args([
                "netns", "exec", &self.b, "ss", "-Hltn", "sport", "=", ":7447",
            ])
            .output()
            .is_ok_and(|o| !o.stdout.is_empty())
    }

    /// The daemon's /dev/shm: what the run left there.
    fn b_shm(&self) -> String {
        let pid = self.daemon.as_ref().expect("started").id().to_string();
        let out = Command::new("nsenter")
            .args(["-t", &pid, "-m", "ls", "-R", "/dev/shm"])
            .output()
            .expect("nsenter");
        String::from_utf8_lossy(&out.stdout).to_string()
    }

    fn daemon_alive(&mut self) -> bool {
        self.daemon
            .as_mut()
            .is_some_and(|c| c.try_wait().ok().flatten().is_none())
    }

    /// `formica ARGS` on host a, with the watchdog.
    fn formica(&self, args: &[&str], watchdog: Duration) -> Output {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.a])
            .arg(util::formica())
            .args(args)
            .env("RUST_LOG", RUN_LOG);
        util::run_watched(c, watchdog)
    }
}

/// formica's warnings even with `-q`: a hang's (whose answers the plant
/// waited for), a resend's, a gateway's failed publish then reach a failing
/// test's message.
const RUN_LOG: &str = "error,formica=warn,formica_node=warn,formica_multihost=warn";

impl TwoHosts {
    /// `formica run scenarios/paper-test1.toml` in realtime for `seconds`
    /// with `chaos`, on host a, in a thread (the test acts on the hosts
    /// meanwhile).
    fn fly_realtime(
        &self,
        out: &Path,
        seconds: &str,
        chaos: &str,
    ) -> std::thread::JoinHandle<Output> {
        // What these tests check is recovery from the faults they cause,
        // so agent 2 gets 3 s, not 1 s, before silence counts as a hang:
        // once, under two busy loops with the other multi-host tests
        // running, the restarted remote agent went more than 1 s of wall
        // time without an answer reaching home, and the supervisor added
        // a hang of its own to the expected faults.
        let scenario = shipped_with(
            &self.dir,
            "paper-test1.toml",
            "[supervision]\nhang_timeout_ms = 3000",
        );
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.a])
            .arg(util::formica())
            .args(["run"])
            .arg(&scenario)
            .args([
                "-q",
                "--clock",
                "realtime",
                "--duration",
                seconds,
                "--hosts",
            ]);
        c.arg(&self.placement)
            .arg("--out")
            .arg(out)
            .args(["--chaos", chaos])
            .env("RUST_LOG", RUN_LOG);
        std::thread::spawn(move || util::run_watched(c, Duration::from_secs(180)))
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        if let Some(mut d) = self.daemon.take() {
            let _ = d.kill();
            let _ = d.wait();
        }
        let _ = Command::new("ip").args(["netns", "del", &self.a]).status();
        let _ = Command::new("ip").args(["netns", "del", &self.b]).status();
    }
}

/// A copy of the shipped scenario `name` in `dir`, with `extra` (a table
/// the shipped file does not have) appended.
fn shipped_with(dir: &TempDir, name: &str, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string(util::root().join("scenarios").join(name)).expect(name);
    let path = dir.join(name);
    std::fs::write(&path, format!("{text}\n{extra}\n")).expect("write the scenario");
    path
}

fn sha(dir: &Path) -> String {
    util::metrics(dir)["trajectory_sha256"]
        .as_str()
        .expect("trajectory_sha256")
        .to_string()
}

/// The reference: the same scenario stepped in this one process.
fn in_process_sha(scenario: &str, extra: &[&str]) -> String {
    let dir = TempDir::new("mh-ref");
    let out = dir.join("run");
    let mut args = vec!["run", scenario, "--in-process", "-q", "--out"];
    let o = out.display().to_string();
    args.push(&o);
    args.extend(extra);
    let r = util::formica_run(&args, Duration::from_secs(300));
    assert!(r.status.success(), "{}", util::stderr(&r));
    sha(&out)
}

fn assert_nothing_left(hosts: &TwoHosts, out: &Path) {
    util::assert_clean(out);
    let id = util::run_id(out);
    let left = hosts.b_shm();
    assert!(!left.contains(&id), "host b kept: {left}");
    // The daemon removed its copy of the run.
    let b_dir = PathBuf::from(format!(
        "/tmp/formica-{}/hosts/b/{id}",
        // SAFETY: geteuid has no preconditions.
        unsafe { libc::geteuid() }
    ));
    assert!(!b_dir.exists(), "{} left", b_dir.display());
}

/// The same scenario flown by `formica run` on this host alone (its own
/// processes, as across hosts: what `--in-process` cannot do, such as a
/// plant killed and restarted).
fn at_home_sha(scenario: &str, extra: &[&str]) -> String {
    let dir = TempDir::new("mh-home");
    let out = dir.join("run");
    let o = out.display().to_string();
    let mut args = vec!["run", scenario, "-q", "--out", &o];
    args.extend(extra);
    let r = util::formica_run(&args, Duration::from_secs(300));
    assert!(r.status.success(), "{}", util::stderr(&r));
    sha(&out)
}

/// Fly `scenario` in lockstep with `agents` on host b; check its hash
/// against the in-process run and that nothing is left; its metrics.
fn fly_across(tag: &str, scenario: &str, agents: &str, extra: &[&str]) -> serde_json::Value {
    let reference = in_process_sha(scenario, extra);
    fly_across_to(tag, scenario, agents, extra, &reference)
}

/// [`fly_across`], checked against the hash `reference`.
fn fly_across_to(
    tag: &str,
    scenario: &str,
    agents: &str,
    extra: &[&str],
    reference: &str,
) -> serde_json::Value {
    let mut hosts = TwoHosts::new(tag, agents);
    hosts.start_daemon();
    let dir = TempDir::new(&format!("{tag}-run"));
    let out = dir.join("run");
    let o = out.display().to_string();
    let p = hosts.placement.display().to_string();
    let mut args = vec!["run", scenario, "-q", "--out", &o, "--hosts", &p];
    args.extend(extra);
    let r = hosts.formica(&args, Duration::from_secs(300));
    assert!(r.status.success(), "{}", util::stderr(&r));
    let m = util::metrics(&out);
    assert_eq!(
        sha(&out),
        reference,
        "faults {}, deadline misses {}, stale {}, rejected {}; the run said:\n{}",
        m["faults"],
        m["deadline_misses"],
        m["stale_setpoints"],
        m["rejected_samples"],
        util::stderr(&r)
    );
    // The remote agents' own histograms came home, named by their host.
    let files: Vec<String> = std::fs::read_dir(out.join("latency"))
        .expect("latency dir")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .collect();
    let first = agents.split(['-', ',']).next().expect("an id");
    let (there, here) = (format!("b-agent-{first}-"), format!("agent-{first}-"));
    assert!(files.iter().any(|f| f.starts_with(&there)), "{files:?}");
    assert!(!files.iter().any(|f| f.starts_with(&here)), "{files:?}");
    assert_nothing_left(&hosts, &out);
    m
}

#[test]
fn paper_test1_with_agent_2_on_another_host_flies_to_the_in_process_hash() {
    if !available() {
        return;
    }
    let m = fly_across("mh-t1", "scenarios/paper-test1.toml", "2", &[]);
    // Agent 2's measurements went through both gateways: the hop is
    // measured once per tick.
    assert_eq!(
        m["latency_us"]["hop"]["count"].as_u64(),
        Some(10_000),
        "{m}"
    );
}

/// Lockstep through a partition: what the cut dropped, one way or the
/// other, is sent again once it is over (`multihost/src/resend.rs`), so the
/// run flies on to the in-process hash with no deadline missed. Without the
/// resend the plant waits out its deadline and flies on with a held set
/// point.
#[test]
fn a_lockstep_run_through_a_partition_flies_to_the_in_process_hash() {
    if !available() {
        return;
    }
    fly_through_a_partition("mh-cut", "paper-test1.toml");
}

/// The same with obstacles: every robot has a camera, so agent 2's newest
/// frame is sent again with its measurement. (Whether the away gateway
/// also holds back a repeated frame is not seen here: an agent takes the
/// newest frame before its tick, so a frame twice changes nothing.)
#[test]
fn a_lockstep_run_with_cameras_through_a_partition_flies_to_the_in_process_hash() {
    if !available() {
        return;
    }
    fly_through_a_partition("mh-cut-cam", "paper-test3.toml");
}

/// The shipped scenario `name`, agent 2 on host b, 3 s in lockstep with
/// host b cut off at 1 s for 0.5 s: the in-process hash, nothing missed.
fn fly_through_a_partition(tag: &str, name: &str) {
    let dir = TempDir::new(&format!("{tag}-scenario"));
    let scenario = shipped_with(&dir, name, "[timing]\ndeadline_ms = 60000");
    let scenario = scenario.display().to_string();
    // The in-process run has no hosts to cut.
    let reference = in_process_sha(&scenario, &["--duration", "3"]);
    let m = fly_across_to(
        tag,
        &scenario,
        "2",
        &[
            "--duration",
            "3",
            "--chaos",
            "partition host b at 1s for 0.5s",
        ],
        &reference,
    );
    assert_eq!(m["deadline_misses"].as_u64(), Some(0), "{m}");
    let kinds: Vec<&str> = m["faults"]
        .as_array()
        .expect("faults")
        .iter()
        .filter_map(|f| f["kind"].as_str())
        .collect();
    assert_eq!(kinds, ["partition"], "{m}");
}

/// A plant killed in lockstep with agent 2 on host b, restarted, resumed:
/// the run flies to the hash of the same kill with every agent at home,
/// with nothing missed (the resend and its repeat detection,
/// `multihost/src/resend.rs`, change nothing there; what tells a repeat
/// from a restarted plant's sample is unit-tested there).
#[test]
fn a_plant_killed_in_lockstep_across_hosts_flies_to_the_hash_of_the_same_kill_at_home() {
    if !available() {
        return;
    }
    let scenario = "scenarios/paper-test1.toml";
    let args = ["--duration", "3", "--chaos", "kill plant at 1s"];
    let reference = at_home_sha(scenario, &args);
    let m = fly_across_to("mh-kp", scenario, "2", &args, &reference);
    assert_eq!(m["deadline_misses"].as_u64(), Some(0), "{m}");
}

#[test]
fn a_64_agent_swarm_split_half_and_half_flies_to_the_in_process_hash() {
    if !available() {
        return;
    }
    // What is checked is determinism across hosts, not the lockstep
    // deadline, so the plant waits as long as the test itself would. (Two
    // CI failures here, first at the scenario's 5 s and then at 120 s,
    // had the signature of one bug, not of a slow machine: the away
    // gateway's wait for a batch already due was a zero timeout, which
    // iceoryx2 takes as "forever". `services::wait_at_most` is the fix;
    // under two busy loops this test failed 3 times in 23, and passed
    // 25 of 25 after it.)
    let dir = TempDir::new("mh-64-scenario");
    let scenario = shipped_with(&dir, "swarm-64.toml", "[timing]\ndeadline_ms = 120000");
    let m = fly_across(
        "mh-64",
        &scenario.display().to_string(),
        "32-63",
        &["--duration", "4"],
    );
    assert!(
        m["latency_us"]["hop"]["count"]
            .as_u64()
            .is_some_and(|c| c > 0),
        "{m}"
    );
}

/// Realtime across hosts: a remote agent killed, the host cut off for 2 s,
/// then the whole host lost (its daemon SIGKILLed, as a host losing power)
/// and started again. Each is recovered; the hop is reported.
#[test]
fn a_realtime_swarm_across_hosts_survives_a_remote_kill_a_partition_and_a_lost_host() {
    if !available() {
        return;
    }
    let mut hosts = TwoHosts::new("mh-rt", "2");
    hosts.start_daemon();
    let dir = TempDir::new("mh-rt-run");
    let out = dir.join("run");
    let killer = {
        let out = out.clone();
        let pid = hosts.daemon.as_ref().expect("started").id() as i32;
        std::thread::spawn(move || {
            // At about 10 s simulated (paper-test1: 3 robots at 100 Hz).
            util::wait_for_frames(&out, 3, 1000);
            // SAFETY: kill with the pid of the daemon this test started.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        })
    };
    let runner = hosts.fly_realtime(
        &out,
        "18",
        "kill agent 2 at 3s; partition host b at 5s for 2s",
    );
    killer.join().expect("killer");
    let t = Instant::now();
    while hosts.daemon_alive() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "the daemon outlived SIGKILL"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_secs(1));
    hosts.start_daemon();
    let r = runner.join().expect("runner");
    assert!(r.status.success(), "{}", util::stderr(&r));
    let m = util::metrics(&out);
    let faults = m["faults"].as_array().expect("faults");
    let kinds: Vec<&str> = faults
        .iter()
        .map(|f| f["kind"].as_str().unwrap_or(""))
        .collect();
    assert_eq!(
        kinds,
        ["kill", "partition", "crash"],
        "{faults:?}; the run said:\n{}",
        util::stderr(&r)
    );
    for f in faults {
        assert_eq!(f["target"], "agent 2", "{f}");
        assert!(f["rejoined_s"].is_number(), "not rejoined: {f}");
        assert!(f["recovered_s"].is_number(), "formation not restored: {f}");
    }
    // The partition: agent 2 was silent for its 2 s and then answered again.
    assert!(
        faults[1]["rejoin_ms"]
            .as_f64()
            .is_some_and(|ms| ms >= 1900.0),
        "{}",
        faults[1]
    );
    let hop = &m["latency_us"]["hop"];
    assert!(hop["count"].as_u64().is_some_and(|c| c > 500), "{hop}");
    assert!(hop["p50"].as_f64().is_some_and(|p| p > 0.0), "{hop}");
    assert!(
        m["safety"]["contacts"] == 0 && m["safety"]["overlaps"] == 0,
        "{}",
        m["safety"]
    );
    assert_nothing_left(&hosts, &out);
}

#[test]
fn a_placement_or_host_fault_that_cannot_be_is_refused_in_one_line() {
    let dir = TempDir::new("mh-bad");
    let bad = dir.join("hosts.toml");
    std::fs::write(
        &bad,
        "[[host]]\nname = \"b\"\nendpoint = \"tcp/0.0.0.0:7447\"\nagents = \"2\"\n",
    )
    .unwrap();
    let good = dir.join("good.toml");
    std::fs::write(
        &good,
        "[[host]]\nname = \"b\"\nendpoint = \"tcp/10.232.250.2:7447\"\nagents = \"2\"\n",
    )
    .unwrap();
    let out = dir.join("run").display().to_string();
    let (bad, good) = (bad.display().to_string(), good.display().to_string());
    let cases: [(&[&str], &str); 3] = [
        (&["--hosts", &bad], "host[0].endpoint"),
        (
            &["--hosts", "/nonexistent/hosts.toml"],
            "--hosts /nonexistent/hosts.toml",
        ),
        (
            &["--hosts", &good, "--chaos", "kill host c at 1s"],
            "host \"c\" is not one of this run's hosts",
        ),
    ];
    for (extra, want) in cases {
        let mut args = vec!["run", "scenarios/paper-test1.toml", "--out", &out];
        args.extend(extra);
        let r = util::formica_run(&args, Duration::from_secs(60));
        let err = util::stderr(&r);
        assert_eq!(r.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(want), "{extra:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
}

#[test]
fn a_host_whose_daemon_never_answers_stops_the_run_saying_so() {
    if !available() {
        return;
    }
    let _ = multihost();
    let dir = TempDir::new("mh-none");
    let hosts = dir.join("hosts.toml");
    // An address of this test's subnet nobody has: nothing answers there.
    std::fs::write(
        &hosts,
        "[[host]]\nname = \"c\"\nendpoint = \"tcp/10.232.251.9:7447\"\nagents = \"1\"\n",
    )
    .unwrap();
    let out = dir.join("run");
    let r = util::formica_run(
        &[
            "run",
            "scenarios/paper-test1.toml",
            "-q",
            "--out",
            &out.display().to_string(),
            "--hosts",
            &hosts.display().to_string(),
        ],
        Duration::from_secs(120),
    );
    let err = util::stderr(&r);
    assert_eq!(r.status.code(), Some(1), "{err}");
    assert!(
        err.contains("host c (tcp/10.232.251.9:7447) did not answer")
            && err.contains("formica host --name c"),
        "{err}"
    );
    util::assert_clean(&out);
}

/// `kill host b` from the chaos language: its daemon kills the run's
/// processes there and exits; once a daemon runs there again, agent 2
/// rejoins with its slot.
#[test]
fn a_host_killed_on_purpose_rejoins_when_its_daemon_is_back() {
    if !available() {
        return;
    }
    let mut hosts = TwoHosts::new("mh-kill", "2");
    hosts.start_daemon();
    let dir = TempDir::new("mh-kill-run");
    let out = dir.join("run");
    let runner = hosts.fly_realtime(&out, "12", "kill host b at 3s");
    // The daemon exits by itself when the fault lands.
    let t = Instant::now();
    while hosts.daemon_alive() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "kill host b never landed"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let killed = hosts
        .daemon
        .as_mut()
        .expect("started")
        .wait()
        .expect("wait");
    assert_eq!(killed.code(), Some(137), "the daemon's exit: {killed:?}");
    std::thread::sleep(Duration::from_millis(500));
    hosts.start_daemon();
    let r = runner.join().expect("runner");
    assert!(r.status.success(), "{}", util::stderr(&r));
    let m = util::metrics(&out);
    let faults = m["faults"].as_array().expect("faults");
    assert_eq!(
        faults.len(),
        1,
        "one fault, agent 2's: {faults:?}; the run said:\n{}",
        util::stderr(&r)
    );
    let f = &faults[0];
    assert_eq!(
        (f["kind"].as_str(), f["target"].as_str()),
        (Some("kill"), Some("agent 2")),
        "{f}"
    );
    assert!(
        f["rejoined_s"].is_number() && f["recovered_s"].is_number(),
        "{f}"
    );
    assert_nothing_left(&hosts, &out);
}
