//! Futex doorbells: how the plant (or a host's gateway) wakes a Rust agent.
//!
//! iceoryx2's event is a Unix datagram socket kept non-blocking, so an
//! agent woken through it pays three syscalls a tick: a `ppoll` to block,
//! a `recvfrom` to take the datagram, and its own notify of the plant. A
//! plain Unix-socket loop pays two (a blocking `read`, a `write`). Here each
//! agent has one cache line of a small shared file, `fm_<run>_bells` in the
//! run's private iceoryx2 root (swept with the rest of the run's files):
//! a sequence number the waker bumps, and a flag saying the agent sleeps on
//! it. The agent blocks in one `futex(FUTEX_WAIT)`; the waker's
//! `futex(FUTEX_WAKE)` is skipped when the agent is not asleep (busy on the
//! last tick, or not started), which at swarm sizes is most of them.
//!
//! The other way, an agent that answered sets its bit in a ready set and
//! wakes the plant (iceoryx2's notify, a `sendto`) only if the plant sleeps
//! ([`Bells::answered`]): while the plant is still publishing the tick or
//! draining answers it finds the bit by itself ([`Bells::take_answers`]).
//!
//! An agent that waits here says so ([`Bells::listen`]); one that does not
//! (the Python agent, which waits on its iceoryx2 listener) is woken through
//! the listener as before. Nothing is lost either way: a ring bumps the
//! sequence before it looks at the sleeper flag, and a sleeper sets the
//! flag before it looks at the sequence (both sequentially consistent), so
//! either the waker sees the sleeper or the sleeper sees the ring; the
//! futex itself refuses to sleep on a sequence that moved.

use std::fs::OpenOptions;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering::SeqCst};
use std::time::Duration;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::EventId;

use crate::services::{FILE_PREFIX, Ipc, RunSpec, ServiceError, WAKE_MEASUREMENT};

/// One agent's doorbell, alone on its cache line (the plant rings many in a
/// row while the agents read theirs).
#[repr(C, align(64))]
struct Slot {
    /// Bumped by every ring: the futex word.
    seq: AtomicU32,
    /// 1 while the agent is in (or about to enter) its futex wait.
    sleeping: AtomicU32,
    /// 1 once an agent waiting on this bell, not on its listener, started.
    listens: AtomicU32,
}

const SLOT: usize = std::mem::size_of::<Slot>();

/// The plant's side, on the first cache line.
#[repr(C, align(64))]
struct Head {
    /// 1 while the plant is in (or about to enter) its wait for answers.
    plant_waiting: AtomicU32,
}

const HEAD: usize = std::mem::size_of::<Head>();

/// The run's doorbells, mapped shared: the head, the ready set (a bit per
/// agent, whole cache lines), one slot per agent.
#[derive(Debug)]
pub struct Bells {
    base: NonNull<u8>,
    len: usize,
    /// Words in the ready set.
    words: usize,
    bytes: usize,
    /// Set once a stop signal rings one of these bells
    /// ([`Bells::ring_on_stop`]): the mapping then outlives this value.
    handler_holds: AtomicBool,
}

/// The mapping's layout for `n` agents: (words of the ready set, bytes in
/// all).
fn layout(n: usize) -> (usize, usize) {
    let words = n.div_ceil(64).max(1);
    let ready = (words * 8).div_ceil(SLOT) * SLOT;
    (words, HEAD + ready + n * SLOT)
}

// SAFETY: the mapping is shared memory that every user of it touches only
// through atomics; it lives until `drop`.
unsafe impl Send for Bells {}
// SAFETY: as above.
unsafe impl Sync for Bells {}

/// Where run `spec`'s doorbells live.
pub fn path(spec: &RunSpec) -> Result<PathBuf, ServiceError> {
    Ok(crate::services::iceoryx2_root()?.join(format!("{FILE_PREFIX}{}_bells", spec.run_id())))
}

impl Bells {
    /// Open run `spec`'s doorbells, creating them if this process is the
    /// first of the run to come.
    pub fn open(spec: &RunSpec) -> Result<Self, ServiceError> {
        let p = path(spec)?;
        Self::open_at(&p, spec.agents()).map_err(|e| ServiceError::Open {
            name: format!("doorbells {}", p.display()),
            reason: match e.raw_os_error() {
                Some(libc::ENOSPC) => {
                    format!(
                        "{e}: /dev/shm is full; remove leftovers (`formica clean`) or enlarge it"
                    )
                }
                _ => e.to_string(),
            },
        })
    }

