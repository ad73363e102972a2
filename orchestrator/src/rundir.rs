//! A run's directory is its own: claimed under an exclusive lock for the
//! whole run, never shared with a run still flying, never replaced without
//! `--force`, never reached through a symbolic link, private by default.
//!
//! Two runs given the same `--out` used to write into each other (one ended
//! with the other's metrics); a link planted in `--out` made a root run write
//! through it. So the directory is opened with `O_NOFOLLOW`, must belong to
//! this user and be writable by no one else (then no one else can plant a
//! link in it during the run), and the orchestrator's own files are created
//! with `O_EXCL` (which never follows a link).
//!
//! Private means 0700 directories and 0600 files (the umask the run's
//! processes inherit); `formica run --share` makes them 0755/0644, readable
//! by other users, never writable.

use formica_node::run_dir::RunDir;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::unix::fs::{DirBuilderExt, MetadataExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

use formica_node::exit::bad_input;

/// Who may read a run's files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sharing {
    /// 0700 directories, 0600 files.
    Private,
    /// 0755 directories, 0644 files: other users may read, never write.
    Readable,
}

impl Sharing {
    pub fn dir_mode(self) -> u32 {
        match self {
            Sharing::Private => 0o700,
            Sharing::Readable => 0o755,
        }
    }

    pub fn file_mode(self) -> u32 {
        self.dir_mode() & 0o666
    }

    /// The umask the run's processes inherit, so every file they create
    /// gets these permissions.
    pub fn umask(self) -> u32 {
        0o777 & !self.dir_mode()
    }

    /// The sharing of an existing run directory (`formica report` writes
    /// its files as the run did).
    pub fn of_dir(dir: &Path) -> Sharing {
        match std::fs::metadata(dir) {
            Ok(m) if m.mode() & 0o055 != 0 => Sharing::Readable,
            _ => Sharing::Private,
        }
    }
}

/// A claimed run directory: locked for as long as this lives.
#[derive(Debug)]
pub struct Claimed {
    /// Holds the `flock`; closing it (drop, or the process dying in any
    /// way) releases the directory.
    _lock: File,
    files: RunDir,
}

impl Claimed {
    /// Where this run's files go.
    pub fn files(&self) -> &RunDir {
        &self.files
    }

