//! Every ending leaves a complete record, and a run's directory is its own:
//! locks, refusals, stop signals, a closed stderr, an exhausted restart
//! budget, a full disk and a SIGKILLed orchestrator.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::util::{self, TempDir, run_id};

const WATCHDOG: Duration = Duration::from_secs(240);
const SCENARIO: &str = "scenarios/paper-test1.toml";

fn signal(child: &std::process::Child, sig: i32) {
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, sig) };
}

/// Wait for `child` under the watchdog; kill it and fail if it hangs.
fn wait(child: &mut std::process::Child) -> std::process::ExitStatus {
    let t = std::time::Instant::now();
    loop {
        if let Some(st) = child.try_wait().expect("wait") {
            return st;
        }
        if t.elapsed() > WATCHDOG {
            let _ = child.kill();
            let _ = child.wait();
            panic!("formica hung after the signal");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A run's record: metrics with an outcome, the MCAP and a report that does
/// not pass an unfinished run; nothing left in /dev/shm or iceoryx2's dirs.
fn assert_complete_record(out: &Path, outcome_starts: &str) -> serde_json::Value {
    let m = util::metrics(out);
    let outcome = m["outcome"].as_str().unwrap_or_default();
    assert!(outcome.starts_with(outcome_starts), "outcome {outcome:?}");
    assert!(out.join("run.mcap").exists(), "no run.mcap");
    let report = std::fs::read_to_string(out.join("report.html")).expect("report.html");
    if outcome != "completed" {
        assert!(
            report.contains(r#"<p class="summary fail">FAIL (run "#),
            "the report of a {outcome:?} run does not say so"
        );
    }
    let id = run_id(out);
    assert!(
        util::leftovers(&id).is_empty(),
        "{:?}",
        util::leftovers(&id)
    );
    m
}

#[test]
fn a_second_run_into_the_same_directory_is_refused_naming_the_first() {
    let dir = TempDir::new("lock");
    let out = dir.join("run");
    let mut first = util::spawn_realtime(SCENARIO, &out, &["--duration", "30"]);
    util::wait_for_frames(&out, 3, 5);
    let id = run_id(&out);
    let o = util::formica_run(
        &[
            "run",
            SCENARIO,
            "--out",
            &out.display().to_string(),
            "--force",
            "-q",
        ],
        WATCHDOG,
    );
    signal(&first, libc::SIGTERM);
    wait(&mut first);
    let err = util::stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--out") && err.contains(&format!("pid {} run {id}", first.id())),
        "{err}"
    );
    // The first run's record is its own.
    let m = assert_complete_record(&out, "interrupted");
    assert_eq!(m["run_id"].as_str(), Some(id.as_str()));

    // Ended, the directory holds a run: refused without --force …
    let args = ["run", SCENARIO, "--out", &out.display().to_string(), "-q"];
    let o = util::formica_run(&args, WATCHDOG);
    assert_eq!(o.status.code(), Some(2), "{}", util::stderr(&o));
    assert!(util::stderr(&o).contains(&format!("holds run {id}")));
    assert_eq!(run_id(&out), id, "a refused run touches nothing");
    // … replaced with it.
    let mut forced = args.to_vec();
    forced.extend(["--force", "--duration", "0.5"]);
    let o = util::formica_run(&forced, WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    let m = assert_complete_record(&out, "completed");
    assert_ne!(m["run_id"].as_str(), Some(id.as_str()));
}

#[test]
fn run_files_are_private_and_links_in_out_are_not_followed() {
    use std::os::unix::fs::PermissionsExt;
    let dir = TempDir::new("private");
    let precious = dir.join("precious");
    std::fs::write(&precious, "keep").unwrap();
    std::fs::set_permissions(&precious, std::fs::Permissions::from_mode(0o600)).unwrap();
    let out = dir.join("run");
    std::fs::create_dir(&out).unwrap();
    std::os::unix::fs::symlink(&precious, out.join("scenario.toml")).unwrap();
    let out_s = out.display().to_string();
    let args = ["run", SCENARIO, "--out", &out_s, "-q", "--duration", "0.5"];
    let o = util::formica_run(&args, WATCHDOG);
    assert_eq!(
        o.status.code(),
        Some(2),
        "a planted link is an earlier run's file"
    );
    let mut forced = args.to_vec();
    forced.push("--force");
    let o = util::formica_run(&forced, WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "keep");
    let mode = |p: &Path| std::fs::symlink_metadata(p).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode(&precious), 0o600);
    assert_eq!(mode(&out), 0o700);
    for e in std::fs::read_dir(&out).unwrap().flatten() {
        let m = mode(&e.path());
        let want = if e.path().is_dir() { 0o700 } else { 0o600 };
        assert_eq!(m, want, "{} is {m:o}", e.path().display());
    }
    // --out itself a link: refused.
    let link = dir.join("link");
    std::os::unix::fs::symlink(&out, &link).unwrap();
    let o = util::formica_run(
        &[
            "run",
            SCENARIO,
            "--out",
            &link.display().to_string(),
            "--force",
        ],
        WATCHDOG,
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(
        util::stderr(&o).contains("symbolic link"),
        "{}",
        util::stderr(&o)
    );
    // Shared on request: readable, never writable, by others.
    let shared = dir.join("shared");
    let o = util::formica_run(
        &[
            "run",
            SCENARIO,
            "--out",
            &shared.display().to_string(),
            "--share",
            "-q",
            "--duration",
            "0.5",
        ],
        WATCHDOG,
    );
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert_eq!(mode(&shared), 0o755);
    assert_eq!(mode(&shared.join("metrics.json")), 0o644);
}

#[test]
fn every_stop_signal_leaves_a_complete_record() {
    for (sig, name) in [
        (libc::SIGHUP, "hup"),
        (libc::SIGTERM, "term"),
        (libc::SIGINT, "int"),
        (libc::SIGUSR1, "usr1"),
    ] {
        let dir = TempDir::new(name);
        let out = dir.join("run");
        let mut child = util::spawn_realtime(SCENARIO, &out, &["--duration", "30"]);
        util::wait_for_frames(&out, 3, 20);
        signal(&child, sig);
        let st = wait(&mut child);
        assert_eq!(st.code(), Some(1), "SIG{name}: {st:?}");
        assert_complete_record(&out, "interrupted");
        assert!(util::processes_with(&run_id(&out)).is_empty());
    }
}

#[test]
fn a_closed_stderr_does_not_stop_the_swarm() {
    let dir = TempDir::new("epipe");
    let out = dir.join("run");
    let mut child = Command::new(util::formica())
        .args(["-vv", "run", SCENARIO, "--duration", "2", "--out"])
        .arg(&out)
        .current_dir(util::root())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start formica");
    // `formica -vv run … 2>&1 | head -2`: the reader goes away at once.
    drop(child.stderr.take());
    let st = wait(&mut child);
    assert!(st.success(), "{st:?}");
    assert_complete_record(&out, "completed");
}

#[test]
fn an_exhausted_restart_budget_still_writes_the_record() {
    let dir = TempDir::new("budget");
    let out = dir.join("run");
    let o = util::formica_run(
        &[
            "run",
            SCENARIO,
            "--duration",
            "20",
            "--out",
            &out.display().to_string(),
            "-q",
            "--agent-fixture",
            "1:crash-on-first-sample",
        ],
        WATCHDOG,
    );
    let err = util::stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("restart budget exhausted"), "{err}");
    let m = assert_complete_record(&out, "failed: agent 1");
    let faults = m["faults"].as_array().expect("faults");
    assert!(faults.len() > 1, "{faults:?}");
    assert!(m["restarts"].as_u64() > Some(0));
}

/// A full /dev/shm (a tmpfs of its own in a mount namespace of its own,
/// filled to the last block): iceoryx2 would take a SIGBUS writing its
/// first segment; formica refuses in one line and exits 1.
#[test]
fn a_full_dev_shm_is_refused_in_one_line_not_a_sigbus() {
    let dir = TempDir::new("fullshm");
    let out = dir.join("run");
    let script = format!(
        "mount -t tmpfs -o size=2M tmpfs /dev/shm || exit 77; \
         dd if=/dev/zero of=/dev/shm/filler bs=64k 2>/dev/null; \
         exec {} run {SCENARIO} -q --duration 1 --out {}",
        util::formica().display(),
        out.display()
    );
    let o = Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .current_dir(util::root())
        .output()
        .expect("run unshare");
    if o.status.code() == Some(77) || (!o.status.success() && o.stderr.starts_with(b"unshare")) {
        eprintln!("skipped: cannot make a mount namespace here (needs root)");
        return;
    }
    let err = util::stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 1, "{err}");
    assert!(lines[0].contains("/dev/shm has only"), "{err}");
}

#[test]
fn a_full_disk_stops_the_run_at_once_and_keeps_what_was_written() {
    let dir = TempDir::new("enospc");
    let mnt = dir.join("disk");
    std::fs::create_dir(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=300k", "tmpfs"])
        .arg(&mnt)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: cannot mount a tmpfs here (needs root)");
        return;
    }
    struct Unmount<'a>(&'a Path);
    impl Drop for Unmount<'_> {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(self.0).status();
        }
    }
    let _unmount = Unmount(&mnt);
    let out = mnt.join("run");
    let o = util::formica_run(
        &[
            "run",
            SCENARIO,
            "--duration",
            "60",
            "--out",
            &out.display().to_string(),
            "-q",
        ],
        WATCHDOG,
    );
    let err = util::stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("no space left on {}", out.display())),
        "{err}"
    );
    assert!(
        !err.contains("restarted"),
        "a full disk is not restarted: {err}"
    );
    let trajectory = std::fs::metadata(out.join("trajectory.bin")).expect("trajectory kept");
    assert!(trajectory.len() > 24, "what was written is kept");
    let parts: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".part"))
        .collect();
    assert!(parts.is_empty(), "{parts:?}");
    let id = run_id(&out);
    assert!(
        util::leftovers(&id).is_empty(),
        "{:?}",
        util::leftovers(&id)
    );
    assert!(util::processes_with(&id).is_empty());
}

