//! NMT commands and heartbeat / boot-up messages (CiA 301).

use vservo_can::CanFrame;

use crate::cob;

/// NMT commands, sent on COB-ID 0x000 as `[command, node]` (node 0 = all).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum NmtCommand {
    Start = 0x01,
    Stop = 0x02,
    EnterPreOperational = 0x80,
    ResetNode = 0x81,
    ResetCommunication = 0x82,
}

impl NmtCommand {
    pub fn from_byte(byte: u8) -> Option<Self> {
        Some(match byte {
            0x01 => Self::Start,
            0x02 => Self::Stop,
            0x80 => Self::EnterPreOperational,
            0x81 => Self::ResetNode,
            0x82 => Self::ResetCommunication,
            _ => return None,
        })
    }

    pub fn frame(self, node: u8) -> CanFrame {
        cob::frame(cob::NMT, 0, &[self as u8, node])
    }
}

/// Decodes an NMT command frame into (command, addressed node).
pub fn decode_command(frame: &CanFrame) -> Option<(NmtCommand, u8)> {
    match (cob::Cob::of(frame), frame.payload()) {
        (cob::Cob::Nmt, [command, node]) => Some((NmtCommand::from_byte(*command)?, *node)),
        _ => None,
    }
}

/// The NMT state a heartbeat reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NmtState {
    BootUp,
    Stopped,
    Operational,
    PreOperational,
}

impl NmtState {
    pub fn byte(self) -> u8 {
        match self {
            Self::BootUp => 0x00,
            Self::Stopped => 0x04,
            Self::Operational => 0x05,
            Self::PreOperational => 0x7f,
        }
    }

    /// Bit 7 is the (unused here) toggle bit of node guarding and is ignored.
    pub fn from_byte(byte: u8) -> Option<Self> {
        Some(match byte & 0x7f {
            0x00 => Self::BootUp,
            0x04 => Self::Stopped,
            0x05 => Self::Operational,
            0x7f => Self::PreOperational,
            _ => return None,
        })
    }
}

/// A heartbeat (or boot-up) frame of `node`.
pub fn heartbeat_frame(node: u8, state: NmtState) -> CanFrame {
    cob::frame(cob::HEARTBEAT_BASE, node, &[state.byte()])
}

/// Decodes a heartbeat / boot-up frame into (node, state).
pub fn decode_heartbeat(frame: &CanFrame) -> Option<(u8, NmtState)> {
    match (cob::Cob::of(frame), frame.payload()) {
        (cob::Cob::Heartbeat(node), [state]) => Some((node, NmtState::from_byte(*state)?)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_and_heartbeats_round_trip() {
        let frame = NmtCommand::Start.frame(3);
        assert_eq!(frame.payload(), &[0x01, 3]);
        assert_eq!(decode_command(&frame), Some((NmtCommand::Start, 3)));
        let beat = heartbeat_frame(4, NmtState::PreOperational);
        assert_eq!(beat.payload(), &[0x7f]);
        assert_eq!(decode_heartbeat(&beat), Some((4, NmtState::PreOperational)));
        assert_eq!(decode_heartbeat(&cob::frame(0x700, 4, &[0x7f, 0])), None);
    }
}
