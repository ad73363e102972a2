//! Users' agent programs (`agents[].program`) and the Python agent package:
//! the ctypes layout against `formica layout`, paper-test1 with agent 2 as
//! the Python process against the all-Rust run, a chaos kill of the Python
//! agent, and user programs that never connect or send garbage.
//!
//! The Python tests need `python3` with `iceoryx2` (and numpy); without
//! them they say so and pass, unless `FORMICA_REQUIRE_PY_AGENT` is set
//! (`.ci/run` installs them and sets it).

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::util::{self, TempDir};

const WATCHDOG: Duration = Duration::from_secs(300);
const REQUIRE: &str = "FORMICA_REQUIRE_PY_AGENT";

/// Whether `python3 -c CODE` succeeds; a missing interpreter or module
/// skips the test (false), or fails it when [`REQUIRE`] is set.
fn python_has(code: &str, what: &str) -> bool {
    let ok = Command::new("python3")
        .args(["-c", code])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        assert!(
            std::env::var_os(REQUIRE).is_none(),
            "{REQUIRE} is set but python3 lacks {what}: pip install iceoryx2==0.10.0 numpy"
        );
        eprintln!("skipped: python3 with {what} not found (set {REQUIRE} to require it)");
    }
    ok
}

fn python_agent_available() -> bool {
    python_has("import iceoryx2, numpy", "the iceoryx2 and numpy modules")
}

fn run(args: &[&str], out: &Path) -> std::process::Output {
    let out = out.display().to_string();
    let mut a = vec!["run"];
    a.extend_from_slice(args);
    a.extend_from_slice(&["--out", &out, "-q"]);
    util::formica_run(&a, WATCHDOG)
}

/// Positions per frame from trajectory.bin (format 5: 24-byte header, then
/// per frame the tick and 152 bytes per robot, position first).
fn positions(dir: &Path) -> Vec<(u64, Vec<[f64; 2]>)> {
    let b = std::fs::read(dir.join("trajectory.bin")).unwrap();
    assert_eq!(
        u32::from_le_bytes(b[4..8].try_into().unwrap()),
        5,
        "trajectory.bin format"
    );
    let n = u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize;
    b[24..]
        .chunks_exact(8 + n * 152)
        .map(|f| {
            let tick = u64::from_le_bytes(f[..8].try_into().unwrap());
            let v = |o: usize| f64::from_le_bytes(f[o..o + 8].try_into().unwrap());
            (
                tick,
                (0..n).map(|r| [v(8 + r * 152), v(16 + r * 152)]).collect(),
            )
        })
        .collect()
}

