//! `formica run` end to end: separate processes over iceoryx2.

use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(240);

fn run_scenario(scenario: &str, dir: &TempDir, extra: &[&str]) -> serde_json::Value {
    let out = dir.path().display().to_string();
    let mut args = vec!["run", scenario, "--out", &out, "-q"];
    args.extend_from_slice(extra);
    let o = util::formica_run(&args, WATCHDOG);
    assert!(
        o.status.success(),
        "formica {args:?} failed: {}",
        util::stderr(&o)
    );
    let m = util::metrics(dir.path());
    if let Some(run_id) = m["run_id"].as_str() {
        assert!(
            util::leftovers(run_id).is_empty(),
            "leftovers: {:?}",
            util::leftovers(run_id)
        );
        assert!(
            util::processes_with(run_id).is_empty(),
            "processes left: {:?}",
            util::processes_with(run_id)
        );
    }
    m
}

#[test]
fn paper_test1_flies_the_lap_in_formation() {
    let dir = TempDir::new("test1");
    let m = run_scenario("scenarios/paper-test1.toml", &dir, &["--clock", "lockstep"]);
    assert_eq!(m["ticks"], 10000);
    let lap = m["lap_time_s"]
        .as_f64()
        .expect("the master completes its lap");
    assert!(lap <= 100.0, "lap {lap}");
    let err = |i: usize| m["agents"][i]["formation_error_m"]["max"].as_f64().unwrap();
    assert!(err(1) <= 0.15, "UAV formation error {}", err(1));
    assert!(err(2) <= 0.07, "UGV formation error {}", err(2));
    assert!(m["min_separation_m"].as_f64().unwrap() > 0.0);
    assert_eq!(m["rejected_samples"], 0);
    // The start-up's phases are there and add up (never judged by size).
    let st = &m["startup_s"];
    let phase = |k: &str| {
        let x = st[k]
            .as_f64()
            .unwrap_or_else(|| panic!("startup_s.{k}: {st}"));
        assert!(x.is_finite() && x >= 0.0, "startup_s.{k} = {x}");
        x
    };
    let parts = phase("setup") + phase("plant_connect") + phase("barrier");
    assert!((phase("total") - parts).abs() < 1e-6, "{st}");
    assert!(phase("first_agent") <= phase("barrier"), "{st}");
    phase("spawn");
    phase("after_spawn");
}

#[test]
fn lockstep_is_deterministic_and_matches_in_process() {
    for scenario in [
        "scenarios/paper-test1.toml",
        "scenarios/paper-case1.toml",
        "scenarios/paper-case2-yaw.toml",
        "scenarios/swarm-64.toml",
    ] {
        let duration = if scenario.contains("swarm") {
            "6"
        } else {
            "20"
        };
        let a = TempDir::new("det-a");
        let b = TempDir::new("det-b");
        let c = TempDir::new("det-ip");
        let ma = run_scenario(
            scenario,
            &a,
            &["--clock", "lockstep", "--duration", duration],
        );
        let mb = run_scenario(
            scenario,
            &b,
            &["--clock", "lockstep", "--duration", duration],
        );
        let mc = run_scenario(scenario, &c, &["--in-process", "--duration", duration]);
        assert_eq!(
            ma["trajectory_sha256"], mb["trajectory_sha256"],
            "{scenario}: two lockstep runs differ"
        );
        assert_eq!(
            ma["trajectory_sha256"], mc["trajectory_sha256"],
            "{scenario}: lockstep differs from in-process"
        );
        // A lockstep deadline miss (a starved machine) would change the
        // trajectory; the hashes above are what this test asserts.
    }
}

#[test]
fn realtime_run_completes_and_counts() {
    let dir = TempDir::new("rt");
    let m = run_scenario(
        "scenarios/paper-test1.toml",
        &dir,
        &["--clock", "realtime", "--duration", "2"],
    );
    assert_eq!(m["clock"], "realtime");
    assert_eq!(m["ticks"], 200);
    assert!(m["deadline_misses"].as_u64().is_some());
    assert!(m["stale_setpoints"].as_u64().is_some());
}

