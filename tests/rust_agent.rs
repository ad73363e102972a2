//! A user's own Rust agent (`examples/rust-agent`, the `p-follower` crate,
//! built on `formica_node::run_agent`) flies agent 2 of paper-test1: it
//! completes the run, holds its slot, and a chaos kill of it recovers.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(300);

/// Build the example (debug) with the cargo running these tests; its path.
fn p_follower() -> PathBuf {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let o = Command::new(cargo)
        .args(["build", "-q", "-p", "p-follower"])
        .current_dir(util::root())
        .output()
        .expect("run cargo build -p p-follower");
    assert!(o.status.success(), "{}", util::stderr(&o));
    util::formica().with_file_name("p-follower")
}

/// The shipped scenario with the debug build of the example as agent 2.
fn scenario(dir: &TempDir) -> PathBuf {
    let exe = p_follower();
    let text = std::fs::read_to_string(util::root().join("scenarios/paper-test1-rust.toml"))
        .unwrap()
        .replace(
            "\"../target/release/p-follower\"",
            &format!("{:?}", exe.display().to_string()),
        );
    assert!(
        text.contains("debug/p-follower"),
        "the scenario names the example"
    );
    let p = dir.join("s.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn run(scenario: &std::path::Path, dir: &TempDir, extra: &[&str]) -> serde_json::Value {
    let (s, out) = (scenario.display().to_string(), dir.join("run"));
    let out = out.display().to_string();
    let mut args = vec!["run", &s, "--out", &out, "-q"];
    args.extend_from_slice(extra);
    let o = util::formica_run(&args, WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    util::assert_clean(&dir.join("run"));
    util::metrics(&dir.join("run"))
}

#[test]
fn a_users_rust_agent_flies_its_slot_of_paper_test1() {
    let dir = TempDir::new("rust-agent");
    let m = run(&scenario(&dir), &dir, &[]);
    assert_eq!(m["goal_reached"], true, "{m}");
    let e = m["agents"][2]["formation_error_m"]["max"].as_f64().unwrap();
    assert!(e < 0.05, "the P-law holds its slot: max error {e} m");
    assert_eq!(m["rejected_samples"], 0);
}

#[test]
fn a_killed_rust_agent_gets_its_slot_back() {
    let dir = TempDir::new("rust-kill");
    let m = run(&scenario(&dir), &dir, &["--chaos", "kill agent 2 at 40s"]);
    let faults = m["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert!(
        faults[0]["recovered_s"].is_f64(),
        "not recovered: {}",
        faults[0]
    );
    assert_eq!(m["agents"][2]["restarts"], 1);
    assert_eq!(m["unrecovered"], 0);
}