    /// Claim `path` for run `run_id`: `given` says it came from `--out` (a
    /// default directory under `runs/` is created fresh). A directory
    /// holding another run is refused unless `force`; with `force` that
    /// run's files are removed. Every refusal is bad input naming `--out`.
    pub fn claim(
        path: &Path,
        given: bool,
        force: bool,
        sharing: Sharing,
        run_id: &str,
    ) -> Result<Claimed> {
        let what = if given { "--out" } else { "run directory" };
        let shown = path.display();
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("{what}: create {}", parent.display()))?;
        }
        match std::fs::DirBuilder::new()
            .mode(sharing.dir_mode())
            .create(path)
        {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && given => {}
            Err(e) => return Err(e).with_context(|| format!("{what}: create {shown}")),
        }
        let dir = OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_DIRECTORY | libc::O_NOFOLLOW)
            .open(path)
            .map_err(|e| match e.raw_os_error() {
                Some(libc::ELOOP | libc::ENOTDIR)
                    if path.symlink_metadata().is_ok_and(|m| m.is_symlink()) =>
                {
                    bad_input(format!(
                    "{what}: {shown} is a symbolic link; give the directory itself (a run never writes through a link)"
                ))
                }
                Some(libc::ENOTDIR) => bad_input(format!("{what}: {shown} is not a directory")),
                _ => bad_input(format!("{what}: cannot open {shown}: {e}")),
            })?;
        let meta = dir.metadata().with_context(|| format!("{what}: {shown}"))?;
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        if meta.uid() != me {
            return Err(bad_input(format!(
                "{what}: {shown} belongs to another user (uid {}); a run writes only into a directory of its own user",
                meta.uid()
            )));
        }
        if meta.mode() & 0o022 != 0 {
            return Err(bad_input(format!(
                "{what}: {shown} is writable by other users (mode {:o}), who could replace the run's files; `chmod go-w` it or choose another directory",
                meta.mode() & 0o777
            )));
        }
        dir.set_permissions(std::fs::Permissions::from_mode(sharing.dir_mode()))
            .with_context(|| format!("{what}: chmod {shown}"))?;
        let lock = lock(path, sharing).map_err(|e| match e {
            Locked::Held(holder) => bad_input(format!(
                "{what}: {shown} is in use by {holder}; wait for it to end or choose another directory"
            )),
            Locked::Io(e) => bad_input(format!("{what}: cannot lock {shown}: {e}")),
        })?;
        let held: Vec<&str> = RunDir::RUN_FILES
            .iter()
            .copied()
            .filter(|f| path.join(f).symlink_metadata().is_ok())
            .collect();
        if !held.is_empty() {
            if !force {
                let old = std::fs::read_to_string(RunDir::new(path).run_id())
                    .ok()
                    .map(|r| format!("run {}", r.trim()))
                    .unwrap_or_else(|| format!("an earlier run ({})", held.join(", ")));
                return Err(bad_input(format!(
                    "{what}: {shown} holds {old}; give --force to replace it, or another directory"
                )));
            }
            for f in held {
                let p = path.join(f);
                // Never follows a link: a link is removed, not its target.
                let r = match p.symlink_metadata() {
                    Ok(m) if m.is_dir() => std::fs::remove_dir_all(&p),
                    _ => std::fs::remove_file(&p),
                };
                r.with_context(|| format!("{what}: remove the earlier run's {}", p.display()))?;
            }
        }
        let mut lock = lock;
        lock.set_len(0).ok();
        // The holder's name, for a run refused while this one flies.
        write!(lock, "pid {} run {run_id}", std::process::id())
            .with_context(|| format!("{what}: write {}", path.join(RunDir::LOCK).display()))?;
        Ok(Claimed {
            _lock: lock,
            files: RunDir::new(path),
        })
    }
}

enum Locked {
    Held(String),
    Io(std::io::Error),
}

fn lock(dir: &Path, sharing: Sharing) -> Result<File, Locked> {
    let path = RunDir::new(dir).lock();
    let f = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .mode(sharing.file_mode())
        .custom_flags(libc::O_NOFOLLOW)
        .open(&path)
        .map_err(Locked::Io)?;
    // SAFETY: flock on a descriptor this function owns.
    if unsafe {
        libc::flock(
            std::os::fd::AsRawFd::as_raw_fd(&f),
            libc::LOCK_EX | libc::LOCK_NB,
        )
    } != 0
    {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            let holder = std::fs::read_to_string(&path)
                .ok()
                .filter(|h| !h.trim().is_empty())
                .map_or("another run".to_string(), |h| h.trim().to_string());
            return Err(Locked::Held(holder));
        }
        return Err(Locked::Io(e));
    }
    Ok(f)
}

/// Who holds run directory `dir` (`pid <pid> run <id>`), if a run is
/// flying in it: its lock is released however that run ends, so this is
/// right across PID namespaces and after PID reuse.
pub fn holder(dir: &Path) -> Option<String> {
    let f = OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(RunDir::new(dir).lock())
        .ok()?;
    // SAFETY: flock on a descriptor this function owns; closing it drops
    // the shared lock again.
    let held = unsafe {
        libc::flock(
            std::os::fd::AsRawFd::as_raw_fd(&f),
            libc::LOCK_SH | libc::LOCK_NB,
        )
    } != 0;
    held.then(|| {
        std::fs::read_to_string(RunDir::new(dir).lock())
            .map(|h| h.trim().to_string())
            .unwrap_or_default()
    })
}

/// Create `path` as a new file (`O_CREAT|O_EXCL`, so never through a link
/// and never over a file someone else made) with the run's permissions.
pub fn create_new(path: &Path, sharing: Sharing) -> std::io::Result<File> {
    let f = OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(sharing.file_mode())
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)?;
    // The mode asked for, whatever the umask: a run sets its process's
    // umask to its sharing, but another thread may have set another since
    // (a readable run's metrics came out 0600 in a test binary where a
    // private run was starting at the same time).
    f.set_permissions(std::fs::Permissions::from_mode(sharing.file_mode()))?;
    Ok(f)
}

