//! The project's CAN frame: plain `Copy` data with no back-end types, so protocol code can
//! build, compare and store frames without depending on SocketCAN.

use crate::CanError;

/// Bytes in a classic CAN data field.
pub const MAX_DLC: usize = 8;

const STANDARD_ID_MAX: u16 = 0x7ff;
const EXTENDED_ID_MAX: u32 = 0x1fff_ffff;

/// An arbitration identifier: 11-bit standard or 29-bit extended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CanId {
    Standard(u16),
    Extended(u32),
}

impl CanId {
    /// A standard identifier, checked to fit 11 bits.
    pub fn standard(raw: u16) -> Result<Self, CanError> {
        if raw <= STANDARD_ID_MAX {
            Ok(Self::Standard(raw))
        } else {
            Err(CanError::InvalidId(u32::from(raw)))
        }
    }

    /// An extended identifier, checked to fit 29 bits.
    pub fn extended(raw: u32) -> Result<Self, CanError> {
        if raw <= EXTENDED_ID_MAX {
            Ok(Self::Extended(raw))
        } else {
            Err(CanError::InvalidId(raw))
        }
    }

    /// The numeric identifier without format flags.
    pub fn raw(self) -> u32 {
        match self {
            Self::Standard(id) => u32::from(id),
            Self::Extended(id) => id,
        }
    }

    pub fn is_extended(self) -> bool {
        matches!(self, Self::Extended(_))
    }
}

/// The error classes of a Linux CAN error frame (the `CAN_ERR_*` bits of its identifier).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ErrorClass {
    TransmitTimeout,
    LostArbitration,
    Controller,
    Protocol,
    Transceiver,
    NoAck,
    BusOff,
    BusError,
    Restarted,
    ErrorCounters,
}

impl ErrorClass {
    /// Every class, in the order of its bit in the error-frame identifier.
    pub const ALL: [ErrorClass; 10] = [
        Self::TransmitTimeout,
        Self::LostArbitration,
        Self::Controller,
        Self::Protocol,
        Self::Transceiver,
        Self::NoAck,
        Self::BusOff,
        Self::BusError,
        Self::Restarted,
        Self::ErrorCounters,
    ];

    /// The class's bit in the error-frame identifier (linux/can/error.h).
    pub fn bit(self) -> u32 {
        match self {
            Self::TransmitTimeout => 0x001,
            Self::LostArbitration => 0x002,
            Self::Controller => 0x004,
            Self::Protocol => 0x008,
            Self::Transceiver => 0x010,
            Self::NoAck => 0x020,
            Self::BusOff => 0x040,
            Self::BusError => 0x080,
            Self::Restarted => 0x100,
            Self::ErrorCounters => 0x200,
        }
    }
}

/// The CAN controller's fault-confinement state (ISO 11898-1), as error frames report it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ErrorState {
    /// Error counters below 96: normal operation.
    #[default]
    Active,
    /// A counter reached the warning level (96).
    Warning,
    /// A counter passed 127: the controller no longer sends active error flags.
    Passive,
    /// The transmit counter passed 255: the controller takes no part in the bus.
    BusOff,
}

/// A decoded error frame: which classes the controller reported, plus the detail bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BusError {
    class_bits: u32,
    detail: [u8; MAX_DLC],
}

impl BusError {
    /// Error-class bits above `CAN_ERR_CNT` are not defined by Linux and are dropped.
    const KNOWN_BITS: u32 = 0x3ff;

    /// Builds an error report from the classes and the eight detail bytes.
    pub fn new(classes: &[ErrorClass], detail: [u8; MAX_DLC]) -> Self {
        let class_bits = classes.iter().fold(0, |bits, class| bits | class.bit());
        Self { class_bits, detail }
    }

    /// Decodes the identifier bits (without the error flag) and data of an error frame.
    pub fn from_raw(class_bits: u32, detail: [u8; MAX_DLC]) -> Self {
        Self {
            class_bits: class_bits & Self::KNOWN_BITS,
            detail,
        }
    }

