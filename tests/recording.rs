//! `DIR/run.mcap`: every run's samples in one MCAP file that an independent
//! reader accepts, from which `formica report` alone rebuilds the report.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(180);

/// Messages per topic, read with the `mcap` crate's reader, which also
/// checks the file's structure and CRCs and requires its summary (a file
/// not closed properly has none).
pub fn message_counts(path: &Path) -> BTreeMap<String, u64> {
    let bytes = std::fs::read(path).expect("read run.mcap");
    let summary = mcap::Summary::read(&bytes)
        .expect("run.mcap parses")
        .expect("run.mcap has a summary: it was closed");
    let mut counts: BTreeMap<String, u64> = summary
        .channels
        .values()
        .map(|c| (c.topic.clone(), 0))
        .collect();
    for m in mcap::MessageStream::new(&bytes).expect("run.mcap streams") {
        let m = m.expect("a valid message");
        serde_json::from_slice::<serde_json::Value>(&m.data).expect("JSON messages");
        *counts
            .get_mut(&m.channel.topic)
            .expect("a summarised channel") += 1;
    }
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, counts.values().sum::<u64>());
    counts
}

/// The JSON messages of one topic, in the file's order.
fn messages(path: &Path, topic: &str) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).expect("read run.mcap");
    mcap::MessageStream::new(&bytes)
        .expect("run.mcap streams")
        .map(|m| m.expect("a valid message"))
        .filter(|m| m.channel.topic == topic)
        .map(|m| serde_json::from_slice(&m.data).expect("JSON"))
        .collect()
}

/// Validate with Foxglove's Python reader and JSON-schema validation
/// (`tests/tools/validate_mcap.py`): per-topic counts. CI installs the
/// packages and sets `FORMICA_REQUIRE_PY_MCAP=1`; elsewhere a machine
/// without them skips this check (and says so).
fn validate_with_python(path: &Path) -> Option<BTreeMap<String, u64>> {
    let script = util::root().join("tests/tools/validate_mcap.py");
    let o = Command::new("python3").arg(&script).arg(path).output();
    let required = std::env::var_os("FORMICA_REQUIRE_PY_MCAP").is_some();
    let o = match o {
        Ok(o) => o,
        Err(e) if !required => {
            eprintln!("skipping the Python MCAP check: no python3 ({e})");
            return None;
        }
        Err(e) => panic!("python3: {e}"),
    };
    let err = util::stderr(&o);
    if !o.status.success() && err.contains("ModuleNotFoundError") && !required {
        eprintln!("skipping the Python MCAP check: pip install mcap jsonschema ({err})");
        return None;
    }
    assert!(
        o.status.success(),
        "the independent reader rejects {}: {err}",
        path.display()
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("validator JSON");
    Some(
        v["topics"]
            .as_object()
            .expect("topics")
            .iter()
            .map(|(k, n)| (k.clone(), n.as_u64().expect("count")))
            .collect(),
    )
}

#[test]
fn the_recording_holds_every_channel_and_rebuilds_the_same_report() {
    let dir = TempDir::new("mcap");
    let out = dir.join("run");
    let o = util::formica_run(
        &[
            "run",
            "scenarios/paper-test2-one-obstacle.toml",
            "--duration",
            "6",
            "--chaos",
            "kill agent 1 at 2s",
            "--out",
            out.to_str().unwrap(),
            "-q",
        ],
        WATCHDOG,
    );
    assert!(o.status.success(), "{}", util::stderr(&o));
    let mcap = out.join("run.mcap");
    let counts = message_counts(&mcap);
    let ticks = util::metrics(&out)["ticks"].as_u64().unwrap();
    assert_eq!(counts["/world"], ticks);
    for i in 0..3 {
        for what in ["measurement", "setpoint", "obstacles"] {
            let n = counts[&format!("/agent/{i}/{what}")];
            // The camera may publish one frame past the plant's last tick.
            assert!(
                n == ticks || (what == "obstacles" && n == ticks + 1),
                "{what} {i}: {n}"
            );
        }
    }
    assert_eq!(counts["/faults"], 1, "the kill is recorded");
    // Every answered tick carries its own loop latency; a held set point
    // (the killed agent's restart) carries none.
    let sp = messages(&mcap, "/agent/1/setpoint");
    let timed = sp
        .iter()
        .filter(|m| m["loop_ns"].as_u64().is_some_and(|v| v > 0));
    assert!(timed.count() as u64 >= ticks - 100, "per-sample latency");
    assert!(
        sp.iter()
            .all(|m| m["stale"] == false || m["loop_ns"].is_null())
    );
    assert!(counts["/modes"] >= 1, "the avoidance's mode changes");
    assert!(counts["/latency"] >= 3, "the processes' histograms");
    let last = ticks - 1;
    let scenes = last / 10 + 1 + u64::from(!last.is_multiple_of(10));
    assert_eq!(counts["/scene"], scenes, "10 Hz, and the last tick");
    assert_eq!(counts["/run/scenario"], 1);
    assert_eq!(counts["/run/metrics"], 1);
    if let Some(py) = validate_with_python(&mcap) {
        assert_eq!(py, counts, "both readers read the same messages");
    }

    // The report's numbers are the run's metrics.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let m = util::metrics(&out);
    for (key, what) in [
        ("min_separation_m", "min separation"),
        ("min_clearance_m", "min clearance"),
    ] {
        let v = m[key].as_f64().unwrap();
        assert!(
            html.contains(&format!("{what} {v:.3} m")),
            "{what} {v:.3} m not in the summary"
        );
    }
    for a in m["agents"].as_array().unwrap() {
        let id = a["id"].as_u64().unwrap();
        let row = html
            .lines()
            .find(|l| l.starts_with(&format!("<tr><td>{id}</td>")))
            .expect("a row per agent");
        if let Some(e) = a["formation_error_m"]["max"].as_f64() {
            assert!(
                row.contains(&format!("<td>{e:.4}</td>")),
                "agent {id}: {row}"
            );
        }
        let r = a["restarts"].as_u64().unwrap();
        assert!(
            row.ends_with(&format!("<td>{r}</td></tr>")),
            "agent {id}: {row}"
        );
    }
    // The recording alone rebuilds the same report.
    let alone = dir.join("alone");
    std::fs::create_dir_all(&alone).unwrap();
    std::fs::copy(&mcap, alone.join("run.mcap")).unwrap();
    let o = util::formica_run(&["report", alone.to_str().unwrap()], WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    let a = std::fs::read_to_string(out.join("report.html")).unwrap();
    let b = std::fs::read_to_string(alone.join("report.html")).unwrap();
    assert!(
        a == b,
        "the report from run.mcap alone differs from the run's"
    );
}

#[test]
fn ctrl_c_closes_the_recording() {
    let dir = TempDir::new("mcap-int");
    let out = dir.join("run");
    let mut child = util::spawn_realtime("scenarios/paper-test1.toml", &out, &[]);
    util::wait_for_frames(&out, 3, 50);
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > WATCHDOG {
            let _ = child.kill();
            panic!("formica run did not stop on SIGINT");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(!status.success(), "an interrupted run says so");
    let counts = message_counts(&out.join("run.mcap"));
    let ticks = util::metrics(&out)["ticks"].as_u64().unwrap();
    assert!((50..10_000).contains(&ticks), "stopped early: {ticks}");
    assert_eq!(counts["/world"], ticks);
    assert_eq!(counts["/agent/2/setpoint"], ticks);
    if let Some(py) = validate_with_python(&out.join("run.mcap")) {
        assert_eq!(py, counts);
    }
}