#[test]
fn report_after_an_orchestrator_sigkill_rebuilds_mcap_and_metrics() {
    let dir = TempDir::new("sigkill");
    let out = dir.join("run");
    let mut child = util::spawn_realtime(SCENARIO, &out, &["--duration", "30"]);
    util::wait_for_frames(&out, 3, 20);
    let id = run_id(&out);
    signal(&child, libc::SIGKILL);
    wait(&mut child);
    // Its processes die with it (PR_SET_PDEATHSIG); wait for the last.
    let t = std::time::Instant::now();
    while !util::processes_with(&id).is_empty() {
        assert!(t.elapsed() < WATCHDOG, "{:?}", util::processes_with(&id));
        std::thread::sleep(Duration::from_millis(20));
    }
    // A half-written MCAP of the killed orchestrator.
    let stale = out.join(format!("run.mcap.{}.part", child.id()));
    std::fs::write(&stale, b"").unwrap();
    let o = util::formica_run(&["report", &out.display().to_string()], WATCHDOG);
    assert!(o.status.success(), "{}", util::stderr(&o));
    assert!(!stale.exists(), "the stale part file stays");
    let m = assert_metrics_rebuilt(&out);
    assert_eq!(m["run_id"].as_str(), Some(id.as_str()));
    let o = util::formica_run(&["clean"], WATCHDOG);
    assert!(o.status.success());
    assert!(
        util::leftovers(&id).is_empty(),
        "{:?}",
        util::leftovers(&id)
    );
}

