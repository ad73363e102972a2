//! `formica bench --across-hosts`: the cross-host hop of a run next to
//! Zenoh's own ping-pong, measured in the same run on the same link.
//!
//! Two simulated hosts as the tests make them: network namespaces joined by
//! a veth pair of our own (10.233.N.1 and .2), the second host's daemon in
//! a mount namespace with a private /dev/shm. First a two-process Zenoh
//! ping-pong across the pair (the same session modes as the gateway path:
//! a router there, a peer here; express, blocking congestion control), then
//! paper-test1 in realtime with agent 2 on the other host, whose
//! `latency_us.hop` is the gateway-to-gateway one-way hop. Everything made
//! is removed at the end, also on failure.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

use crate::zconf::{self, Mode};

#[derive(Debug, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
}

#[derive(Debug, Serialize)]
pub struct HopReport {
    /// Zenoh alone, two processes, one way (half the round trip), µs.
    pub zenoh_ping_us: Percentiles,
    pub zenoh_ping_bytes: usize,
    /// formica's gateway → gateway hop of a realtime run, one way, µs.
    pub gateway_hop_us: Percentiles,
    /// That run's whole loop (plant → agents on both hosts → plant), µs.
    pub loop_us: Percentiles,
    pub run_seconds: f64,
}

/// Namespaces and the processes in them; removed on drop.
struct Pair {
    a: String,
    b: String,
    b_ip: String,
    children: Vec<Child>,
}

impl Pair {
    fn new() -> Result<Self> {
        let id = std::process::id() % 100_000;
        let (a, b) = (format!("fmb{id}a"), format!("fmb{id}b"));
        let (va, vb) = (format!("fw{id}a"), format!("fw{id}b"));
        let net = 1 + id % 250;
        let (a_ip, b_ip) = (format!("10.233.{net}.1"), format!("10.233.{net}.2"));
        let pair = Self {
            a: a.clone(),
            b: b.clone(),
            b_ip,
            children: Vec::new(),
        };
        let ip = |args: &[&str]| -> Result<()> {
            let out = Command::new("ip").args(args).output().context("run ip")?;
            if !out.status.success() {
                bail!(
                    "ip {}: {}",
                    args.join(" "),
                    String::from_utf8_lossy(&out.stderr).trim()
                );
            }
            Ok(())
        };
        ip(&["netns", "add", &a])?;
        ip(&["netns", "add", &b])?;
        ip(&["link", "add", &va, "type", "veth", "peer", "name", &vb])?;
        ip(&["link", "set", &va, "netns", &a])?;
        ip(&["link", "set", &vb, "netns", &b])?;
        ip(&["-n", &a, "addr", "add", &format!("{a_ip}/24"), "dev", &va])?;
        ip(&[
            "-n",
            &b,
            "addr",
            "add",
            &format!("{}/24", pair.b_ip),
            "dev",
            &vb,
        ])?;
        for (ns, v) in [(&a, &va), (&b, &vb)] {
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
            ip(&["-n", ns, "link", "set", v, "up"])?;
        }
        Ok(pair)
    }

    fn in_ns(ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program);
        c.stdin(Stdio::null());
        c
    }
}

impl Drop for Pair {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = Command::new("ip").args(["netns", "del", &self.a]).status();
        let _ = Command::new("ip").args(["netns", "del", &self.b]).status();
    }
}

