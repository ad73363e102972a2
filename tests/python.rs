//! Users' agent programs (`agents[].program`) and the Python agent package:
//! the ctypes layout, service limits and latency links against `formica
//! layout`, paper-test1 with agent 2 as the Python process against the
//! all-Rust run (latency files merged), the same under chaos sensor faults,
//! the fault generator against `protocol::rng`, a chaos kill of the Python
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

/// Run `python3 script` with `input` on stdin; its output, or a failure
/// saying `what` disagrees.
fn python_check(script: &str, input: &[u8], what: &str) {
    let mut child = Command::new("python3")
        .arg(util::root().join(script))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start python3");
    child.stdin.take().unwrap().write_all(input).unwrap();
    let o = child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "{what}:\n{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    eprint!("{script}: {}", String::from_utf8_lossy(&o.stdout));
}

#[test]
fn the_ctypes_structures_match_the_rust_layout() {
    if !python_has("import ctypes", "ctypes") {
        return;
    }
    let layout = util::formica_run(&["layout"], WATCHDOG);
    assert!(layout.status.success(), "{}", util::stderr(&layout));
    // The services were opened on a throwaway run: nothing of it is left.
    let v: serde_json::Value = serde_json::from_slice(&layout.stdout).unwrap();
    let run = v["services"]["run_id"].as_str().unwrap();
    assert_eq!(util::leftovers(run), Vec::<String>::new());
    python_check(
        "python/tests/check_layout.py",
        &layout.stdout,
        "formica layout and python/formica/{wire,names,qos,latency}.py disagree",
    );
}

/// The Python agent's sensor-fault generator draws the numbers of
/// `protocol::rng` bit for bit (so its noise and dropouts are the Rust
/// agent's), and its fault, spec and latency-book units pass.
#[test]
fn the_python_fault_generator_draws_the_rust_numbers() {
    if !python_has("import json", "the standard library") {
        return;
    }
    use protocol::rng::Rng;
    let cases: Vec<serde_json::Value> = [(0u64, 2002u64), (7, 2001), (u64::MAX, 2000 + 1023)]
        .iter()
        .map(|&(seed, stream)| {
            let mut r = Rng::stream(seed, stream);
            let u: Vec<u64> = (0..64).map(|_| r.next_u64()).collect();
            let f: Vec<f64> = (0..64).map(|_| r.next_f64()).collect();
            let n: Vec<f64> = (0..256).map(|_| r.normal()).collect();
            serde_json::json!({ "seed": seed, "stream": stream, "u64": u, "f64": f, "normal": n })
        })
        .collect();
    let input = serde_json::to_vec(&serde_json::json!({ "cases": cases })).unwrap();
    python_check(
        "python/tests/check_rng.py",
        &input,
        "python/formica/faults.py's Rng and protocol::rng disagree",
    );
    python_check(
        "python/tests/test_faults.py",
        b"",
        "python/tests/test_faults.py failed",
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
    // The Python agent's latency book is merged like the Rust agent's: its
    // measurement hops count as many samples (one a tick for each agent;
    // the leader's broadcast comes inside the measurement, no hop of its
    // own, in Rust as in Python).
    let r = util::metrics(rust.path());
    let count =
        |m: &serde_json::Value, link: &str| m["latency_us"][link]["count"].as_u64().unwrap();
    assert_eq!(
        count(&m, "measurement"),
        count(&r, "measurement"),
        "{}",
        m["latency_us"]
    );
    assert!(
        m["latency_us"].get("leader").is_none() && r["latency_us"].get("leader").is_none(),
        "{} vs {}",
        m["latency_us"],
        r["latency_us"]
    );
    let files = latency_files(py.path(), "agent-2");
    assert_eq!(files.len(), 1, "{files:?}");
    let f = &files[0];
    assert!(f["cpu_s"].as_f64().unwrap() > 0.0, "{f}");
    let counted = |f: &serde_json::Value, link: &str| -> u64 {
        let l = f["links"].as_array().unwrap().iter().find(|l| l[0] == link);
        l.map_or(0, |l| {
            l[1].as_array()
                .unwrap()
                .iter()
                .map(|b| b[1].as_u64().unwrap())
                .sum()
        })
    };
    let ticks = m["ticks"].as_u64().unwrap();
    assert_eq!(counted(f, "measurement"), ticks, "one measurement a tick");
}

/// The latency files of `process` in a run directory, parsed.
fn latency_files(dir: &Path, process: &str) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir.join("latency")).unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(&format!("{process}-")) && name.ends_with(".json") {
            let f: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(e.path()).unwrap()).unwrap();
            assert_eq!(f["process"], process, "{name}");
            out.push(f);
        }
    }
    out
}

