//! Helpers for the multi-process tests: the binary, temporary run
//! directories, and commands with a watchdog (a hang fails the test with a
//! message instead of stalling the suite; no test asserts a duration).

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The workspace root (the tests crate is one of its members).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// The `formica` binary, built once if it is not there yet.
pub fn formica() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let target = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| root().join("target"));
        let bin = target.join("debug").join("formica");
        let status = Command::new(env!("CARGO"))
            .args(["build", "-q", "-p", "formica"])
            .current_dir(root())
            .status()
            .expect("run cargo build");
        assert!(status.success(), "cargo build -p formica failed");
        bin
    })
    .clone()
}

/// A directory removed on drop, unique per test.
#[derive(Debug)]
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = N.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let p = std::env::temp_dir().join(format!("formica-test-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("create temp dir");
        Self(p)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    pub fn join(&self, s: &str) -> PathBuf {
        self.0.join(s)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Run formica with `args`; kill it (and fail) if it outlives `watchdog`.
pub fn formica_run(args: &[&str], watchdog: Duration) -> Output {
    let mut c = Command::new(formica());
    c.args(args);
    run_watched(c, watchdog)
}

/// Run `c` in the workspace root, output captured; kill it (and fail) if
/// it outlives `watchdog`.
pub fn run_watched(mut c: Command, watchdog: Duration) -> Output {
    let mut child = c
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start formica");
    let start = Instant::now();
    loop {
        if let Some(_st) = child.try_wait().expect("wait") {
            return child.wait_with_output().expect("output");
        }
        if start.elapsed() > watchdog {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "{c:?} hung (watchdog {watchdog:?}); stderr: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Write `text` to `path` as an executable script (a fake or wrapped
/// program for `--agent-exe` and `agents[].program`).
pub fn executable(path: &Path, text: &str) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::write(path, text).expect("write the script");
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755))
        .expect("make the script executable");
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// This user's iceoryx2 root (formica keeps one per user).
pub fn iceoryx2_root() -> PathBuf {
    // SAFETY: geteuid has no preconditions.
    PathBuf::from(format!("/dev/shm/formica-{}/iceoryx2", unsafe {
        libc::geteuid()
    }))
}

/// Files a run left in /dev/shm or iceoryx2's directory.
pub fn leftovers(run_id: &str) -> Vec<String> {
    let prefix = format!("fm_{run_id}_");
    let mut out = Vec::new();
    for root in [PathBuf::from("/dev/shm"), iceoryx2_root()] {
        walk(&root, &prefix, &mut out);
    }
    // The iceoryx2 root lies under /dev/shm.
    out.sort();
    out.dedup();
    out
}

fn walk(dir: &Path, prefix: &str, out: &mut Vec<String>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with(prefix) {
            out.push(e.path().display().to_string());
        } else if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            walk(&e.path(), prefix, out);
        }
    }
}

/// Processes whose command line mentions `needle` (e.g. a run id).
pub fn processes_with(needle: &str) -> Vec<String> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return out;
    };
    for e in rd.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if !name.chars().all(|c| c.is_ascii_digit()) {
            continue;
        }
        if let Ok(cmd) = std::fs::read(e.path().join("cmdline")) {
            let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
            if cmd.contains(needle) {
                out.push(format!("{name}: {cmd}"));
            }
        }
    }
    out
}

pub fn metrics(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("metrics.json")).expect("metrics.json");
    serde_json::from_str(&text).expect("metrics.json parses")
}

/// Start `formica run SCENARIO --clock realtime --out OUT -q ARGS…` in the
/// background (stdout and stderr discarded); the caller stops it.
pub fn spawn_realtime(scenario: &str, out: &Path, args: &[&str]) -> std::process::Child {
    Command::new(formica())
        .args(["run", scenario, "--clock", "realtime", "--out"])
        .arg(out)
        .arg("-q")
        .args(args)
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start formica run")
}

/// Wait until the run in `out` has recorded `frames` ticks of `robots`
/// robots (trajectory.bin format 5: 24-byte header, 8 + 152 per robot a
/// frame); fails the test after a minute.
pub fn wait_for_frames(out: &Path, robots: u64, frames: u64) {
    let want = 24 + frames * (8 + 152 * robots);
    let t = Instant::now();
    while std::fs::metadata(out.join("trajectory.bin")).map_or(0, |m| m.len()) < want {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the run never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The run id a run directory was given.
pub fn run_id(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("run_id"))
        .expect("run_id written at start")
        .trim()
        .to_string()
}

/// The run of `dir` left nothing behind: no shared memory, no process.
pub fn assert_clean(dir: &Path) {
    let id = run_id(dir);
    assert!(leftovers(&id).is_empty(), "leftovers: {:?}", leftovers(&id));
    assert!(
        processes_with(&id).is_empty(),
        "processes left: {:?}",
        processes_with(&id)
    );
}
