//! An allocation-free alternative to the iceoryx2 WaitSet for per-frame loops.
//!
//! iceoryx2 0.10's `WaitSet::wait_and_process_once_with_timeout` (iceoryx2-0.10.0
//! src/waitset.rs:941) allocates on every wake-up with a ready attachment: the
//! `triggered_file_descriptors` vector it collects the ready descriptors into (`vec![]`, grown
//! by `push`: one allocation of 4 × `i32` = 16 bytes, a reallocation from the 5th ready
//! descriptor on) and, in `handle_all_attachments` (src/waitset.rs:624),
//! `fd_and_deadline_queue_idx` (`Vec::with_capacity(n)` of `(&i32,
//! Option<DeadlineQueueIndex>)`: one allocation of n × 24 bytes). One ready listener: 2
//! allocations, 40 bytes (measured in tests/sleeper.rs); a wake at the deadline with nothing
//! ready: none. Every WaitSet entry point goes
//! through that function, so no variant avoids it without patching iceoryx2. The epoll reactor
//! underneath is allocation-free (its events array is on the stack).
//!
//! [`Sleeper`] therefore sleeps in `ppoll(2)` on the same descriptors the WaitSet would watch
//! — each listener's socket and the [`Shutdown`] self-pipe — with the descriptor array held
//! inline: a blocking sleep until data, a signal or the deadline (no polling loop), and no heap
//! use per wake. It is meant for the few listeners of one process loop (at most
//! [`MAX_LISTENERS`]); the WaitSet stays the tool for anything else (intervals, deadlines per
//! attachment).

use std::os::fd::RawFd;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{FileDescriptorBased, ipc};

use crate::{Activity, MessageError, Shutdown, Wake, drain};

/// Most listeners one [`Sleeper`] watches (besides the shutdown pipe).
pub const MAX_LISTENERS: usize = 7;

/// Why a [`Sleeper`] could not be set up or sleep.
#[derive(Debug, thiserror::Error)]
pub enum SleeperError {
    #[error("a Sleeper watches at most {MAX_LISTENERS} listeners")]
    TooManyListeners,
    #[error("ppoll(2) failed")]
    Poll(#[source] std::io::Error),
}

/// Sleeps until one of its listeners is notified, the shutdown is signalled, or a deadline
/// passes — without heap allocations after construction.
#[derive(Debug)]
pub struct Sleeper<'a> {
    shutdown: &'a Shutdown,
    listeners: [Option<&'a Listener<ipc::Service>>; MAX_LISTENERS],
    len: usize,
    /// Entry 0 is the shutdown pipe, then the listeners in attachment order.
    fds: [libc::pollfd; MAX_LISTENERS + 1],
}

fn readable(fd: RawFd) -> libc::pollfd {
    libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    }
}

fn raw_fd(attachment: &impl FileDescriptorBased) -> RawFd {
    // SAFETY: the descriptor is only read while `attachment` (borrowed for the Sleeper's
    // lifetime) keeps it open.
    unsafe { attachment.file_descriptor().native_handle() }
}

/// One `ppoll(2)` on `fds` (their `revents` cleared first) until one is readable, a signal
/// or `timeout` (`None`: no deadline). EINTR is not an error: the caller decides whether to
/// sleep again. Allocation-free.
fn poll(fds: &mut [libc::pollfd], timeout: Option<Duration>) -> Result<(), MessageError> {
    let spec = timeout.map(|r| libc::timespec {
        tv_sec: r.as_secs().min(i64::MAX as u64) as libc::time_t,
        tv_nsec: r.subsec_nanos() as libc::c_long,
    });
    let spec_ptr = spec
        .as_ref()
        .map_or(std::ptr::null(), |s| s as *const libc::timespec);
    for fd in fds.iter_mut() {
        fd.revents = 0;
    }
    // SAFETY: `fds` is a live slice of initialised pollfd entries; the timeout is null or
    // points at a live timespec; a null signal mask keeps the current one.
    let ready = unsafe {
        libc::ppoll(
            fds.as_mut_ptr(),
            fds.len() as libc::nfds_t,
            spec_ptr,
            std::ptr::null(),
        )
    };
    if ready < 0 {
        let error = std::io::Error::last_os_error();
        if error.kind() != std::io::ErrorKind::Interrupted {
            return Err(MessageError::Wait(Box::new(SleeperError::Poll(error))));
        }
    }
    Ok(())
}

/// Sleeps until `listener` is notified or `timeout` passes; a signal (EINTR) ends the sleep
/// early. No shutdown pipe: for a loop that checks for shutdown itself, between short waits.
/// Does not drain the listener (the caller's next receive does). Allocation-free.
pub fn wait_for_notification(
    listener: &Listener<ipc::Service>,
    timeout: Duration,
) -> Result<(), MessageError> {
    poll(&mut [readable(raw_fd(listener))], Some(timeout))
}

impl<'a> Sleeper<'a> {
    /// A sleeper that wakes on `shutdown` (and on the listeners attached next).
    pub fn new(shutdown: &'a Shutdown) -> Self {
        let mut fds = [readable(-1); MAX_LISTENERS + 1];
        fds[0] = readable(raw_fd(shutdown));
        Self {
            shutdown,
            listeners: [None; MAX_LISTENERS],
            len: 0,
            fds,
        }
    }

    /// Also wake when `listener` is notified.
    pub fn attach(&mut self, listener: &'a Listener<ipc::Service>) -> Result<(), MessageError> {
        if self.len == MAX_LISTENERS {
            return Err(MessageError::Wait(Box::new(SleeperError::TooManyListeners)));
        }
        self.listeners[self.len] = Some(listener);
        self.fds[1 + self.len] = readable(raw_fd(listener));
        self.len += 1;
        Ok(())
    }

    /// Sleeps until a listener is notified, shutdown is signalled, or `timeout` has passed
    /// (`Duration::MAX`: no deadline). Drains every listener's pending notifications before
    /// returning, so the next call sleeps again; an interrupted sleep (EINTR) resumes until the
    /// same deadline. Allocation-free.
    pub fn wait(&mut self, timeout: Duration) -> Result<Wake, MessageError> {
        let deadline = Instant::now().checked_add(timeout);
        loop {
            if self.shutdown.take() {
                return Ok(Wake::Shutdown);
            }
            let remaining = deadline.map(|d| d.saturating_duration_since(Instant::now()));
            poll(&mut self.fds[..1 + self.len], remaining)?;
            if self.shutdown.take() {
                return Ok(Wake::Shutdown);
            }
            let activity = self.drain()?;
            if activity != Activity::default() {
                return Ok(Wake::Notified(activity));
            }
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return Ok(Wake::DeadlinePassed);
            }
        }
    }

    /// Consumes the pending notifications of every attached listener without blocking.
    pub fn drain(&self) -> Result<Activity, MessageError> {
        let mut total = Activity::default();
        for listener in self.listeners[..self.len].iter().flatten() {
            let activity = drain(&[*listener])?;
            total.data += activity.data;
            total.peers_changed |= activity.peers_changed;
            total.peer_died |= activity.peer_died;
        }
        Ok(total)
    }
}