pub fn run(formica: &Path, scenario: &Path, seconds: f64) -> Result<HopReport> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        bail!("--across-hosts makes two network namespaces: it needs root");
    }
    let me = std::env::current_exe()?;
    let mut pair = Pair::new()?;
    let ep = format!("tcp/{}:7447", pair.b_ip);
    // Zenoh alone: an echo there, the pinger here.
    let echo = Pair::in_ns(&pair.b, &me)
        .args(["ping-echo", "--listen", &ep])
        .stdout(Stdio::null())
        .spawn()
        .context("start the Zenoh echo")?;
    pair.children.push(echo);
    let out = Pair::in_ns(&pair.a, &me)
        .args(["ping", "--connect", &ep])
        .stderr(Stdio::inherit())
        .output()
        .context("run the Zenoh ping")?;
    if !out.status.success() {
        bail!("the Zenoh ping-pong failed (exit {:?})", out.status.code());
    }
    let ping: serde_json::Value = serde_json::from_slice(&out.stdout).context("ping's JSON")?;
    let echo = pair.children.pop().expect("pushed");
    drop_child(echo);
    // A run across the pair.
    let daemon_cmd = format!(
        "mount -t tmpfs -o mode=1777 tmpfs /dev/shm && exec {} host --name b --listen {ep} --formica {}",
        me.display(),
        formica.display()
    );
    let daemon = Command::new("ip")
        .args([
            "netns",
            "exec",
            &pair.b,
            "unshare",
            "-m",
            "sh",
            "-c",
            &daemon_cmd,
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .context("start formica host")?;
    pair.children.push(daemon);
    let dir = std::env::temp_dir().join(format!("formica-bench-hosts-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir)?;
    let result = (|| -> Result<HopReport> {
        let hosts = dir.join("hosts.toml");
        std::fs::write(
            &hosts,
            format!("[[host]]\nname = \"b\"\nendpoint = \"{ep}\"\nagents = \"2\"\n"),
        )?;
        let run_dir = dir.join("run");
        let status = Pair::in_ns(&pair.a, formica)
            .arg("run")
            .arg(scenario)
            .args([
                "-q",
                "--clock",
                "realtime",
                "--duration",
                &seconds.to_string(),
            ])
            .arg("--out")
            .arg(&run_dir)
            .arg("--hosts")
            .arg(&hosts)
            .status()
            .context("run formica")?;
        if !status.success() {
            bail!("the run across hosts failed (exit {:?})", status.code());
        }
        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(run_dir.join("metrics.json")).context("metrics.json")?,
        )?;
        let pct = |v: &serde_json::Value| Percentiles {
            p50: v["p50"].as_f64().unwrap_or(f64::NAN),
            p99: v["p99"].as_f64().unwrap_or(f64::NAN),
        };
        Ok(HopReport {
            zenoh_ping_us: pct(&ping),
            zenoh_ping_bytes: ping["bytes"].as_u64().unwrap_or(0) as usize,
            gateway_hop_us: pct(&m["latency_us"]["hop"]),
            loop_us: pct(&m["latency_us"]["loop"]),
            run_seconds: seconds,
        })
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn drop_child(mut c: Child) {
    let _ = c.kill();
    let _ = c.wait();
}

/// The key a ping and its echo use.
const PING: &str = "formica/bench/ping";
const PONG: &str = "formica/bench/pong";

/// Echo every ping until killed (a router, as a host's daemon is).
pub fn echo(listen: &str) -> Result<()> {
    let z = zconf::open(Mode::Router, &[listen.to_string()], &[])?;
    let pong = z
        .declare_publisher(PONG)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = z
        .declare_subscriber(PING)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    while !formica_node::signals::terminated() {
        if let Ok(Some(s)) = sub.recv_timeout(Duration::from_millis(200)) {
            let _ = pong.put(s.payload().clone()).wait();
        }
    }
    Ok(())
}

/// Ping `connect` `count` times with `bytes`-byte payloads (a peer, as the
/// home gateway is); print the one-way p50/p99 (µs) as JSON.
pub fn ping(connect: &str, count: usize, bytes: usize) -> Result<()> {
    let z = zconf::open(Mode::Peer, &[], &[connect.to_string()])?;
    let ping = z
        .declare_publisher(PING)
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sub = z
        .declare_subscriber(PONG)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let payload = vec![0u8; bytes];
    // Until the echo answers (its session and routes are up).
    let t = Instant::now();
    loop {
        let _ = ping.put(payload.clone()).wait();
        if let Ok(Some(_)) = sub.recv_timeout(Duration::from_millis(100)) {
            break;
        }
        if t.elapsed() > Duration::from_secs(20) {
            bail!("no echo from {connect} within 20 s");
        }
    }
    while let Ok(Some(_)) = sub.try_recv() {}
    let mut one_way_us = Vec::with_capacity(count);
    for _ in 0..count {
        let t = Instant::now();
        ping.put(payload.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        match sub.recv_timeout(Duration::from_secs(2)) {
            Ok(Some(_)) => one_way_us.push(t.elapsed().as_secs_f64() * 1e6 / 2.0),
            _ => bail!("a pong was lost"),
        }
    }
    one_way_us.sort_by(f64::total_cmp);
    let q = |p: f64| one_way_us[((one_way_us.len() - 1) as f64 * p).round() as usize];
    println!(
        "{}",
        serde_json::json!({"p50": q(0.5), "p99": q(0.99), "count": count, "bytes": bytes})
    );
    let _ = z.close().wait();
    Ok(())
}

/// Where `formica` is: beside this program.
pub fn formica_beside(me: &Path) -> PathBuf {
    me.with_file_name("formica")
}