    /// Open (or create) `n` doorbells in the file at `path`.
    pub fn open_at(path: &Path, n: usize) -> std::io::Result<Self> {
        use std::io::{Error, ErrorKind};
        let (words, bytes) = layout(n);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        // Owner only, and never through a link: the file decides who may
        // wake whom.
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .mode(0o600)
            .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
            .open(path)?;
        let meta = file.metadata()?;
        // SAFETY: geteuid has no preconditions.
        if meta.uid() != unsafe { libc::geteuid() } || meta.mode() & 0o077 != 0 {
            return Err(Error::new(
                ErrorKind::PermissionDenied,
                "not a private file of yours: remove it (formica clean) and run again",
            ));
        }
        // The first opener sizes it (two at once size it the same); a file
        // of another size is another swarm's. Allocated, not just sized: a
        // page of a full /dev/shm first touched through the mapping would
        // be a SIGBUS in the middle of a run instead of this error now.
        match meta.len() {
            0 => {
                // SAFETY: a valid descriptor; offset and length in range.
                let e = unsafe { libc::posix_fallocate(file.as_raw_fd(), 0, bytes as libc::off_t) };
                if e != 0 {
                    return Err(Error::from_raw_os_error(e));
                }
            }
            l if l == bytes as u64 => {}
            l => {
                return Err(Error::new(
                    ErrorKind::InvalidData,
                    format!(
                        "{l} bytes, not the {bytes} of {n} agents: a stale run's; formica clean"
                    ),
                ));
            }
        }
        // SAFETY: a fresh shared mapping of a file of at least `bytes`
        // bytes; checked for failure below.
        let ptr = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                bytes,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if ptr == libc::MAP_FAILED {
            return Err(Error::last_os_error());
        }
        Ok(Self {
            base: NonNull::new(ptr.cast()).ok_or_else(|| Error::other("mmap gave null"))?,
            len: n,
            words,
            bytes,
            handler_holds: AtomicBool::new(false),
        })
    }

    fn head(&self) -> &Head {
        // SAFETY: the mapping starts with a Head (all atomics, so zeroed
        // memory is valid) and lives as long as `self`; it is page-aligned.
        unsafe { &*self.base.as_ptr().cast::<Head>() }
    }

    fn ready(&self) -> &[AtomicU64] {
        // SAFETY: `words` u64 atomics right after the head, inside the
        // mapping (see `layout`), 64-byte aligned.
        unsafe {
            std::slice::from_raw_parts(self.base.as_ptr().add(HEAD).cast::<AtomicU64>(), self.words)
        }
    }

    fn slot(&self, i: usize) -> &Slot {
        assert!(i < self.len, "doorbell {i} of {}", self.len);
        let at = self.bytes - (self.len - i) * SLOT;
        // SAFETY: in bounds of the mapping (the slots are its last `len`
        // lines), which lives as long as `self`; every field is an atomic.
        unsafe { &*self.base.as_ptr().add(at).cast::<Slot>() }
    }

    /// Agent `i` waits on its doorbell from now on. Returns the sequence
    /// to wait past (everything rung before is the caller's to drain).
    pub fn listen(&self, i: usize) -> u32 {
        let s = self.slot(i);
        s.listens.store(1, SeqCst);
        s.seq.load(SeqCst)
    }

    /// Wake agent `i`: through its doorbell if it waits on one, otherwise
    /// through its iceoryx2 listener (`listener`). A dead agent's wake-up is
    /// not an error: it is restarted.
    pub fn ring(&self, i: usize, listener: &Notifier<Ipc>) {
        if self.slot(i).listens.load(SeqCst) == 0 {
            let _ = listener.notify_with_custom_event_id(EventId::new(WAKE_MEASUREMENT));
            return;
        }
        self.ring_bell(i);
    }

