//! Leaving nothing behind: a run's iceoryx2 resources are found by their file
//! prefix (`fm_<run>_`, see `protocol::services::FILE_PREFIX`) in `/dev/shm`
//! and under iceoryx2's runtime directory.

use std::path::{Path, PathBuf};

use iceoryx2::prelude::*;
use protocol::services::{FILE_PREFIX, Ipc, RunSpec};

/// Where iceoryx2 keeps its node and service files (its default root).
pub const IOX_ROOT: &str = "/tmp/iceoryx2";
pub const SHM_ROOT: &str = "/dev/shm";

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

/// Every file of a run (or of all runs when `run_id` is `None`).
pub fn files_of(run_id: Option<&str>) -> Vec<PathBuf> {
    let prefix = match run_id {
        Some(id) => format!("{FILE_PREFIX}{id}_"),
        None => FILE_PREFIX.to_string(),
    };
    let mut out = Vec::new();
    for root in [SHM_ROOT, IOX_ROOT] {
        walk(Path::new(root), &prefix, &mut out);
    }
    out.sort();
    out
}

fn walk(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name();
        let name = name.to_string_lossy();
        let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if name.starts_with(prefix) {
            out.push(path);
        } else if is_dir {
            walk(&path, prefix, out);
        }
    }
}

/// Remove every file of a run; returns what was removed.
pub fn sweep(run_id: Option<&str>) -> Vec<PathBuf> {
    let files = files_of(run_id);
    let mut removed = Vec::new();
    for f in files {
        let ok = if f.is_dir() {
            std::fs::remove_dir_all(&f).is_ok()
        } else {
            std::fs::remove_file(&f).is_ok()
        };
        if ok {
            removed.push(f);
        }
    }
    removed
}

/// Run ids that have files but whose orchestrator is gone: every run records
/// its orchestrator's pid in `runs/.live/<run>`; when that pid no longer
/// exists the run is dead and its files can go.
pub fn dead_runs(live_dir: &Path) -> Vec<String> {
    let mut runs: Vec<String> = files_of(None)
        .iter()
        .filter_map(|p| {
            let name = p.file_name()?.to_string_lossy().to_string();
            let rest = name.strip_prefix(FILE_PREFIX)?;
            Some(rest.split('_').next()?.to_string())
        })
        .collect();
    runs.sort();
    runs.dedup();
    runs.into_iter()
        .filter(|run| {
            let pid = std::fs::read_to_string(live_dir.join(run))
                .ok()
                .and_then(|s| s.trim().parse::<i32>().ok());
            match pid {
                // SAFETY: kill(pid, 0) only checks for existence.
                Some(pid) => (unsafe { libc::kill(pid, 0) }) != 0,
                None => true,
            }
        })
        .collect()
}

/// A run's live marker: `/tmp/formica-live/<run>` holding this process's
/// pid, from before the run's first iceoryx2 file exists until it is gone,
/// so no other formica process takes the run's files for a dead run's.
#[derive(Debug)]
pub struct LiveMarker {
    path: PathBuf,
}

impl LiveMarker {
    pub fn register(run_id: &str) -> Self {
        let dir = crate::run::live_dir();
        std::fs::create_dir_all(&dir).ok();
        let path = dir.join(run_id);
        std::fs::write(&path, std::process::id().to_string()).ok();
        Self { path }
    }
}

impl Drop for LiveMarker {
    fn drop(&mut self) {
        std::fs::remove_file(&self.path).ok();
    }
}

/// Remove what dead runs left (a SIGKILLed orchestrator cannot clean up
/// after itself); every user-facing command starts with this. Returns the
/// number of files removed.
pub fn clean_dead_runs() -> usize {
    let live = crate::run::live_dir();
    let mut total = 0;
    for run in dead_runs(&live) {
        total += sweep(Some(&run)).len();
        std::fs::remove_file(live.join(&run)).ok();
    }
    total
}
