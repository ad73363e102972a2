//! Obstacle scenarios end to end: the detector process, reshaping, restore.

use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(240);

fn run(scenario: &str, extra: &[&str], dir: &TempDir) -> serde_json::Value {
    let out = dir.path().display().to_string();
    let mut args = vec!["run", scenario, "--out", &out, "-q"];
    args.extend_from_slice(extra);
    let o = util::formica_run(&args, WATCHDOG);
    assert!(o.status.success(), "formica {args:?}: {}", util::stderr(&o));
    util::metrics(dir.path())
}

fn assert_safe_and_restored(m: &serde_json::Value) {
    assert_eq!(m["goal_reached"], true, "{}", m["scenario"]);
    let clearance = m["min_clearance_m"].as_f64().unwrap();
    assert!(
        clearance > 0.0,
        "{}: touched an obstacle ({clearance} m)",
        m["scenario"]
    );
    let sep = m["min_separation_m"].as_f64().unwrap();
    assert!(sep > 0.0, "{}: robots touched ({sep} m)", m["scenario"]);
    let windows = m["avoidances"].as_array().unwrap();
    assert!(
        !windows.is_empty(),
        "{}: nothing was avoided",
        m["scenario"]
    );
    for w in windows {
        assert!(
            w["restored_after_s"].is_f64(),
            "{}: not restored: {w}",
            m["scenario"]
        );
    }
}

#[test]
fn every_obstacle_scenario_reaches_its_goal_safely_and_restores() {
    for (scenario, mode) in [
        ("scenarios/paper-test2-one-obstacle.toml", "avoid-master"),
        ("scenarios/paper-test2-facing.toml", "squeeze"),
        ("scenarios/queue.toml", "queue"),
        ("scenarios/paper-test3.toml", "avoid-slave"),
    ] {
        let dir = TempDir::new("obst");
        let m = run(scenario, &[], &dir);
        assert_safe_and_restored(&m);
        let modes: Vec<&str> = m["avoidances"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|w| {
                w["modes"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter_map(|v| v.as_str())
            })
            .collect();
        assert!(
            modes.contains(&mode),
            "{scenario}: expected {mode} among {modes:?}"
        );
        // The detector's hop is profiled like every other link.
        assert!(m["latency_us"]["obstacles"]["count"].as_u64().unwrap() > 0);
    }
}

#[test]
fn obstacle_runs_are_deterministic_and_match_in_process() {
    let a = TempDir::new("obst-a");
    let b = TempDir::new("obst-b");
    let c = TempDir::new("obst-ip");
    let sc = "scenarios/paper-test2-facing.toml";
    let ma = run(sc, &["--duration", "15"], &a);
    let mb = run(sc, &["--duration", "15"], &b);
    let mc = run(sc, &["--duration", "15", "--in-process"], &c);
    assert_eq!(ma["trajectory_sha256"], mb["trajectory_sha256"]);
    assert_eq!(ma["trajectory_sha256"], mc["trajectory_sha256"]);
}

#[test]
fn the_realtime_clock_also_avoids() {
    let dir = TempDir::new("obst-rt");
    let m = run(
        "scenarios/paper-test2-one-obstacle.toml",
        &["--clock", "realtime"],
        &dir,
    );
    assert_safe_and_restored(&m);
}
