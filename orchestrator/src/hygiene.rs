//! Leaving nothing behind: a run's iceoryx2 resources are found by their file
//! prefix (`fm_<run>_`, see `formica_node::services::FILE_PREFIX`) in `/dev/shm`
//! and under this user's iceoryx2 root (`/dev/shm/formica-<uid>/iceoryx2`),
//! and under the root earlier versions used (`/tmp/formica-<uid>/iceoryx2`),
//! where their dead runs left files too.
//!
//! A run is alive while its orchestrator holds the `flock` on its live
//! marker (`/tmp/formica-<uid>/live/<run>`): the kernel drops the lock when
//! that process ends in any way, so liveness is right across PID namespaces
//! (`unshare -p formica clean` once swept a live run whose pid it could not
//! see) and after PID reuse (a reused pid kept a dead run "alive"). Only
//! this user's files are ever touched: `/dev/shm` is shared by everyone.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use formica_node::services::{FILE_PREFIX, Ipc, RunSpec};
use iceoryx2::prelude::*;

pub const SHM_ROOT: &str = "/dev/shm";

/// This user's iceoryx2 root (node and service files); None if the user's
/// directory is not safe to use (every command that needs it says why).
pub fn iox_root() -> Option<PathBuf> {
    formica_node::services::iceoryx2_root().ok()
}

/// The iceoryx2 roots whose files may be this user's runs': the current
/// one and, if it exists, the one earlier versions used (on `/tmp`, in this
/// user's private directory), where their dead runs' files stay otherwise.
fn iox_roots() -> Vec<PathBuf> {
    let old = formica_node::services::user_dir()
        .ok()
        .map(|d| d.join("iceoryx2"))
        .filter(|d| d.symlink_metadata().is_ok_and(|m| m.is_dir()));
    iox_root().into_iter().chain(old).collect()
}

/// Where live runs register, so the next formica command can tell a dead
/// run's leftovers from a live run's files.
pub fn live_dir() -> anyhow::Result<PathBuf> {
    let dir = formica_node::services::user_dir()?.join("live");
    match std::fs::DirBuilder::new().create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(anyhow::anyhow!("create {}: {e}", dir.display())),
    }
    Ok(dir)
}

/// Remove the stale resources of every dead node of a run (iceoryx2's own
/// cleanup, which also tells live peers through the notifier-dead event).
pub fn cleanup_dead_nodes(spec: &RunSpec) -> usize {
    let mut removed = 0;
    let _ = Node::<Ipc>::list(spec.config(), |state| {
        if let NodeState::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// How many nodes of a run are alive (on this host's shared memory).
pub fn live_nodes(spec: &RunSpec) -> usize {
    let mut alive = 0;
    let _ = Node::<Ipc>::list(spec.config(), |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    });
    alive
}

fn my_uid() -> u32 {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() }
}

/// Every file of a run (or of all runs when `run_id` is `None`) that
/// belongs to this user.
pub fn files_of(run_id: Option<&str>) -> Vec<PathBuf> {
    let prefix = match run_id {
        Some(id) => format!("{FILE_PREFIX}{id}_"),
        None => FILE_PREFIX.to_string(),
    };
    let mut out = Vec::new();
    walk(Path::new(SHM_ROOT), &prefix, &mut out);
    for root in iox_roots() {
        walk(&root, &prefix, &mut out);
    }
    out.sort();
    // The iceoryx2 root lies under /dev/shm: its files were seen twice.
    out.dedup();
    out
}

fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let me = my_uid();
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name();
        let name = name.to_string_lossy();
        // Another user's files are never this user's to list or remove.
        let Ok(meta) = path.symlink_metadata() else {
            continue;
        };
        if meta.uid() != me {
            continue;
        }
        if name.starts_with(prefix) {
            out.push(path);
        } else if meta.is_dir() {
            walk(&path, prefix, out);
        }
    }
}