fn assert_metrics_rebuilt(out: &Path) -> serde_json::Value {
    let m = util::metrics(out);
    assert!(
        m["outcome"]
            .as_str()
            .is_some_and(|o| o.starts_with("interrupted")),
        "{}",
        m["outcome"]
    );
    assert!(m["ticks"].as_u64() >= Some(20), "{}", m["ticks"]);
    assert!(out.join("run.mcap").exists());
    m
}

/// `formica ARGS` as user nobody (`setpriv`), when this test runs as root;
/// None otherwise (the caller skips, saying so).
fn as_nobody(args: &[&str]) -> Option<std::process::Output> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return None;
    }
    let o = Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "--"])
        .arg(util::formica())
        .args(args)
        .current_dir("/")
        .stdin(Stdio::null())
        .output()
        .ok()?;
    Some(o)
}

/// The per-user directories the second user's formica makes (its iceoryx2
/// root on tmpfs, its run markers), removed when the test ends if the test
/// made them: a test leaves nothing in /dev/shm, pass or fail.
struct NobodysDirs(Vec<std::path::PathBuf>);

impl NobodysDirs {
    fn note() -> Self {
        let dirs = ["/dev/shm/formica-65534", "/tmp/formica-65534"]
            .into_iter()
            .map(std::path::PathBuf::from)
            .filter(|d| !d.exists())
            .collect();
        Self(dirs)
    }
}

