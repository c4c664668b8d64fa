//! The predefined connection set of CiA 301: COB-IDs by function and node id.

use vservo_can::{CanFrame, CanId};

pub const NMT: u16 = 0x000;
pub const SYNC: u16 = 0x080;
pub const EMCY_BASE: u16 = 0x080;
pub const TPDO1_BASE: u16 = 0x180;
pub const RPDO1_BASE: u16 = 0x200;
pub const SDO_RESPONSE_BASE: u16 = 0x580;
pub const SDO_REQUEST_BASE: u16 = 0x600;
pub const HEARTBEAT_BASE: u16 = 0x700;

/// Highest node id of CiA 301.
pub const MAX_NODE_ID: u8 = 127;

/// What a standard-id frame is, seen from the function code and node id.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cob {
    Nmt,
    Sync,
    Emergency(u8),
    Tpdo1(u8),
    Rpdo1(u8),
    SdoResponse(u8),
    SdoRequest(u8),
    Heartbeat(u8),
    /// Any other identifier (other PDOs, extended ids, remote or error frames).
    Other,
}

impl Cob {
    /// Classifies a frame; only data frames with standard ids are CANopen objects here.
    pub fn of(frame: &CanFrame) -> Self {
        let CanFrame::Data {
            id: CanId::Standard(raw),
            ..
        } = *frame
        else {
            return Self::Other;
        };
        let node = (raw & 0x7f) as u8;
        match (raw & 0x780, node) {
            (0x000, 0) => Self::Nmt,
            (0x080, 0) => Self::Sync,
            (0x080, n) => Self::Emergency(n),
            (0x180, n) if n > 0 => Self::Tpdo1(n),
            (0x200, n) if n > 0 => Self::Rpdo1(n),
            (0x580, n) if n > 0 => Self::SdoResponse(n),
            (0x600, n) if n > 0 => Self::SdoRequest(n),
            (0x700, n) if n > 0 => Self::Heartbeat(n),
            _ => Self::Other,
        }
    }
}

/// A standard id `base + node`; both are in range by construction of the callers.
pub fn id(base: u16, node: u8) -> CanId {
    CanId::Standard((base + u16::from(node)) & 0x7ff)
}

/// A data frame on `base + node`.
pub fn frame(base: u16, node: u8, payload: &[u8]) -> CanFrame {
    let mut data = [0u8; 8];
    let len = payload.len().min(8);
    data[..len].copy_from_slice(&payload[..len]);
    CanFrame::Data {
        id: id(base, node),
        dlc: len as u8,
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn function_codes_classify() {
        assert_eq!(Cob::of(&frame(SYNC, 0, &[])), Cob::Sync);
        assert_eq!(Cob::of(&frame(EMCY_BASE, 5, &[0; 8])), Cob::Emergency(5));
        assert_eq!(Cob::of(&frame(TPDO1_BASE, 3, &[0; 6])), Cob::Tpdo1(3));
        assert_eq!(Cob::of(&frame(RPDO1_BASE, 3, &[0; 6])), Cob::Rpdo1(3));
        assert_eq!(
            Cob::of(&frame(SDO_RESPONSE_BASE, 9, &[0; 8])),
            Cob::SdoResponse(9)
        );
        assert_eq!(
            Cob::of(&frame(SDO_REQUEST_BASE, 9, &[0; 8])),
            Cob::SdoRequest(9)
        );
        assert_eq!(
            Cob::of(&frame(HEARTBEAT_BASE, 127, &[5])),
            Cob::Heartbeat(127)
        );
        assert_eq!(Cob::of(&frame(NMT, 0, &[1, 0])), Cob::Nmt);
        assert_eq!(Cob::of(&frame(0x280, 1, &[])), Cob::Other);
    }
}