#[test]
fn an_agent_that_cannot_start_is_a_clear_error() {
    let dir = TempDir::new("noexe");
    let out = dir.path().display().to_string();
    let o = util::formica_run(
        &[
            "run",
            "scenarios/paper-test1.toml",
            "--out",
            &out,
            "--agent-exe",
            "/nonexistent/formica-agent",
        ],
        WATCHDOG,
    );
    assert_eq!(o.status.code(), Some(1), "{}", util::stderr(&o));
    let err = util::stderr(&o);
    assert!(err.contains("cannot start agent 0"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn an_agent_that_dies_at_once_stops_the_run() {
    let dir = TempDir::new("false");
    let out = dir.path().display().to_string();
    let o = util::formica_run(
        &[
            "run",
            "scenarios/paper-test1.toml",
            "--out",
            &out,
            "--agent-exe",
            "/bin/false",
        ],
        WATCHDOG,
    );
    assert_eq!(o.status.code(), Some(1));
    let err = util::stderr(&o);
    assert!(err.contains("exited with status 1"), "{err}");
}

#[test]
fn an_agent_programs_own_children_stop_with_it() {
    // A wrapper that starts the real agent as its child (not exec) and
    // waits for it: the orchestrator's stop must reach the child as well.
    // (The child writes to its own log: one left running would otherwise
    // hold this test's stderr pipe open, and the test would hang, not fail.)
    let dir = TempDir::new("wrap");
    let script = dir.join("wrap.sh");
    let pids = dir.join("pids");
    util::executable(
        &script,
        &format!(
            "#!/bin/sh\n{} \"$@\" 2>> {} &\necho $! >> {}\nwait\n",
            util::formica().display(),
            dir.join("agents.log").display(),
            pids.display()
        ),
    );
    let out = dir.join("run").display().to_string();
    let o = util::formica_run(
        &[
            "run",
            "scenarios/paper-test1.toml",
            "--out",
            &out,
            "--agent-exe",
            script.to_str().unwrap(),
        ],
        WATCHDOG,
    );
    assert!(o.status.success(), "{}", util::stderr(&o));
    let pids: Vec<i32> = std::fs::read_to_string(&pids)
        .expect("the wrapper started the agents")
        .split_whitespace()
        .map(|p| p.parse().expect("a pid"))
        .collect();
    assert_eq!(pids.len(), 3, "one agent per robot: {pids:?}");
    // Gone, or a zombie waiting for init: not running.
    let running = |pid: i32| {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .ok()
            .and_then(|s| s.rsplit(')').next().map(|r| r.trim().to_string()))
            .is_some_and(|r| !r.starts_with('Z'))
    };
    let t = std::time::Instant::now();
    while pids.iter().any(|&p| running(p)) && t.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let left: Vec<i32> = pids.iter().copied().filter(|&p| running(p)).collect();
    for &p in &left {
        // SAFETY: kill of a process this test's run started.
        unsafe { libc::kill(p, libc::SIGKILL) };
    }
    assert!(
        left.is_empty(),
        "agents left running after the run: {left:?}"
    );
    util::assert_clean(std::path::Path::new(&out));
}

#[test]
fn children_do_not_inherit_descriptors() {
    // A fake agent reports the descriptors it was started with, then exits
    // (which ends the run with an error; that part is not under test here).
    let dir = TempDir::new("fds");
    let script = dir.join("count-fds.py");
    let report = dir.join("fds.txt");
    util::executable(
        &script,
        &format!(
            "#!/usr/bin/env python3\nimport os\nopen({:?}, 'w').write(' '.join(os.listdir('/proc/self/fd')))\n",
            report.display().to_string()
        ),
    );
    let out = dir.join("run").display().to_string();
    let _ = util::formica_run(
        &[
            "run",
            "scenarios/paper-case2-yaw.toml",
            "--out",
            &out,
            "--agent-exe",
            script.to_str().unwrap(),
        ],
        WATCHDOG,
    );
    let fds = std::fs::read_to_string(&report).expect("the fake agent ran");
    let mut fds: Vec<i32> = fds
        .split_whitespace()
        .filter_map(|s| s.parse().ok())
        .collect();
    fds.sort();
    // stdin, stdout, stderr, the report file being written and the directory
    // listdir opens: nothing of the orchestrator's.
    assert!(
        fds.iter().all(|&fd| fd <= 4),
        "inherited descriptors: {fds:?}"
    );
}

#[test]
fn formicas_own_children_hold_nothing_of_the_orchestrators() {
    // The plant and the agents are started with posix_spawn and do their
    // hygiene themselves (spawn::child_hygiene): none of them may hold a
    // descriptor of the orchestrator's, e.g. its iceoryx2 node's monitor
    // files (opened without close-on-exec), whose lock would keep its node
    // "alive" after it died.
    let dir = TempDir::new("ownfds");
    let out = dir.join("run");
    let mut child = util::spawn_realtime("scenarios/paper-test1.toml", &out, &["--duration", "30"]);
    util::wait_for_frames(&out, 3, 2);
    let run = util::run_id(&out);
    let links = |pid: &str| -> Vec<String> {
        std::fs::read_dir(format!("/proc/{pid}/fd"))
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| std::fs::read_link(e.path()).ok())
            .map(|p| p.display().to_string())
            .collect()
    };
    let mine: Vec<String> = links(&child.id().to_string())
        .into_iter()
        .filter(|l| l.contains(".node_monitor"))
        .collect();
    assert!(!mine.is_empty(), "the orchestrator's node is open");
    let children: Vec<String> = util::processes_with(&run)
        .into_iter()
        .filter(|p| p.contains(" plant ") || p.contains(" agent "))
        .collect();
    let held: Vec<(String, Vec<String>)> = children
        .iter()
        .map(|p| {
            let pid = p.split(':').next().unwrap();
            let fds = links(pid);
            assert!(!fds.is_empty(), "{p}: its descriptors are readable");
            (
                p.clone(),
                fds.into_iter().filter(|l| mine.contains(l)).collect(),
            )
        })
        .collect();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let _ = child.wait();
    assert_eq!(children.len(), 4, "the plant and 3 agents: {children:?}");
    for (p, fds) in &held {
        assert!(fds.is_empty(), "{p} holds {fds:?}");
    }
    util::assert_clean(&out);
}

#[test]
fn bench_quick_reports_every_figure() {
    let o = util::formica_run(&["bench", "--quick", "--json"], WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("bench JSON");
    let finite = |v: &serde_json::Value, what: &str| {
        let x = v.as_f64().unwrap_or_else(|| panic!("{what} missing: {r}"));
        assert!(x.is_finite(), "{what} = {x}");
    };
    for k in [
        "pubsub_busy_one_way_us",
        "event_round_trip_same_core_us",
        "event_round_trip_cross_core_us",
    ] {
        finite(&r["floor"][k], k);
    }
    finite(&r["formica"]["hop_us"]["p50"], "hop p50");
    finite(&r["formica"]["hop_us"]["p99"], "hop p99");
    finite(&r["formica"]["loop_us"]["p50"], "loop p50");
    finite(&r["formica"]["loop_us"]["p99"], "loop p99");
    finite(&r["formica"]["ratio_to_floor"], "ratio");
    finite(&r["uds_round_trip_us"], "uds");
    let s = &r["swarms"][0];
    for k in ["p50", "p99", "max"] {
        finite(&s["loop_us"][k], k);
    }
    finite(&s["miss_rate"], "miss rate");
    finite(&s["cpu_per_agent_pct"], "cpu");
    assert_eq!(r["lockstep"].as_array().unwrap().len(), 2);
    let startup = r["startup"].as_array().expect("start-up table");
    assert_eq!(startup.len(), 2, "{r}");
    for row in startup {
        for k in ["total", "setup", "spawn", "plant_connect", "barrier"] {
            finite(&row["startup_s"][k], k);
        }
        finite(&row["run_wall_s"], "run wall");
    }
    finite(&startup[1]["growth"], "growth");
    for l in r["lockstep"].as_array().unwrap() {
        finite(&l["ticks_per_s"], "ticks/s");
        finite(&l["in_process_ticks_per_s"], "in-process ticks/s");
    }
}

#[test]
fn no_progress_line_when_not_a_terminal() {
    // The test harness pipes stderr: no carriage-return progress may appear.
    let dir = TempDir::new("noprogress");
    let out = dir.path().display().to_string();
    let o = util::formica_run(
        &[
            "run",
            "scenarios/paper-test1.toml",
            "--duration",
            "3",
            "--out",
            &out,
        ],
        WATCHDOG,
    );
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert!(!util::stderr(&o).contains('\r'), "{:?}", util::stderr(&o));
    assert!(!String::from_utf8_lossy(&o.stdout).contains('\r'));
}

#[test]
fn top_shows_a_running_swarms_agents() {
    let dir = TempDir::new("top");
    let out = dir.join("run");
    let mut child = util::spawn_realtime("scenarios/paper-test1.toml", &out, &["--duration", "30"]);
    let t = std::time::Instant::now();
    let mut table = String::new();
    while t.elapsed() < Duration::from_secs(60) {
        if let Ok(id) = std::fs::read_to_string(out.join("run_id")) {
            let o = util::formica_run(&["top", id.trim(), "--once"], Duration::from_secs(30));
            table = String::from_utf8_lossy(&o.stdout).to_string();
            if o.status.success() && table.contains("agents 3/3 alive") && table.contains("µs") {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let _ = child.wait();
    assert!(table.contains("agents 3/3 alive"), "{table}");
    let rows: Vec<&str> = table.lines().skip(2).collect();
    assert_eq!(rows.len(), 3, "one row per agent: {table}");
    // The master has no formation error; the slaves do.
    assert!(rows[0].contains('—') && rows[1].contains(" m "), "{table}");

    let o = util::formica_run(&["top", "rnosuchrun", "--once"], WATCHDOG);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(util::stderr(&o).trim().lines().count(), 1);
}

#[test]
fn logs_follow_verbosity_and_rust_log_and_reach_the_agents() {
    let dir = TempDir::new("logs");
    let out = dir.path().display().to_string();
    let args = |extra: &'static str| {
        let mut a = vec![
            "run",
            "scenarios/paper-test1.toml",
            "--duration",
            "3",
            "--chaos",
            "kill agent 1 at 1s",
            "--out",
            out.as_str(),
            // One directory for the three runs: each replaces the last.
            "--force",
        ];
        if !extra.is_empty() {
            a.push(extra);
        }
        a
    };
    let o = util::formica_run(&args("-v"), WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    let err = util::stderr(&o);
    assert!(
        err.contains("INFO") && err.contains("restarted agent 1"),
        "{err}"
    );
    // The restarted agent's own log line: -v reached the child process.
    assert!(err.contains("agent 1: resumed at tick"), "{err}");

    let o = util::formica_run(&args(""), WATCHDOG);
    assert!(o.status.success());
    assert!(!util::stderr(&o).contains("INFO"), "{}", util::stderr(&o));

    let mut cmd = std::process::Command::new(util::formica());
    cmd.args(args("-q"))
        .current_dir(util::root())
        .env("RUST_LOG", "formica::spawn=debug");
    let o = cmd.output().unwrap();
    assert!(o.status.success());
    let err = util::stderr(&o);
    assert!(
        err.contains("spawned agent 1") && !err.contains("INFO"),
        "{err}"
    );
}