impl Drop for NobodysDirs {
    fn drop(&mut self) {
        for d in &self.0 {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

#[test]
fn another_user_cannot_read_write_stop_or_sweep_a_run() {
    let _made = NobodysDirs::note();
    let dir = TempDir::new("nobody");
    let out = dir.join("run");
    let mut child = util::spawn_realtime(SCENARIO, &out, &["--duration", "30"]);
    util::wait_for_frames(&out, 3, 20);
    let id = run_id(&out);
    let files = util::leftovers(&id);
    let checks = || {
        // Every shared-memory file of the run is owner-only.
        for f in files.iter().filter(|f| f.starts_with("/dev/shm/")) {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode & 0o077, 0, "{f} is {mode:o}");
        }
        let Some(o) = as_nobody(&["clean"]) else {
            eprintln!("skipped the second-user part: not root");
            return;
        };
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let o = as_nobody(&["chaos", &id, "kill agent 1"]).unwrap();
        assert_eq!(o.status.code(), Some(2), "nobody reached the swarm");
        let o = as_nobody(&["ps"]).unwrap();
        assert!(!String::from_utf8_lossy(&o.stdout).contains(&id));
        let o = as_nobody(&["report", &out.display().to_string()]).unwrap();
        assert!(!o.status.success(), "nobody wrote a report");
        // Reading the run's files or its shared memory directly: refused.
        let shm = files.iter().find(|f| f.contains("global_mgmt")).cloned();
        for f in [
            out.join("metrics.json").display().to_string(),
            out.join("trajectory.bin").display().to_string(),
        ]
        .into_iter()
        .chain(shm)
        {
            let st = Command::new("setpriv")
                .args([
                    "--reuid=65534",
                    "--regid=65534",
                    "--clear-groups",
                    "--",
                    "dd",
                    "of=/dev/null",
                    "count=1",
                ])
                .arg(format!("if={f}"))
                .stderr(Stdio::null())
                .status()
                .unwrap();
            assert!(!st.success(), "nobody read {f}");
        }
        // A `clean` in another PID namespace sees no orchestrator pid, but
        // the run's lock still says it is alive.
        let st = Command::new("unshare")
            .args(["-p", "-f", "--mount-proc"])
            .arg(util::formica())
            .arg("clean")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        if st.is_ok_and(|s| s.success()) {
            assert_eq!(util::leftovers(&id), files, "a live run was swept");
        } else {
            eprintln!("skipped the PID-namespace part: unshare -p failed");
        }
    };
    let result = std::panic::catch_unwind(checks);
    let live = util::leftovers(&id);
    signal(&child, libc::SIGTERM);
    let st = wait(&mut child);
    result.unwrap();
    assert_eq!(live.len(), files.len(), "nobody swept the run");
    assert_eq!(st.code(), Some(1), "stopped by our SIGTERM only");
    assert_complete_record(&out, "interrupted");
}

#[test]
fn chaos_requests_are_answered_refusals_and_busy_included() {
    let dir = TempDir::new("chaosreply");
    let out = dir.join("run");
    let mut child = util::spawn_realtime(SCENARIO, &out, &["--duration", "60"]);
    util::wait_for_frames(&out, 3, 20);
    let id = run_id(&out);
    let chaos = |spec: &str| util::formica_run(&["chaos", &id, spec], WATCHDOG);
    let checks = || {
        // The words parse, but the swarm has no agent 7.
        let o = chaos("kill agent 7");
        let err = util::stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("refused") && err.contains('7'), "{err}");
        // Sensor faults are set at start only.
        let o = chaos("noise agent 1 0.05m for 1s");
        let err = util::stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(
            err.contains("sensor faults are set when a run starts"),
            "{err}"
        );
        let o = chaos("stop agent 2 for 0.2s");
        assert!(o.status.success(), "{}", util::stderr(&o));
        assert!(String::from_utf8_lossy(&o.stdout).contains("1 fault(s) scheduled"));
        // Many clients at once: each is answered or told it is busy.
        let clients: Vec<_> = (0..40)
            .map(|_| {
                Command::new(util::formica())
                    .args(["chaos", &id, "stop agent 2 for 0.01s"])
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .expect("start formica chaos")
            })
            .collect();
        let mut busy = 0;
        for c in clients {
            let o = c.wait_with_output().expect("wait");
            if !o.status.success() {
                let err = String::from_utf8_lossy(&o.stderr).to_string();
                assert!(err.contains("busy") && err.contains("retry"), "{err}");
                busy += 1;
            }
        }
        eprintln!("{busy} of 40 concurrent chaos clients were told to retry");
    };
    let result = std::panic::catch_unwind(checks);
    signal(&child, libc::SIGTERM);
    wait(&mut child);
    result.unwrap();
    let m = assert_complete_record(&out, "interrupted");
    let faults = m["faults"].as_array().expect("faults");
    assert!(
        faults.iter().any(|f| f["origin"] == "request"),
        "{faults:?}"
    );
}