/// Remove every file of a run, and the node directories that this left
/// empty; returns what was removed.
///
/// A dead node's directory is named by its node id, not the run's prefix:
/// without the second step every process of a run that was killed left one
/// behind (ten a test suite, hundreds after a big swarm) until a `formica
/// clean` found it old and empty.
pub fn sweep(run_id: Option<&str>) -> Vec<PathBuf> {
    let files = files_of(run_id);
    let mut removed = Vec::new();
    let mut emptied = std::collections::BTreeSet::new();
    for f in files {
        let ok = match f.symlink_metadata() {
            Ok(m) if m.is_dir() => std::fs::remove_dir_all(&f).is_ok(),
            _ => std::fs::remove_file(&f).is_ok(),
        };
        if ok {
            if let Some(dir) = f.parent()
                && dir.parent().is_some_and(|p| p.ends_with("nodes"))
            {
                emptied.insert(dir.to_path_buf());
            }
            removed.push(f);
        }
    }
    // rmdir removes only an empty directory: one still holding another
    // run's files (none should) stays.
    removed.extend(
        emptied
            .into_iter()
            .filter(|d| std::fs::remove_dir(d).is_ok()),
    );
    removed
}

/// Make a run's shared memory owner-only. iceoryx2 creates its global
/// management segment (`fm_<run>_…global_mgmt`) readable and writable by
/// every user, whatever its configuration: 64 bytes written into it by
/// another user once stopped a swarm from restarting agents. Every process
/// of a run is this user's, so owner-only costs nothing. Called right after
/// the run's first node exists.
pub fn make_private(run_id: &str) -> usize {
    let mut changed = 0;
    for f in files_of(Some(run_id)) {
        let Ok(m) = f.symlink_metadata() else {
            continue;
        };
        if m.is_file() && m.mode() & 0o077 != 0 {
            let private = std::fs::Permissions::from_mode(m.mode() & 0o700);
            if std::fs::set_permissions(&f, private).is_ok() {
                changed += 1;
            }
        }
    }
    changed
}

/// Whether the marker `path` is held by a live orchestrator.
fn held(path: &Path) -> bool {
    let Ok(f) = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
    else {
        return false;
    };
    // SAFETY: flock on a descriptor this function owns; closing it drops
    // the shared lock again.
    let r = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_SH | libc::LOCK_NB) };
    r != 0 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EWOULDBLOCK)
}

/// The orchestrator pid (as it saw itself) of live run `run`, if it is alive.
pub fn live_pid(run: &str) -> Option<i32> {
    let path = live_dir().ok()?.join(run);
    if !held(&path) {
        return None;
    }
    std::fs::read_to_string(&path).ok()?.trim().parse().ok()
}

/// Live runs of this user: (run id, pid).
pub fn live_runs() -> Vec<(String, i32)> {
    let Ok(dir) = live_dir() else {
        return Vec::new();
    };
    let mut runs: Vec<(String, i32)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let run = e.file_name().to_string_lossy().to_string();
            if run.starts_with('.') {
                return None;
            }
            let pid = live_pid(&run)?;
            Some((run, pid))
        })
        .collect();
    runs.sort();
    runs
}

/// Run ids that have files but whose orchestrator is gone (its marker is
/// missing or no longer locked).
pub fn dead_runs() -> Vec<String> {
    let Ok(live) = live_dir() else {
        return Vec::new();
    };
    // Runs of this user's iceoryx2 root: a run id seen only in the shared
    // /dev/shm may be another formica's (another user, or another version
    // beside this one), whose liveness this marker directory cannot tell.
    let mut mine = Vec::new();
    for root in iox_roots() {
        walk(&root, FILE_PREFIX, &mut mine);
    }
    let mut runs: Vec<String> = mine
        .iter()
        .filter_map(|p| {
            let name = p.file_name()?.to_string_lossy().to_string();
            let rest = name.strip_prefix(FILE_PREFIX)?;
            Some(rest.split('_').next()?.to_string())
        })
        .collect();
    // Markers left unlocked by a killed orchestrator, even with no files.
    for e in std::fs::read_dir(&live).into_iter().flatten().flatten() {
        let run = e.file_name().to_string_lossy().to_string();
        if !run.starts_with('.') {
            runs.push(run);
        }
    }
    runs.sort();
    runs.dedup();
    runs.into_iter()
        .filter(|run| !held(&live.join(run)))
        .collect()
}