    /// The doorbell half of [`Bells::ring`]: bump the sequence, and wake the
    /// agent only if it sleeps.
    fn ring_bell(&self, i: usize) {
        let s = self.slot(i);
        s.seq.fetch_add(1, SeqCst);
        if s.sleeping.load(SeqCst) != 0 {
            futex(&s.seq, libc::FUTEX_WAKE, 1, None);
        }
    }

    /// Agent `i` has sent its answer: mark it ready. Returns whether the
    /// plant sleeps and must be notified (otherwise it finds the mark).
    pub fn answered(&self, i: usize) -> bool {
        assert!(i < self.len, "agent {i} of {}", self.len);
        self.ready()[i / 64].fetch_or(1 << (i % 64), SeqCst);
        self.head().plant_waiting.load(SeqCst) != 0
    }

    /// The plant: hand every agent marked ready since the last call to
    /// `on_ready` (and unmark it). Returns whether any was.
    pub fn take_answers(&self, mut on_ready: impl FnMut(usize)) -> bool {
        let mut any = false;
        for (w, word) in self.ready().iter().enumerate() {
            // A load first: most words are empty, and a swap would take the
            // cache line from the agents for nothing.
            if word.load(SeqCst) == 0 {
                continue;
            }
            let mut bits = word.swap(0, SeqCst);
            while bits != 0 {
                any = true;
                on_ready(w * 64 + bits.trailing_zeros() as usize);
                bits &= bits - 1;
            }
        }
        any
    }

    /// The plant is about to sleep (`true`) or woke (`false`). Between the
    /// two an agent that answers notifies it; after setting it, the plant
    /// must look at the ready set once more before it sleeps.
    pub fn plant_waiting(&self, waiting: bool) {
        self.head().plant_waiting.store(u32::from(waiting), SeqCst);
    }

    /// Agent `i`: a stop signal rings its own bell from now on, so that
    /// [`Bells::wait`] needs no timeout to notice a termination request
    /// that came between the caller's last look and its futex wait.
    ///
    /// Why no timeout: a futex wait with one arms and cancels a kernel
    /// timer at every tick, and on the 2-vCPU VM that cost an agent up to a
    /// fifth of its whole-life CPU when the machine was quiet, nothing when
    /// it was busy (see the README's *Benchmarks*; that arming a timer on an
    /// idle vCPU traps to the hypervisor is the likely reason, not a
    /// measurement).
    ///
    /// The mapping then stays until the process exits: the handler may run
    /// on another thread of a user's agent while this value drops.
    pub fn ring_on_stop(&self, i: usize) {
        self.handler_holds.store(true, SeqCst);
        // SAFETY: the slot is in this mapping, which `handler_holds` now
        // keeps for the rest of the process's life (see `drop`).
        unsafe { crate::signals::wake_on_stop(&self.slot(i).seq) };
    }

    /// Agent `i`: wait until a ring after `seen`, a signal, or `timeout`
    /// (`None`: no limit; see [`Bells::ring_on_stop`]). Returns whether it
    /// was rung; `seen` moves to the newest.
    pub fn wait(&self, i: usize, seen: &mut u32, timeout: Option<Duration>) -> bool {
        let s = self.slot(i);
        let rung = |seen: &mut u32| {
            let v = s.seq.load(SeqCst);
            let moved = v != *seen;
            *seen = v;
            moved
        };
        if rung(seen) {
            return true;
        }
        s.sleeping.store(1, SeqCst);
        // A ring between the check above and the flag would not wake us:
        // look again now that the waker will.
        if !rung(seen) {
            // Returns on a wake, a signal, the timeout, or at once if the
            // sequence is no longer `seen`.
            futex(&s.seq, libc::FUTEX_WAIT, *seen, timeout);
        }
        s.sleeping.store(0, SeqCst);
        rung(seen)
    }
}

impl Drop for Bells {
    fn drop(&mut self) {
        if self.handler_holds.load(SeqCst) {
            // A signal handler may still write here; the process's exit
            // unmaps it (a few cache lines).
            return;
        }
        // SAFETY: the mapping this struct made, of this length.
        unsafe { libc::munmap(self.base.as_ptr().cast(), self.bytes) };
    }
}

