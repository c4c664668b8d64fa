//! The CAN bus stage: the project's own classic-CAN frame type and a small, blocking,
//! non-allocating transport trait in the spirit of embedded-hal, so that the CANopen master
//! and every later consumer depend on these types only, never on a particular back end.
//!
//! [`SocketCanTransport`] implements the trait on Linux SocketCAN (the `socketcan` crate);
//! [`UserBus`] is an in-process bus with vcan's semantics for machines without SocketCAN;
//! [`ShmBusMember`] is the same across processes, over one shared-memory file.
//! [`open_transport`] picks one from an interface name (`"vcan0"`, `"user:cell"`).
//! [`conformance`] holds the checks both must pass.

pub mod conformance;
mod frame;
mod shm_bus;
mod socketcan_transport;
mod transport;
mod user_bus;

pub use frame::{BusError, CanFrame, CanId, ErrorClass, ErrorState, MAX_DLC};
pub use shm_bus::{
    MAX_MEMBERS, RING_SLOTS, SHM_DIRECTORY, STALLED_SLOT_GRACE, ShmBusMember, bus_path,
};
pub use socketcan_transport::SocketCanTransport;
pub use transport::{Interface, Transport, USER_BUS_PREFIX, open_transport};
pub use user_bus::{DEFAULT_QUEUE_FRAMES, UserBus, UserBusMember};

use std::time::Duration;

/// Errors of a CAN transport. Per-frame variants carry no heap data.
#[derive(Debug, thiserror::Error)]
pub enum CanError {
    #[error(
        "CAN interface {interface:?} does not exist (is the vcan/can module loaded and the link up?)"
    )]
    InterfaceNotFound { interface: String },
    #[error("cannot open CAN interface {interface:?}")]
    Open {
        interface: String,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot configure the CAN socket")]
    Configure(#[source] std::io::Error),
    #[error("sending a CAN frame failed")]
    Send(#[source] std::io::Error),
    #[error("receiving a CAN frame failed")]
    Receive(#[source] std::io::Error),
    #[error("CAN identifier {0:#x} does not fit its format (11-bit standard or 29-bit extended)")]
    InvalidId(u32),
    #[error("CAN data length {0} exceeds the 8 bytes of a classic frame")]
    InvalidLength(usize),
    #[error(
        "user-space CAN bus name {name:?} is not valid (letters, digits, '-', '_', '.'; at most 200)"
    )]
    InvalidBusName { name: String },
    #[error("user-space CAN bus file {path:?}")]
    SharedMemory {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("user-space CAN bus file {path:?} has another layout (from another version?)")]
    IncompatibleBus { path: std::path::PathBuf },
    #[error("user-space CAN bus {name:?} already has its maximum of members")]
    BusFull { name: String },
}

/// A classic CAN bus endpoint. Implementations must not allocate per frame.
pub trait CanTransport {
    /// Queues one frame for transmission (data, remote, or — for test buses — error frames).
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError>;

    /// Waits up to `timeout` for the next frame; `Ok(None)` means the time-out elapsed.
    /// Error frames reported by the controller arrive as [`CanFrame::Error`].
    fn receive(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError>;
}