    /// The raw class bits, as in the identifier of a Linux error frame.
    pub fn class_bits(&self) -> u32 {
        self.class_bits
    }

    pub fn has(&self, class: ErrorClass) -> bool {
        self.class_bits & class.bit() != 0
    }

    /// The reported classes, without allocating.
    pub fn classes(&self) -> impl Iterator<Item = ErrorClass> + '_ {
        ErrorClass::ALL.into_iter().filter(|class| self.has(*class))
    }

    /// What the frame says of the controller's error state, if anything: bus-off, a
    /// restart (back to active), or the controller problem byte (`data[1]` of
    /// `CAN_ERR_CRTL`: passive, warning, or back to active).
    pub fn error_state(&self) -> Option<ErrorState> {
        // linux/can/error.h, CAN_ERR_CRTL_*.
        const RX_WARNING: u8 = 0x04;
        const TX_WARNING: u8 = 0x08;
        const RX_PASSIVE: u8 = 0x10;
        const TX_PASSIVE: u8 = 0x20;
        const ACTIVE: u8 = 0x40;
        if self.has(ErrorClass::BusOff) {
            return Some(ErrorState::BusOff);
        }
        if self.has(ErrorClass::Restarted) {
            return Some(ErrorState::Active);
        }
        if !self.has(ErrorClass::Controller) {
            return None;
        }
        let problem = self.detail[1];
        if problem & (RX_PASSIVE | TX_PASSIVE) != 0 {
            Some(ErrorState::Passive)
        } else if problem & (RX_WARNING | TX_WARNING) != 0 {
            Some(ErrorState::Warning)
        } else if problem & ACTIVE != 0 {
            Some(ErrorState::Active)
        } else {
            None
        }
    }

    /// The eight detail bytes (controller state, protocol violation, counters...).
    pub fn detail(&self) -> &[u8; MAX_DLC] {
        &self.detail
    }

    /// Bit position at which arbitration was lost, when that class is reported.
    pub fn lost_arbitration_bit(&self) -> Option<u8> {
        self.has(ErrorClass::LostArbitration)
            .then_some(self.detail[0])
    }

    /// The controller status byte (`CAN_ERR_CRTL_*`), when that class is reported.
    pub fn controller_status(&self) -> Option<u8> {
        self.has(ErrorClass::Controller).then_some(self.detail[1])
    }

    /// Transmit and receive error counters, when the controller reports them.
    pub fn error_counters(&self) -> Option<(u8, u8)> {
        self.has(ErrorClass::ErrorCounters)
            .then_some((self.detail[6], self.detail[7]))
    }
}

/// One classic CAN frame as seen on the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CanFrame {
    /// A data frame with `dlc` valid bytes at the start of `data` (the rest are zero).
    Data {
        id: CanId,
        dlc: u8,
        data: [u8; MAX_DLC],
    },
    /// A remote transmission request for `dlc` bytes.
    Remote { id: CanId, dlc: u8 },
    /// An error frame generated by a controller (never arbitrated on the wire).
    Error(BusError),
}

impl CanFrame {
    /// A data frame carrying `payload` (at most 8 bytes).
    pub fn data(id: CanId, payload: &[u8]) -> Result<Self, CanError> {
        if payload.len() > MAX_DLC {
            return Err(CanError::InvalidLength(payload.len()));
        }
        let mut data = [0; MAX_DLC];
        data[..payload.len()].copy_from_slice(payload);
        Ok(Self::Data {
            id,
            dlc: payload.len() as u8,
            data,
        })
    }

    /// A remote frame requesting `dlc` bytes (at most 8).
    pub fn remote(id: CanId, dlc: u8) -> Result<Self, CanError> {
        if usize::from(dlc) > MAX_DLC {
            return Err(CanError::InvalidLength(usize::from(dlc)));
        }
        Ok(Self::Remote { id, dlc })
    }

