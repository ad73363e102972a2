//! Supervision and chaos end to end: faults on purpose, restarts, slot
//! recovery, misbehaving fixtures, and nothing left behind.

use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(240);

fn assert_clean(dir: &TempDir) {
    util::assert_clean(dir.path())
}

/// A run that flew to its end: exit 0, or 4 when some fault was never
/// recovered from (what `metrics.json` then counts).
fn run_flown(args: &[&str], dir: &TempDir) -> serde_json::Value {
    let out = dir.path().display().to_string();
    let mut a = vec!["run"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--out", &out, "-q"]);
    let o = util::formica_run(&a, WATCHDOG);
    let m = util::metrics(dir.path());
    let unrecovered = m["unrecovered"].as_u64().unwrap_or(0);
    let want = if unrecovered > 0 { 4 } else { 0 };
    assert_eq!(
        o.status.code(),
        Some(want),
        "formica {a:?}: {}",
        util::stderr(&o)
    );
    assert_eq!(m["outcome"], "completed");
    assert_clean(dir);
    m
}

fn run_ok(args: &[&str], dir: &TempDir) -> serde_json::Value {
    let out = dir.path().display().to_string();
    let mut a = vec!["run"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--out", &out, "-q"]);
    let o = util::formica_run(&a, WATCHDOG);
    assert!(o.status.success(), "formica {a:?}: {}", util::stderr(&o));
    assert_clean(dir);
    util::metrics(dir.path())
}

/// Bytes per robot per frame of trajectory.bin (format 5, plant_sim::record).
const ROBOT_BYTES: usize = 152;
const FORMAT: u32 = 5;

/// Positions per frame from trajectory.bin (format in plant_sim::record).
fn positions(dir: &TempDir) -> Vec<(u64, Vec<[f64; 2]>)> {
    let b = std::fs::read(dir.join("trajectory.bin")).unwrap();
    let version = u32::from_le_bytes(b[4..8].try_into().unwrap());
    assert_eq!(
        version, FORMAT,
        "trajectory.bin format changed: update ROBOT_BYTES"
    );
    let n = u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize;
    let frame = 8 + n * ROBOT_BYTES;
    b[24..]
        .chunks_exact(frame)
        .map(|f| {
            let tick = u64::from_le_bytes(f[..8].try_into().unwrap());
            let p = (0..n)
                .map(|r| {
                    let o = 8 + r * ROBOT_BYTES;
                    let v = |k: usize| {
                        f64::from_le_bytes(f[o + 8 * k..o + 8 * k + 8].try_into().unwrap())
                    };
                    [v(0), v(1)]
                })
                .collect();
            (tick, p)
        })
        .collect()
}

#[test]
fn killed_agents_get_their_slot_back() {
    // The master dies at 30 s, past its second waypoint: if it lost its slot
    // it would head back to waypoint 0 and miss the lap.
    let dir = TempDir::new("slot");
    let m = run_ok(
        &[
            "scenarios/paper-test1.toml",
            "--chaos",
            "kill agent 0 at 30s; kill agent 1 at 40s; kill agent 2 at 50s",
        ],
        &dir,
    );
    let faults = m["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 3, "{faults:?}");
    for f in faults {
        assert!(f["rejoined_s"].is_f64(), "{f}");
        assert!(f["recovered_s"].is_f64(), "not recovered: {f}");
    }
    assert_eq!(m["restarts"], 3);
    assert_eq!(m["unrecovered"], 0);
    let lap = m["lap_time_s"]
        .as_f64()
        .expect("the lap is still completed");
    assert!(
        (lap - 73.77).abs() < 3.0,
        "lap {lap} s (73.77 s without faults)"
    );
    assert_eq!(m["agents"][0]["restarts"], 1);
}

#[test]
fn plant_and_detector_restarts_do_not_teleport_robots() {
    let dir = TempDir::new("plantkill");
    let m = run_flown(
        &[
            "scenarios/paper-test2-one-obstacle.toml",
            "--duration",
            "20",
            "--chaos",
            "kill plant at 5s; kill sense at 8s",
        ],
        &dir,
    );
    let faults = m["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 2, "{faults:?}");
    for f in faults {
        assert!(f["rejoined_s"].is_f64(), "{f}");
    }
    let frames = positions(&dir);
    assert_eq!(frames.len(), 2000, "one frame per tick across the restart");
    assert!(frames.iter().enumerate().all(|(k, f)| f.0 == k as u64));
    // No step longer than the fastest robot can drive in a tick (0.6 m/s).
    for w in frames.windows(2) {
        for (a, b) in w[0].1.iter().zip(&w[1].1) {
            let step = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            assert!(
                step < 0.6 * 0.01 * 1.5,
                "jump of {step} m at tick {}",
                w[1].0
            );
        }
    }
    assert!(m["min_clearance_m"].as_f64().unwrap() > 0.0);
}

// Long enough for the master's lap (7.4 s): a run that flies but does not
// finish its task exits 4.
const SMALL: &str = r#"name = "small"
dt_s = 0.01
duration_s = 10.0
edges = [[0, 1]]

[[agents]]
id = 0
kind = "ugv"
start_m = [0.0, 0.0]

[[agents]]
id = 1
kind = "ugv"
start_m = [-1.0, 0.0]
offset_m = [-1.0, 0.0]

[path]
waypoints_m = [[1.0, 0.0]]

[supervision]
hang_timeout_ms = 300
agents = { max_restarts = 3, window_s = 60, backoff_ms = 5 }
"#;

/// Run the small scenario with agent 1 misbehaving as `fixture`; whatever
/// the outcome, nothing of the run may be left behind.
fn run_fixture(tag: &str, fixture: &str) -> (TempDir, std::process::Output) {
    let dir = TempDir::new(tag);
    let scenario = dir.join("small.toml");
    std::fs::write(&scenario, SMALL).unwrap();
    let out = dir.join("run");
    let o = util::formica_run(
        &[
            "run",
            scenario.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            // Not -q: the SIGKILL at the end is a warning.
            "--agent-fixture",
            &format!("1:{fixture}"),
        ],
        WATCHDOG,
    );
    let id = std::fs::read_to_string(out.join("run_id")).unwrap();
    let id = id.trim();
    assert!(util::leftovers(id).is_empty(), "{:?}", util::leftovers(id));
    assert!(
        util::processes_with(id).is_empty(),
        "{:?}",
        util::processes_with(id)
    );
    (dir, o)
}

#[test]
fn an_agent_that_crashes_every_time_exhausts_its_budget() {
    let (_dir, o) = run_fixture("crash", "crash-on-first-sample");
    assert_eq!(o.status.code(), Some(1), "{}", util::stderr(&o));
    let err = util::stderr(&o);
    assert!(err.contains("agent 1 exited with status 101"), "{err}");
    assert!(err.contains("restart budget exhausted"), "{err}");
}

#[test]
fn an_agent_that_ignores_sigterm_is_killed_at_the_end() {
    let (_dir, o) = run_fixture("noterm", "ignore-sigterm");
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert!(util::stderr(&o).contains("SIGKILL"), "{}", util::stderr(&o));
}

#[test]
fn a_hung_agent_is_killed_and_restarted() {
    let (dir, o) = run_fixture("hang", "hang-at-tick:100");
    assert!(o.status.success(), "{}", util::stderr(&o));
    let m = util::metrics(&dir.join("run"));
    let f = &m["faults"][0];
    assert_eq!(f["kind"], "hang", "{m}");
    assert_eq!(f["target"], "agent 1");
    assert!(f["restarted_s"].is_f64() && f["rejoined_s"].is_f64(), "{f}");
    assert_eq!(m["ticks"], 1000);
}

#[test]
fn a_sigkilled_orchestrator_leaves_nothing_after_the_next_command() {
    let dir = TempDir::new("orphan");
    let out = dir.join("run");
    let mut child = util::spawn_realtime("scenarios/paper-test1.toml", &out, &[]);
    // Wait until the swarm is up (its plant reports ticks into the recording).
    util::wait_for_frames(&out, 3, 8);
    let id = std::fs::read_to_string(out.join("run_id"))
        .unwrap()
        .trim()
        .to_string();
    child.kill().unwrap();
    child.wait().unwrap();
    // Children die with their parent (PDEATHSIG); give the kernel a moment.
    let t = std::time::Instant::now();
    while !util::processes_with(&id).is_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(10),
            "{:?}",
            util::processes_with(&id)
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = util::formica_run(
        &["check", "--plant", "ugv-x", "--gain", "-0.28", "-q"],
        WATCHDOG,
    );
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert!(
        util::leftovers(&id).is_empty(),
        "{:?}",
        util::leftovers(&id)
    );
    // Its samples are not lost: the report assembles the MCAP from the
    // journals the dead run's processes kept.
    assert!(!out.join("run.mcap").exists());
    let o = util::formica_run(&["report", out.to_str().unwrap()], WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert!(util::stderr(&o).contains("assembled it from the run's journals"));
    let counts = crate::recording::message_counts(&out.join("run.mcap"));
    assert!(counts["/world"] >= 8, "{counts:?}");
}
