//! A process's wake-up listener, waited on with one `ppoll(2)`.
//!
//! iceoryx2's event is a Unix datagram socket (the doorbell) beside a bit
//! set in shared memory (which ids rang). Its own ways to wait cost more
//! than the wait: a WaitSet allocates, reads the clock and checks the
//! descriptor with `fcntl` on every pass before its `epoll_wait`, and
//! `Listener::timed_wait` switches the socket to blocking and back (four
//! `fcntl`s) and sets `SO_RCVTIMEO` each time. Profiled at 64 agents, that
//! bookkeeping was a fifth of an agent's CPU per tick. Here a wait is one
//! `ppoll` on the socket, then the listener's non-blocking `try_wait`
//! consumes the datagram and hands over the ids (one `recvfrom`): the same
//! two syscalls a plain Unix-socket loop makes.
//!
//! It waits on the socket, as a WaitSet does, so it shares the WaitSet's
//! blind spot: a notifier that finds the listener already "notified" sends
//! no datagram, and a drain racing two notifiers can consume the second's
//! datagram before that one marks the state notified — the next wake-up
//! then waits for the timeout. `Listener::timed_wait` checks the state
//! first and never misses one. So only an agent waits here (its wake-ups
//! come from the plant, one per tick, and bounded by a 200 ms timeout);
//! the plant, woken by N agents at once, keeps the listener's own wait.

use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{EventId, FileDescriptorBased};

use crate::services::Ipc;

/// A listener and its socket's descriptor.
#[derive(Debug)]
pub struct Doorbell {
    listener: Listener<Ipc>,
    fd: libc::c_int,
}

impl Doorbell {
    pub fn new(listener: Listener<Ipc>) -> Self {
        // SAFETY: the descriptor belongs to the listener, which this struct
        // owns: it stays open as long as `fd` is used.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        Self { listener, fd }
    }

    /// Wait until a notification arrived or `timeout` passed (or a signal
    /// came), then hand every event id that rang to `on_event`. Returns
    /// whether any rang.
    pub fn wait(&self, timeout: Duration, mut on_event: impl FnMut(EventId)) -> bool {
        let mut pfd = libc::pollfd {
            fd: self.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // ppoll, not poll: a deadline in nanoseconds (the plant waits for
        // set points until the next tick is due, not to the millisecond
        // after it); no signal mask, so it is poll otherwise.
        let ts = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd (ppoll writes only its revents), a valid
        // timespec, and a null signal mask (the process's own is kept).
        let ready = unsafe { libc::ppoll(&mut pfd, 1, &ts, core::ptr::null()) };
        if ready <= 0 {
            return false;
        }
        self.try_take(&mut on_event)
    }

    /// Hand every event id that rang to `on_event`, without waiting.
    pub fn try_take(&self, mut on_event: impl FnMut(EventId)) -> bool {
        let mut any = false;
        let _ = self.listener.try_wait(|e| {
            any = true;
            on_event(e.id)
        });
        any
    }
}
