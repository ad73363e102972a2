//! Issue 12, part B end to end: inputs past their bounds are refused before
//! anything starts (exit 2, naming the field), and chaos in lockstep is
//! reproducible and recoverable.

use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(240);

fn run_id(dir: &TempDir) -> String {
    util::run_id(dir.path())
}

/// A lockstep run that must succeed and leave nothing behind; its metrics.
fn run_ok(args: &[&str], dir: &TempDir) -> serde_json::Value {
    let out = dir.path().display().to_string();
    let mut a = vec!["run"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--out", &out, "-q"]);
    let o = util::formica_run(&a, WATCHDOG);
    assert!(o.status.success(), "formica {a:?}: {}", util::stderr(&o));
    let id = run_id(dir);
    assert!(
        util::leftovers(&id).is_empty(),
        "{:?}",
        util::leftovers(&id)
    );
    assert!(util::processes_with(&id).is_empty());
    util::metrics(dir.path())
}

/// Bad input: exit 2, one line, naming `field`, and no run started.
fn refused(args: &[&str], field: &str) {
    let dir = TempDir::new("refused");
    let out = dir.join("run");
    let out = out.display().to_string();
    let mut a = args.to_vec();
    if a[0] == "run" {
        a.extend_from_slice(&["--out", &out]);
    }
    let o = util::formica_run(&a, WATCHDOG);
    let err = util::stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{a:?}: {err}");
    assert_eq!(err.trim().lines().count(), 1, "{a:?}: {err}");
    assert!(err.contains(field), "{a:?} should name {field}: {err}");
    assert!(
        !dir.join("run").join("run_id").exists(),
        "{a:?} started a run"
    );
}

#[test]
fn huge_numbers_are_refused_before_anything_starts() {
    let dir = TempDir::new("huge");
    let base = std::fs::read_to_string(util::root().join("scenarios/paper-case1.toml")).unwrap();
    let with = |extra: &str| {
        let p = dir.join(&format!("s{}.toml", extra.len()));
        std::fs::write(&p, format!("{base}\n{extra}\n")).unwrap();
        p.display().to_string()
    };
    let s = "scenarios/paper-case1.toml";
    // Each of these panicked the orchestrator in a Duration conversion.
    refused(
        &["run", &with("[timing]\ndeadline_ms = 1e300")],
        "timing.deadline_ms",
    );
    refused(
        &["run", &with("[supervision]\nhang_timeout_ms = 1e300")],
        "supervision.hang_timeout_ms",
    );
    refused(
        &["run", &with("[supervision.agents]\nwindow_s = 1e300")],
        "supervision.agents.window_s",
    );
    refused(
        &["run", s, "--chaos", "stop agent 1 at 0.5s for 1e300s"],
        "--chaos",
    );
    // Unbounded work.
    refused(&["run", s, "--duration", "1e300"], "--duration");
    refused(&["run", "/dev/zero"], "larger than 16 MiB");
    refused(
        &["run", s, "--clock", "realtime", "--duration", "0.001"],
        "--duration",
    );
    let dt = dir.join("dt.toml");
    std::fs::write(
        &dt,
        base.replace("dt_s = 0.01", "dt_s = 1e-6")
            .replace("duration_s = 80.0", "duration_s = 2.0"),
    )
    .unwrap();
    refused(
        &["run", &dt.display().to_string(), "--clock", "realtime"],
        "dt_s",
    );
    // The orchestrator refuses it; so does the client, before sending.
    refused(
        &["chaos", "r00000000", "stop agent 1 at 0.5s for 1e300s"],
        "one day",
    );
    let long = vec!["1"; 1501].join(" ");
    refused(&["check", "--tf", "1", &long, "--gain", "-1"], "--tf DEN");
    refused(
        &["check", "--tf", "1e308", "1 1e308 1e308", "--gain", "-1"],
        "--tf NUM",
    );
    refused(&["check", "--tf", "0", "1 1", "--gain", "-1"], "--tf NUM");
}

/// `kill agent 1 at 1s` landed at 1.12, 1.25 and 1.14 s in three lockstep
/// runs, and identical runs gave different hashes: faults ran on the wall
/// clock. Now the plant holds the tick a fault is due on until it is done.
#[test]
fn seeded_chaos_in_lockstep_gives_one_trajectory() {
    let runs: Vec<serde_json::Value> = (0..3)
        .map(|k| {
            let dir = TempDir::new(&format!("repro{k}"));
            run_ok(
                &[
                    "scenarios/paper-case1.toml",
                    "--duration",
                    "12",
                    "--chaos",
                    "random 1/s seed 7 agents count 4 from 1s until 6s; kill agent 1 at 1s",
                ],
                &dir,
            )
        })
        .collect();
    let landed = |m: &serde_json::Value| -> Vec<(String, f64)> {
        m["faults"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| {
                (
                    f["target"].as_str().unwrap().to_string(),
                    f["at_s"].as_f64().unwrap(),
                )
            })
            .collect()
    };
    let first = landed(&runs[0]);
    assert_eq!(first.len(), 5, "every kill lands: {first:?}");
    assert!(first.contains(&("agent 1".to_string(), 1.0)), "{first:?}");
    for m in &runs[1..] {
        assert_eq!(landed(m), first);
        assert_eq!(m["trajectory_sha256"], runs[0]["trajectory_sha256"]);
    }
}

/// A plant killed before it published anything failed 10 restarts with
/// "resume state does not fit this scenario (0 robots)".
#[test]
fn a_plant_killed_before_its_first_tick_starts_from_the_scenario() {
    let dir = TempDir::new("plant0");
    let m = run_ok(
        &[
            "scenarios/paper-case1.toml",
            "--duration",
            "3",
            "--chaos",
            "kill plant at 0s",
        ],
        &dir,
    );
    assert_eq!(m["ticks"], 300);
    let faults = m["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert!(faults[0]["rejoined_s"].is_f64(), "{faults:?}");
}

/// While the plant was stopped every healthy agent was killed as hung.
#[test]
fn agents_waiting_on_a_stopped_plant_are_not_hung() {
    let dir = TempDir::new("plantstop");
    let m = run_ok(
        &[
            "scenarios/paper-case1.toml",
            "--duration",
            "8",
            "--chaos",
            "stop plant at 4s for 3s",
        ],
        &dir,
    );
    let faults = m["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 1, "only the stop: {faults:?}");
    assert_eq!(faults[0]["kind"], "stop");
    assert!(faults[0]["rejoined_s"].is_f64(), "{faults:?}");
    assert_eq!(m["restarts"], 0);
}

/// `formica run` with its descriptor limit set to `soft` / `hard` first.
fn run_with_nofile(
    scenario: &str,
    out: &std::path::Path,
    soft: u64,
    hard: u64,
) -> std::process::Output {
    use std::os::unix::process::CommandExt;
    let mut cmd = std::process::Command::new(util::formica());
    cmd.args(["run", scenario, "--duration", "1", "-q", "--out"])
        .arg(out)
        .current_dir(util::root());
    // SAFETY: setrlimit is async-signal-safe and touches only the child.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: soft,
                rlim_max: hard,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &lim) == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    }
    // A hang here is the defect itself; the watchdog is the suite's.
    cmd.output().expect("run formica")
}

/// `ulimit -n 64` with 32 agents: silent agents, hang kills, and a run
/// SIGTERM could not stop. Now the soft limit is raised when the hard one
/// allows, and the run is refused (exit 2, with the number) when not.
#[test]
fn a_run_gets_the_descriptors_it_needs_or_is_refused() {
    let dir = TempDir::new("nofile");
    let s = dir.join("sw16.toml");
    std::fs::write(
        &s,
        "name = \"sw16\"\n[swarm]\ncount = 16\nshape = \"line\"\n[path]\nwaypoints_m = [[5.0, 0.0]]\n",
    )
    .unwrap();
    let s = s.display().to_string();
    let o = run_with_nofile(&s, &dir.join("raised"), 64, 4096);
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert_eq!(util::metrics(&dir.join("raised"))["ticks"], 100);
    let id = std::fs::read_to_string(dir.join("raised").join("run_id")).unwrap();
    assert!(util::leftovers(id.trim()).is_empty());
    let o = run_with_nofile(&s, &dir.join("refused"), 64, 64);
    let err = util::stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("need about 320 file descriptors") && err.contains("limit is 64"),
        "{err}"
    );
}

/// `check` at a high degree ignored Ctrl-C (the handler only sets a flag,
/// and nothing in `check` polls it): a pure computation now ends at once.
#[test]
fn ctrl_c_ends_a_long_check() {
    use std::os::unix::process::ExitStatusExt;
    // (s + 0.5)^30, the highest degree allowed, at twenty gains: seconds of work.
    let mut den = vec![1.0f64];
    for _ in 0..30 {
        let mut next = den.clone();
        next.push(0.0);
        for (k, c) in den.iter().enumerate() {
            next[k + 1] += 0.5 * c;
        }
        den = next;
    }
    let den: Vec<String> = den.iter().map(|c| format!("{c:?}")).collect();
    let mut args = vec![
        "check".to_string(),
        "--tf".into(),
        "1".into(),
        den.join(" "),
    ];
    for _ in 0..20 {
        args.extend(["--gain".into(), "-0.1".into()]);
    }
    args.extend(["--dt".into(), "0.01".into()]);
    let mut child = std::process::Command::new(util::formica())
        .args(&args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start formica check");
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let deadline = std::time::Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(st) = child.try_wait().expect("wait") {
            break st;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            panic!("formica check kept running after SIGINT");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(status.signal(), Some(libc::SIGINT), "{status:?}");
}