    /// The identifier, or `None` for an error frame.
    pub fn id(&self) -> Option<CanId> {
        match self {
            Self::Data { id, .. } | Self::Remote { id, .. } => Some(*id),
            Self::Error(_) => None,
        }
    }

    /// The data length code (8 for error frames, whose detail is always eight bytes).
    pub fn dlc(&self) -> u8 {
        match self {
            Self::Data { dlc, .. } | Self::Remote { dlc, .. } => *dlc,
            Self::Error(_) => MAX_DLC as u8,
        }
    }

    /// The payload bytes (empty for a remote frame, the detail bytes for an error frame).
    pub fn payload(&self) -> &[u8] {
        match self {
            Self::Data { dlc, data, .. } => &data[..usize::from(*dlc)],
            Self::Remote { .. } => &[],
            Self::Error(error) => error.detail(),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn error_frames_report_the_controller_error_state() {
        let controller = |problem: u8| {
            BusError::new(&[ErrorClass::Controller], [0, problem, 0, 0, 0, 0, 0, 0]).error_state()
        };
        assert_eq!(controller(0x04), Some(ErrorState::Warning));
        assert_eq!(controller(0x08), Some(ErrorState::Warning));
        assert_eq!(controller(0x10), Some(ErrorState::Passive));
        assert_eq!(
            controller(0x28),
            Some(ErrorState::Passive),
            "passive outranks warning"
        );
        assert_eq!(controller(0x40), Some(ErrorState::Active));
        assert_eq!(
            controller(0x01),
            None,
            "an overflow says nothing of the state"
        );
        let only = |class| BusError::new(&[class], [0; 8]).error_state();
        assert_eq!(only(ErrorClass::BusOff), Some(ErrorState::BusOff));
        assert_eq!(only(ErrorClass::Restarted), Some(ErrorState::Active));
        assert_eq!(only(ErrorClass::NoAck), None);
    }

    use super::*;

    #[test]
    fn identifiers_are_range_checked() {
        assert_eq!(CanId::standard(0x7ff).unwrap(), CanId::Standard(0x7ff));
        assert!(matches!(
            CanId::standard(0x800),
            Err(CanError::InvalidId(0x800))
        ));
        assert_eq!(CanId::extended(0x1fff_ffff).unwrap().raw(), 0x1fff_ffff);
        assert!(CanId::extended(0x2000_0000).is_err());
    }

    #[test]
    fn data_frame_keeps_length_and_zero_pads() {
        let frame = CanFrame::data(CanId::Standard(0x123), &[1, 2, 3]).unwrap();
        assert_eq!(frame.dlc(), 3);
        assert_eq!(frame.payload(), &[1, 2, 3]);
        let CanFrame::Data { data, .. } = frame else {
            panic!("not a data frame")
        };
        assert_eq!(data, [1, 2, 3, 0, 0, 0, 0, 0]);
        assert!(matches!(
            CanFrame::data(CanId::Standard(1), &[0; 9]),
            Err(CanError::InvalidLength(9))
        ));
        assert!(CanFrame::remote(CanId::Standard(1), 9).is_err());
    }

    #[test]
    fn bus_error_decodes_classes_and_details() {
        let error = BusError::from_raw(0x004 | 0x200 | 0x8000, [0, 0x04, 0, 0, 0, 0, 97, 128]);
        assert_eq!(error.class_bits(), 0x204, "undefined bits are dropped");
        let classes: Vec<_> = error.classes().collect();
        assert_eq!(classes, [ErrorClass::Controller, ErrorClass::ErrorCounters]);
        assert_eq!(error.controller_status(), Some(0x04));
        assert_eq!(error.error_counters(), Some((97, 128)));
        assert_eq!(error.lost_arbitration_bit(), None);
        let rebuilt = BusError::new(
            &[ErrorClass::Controller, ErrorClass::ErrorCounters],
            *error.detail(),
        );
        assert_eq!(rebuilt, error);
    }
}
