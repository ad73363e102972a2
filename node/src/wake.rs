//! A process's wake-up listener, waited on with one `poll(2)`.
//!
//! iceoryx2's event is a Unix datagram socket (the doorbell) beside a bit
//! set in shared memory (which ids rang). Its own ways to wait cost more
//! than the wait: a WaitSet allocates, reads the clock and checks the
//! descriptor with `fcntl` on every pass before its `epoll_wait`, and
//! `Listener::timed_wait` switches the socket to blocking and back (four
//! `fcntl`s) and sets `SO_RCVTIMEO` each time. Profiled at 64 agents, that
//! bookkeeping was a fifth of an agent's CPU per tick. Here a wait is one
//! `poll` on the socket, then the listener's non-blocking `try_wait`
//! consumes the datagram and hands over the ids (one `recvfrom`): the same
//! two syscalls a plain Unix-socket loop makes.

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
        let ms = timeout.as_millis().min(i32::MAX as u128) as libc::c_int;
        // Round up, or a sub-millisecond wait would spin.
        let ms = if Duration::from_millis(ms as u64) < timeout {
            ms + 1
        } else {
            ms
        };
        // SAFETY: one valid pollfd; poll writes only its revents.
        let ready = unsafe { libc::poll(&mut pfd, 1, ms) };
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