/// A run's live marker: `<user dir>/live/<run>` holding this process's pid
/// and locked (`flock`) by it, from before the run's first iceoryx2 file
/// exists until it is gone, so no other formica process takes the run's
/// files for a dead run's.
#[derive(Debug)]
pub struct LiveMarker {
    path: Option<PathBuf>,
    _lock: Option<File>,
}

impl LiveMarker {
    pub fn register(run_id: &str) -> anyhow::Result<Self> {
        let dir = live_dir()?;
        let path = dir.join(run_id);
        // Locked under a temporary name, then renamed into place: a marker
        // is never seen unlocked while its run lives (it would be taken
        // for a dead run's and swept).
        let tmp = dir.join(format!(".{run_id}.{}", std::process::id()));
        let _ = std::fs::remove_file(&tmp);
        let mut f = OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&tmp)
            .map_err(|e| anyhow::anyhow!("create the live marker {}: {e}", tmp.display()))?;
        // SAFETY: flock on a descriptor this function owns.
        if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let e = std::io::Error::last_os_error();
            let _ = std::fs::remove_file(&tmp);
            anyhow::bail!("lock the live marker {}: {e}", tmp.display());
        }
        let _ = write!(f, "{}", std::process::id());
        std::fs::rename(&tmp, &path)
            .map_err(|e| anyhow::anyhow!("register the run at {}: {e}", path.display()))?;
        Ok(Self {
            path: Some(path),
            _lock: Some(f),
        })
    }
}

impl Drop for LiveMarker {
    fn drop(&mut self) {
        if let Some(p) = &self.path {
            std::fs::remove_file(p).ok();
        }
    }
}

/// Empty directories under this user's iceoryx2 `nodes/` that have been
/// empty for a while (a node that is being created has one for an
/// instant): dead nodes leave them behind, hundreds after a big swarm.
pub fn remove_empty_node_dirs() -> Vec<PathBuf> {
    iox_roots()
        .iter()
        .flat_map(|root| remove_empty_node_dirs_in(root))
        .collect()
}

fn remove_empty_node_dirs_in(root: &Path) -> Vec<PathBuf> {
    let old_enough = |m: &std::fs::Metadata| {
        m.modified()
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age > std::time::Duration::from_secs(10))
    };
    let me = my_uid();
    let mut removed = Vec::new();
    for e in std::fs::read_dir(root.join("nodes"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let p = e.path();
        let Ok(m) = p.symlink_metadata() else {
            continue;
        };
        let empty = std::fs::read_dir(&p).is_ok_and(|mut d| d.next().is_none());
        // rmdir removes only an empty directory: a node that just wrote
        // into it keeps it.
        if m.is_dir() && m.uid() == me && empty && old_enough(&m) && std::fs::remove_dir(&p).is_ok()
        {
            removed.push(p);
        }
    }
    removed
}

