//! Transport selection by interface name, so every process takes the same `interface` key:
//! a SocketCAN interface (`can0`, `vcan0`) or the shared-memory user-space bus
//! (`user:<name>`).

use std::time::Duration;

use crate::{CanError, CanFrame, CanTransport, ShmBusMember, SocketCanTransport};

/// Prefix of a user-space bus interface name.
pub const USER_BUS_PREFIX: &str = "user:";

/// What an interface name designates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interface<'a> {
    /// A kernel CAN interface.
    SocketCan(&'a str),
    /// The shared-memory bus of this name.
    UserBus(&'a str),
}

impl<'a> Interface<'a> {
    pub fn parse(interface: &'a str) -> Self {
        match interface.strip_prefix(USER_BUS_PREFIX) {
            Some(name) => Self::UserBus(name),
            None => Self::SocketCan(interface),
        }
    }
}

/// An endpoint on either kind of bus (an enum, not a box: no dynamic dispatch per frame).
#[derive(Debug)]
pub enum Transport {
    SocketCan(SocketCanTransport),
    UserBus(ShmBusMember),
}

/// Opens `interface`: `"user:<name>"` joins the shared-memory bus `<name>`, anything else
/// is a SocketCAN interface.
pub fn open_transport(interface: &str) -> Result<Transport, CanError> {
    match Interface::parse(interface) {
        Interface::SocketCan(name) => SocketCanTransport::open(name).map(Transport::SocketCan),
        Interface::UserBus(name) => ShmBusMember::open(name).map(Transport::UserBus),
    }
}

impl Transport {
    /// How long a send may wait for room in a full transmit queue (SocketCAN; the user-space
    /// bus never waits).
    pub fn set_send_timeout(&mut self, timeout: Duration) {
        if let Self::SocketCan(transport) = self {
            transport.set_send_timeout(timeout);
        }
    }
}

impl CanTransport for Transport {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        match self {
            Self::SocketCan(transport) => transport.send(frame),
            Self::UserBus(transport) => transport.send(frame),
        }
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        match self {
            Self::SocketCan(transport) => transport.receive(timeout),
            Self::UserBus(transport) => transport.receive(timeout),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interface_names_select_the_transport() {
        assert_eq!(Interface::parse("vcan0"), Interface::SocketCan("vcan0"));
        assert_eq!(Interface::parse("user:cell"), Interface::UserBus("cell"));
        assert!(matches!(
            open_transport("user:"),
            Err(CanError::InvalidBusName { .. })
        ));
    }
}