/// One futex call on a word of shared memory (not FUTEX_PRIVATE: the
/// waiter and the waker are different processes). Async-signal-safe (no
/// allocation, one syscall): the stop handler wakes with it too.
pub(crate) fn futex(word: &AtomicU32, op: libc::c_int, val: u32, timeout: Option<Duration>) {
    let ts = timeout.map(|t| libc::timespec {
        tv_sec: t.as_secs().min(i32::MAX as u64) as libc::time_t,
        tv_nsec: t.subsec_nanos() as libc::c_long,
    });
    let ts_ptr = ts
        .as_ref()
        .map_or(std::ptr::null(), |t| t as *const libc::timespec);
    // SAFETY: `word` is a live, aligned u32; the timespec (if any) outlives
    // the call; the remaining arguments are unused by WAIT and WAKE.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            op,
            val,
            ts_ptr,
            std::ptr::null::<u32>(),
            0u32,
        )
    };
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::time::Instant;

    fn bells(tag: &str, n: usize) -> (PathBuf, Bells) {
        let p = std::env::temp_dir().join(format!("formica-bells-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_file(&p);
        let b = Bells::open_at(&p, n).expect("open");
        (p, b)
    }

    /// The doorbell half only (no iceoryx2 listener in these tests).
    fn ring(b: &Bells, i: usize) {
        b.ring_bell(i);
    }

    #[test]
    fn a_ring_before_the_wait_is_not_lost() {
        let (p, b) = bells("early", 2);
        let mut seen = b.listen(1);
        ring(&b, 1);
        let t = Instant::now();
        assert!(b.wait(1, &mut seen, Some(Duration::from_secs(5))));
        assert!(t.elapsed() < Duration::from_secs(1));
        // Nothing more rang: the next wait times out.
        assert!(!b.wait(1, &mut seen, Some(Duration::from_millis(20))));
        let _ = std::fs::remove_file(p);
    }

    #[test]
    fn every_ring_wakes_the_sleeper_and_only_its_own() {
        let (p, b) = bells("wake", 2);
        let b = Arc::new(b);
        let mut seen = b.listen(0);
        let _other = b.listen(1);
        let waker = {
            let b = Arc::clone(&b);
            std::thread::spawn(move || {
                for _ in 0..500 {
                    std::thread::sleep(Duration::from_micros(50));
                    ring(&b, 0);
                }
            })
        };
        let mut wakes = 0;
        let before = seen;
        while seen.wrapping_sub(before) < 500 {
            assert!(
                b.wait(0, &mut seen, Some(Duration::from_secs(5))),
                "a ring was lost after {wakes} wakes"
            );
            wakes += 1;
        }
        waker.join().expect("waker");
        // Agent 1's bell never moved.
        let mut other = b.listen(1);
        assert!(!b.wait(1, &mut other, Some(Duration::from_millis(10))));
        drop(b);
        let _ = std::fs::remove_file(p);
    }

    #[test]
    fn answers_are_found_in_the_ready_set_and_wake_only_a_waiting_plant() {
        let (p, b) = bells("ready", 130);
        assert!(!b.answered(0), "the plant is not waiting");
        assert!(!b.answered(129));
        b.plant_waiting(true);
        assert!(b.answered(64), "the plant waits: notify it");
        b.plant_waiting(false);
        let mut got = Vec::new();
        assert!(b.take_answers(|i| got.push(i)));
        assert_eq!(got, [0, 64, 129]);
        assert!(!b.take_answers(|_| panic!("taken twice")));
        // The slots do not overlap the ready set.
        let mut seen = b.listen(0);
        ring(&b, 0);
        assert!(b.wait(0, &mut seen, Some(Duration::from_secs(5))));
        assert!(!b.take_answers(|_| panic!("a ring is not an answer")));
        let _ = std::fs::remove_file(p);
    }

    #[test]
    fn a_second_opener_shares_the_bells_and_a_stale_size_is_refused() {
        let (p, a) = bells("share", 3);
        let b = Bells::open_at(&p, 3).expect("second open");
        let mut seen = b.listen(2);
        ring(&a, 2);
        assert!(b.wait(2, &mut seen, Some(Duration::from_secs(5))));
        let e = Bells::open_at(&p, 4).expect_err("another size");
        assert!(e.to_string().contains("not the"), "{e}");
        let _ = std::fs::remove_file(p);
    }
}