/// Remove what dead runs left (a SIGKILLed orchestrator cannot clean up
/// after itself); every user-facing command starts with this. Returns the
/// number of files removed.
pub fn clean_dead_runs() -> usize {
    let Ok(live) = live_dir() else {
        return 0;
    };
    let mut total = 0;
    for run in dead_runs() {
        total += sweep(Some(&run)).len();
        std::fs::remove_file(live.join(&run)).ok();
    }
    // A marker whose orchestrator died before renaming it into place.
    for e in std::fs::read_dir(&live).into_iter().flatten().flatten() {
        if e.file_name().to_string_lossy().starts_with('.') && !held(&e.path()) {
            std::fs::remove_file(e.path()).ok();
        }
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Held by every test that makes a dead run's files or sweeps dead
    /// runs: `clean_dead_runs` in one would sweep another's files between
    /// its write and its look.
    static DEAD_RUNS: std::sync::Mutex<()> = std::sync::Mutex::new(());

    fn dead_runs_lock() -> std::sync::MutexGuard<'static, ()> {
        DEAD_RUNS.lock().unwrap_or_else(|e| e.into_inner())
    }

    #[test]
    fn a_run_is_alive_while_its_marker_is_locked_not_while_its_pid_exists() {
        let _serial = dead_runs_lock();
        let run = format!("rlive{}", std::process::id());
        let marker = LiveMarker::register(&run).unwrap();
        assert_eq!(live_pid(&run), Some(std::process::id() as i32));
        assert!(!dead_runs().contains(&run));
        // A marker whose lock is gone is dead, though its pid (ours) exists.
        let path = live_dir().unwrap().join(&run);
        let unlocked = live_dir().unwrap().join(format!("{run}x"));
        std::fs::write(&unlocked, std::process::id().to_string()).unwrap();
        assert_eq!(live_pid(&format!("{run}x")), None);
        assert!(dead_runs().contains(&format!("{run}x")));
        clean_dead_runs();
        assert!(!unlocked.exists(), "a dead marker is removed");
        assert!(path.exists(), "a live one stays");
        drop(marker);
        assert!(!path.exists());
    }

    #[test]
    fn a_dead_runs_files_under_the_old_root_on_tmp_are_swept_too() {
        let _serial = dead_runs_lock();
        let old = formica_node::services::user_dir()
            .unwrap()
            .join("iceoryx2")
            .join("services");
        std::fs::create_dir_all(&old).unwrap();
        let run = format!("rold{}", std::process::id());
        let file = old.join(format!("{FILE_PREFIX}{run}_x.service"));
        std::fs::write(&file, "").unwrap();
        assert!(dead_runs().contains(&run), "{:?}", dead_runs());
        assert!(files_of(Some(&run)).contains(&file));
        clean_dead_runs();
        assert!(!file.exists(), "swept");
        // A live run's file there stays.
        let live = format!("rlold{}", std::process::id());
        let marker = LiveMarker::register(&live).unwrap();
        let kept = old.join(format!("{FILE_PREFIX}{live}_x.service"));
        std::fs::write(&kept, "").unwrap();
        clean_dead_runs();
        assert!(kept.exists(), "a live run's file stays");
        drop(marker);
        std::fs::remove_file(&kept).unwrap();
    }

    #[test]
    fn a_swept_run_leaves_no_node_directory() {
        let root = iox_root().expect("this user's iceoryx2 root");
        let _serial = dead_runs_lock();
        let run = format!("sweeptest{}", std::process::id());
        let dead = root.join("nodes").join(format!("9{}", std::process::id()));
        std::fs::create_dir_all(&dead).unwrap();
        // Gone even if the test fails.
        struct Remove(PathBuf);
        impl Drop for Remove {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
        let _remove = Remove(dead.clone());
        let details = dead.join(format!("{FILE_PREFIX}{run}_node.details"));
        std::fs::write(&details, "").unwrap();
        let removed = sweep(Some(&run));
        assert!(
            removed.contains(&details) && removed.contains(&dead),
            "{removed:?}"
        );
        assert!(
            !dead.exists(),
            "the dead node's directory goes with its files"
        );
    }

    #[test]
    fn empty_node_directories_go_only_when_old() {
        let Some(root) = iox_root() else { return };
        let nodes = root.join("nodes");
        std::fs::create_dir_all(&nodes).unwrap();
        let fresh = nodes.join(format!("formica-test-{}", std::process::id()));
        std::fs::create_dir(&fresh).unwrap();
        assert!(!remove_empty_node_dirs().contains(&fresh), "just made");
        std::fs::remove_dir(&fresh).unwrap();
    }
}
