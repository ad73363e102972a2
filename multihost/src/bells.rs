//! Several iceoryx2 listeners waited on with one `ppoll(2)`.
//!
//! A gateway listens for many agents' wake-ups at once and gains listeners
//! while it runs (an agent on another host becomes ready), which a WaitSet's
//! borrowed attachments make awkward. Each listener's socket goes into one
//! `pollfd` array; after the wait every listener is drained without
//! blocking, so a wake-up whose datagram another notifier's raced away is
//! still seen on the next pass (the wait is bounded for that reason).

use std::time::Duration;

use formica_node::services::Ipc;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{EventId, FileDescriptorBased};

/// Listeners, each with the tag the caller knows it by.
#[derive(Debug, Default)]
pub struct Bells {
    listeners: Vec<(usize, Listener<Ipc>)>,
    fds: Vec<libc::pollfd>,
}

impl Bells {
    pub fn add(&mut self, tag: usize, listener: Listener<Ipc>) {
        // SAFETY: the descriptor belongs to the listener, which `self` owns
        // for as long as the descriptor is polled.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        self.fds.push(libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        });
        self.listeners.push((tag, listener));
    }

    pub fn has(&self, tag: usize) -> bool {
        self.listeners.iter().any(|(t, _)| *t == tag)
    }

    /// Wait until one rings or `timeout` passes (or a signal), then hand
    /// every `(tag, event id)` that rang to `on_event`.
    pub fn wait(&mut self, timeout: Duration, mut on_event: impl FnMut(usize, EventId)) {
        let ts = libc::timespec {
            tv_sec: timeout.as_secs().min(i32::MAX as u64) as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: `fds` is a valid array of its length (ppoll writes only
        // the revents), a valid timespec, and a null signal mask.
        unsafe {
            libc::ppoll(
                self.fds.as_mut_ptr(),
                self.fds.len() as libc::nfds_t,
                &ts,
                core::ptr::null(),
            )
        };
        for (tag, l) in &self.listeners {
            let _ = l.try_wait(|e| on_event(*tag, e.id));
        }
    }
}
