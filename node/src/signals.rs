//! Termination requests for formica's processes.
//!
//! iceoryx2 can install its own SIGINT/SIGTERM handlers, but then a WaitSet
//! reports both as the end of the loop, and any EINTR as an interrupt. formica
//! creates its nodes and WaitSets with signal handling disabled and installs
//! this handler instead: SIGTERM, SIGINT, SIGHUP and SIGUSR1 set a flag (without SA_RESTART, so
//! a blocking wait returns), and every loop asks [`terminated`]. An
//! interrupted wait is never, by itself, a reason to exit.

use std::sync::atomic::{AtomicBool, AtomicI32, AtomicPtr, AtomicU32, Ordering};

static TERMINATED: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);
/// A futex word a stop signal bumps and wakes (see [`wake_on_stop`]).
static WAKE_WORD: AtomicPtr<AtomicU32> = AtomicPtr::new(std::ptr::null_mut());

extern "C" fn on_signal(sig: libc::c_int) {
    // Only async-signal-safe work here: atomics, and one futex syscall.
    SIGNAL.store(sig, Ordering::SeqCst);
    TERMINATED.store(true, Ordering::SeqCst);
    let word = WAKE_WORD.load(Ordering::SeqCst);
    if !word.is_null() {
        // SAFETY: `wake_on_stop`'s caller keeps the word mapped for the
        // rest of the process's life.
        let word = unsafe { &*word };
        word.fetch_add(1, Ordering::SeqCst);
        crate::bell::futex(word, libc::FUTEX_WAKE, i32::MAX as u32, None);
    }
}

/// From now on a stop signal also bumps `word` and wakes whoever waits on
/// it as a futex: a wait on `word` that began just before the signal (after
/// its last look at [`terminated`]) ends at once instead of sleeping until
/// someone else moves the word, so such a wait needs no timeout. One word
/// per process (an agent process has one agent): a later call replaces it.
///
/// # Safety
/// `word` must stay mapped and writable for the rest of the process's life
/// (the handler may run on any thread, at any time).
pub unsafe fn wake_on_stop(word: *const AtomicU32) {
    WAKE_WORD.store(word.cast_mut(), Ordering::SeqCst);
}

/// The signals that ask a formica process to stop cleanly: Ctrl-C, kill,
/// a closed terminal (SIGHUP) and SIGUSR1 (whose default would kill the
/// process with nothing recorded; formica gives it no other meaning).
pub const STOP_SIGNALS: [libc::c_int; 4] =
    [libc::SIGTERM, libc::SIGINT, libc::SIGHUP, libc::SIGUSR1];

/// Install the handler for [`STOP_SIGNALS`] (idempotent), and ignore
/// SIGPIPE: a write to a closed pipe (`formica -vv run … | head`) fails
/// with an error the writer ignores instead of killing the process, so
/// a closed terminal or pager never stops a swarm.
pub fn install() {
    // SAFETY: setting a signal's disposition to ignore has no preconditions.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_IGN) };
    for sig in STOP_SIGNALS {
        // SAFETY: a zeroed sigaction with a valid handler and an empty mask is
        // a valid argument; `on_signal` only touches atomics.
        unsafe {
            let mut sa: libc::sigaction = core::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            sa.sa_flags = 0;
            libc::sigaction(sig, &sa, core::ptr::null_mut());
        }
    }
}

/// Give the [`STOP_SIGNALS`] back their default action (end the process):
/// for commands that only compute and never poll [`terminated`], where the
/// flag would make Ctrl-C do nothing (`check` at a high degree ignored it).
pub fn restore_default() {
    for sig in STOP_SIGNALS {
        // SAFETY: SIG_DFL is always a valid disposition.
        unsafe { libc::signal(sig, libc::SIG_DFL) };
    }
}

/// Whether one of [`STOP_SIGNALS`] arrived.
pub fn terminated() -> bool {
    TERMINATED.load(Ordering::SeqCst)
}

/// The signal that requested termination, if any.
pub fn signal() -> Option<i32> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Ask this process to terminate (as if SIGTERM arrived): for tests and for
/// loops that decide to stop themselves.
pub fn request_termination() {
    TERMINATED.store(true, Ordering::SeqCst);
}

/// Make this process receive SIGKILL when its parent dies, so a SIGKILLed
/// orchestrator never leaves children behind. Returns false if the parent is
/// already gone (the caller should exit).
pub fn die_with_parent(expected_parent: i32) -> bool {
    // SAFETY: prctl with PR_SET_PDEATHSIG and a signal number has no memory effects.
    unsafe {
        libc::prctl(
            libc::PR_SET_PDEATHSIG,
            libc::SIGKILL as libc::c_ulong,
            0,
            0,
            0,
        )
    };
    // The parent may have died before prctl took effect.
    // SAFETY: getppid has no preconditions.
    unsafe { libc::getppid() == expected_parent }
}

/// Ignore SIGTERM from now on (a test fixture for a process that will not
/// stop when asked; only SIGKILL ends it).
pub fn ignore_termination() {
    // SAFETY: setting a signal's disposition to ignore has no preconditions.
    unsafe { libc::signal(libc::SIGTERM, libc::SIG_IGN) };
}