/// The sensor faults of a run, one from a `[[chaos]]` table, the others
/// from `--chaos`: all four kinds on agent 2, windows 8–29 s.
const TABLE_FAULT: &str = "dropout agent 2 0.3 at 8s for 4s";
const CHAOS_FAULTS: &str = "noise agent 2 0.05m at 10s for 5s; stuck agent 2 at 20s for 3s; delay agent 2 0.2s at 26s for 3s";

/// `scenario` with [`TABLE_FAULT`] as a `[[chaos]]` table, written into
/// `dir` (its program path made absolute).
fn with_table_fault(dir: &TempDir, scenario: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(util::root().join("scenarios").join(scenario)).unwrap();
    let agent = util::root().join("examples/python/ni_agent.py");
    let text = text.replace(
        "\"../examples/python/ni_agent.py\"",
        &format!("{:?}", agent.display().to_string()),
    );
    let p = dir.join(scenario);
    std::fs::write(
        &p,
        format!("{text}\n[[chaos]]\nfault = \"{TABLE_FAULT}\"\n"),
    )
    .unwrap();
    p
}

/// A Python agent under chaos sensor faults sees what the Rust agent sees:
/// the same seeded dropouts and noise, the same frozen and delayed
/// readings, so the two runs fly the same trajectory; against the run
/// without faults, agent 2 alone departs once the first window opens and
/// comes back after the last one closes.
#[test]
fn a_python_agent_under_sensor_faults_flies_as_the_rust_one_does() {
    if !python_agent_available() {
        return;
    }
    let dir = TempDir::new("py-faults");
    let mut runs = Vec::new();
    for (scenario, tag) in [
        ("paper-test1.toml", "rust"),
        ("paper-test1-python.toml", "py"),
    ] {
        let s = with_table_fault(&dir, scenario);
        let out = dir.join(tag);
        let o = run(&[s.to_str().unwrap(), "--chaos", CHAOS_FAULTS], &out);
        assert!(o.status.success(), "{tag}: {}", util::stderr(&o));
        util::assert_clean(&out);
        runs.push(positions(&out));
    }
    let clean = dir.join("clean");
    let o = run(&["scenarios/paper-test1.toml"], &clean);
    assert!(o.status.success(), "{}", util::stderr(&o));
    let (rust, py, clean) = (&runs[0], &runs[1], positions(&clean));
    assert_eq!(rust.len(), py.len());
    assert_eq!(py.len(), clean.len());
    let gap = |p: &[f64; 2], q: &[f64; 2]| (p[0] - q[0]).abs().max((p[1] - q[1]).abs());
    let (mut worst, mut during, mut after) = (0.0f64, 0.0f64, 0.0f64);
    for (((t, a), (_, b)), (_, c)) in rust.iter().zip(py).zip(&clean) {
        worst = worst.max(a.iter().zip(b).map(|(p, q)| gap(p, q)).fold(0.0, f64::max));
        // Agent 2 leads no one: the others fly as without faults.
        assert_eq!(&b[..2], &c[..2], "tick {t}: agents 0 and 1 are untouched");
        let d = gap(&b[2], &c[2]);
        match t {
            // The first fault starts at 8 s (tick 800).
            0..=800 => assert_eq!(d, 0.0, "tick {t}: before the first window"),
            801..=2900 => during = during.max(d),
            6000.. => after = after.max(d),
            _ => {}
        }
    }
    eprintln!(
        "under faults: python vs rust {worst:e} m; agent 2 vs no faults: {during:e} m in 8–29 s, {after:e} m after 60 s"
    );
    assert!(
        worst <= TOLERANCE_M,
        "python vs rust under faults: {worst} m"
    );
    assert!(
        during > 1e-3,
        "the faults had no visible effect: {during} m"
    );
    assert!(
        after < 1e-4,
        "agent 2 did not come back: {after} m after 60 s"
    );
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
    // The restarted Python agent leaves its latency book (the killed one
    // its last checkpoint, if it lived to one).
    assert!(!latency_files(dir.path(), "agent-2").is_empty());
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