/// Write `bytes` to `path`, replacing what is there atomically: a new file
/// (`path.<pid>.part`, created `O_EXCL`) renamed over it (a rename replaces
/// a link, never writes through it). A failed write removes the part file.
pub fn write_atomic(path: &Path, bytes: &[u8], sharing: Sharing) -> Result<()> {
    let tmp = part_path(path);
    let _ = std::fs::remove_file(&tmp);
    let written = create_new(&tmp, sharing)
        .and_then(|mut f| f.write_all(bytes))
        .map_err(|e| crate::rundir::io_error(path, e));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).with_context(|| format!("rename to {}", path.display()))
}

/// `path.<pid>.part`: where a file is written before it is renamed into place.
pub fn part_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".{}.part", std::process::id()));
    path.with_file_name(name)
}

/// An I/O error writing `path`, a full disk said plainly.
pub fn io_error(path: &Path, e: std::io::Error) -> anyhow::Error {
    if e.raw_os_error() == Some(libc::ENOSPC) {
        let dir = path.parent().unwrap_or(Path::new("."));
        anyhow::anyhow!(
            "no space left on {}: free some space and run again (what was written so far is kept)",
            dir.display()
        )
    } else {
        anyhow::Error::new(e).context(format!("write {}", path.display()))
    }
}

/// Remove every `<file>.<pid>.part` in `dir` whose writer is gone (a run
/// killed while writing leaves one); returns what was removed.
pub fn remove_stale_parts(dir: &Path) -> Vec<PathBuf> {
    let mut removed = Vec::new();
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(pid) = name
            .strip_suffix(".part")
            .and_then(|s| s.rsplit_once('.'))
            .and_then(|(_, pid)| pid.parse::<u32>().ok())
        else {
            continue;
        };
        let mine = pid == std::process::id();
        if !mine && !pid_writes_here(pid, &e.path()) && std::fs::remove_file(e.path()).is_ok() {
            removed.push(e.path());
        }
    }
    removed
}

