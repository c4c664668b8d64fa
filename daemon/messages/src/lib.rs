//! The message layer of vservo: every iceoryx2 service name, QoS setting and payload type the
//! processes exchange, in one crate so that no two processes can disagree, plus the helpers
//! every process uses the same way:
//!
//! - [`open_node`]: an iceoryx2 node with iceoryx2's own signal handling disabled (signals
//!   belong to [`Shutdown`], i.e. signal-hook) that first removes the resources of dead nodes.
//! - [`Shutdown`]: SIGTERM/SIGINT caught by signal-hook into a flag and a self-pipe that a
//!   WaitSet wakes on, so a sleeping process reacts to a signal at once.
//! - [`waitset`] and [`wait`]: sleep until a listener is notified, a signal arrives or a
//!   deadline passes — no polling — and drain the listeners so the next wait sleeps again.
//!   The iceoryx2 WaitSet allocates on every wake-up (see [`sleeper`]), so per-frame loops
//!   use [`Sleeper`] instead: the same sleep in `ppoll(2)` on the same descriptors, without
//!   heap use.
//!
//! - [`latency`]: the sliding latency window behind every [`LatencyStatistics`] (one
//!   nearest-rank percentile definition for the controller, the joint driver and the bench).
//! - [`paths`]: the iceoryx2 root directory and shared-memory prefix every process and
//!   `vservoctl` share (`VSERVO_IPC_ROOT`, `/etc/vservo/ipc.toml`, else iceoryx2's default).
//!
//! Payloads are in [`payloads`], names and QoS in [`services`]; docs/messages.md explains them.

pub mod latency;
pub mod paths;
pub mod payloads;
pub mod services;
mod shutdown;
pub mod sleeper;

pub use iceoryx2;
pub use paths::{IpcConfigError, ipc_config};
pub use payloads::*;
pub use services::{
    CommandClient, CommandServer, CommandService, DEFAULT_NAMESPACE, FRAME_QOS, Inlet,
    JointsService, OperatorService, Outlet, STATE_QOS, Services, Stream, StreamQos, TrackerService,
    events, names,
};
pub use shutdown::Shutdown;
pub use sleeper::{MAX_LISTENERS, Sleeper, SleeperError, wait_for_notification};

use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;

/// A boxed iceoryx2 error (they are plain enums; boxing keeps this enum small).
pub type Source = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Errors of the message layer, each naming the service or port concerned.
#[derive(Debug, thiserror::Error)]
pub enum MessageError {
    #[error("{name:?} is not a valid iceoryx2 name: {reason}")]
    InvalidName { name: String, reason: String },
    #[error("iceoryx2 paths")]
    Ipc(#[source] &'static IpcConfigError),
    #[error("cannot create the iceoryx2 node {name:?}")]
    Node {
        name: String,
        #[source]
        source: Source,
    },
    #[error("cannot open or create the {pattern} service {service:?}")]
    Service {
        service: String,
        pattern: &'static str,
        #[source]
        source: Source,
    },
    #[error("cannot create a {port} on {service:?}")]
    Port {
        service: String,
        port: &'static str,
        #[source]
        source: Source,
    },
    #[error("sending on {service:?} failed")]
    Send {
        service: String,
        #[source]
        source: Source,
    },
    #[error("receiving on {service:?} failed")]
    Receive {
        service: String,
        #[source]
        source: Source,
    },
    #[error("nobody answers on {service:?} (is the process that serves it running?)")]
    NoServer { service: String },
    #[error("no answer on {service:?} within {after:?}")]
    NoAnswer { service: String, after: Duration },
    #[error("creating or waiting on the WaitSet failed")]
    Wait(#[source] Source),
    #[error("installing the SIGTERM/SIGINT handlers failed")]
    Signals(#[source] std::io::Error),
}

impl MessageError {
    pub(crate) fn service(
        service: &str,
        pattern: &'static str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::Service {
            service: service.to_owned(),
            pattern,
            source: Box::new(source),
        }
    }

    pub(crate) fn port(
        service: &str,
        port: &'static str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::Port {
            service: service.to_owned(),
            port,
            source: Box::new(source),
        }
    }

    pub(crate) fn send(
        service: &str,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::Send {
            service: service.to_owned(),
            source: Box::new(source),
        }
    }

    /// A receive error on `service` (public: consumers call `subscriber.receive()` themselves).
    pub fn receive(service: &str, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        Self::Receive {
            service: service.to_owned(),
            source: Box::new(source),
        }
    }
}

/// Creates this process's node `name` with iceoryx2's signal handling disabled, after
/// iceoryx2's logger is set to errors only (unless `IOX2_LOG_LEVEL` says otherwise), and
/// removes the shared-memory resources of nodes whose process died (a crashed camera must
/// not block the next one from creating its publisher). The node lives under the root and
/// prefix of [`ipc_config`]. Returns the node and how many dead nodes were cleaned up.
pub fn open_node(name: &str) -> Result<(Node<ipc::Service>, u64), MessageError> {
    set_log_level_from_env_or(LogLevel::Error);
    let config = ipc_config().map_err(MessageError::Ipc)?;
    let node_name = NodeName::new(name).map_err(|source| MessageError::InvalidName {
        name: name.to_owned(),
        reason: format!("{source:?}"),
    })?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .config(config)
        .create::<ipc::Service>()
        .map_err(|source| MessageError::Node {
            name: name.to_owned(),
            source: Box::new(source),
        })?;
    let cleaned = node.try_cleanup_dead_nodes();
    Ok((node, cleaned.cleanups))
}

/// A WaitSet that leaves signals to [`Shutdown`].
pub fn waitset() -> Result<WaitSet<ipc::Service>, MessageError> {
    WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|source| MessageError::Wait(Box::new(source)))
}