#[test]
fn the_ctypes_structures_match_the_rust_layout() {
    if !python_has("import ctypes", "ctypes") {
        return;
    }
    let layout = util::formica_run(&["layout"], WATCHDOG);
    assert!(layout.status.success(), "{}", util::stderr(&layout));
    let mut child = Command::new("python3")
        .arg(util::root().join("python/tests/check_layout.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start python3");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(&layout.stdout)
        .unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "formica layout and python/formica/wire.py disagree:\n{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The tolerance the Python agent's trajectory is held to: the NI slave law
/// in numpy does the same IEEE operations in the same order as the Rust
/// controller, and in paper-test1 the safety filter never acts, so the two
/// runs are bit for bit the same (measured: max difference 0 m).
const TOLERANCE_M: f64 = 1e-9;

#[test]
fn a_python_agent_flies_paper_test1_as_the_rust_one_does() {
    if !python_agent_available() {
        return;
    }
    let rust = TempDir::new("py-ref");
    let o = run(&["scenarios/paper-test1.toml"], rust.path());
    assert!(o.status.success(), "{}", util::stderr(&o));
    let py = TempDir::new("py-agent");
    let o = run(&["scenarios/paper-test1-python.toml"], py.path());
    assert!(o.status.success(), "{}", util::stderr(&o));
    util::assert_clean(py.path());
    let (a, b) = (positions(rust.path()), positions(py.path()));
    assert_eq!(a.len(), b.len(), "both runs fly every tick");
    let mut worst = 0.0f64;
    for ((ta, pa), (tb, pb)) in a.iter().zip(&b) {
        assert_eq!(ta, tb);
        for (p, q) in pa.iter().zip(pb) {
            worst = worst.max((p[0] - q[0]).abs()).max((p[1] - q[1]).abs());
        }
    }
    eprintln!("python agent vs rust agent: max position difference {worst:e} m");
    assert!(
        worst <= TOLERANCE_M,
        "max position difference {worst} m > {TOLERANCE_M} m"
    );
    let m = util::metrics(py.path());
    assert_eq!(m["rejected_samples"], 0);
    assert!(m["lap_time_s"].is_f64(), "the lap is done: {m}");
}

#[test]
fn a_killed_python_agent_gets_its_slot_back() {
    if !python_agent_available() {
        return;
    }
    let dir = TempDir::new("py-kill");
    let o = run(
        &[
            "scenarios/paper-test1-python.toml",
            "--chaos",
            "kill agent 2 at 40s",
        ],
        dir.path(),
    );
    assert!(o.status.success(), "{}", util::stderr(&o));
    util::assert_clean(dir.path());
    let m = util::metrics(dir.path());
    let faults = m["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 1, "{faults:?}");
    assert_eq!(faults[0]["target"], "agent 2");
    assert!(faults[0]["rejoined_s"].is_f64(), "{}", faults[0]);
    assert!(
        faults[0]["recovered_s"].is_f64(),
        "not recovered: {}",
        faults[0]
    );
    assert_eq!(m["restarts"], 1);
    assert_eq!(m["unrecovered"], 0);
    assert_eq!(m["agents"][2]["restarts"], 1);
}

/// paper-test1 with agent 2 given `program` (TOML text), in `dir`.
fn with_program(dir: &TempDir, program: &str) -> std::path::PathBuf {
    let base = std::fs::read_to_string(util::root().join("scenarios/paper-test1.toml")).unwrap();
    let text = base.replace(
        "k_c = [-0.69, -0.69]\n",
        &format!("k_c = [-0.69, -0.69]\nprogram = {program}\n"),
    );
    assert_ne!(text, base);
    let p = dir.join("s.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_bad_program_is_refused_naming_the_key() {
    let dir = TempDir::new("py-bad");
    for (program, expect) in [
        ("[]", "empty"),
        ("[\"./no-such-agent\"]", "not an executable file"),
        ("[\"no-such-agent-on-path\"]", "PATH"),
        ("[\"s.toml\"]", "PATH"),
        ("[\"./s.toml\"]", "not an executable file"),
    ] {
        let s = with_program(&dir, program);
        for cmd in ["check", "run"] {
            let o = util::formica_run(&[cmd, s.to_str().unwrap()], WATCHDOG);
            let err = util::stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{cmd} {program}: {err}");
            assert_eq!(err.trim().lines().count(), 1, "{err}");
            assert!(
                err.contains("agents[2].program") && err.contains(expect),
                "{program}: {err}"
            );
        }
    }
}

#[test]
fn a_program_that_never_connects_stops_the_run_naming_it() {
    let dir = TempDir::new("py-silent");
    let s = with_program(&dir, "[\"sleep\", \"600\"]");
    let out = dir.join("run");
    let o = run(&[s.to_str().unwrap(), "--startup-timeout", "2"], &out);
    let err = util::stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("agent 2 (program [\"sleep\", \"600\"]) never connected"),
        "{err}"
    );
    util::assert_clean(&out);
}

#[test]
fn garbage_set_points_of_a_program_are_rejected_and_counted() {
    if !python_agent_available() {
        return;
    }
    let dir = TempDir::new("py-nan");
    let fixture = util::root().join("python/tests/nan_agent.py");
    let s = with_program(
        &dir,
        &format!("[\"python3\", {:?}]", fixture.display().to_string()),
    );
    let out = dir.join("run");
    let o = run(
        &[
            s.to_str().unwrap(),
            "--clock",
            "realtime",
            "--duration",
            "2",
        ],
        &out,
    );
    let m = util::metrics(&out);
    assert!(
        matches!(o.status.code(), Some(0 | 4)),
        "{}",
        util::stderr(&o)
    );
    assert_eq!(m["outcome"], "completed");
    assert!(m["rejected_samples"].as_u64().unwrap() > 0, "{m}");
    util::assert_clean(&out);
}