/// Whether process `pid` (of this PID namespace) has `file` open.
fn pid_writes_here(pid: u32, file: &Path) -> bool {
    std::fs::read_dir(format!("/proc/{pid}/fd"))
        .into_iter()
        .flatten()
        .flatten()
        .any(|fd| {
            std::fs::read_link(fd.path())
                .is_ok_and(|t| t == file || std::fs::canonicalize(file).is_ok_and(|c| c == t))
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("formica-rundir-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn code(e: &anyhow::Error) -> u8 {
        e.downcast_ref::<formica_node::exit::Coded>()
            .map_or(1, |c| c.code)
    }

    #[test]
    fn a_directory_in_use_is_refused_naming_its_holder() {
        let d = temp("lock");
        let a = Claimed::claim(&d, true, false, Sharing::Private, "rA").unwrap();
        let e = Claimed::claim(&d, true, true, Sharing::Private, "rB").unwrap_err();
        assert_eq!(code(&e), formica_node::exit::BAD_INPUT, "{e:#}");
        let msg = format!("{e:#}");
        assert!(msg.contains("--out") && msg.contains("run rA"), "{msg}");
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert_eq!(
            holder(&d),
            Some(format!("pid {} run rA", std::process::id()))
        );
        drop(a);
        assert_eq!(holder(&d), None, "released with its run");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_directory_holding_a_run_needs_force() {
        let d = temp("force");
        drop(Claimed::claim(&d, true, false, Sharing::Private, "rA").unwrap());
        std::fs::write(d.join("run_id"), "rA\n").unwrap();
        std::fs::create_dir(d.join("latency")).unwrap();
        let e = Claimed::claim(&d, true, false, Sharing::Private, "rB").unwrap_err();
        assert_eq!(code(&e), formica_node::exit::BAD_INPUT);
        assert!(format!("{e:#}").contains("holds run rA"), "{e:#}");
        assert!(d.join("run_id").exists(), "a refusal removes nothing");
        drop(Claimed::claim(&d, true, true, Sharing::Private, "rB").unwrap());
        assert!(!d.join("run_id").exists() && !d.join("latency").exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn links_are_never_followed() {
        let d = temp("links");
        std::fs::create_dir_all(&d).unwrap();
        let target = d.join("precious");
        std::fs::write(&target, "keep").unwrap();
        // --out itself a link: refused.
        let link = d.join("out-link");
        std::os::unix::fs::symlink(&d, &link).unwrap();
        let e = Claimed::claim(&link, true, true, Sharing::Private, "rA").unwrap_err();
        assert!(format!("{e:#}").contains("symbolic link"), "{e:#}");
        // A link planted where a run file goes: removed, its target untouched.
        let out = d.join("out");
        std::fs::create_dir(&out).unwrap();
        std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::os::unix::fs::symlink(&target, out.join("scenario.toml")).unwrap();
        assert!(Claimed::claim(&out, true, false, Sharing::Private, "rA").is_err());
        let claimed = Claimed::claim(&out, true, true, Sharing::Private, "rA").unwrap();
        assert!(out.join("scenario.toml").symlink_metadata().is_err());
        // And the orchestrator's own files never go through a link.
        std::os::unix::fs::symlink(&target, out.join("run_id")).unwrap();
        assert!(create_new(&out.join("run_id"), Sharing::Private).is_err());
        write_atomic(&out.join("run_id"), b"rA\n", Sharing::Private).unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep");
        assert!(!out.join("run_id").symlink_metadata().unwrap().is_symlink());
        drop(claimed);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn run_directories_and_files_are_private_unless_shared() {
        let d = temp("modes");
        let mode = |p: &Path| std::fs::metadata(p).unwrap().mode() & 0o777;
        let r = Claimed::claim(&d, true, false, Sharing::Private, "rA").unwrap();
        assert_eq!(mode(&d), 0o700);
        write_atomic(&d.join("metrics.json"), b"{}", Sharing::Private).unwrap();
        assert_eq!(mode(&d.join("metrics.json")), 0o600);
        assert_eq!(mode(&d.join(RunDir::LOCK)), 0o600);
        assert_eq!(Sharing::of_dir(&d), Sharing::Private);
        drop(r);
        let r = Claimed::claim(&d, true, true, Sharing::Readable, "rB").unwrap();
        assert_eq!(mode(&d), 0o755);
        assert_eq!(Sharing::of_dir(&d), Sharing::Readable);
        write_atomic(&d.join("metrics.json"), b"{}", Sharing::Readable).unwrap();
        assert_eq!(mode(&d.join("metrics.json")), 0o644);
        drop(r);
        // A directory others may write into is refused (they could plant links).
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = Claimed::claim(&d, true, true, Sharing::Private, "rC").unwrap_err();
        assert!(
            format!("{e:#}").contains("writable by other users"),
            "{e:#}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn stale_part_files_go_and_live_ones_stay() {
        let d = temp("parts");
        std::fs::create_dir_all(&d).unwrap();
        // pid 0 never writes anything.
        let stale = d.join("run.mcap.0.part");
        std::fs::write(&stale, "").unwrap();
        let mine = part_path(&d.join("run.mcap"));
        std::fs::write(&mine, "").unwrap();
        let kept = d.join("notes.part");
        std::fs::write(&kept, "").unwrap();
        assert_eq!(remove_stale_parts(&d), vec![stale.clone()]);
        assert!(!stale.exists() && mine.exists() && kept.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_full_disk_is_said_plainly() {
        let e = io_error(
            Path::new("/runs/x/run.mcap"),
            std::io::Error::from_raw_os_error(libc::ENOSPC),
        );
        assert!(
            format!("{e:#}").starts_with("no space left on /runs/x"),
            "{e:#}"
        );
    }
}