/// What the listeners reported in one wake-up.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Activity {
    /// `DATA` notifications (samples sent; may be fewer than samples when coalesced — always
    /// drain the subscriber until it is empty).
    pub data: u64,
    /// A publisher appeared or left cleanly.
    pub peers_changed: bool,
    /// A publisher's process died.
    pub peer_died: bool,
}

/// Why [`wait`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    Notified(Activity),
    /// The deadline passed with no notification.
    DeadlinePassed,
    /// SIGTERM or SIGINT: finish and exit.
    Shutdown,
}

/// Sleeps in `waitset` until one of `listeners` is notified, `shutdown` is signalled, or
/// `timeout` has passed. `waitset` must have `shutdown` and every listener attached
/// (`waitset.attach_notification(..)`, keep the guards). All pending notifications of all
/// listeners are drained before returning, so the next call sleeps again. Spurious wake-ups
/// (e.g. EINTR from an unrelated signal) resume the sleep until the same deadline.
///
/// Allocates twice per wake-up with a ready attachment, inside iceoryx2 (16 bytes + 24 bytes
/// per ready descriptor; [`sleeper`] has the source locations): loops that must not touch
/// the heap per frame use [`Sleeper::wait`].
pub fn wait(
    waitset: &WaitSet<ipc::Service>,
    listeners: &[&Listener<ipc::Service>],
    shutdown: &Shutdown,
    timeout: Duration,
) -> Result<Wake, MessageError> {
    let deadline = Instant::now().checked_add(timeout);
    loop {
        if shutdown.take() {
            return Ok(Wake::Shutdown);
        }
        let remaining = match deadline {
            Some(deadline) => deadline.saturating_duration_since(Instant::now()),
            None => Duration::MAX,
        };
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, remaining)
            .map_err(|source| MessageError::Wait(Box::new(source)))?;
        if shutdown.take() {
            return Ok(Wake::Shutdown);
        }
        let activity = drain(listeners)?;
        if activity != Activity::default() {
            return Ok(Wake::Notified(activity));
        }
        if deadline.is_some_and(|deadline| Instant::now() >= deadline) {
            return Ok(Wake::DeadlinePassed);
        }
    }
}

/// Consumes all pending notifications of `listeners` without blocking.
pub fn drain(listeners: &[&Listener<ipc::Service>]) -> Result<Activity, MessageError> {
    let mut activity = Activity::default();
    for listener in listeners {
        listener
            .try_wait(|event| match event.id {
                id if id == events::DATA => activity.data += event.count.max(1),
                id if id == events::PEER_DIED => activity.peer_died = true,
                _ => activity.peers_changed = true,
            })
            .map_err(|source| MessageError::Receive {
                service: listener.name().to_string(),
                source: Box::new(source),
            })?;
    }
    Ok(activity)
}
