//! The process data of cyclic synchronous position mode and the other cyclic frames:
//! RPDO1 (controlword + target position), TPDO1 (statusword + position actual value),
//! SYNC and EMCY. Fixed layouts, decoded without allocation.

use vservo_can::CanFrame;

use crate::cob::{self, Cob};

/// Bytes of RPDO1 and TPDO1: a 16-bit word then a 32-bit position.
pub const PDO1_LEN: u8 = 6;

/// The mapping entries (index << 16 | sub << 8 | bits) written to 0x1600 / 0x1A00.
pub const RPDO1_MAPPING: [u32; 2] = [0x6040_0010, 0x607a_0020];
pub const TPDO1_MAPPING: [u32; 2] = [0x6041_0010, 0x6064_0020];

/// RPDO1: master → drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rpdo1 {
    pub controlword: u16,
    pub target: i32,
}

/// TPDO1: drive → master, on every SYNC.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tpdo1 {
    pub statusword: u16,
    pub actual: i32,
}

fn word_and_position(word: u16, position: i32) -> [u8; 6] {
    let mut data = [0u8; 6];
    data[..2].copy_from_slice(&word.to_le_bytes());
    data[2..].copy_from_slice(&position.to_le_bytes());
    data
}

fn split(payload: &[u8]) -> Option<(u16, i32)> {
    let data = <[u8; 6]>::try_from(payload).ok()?;
    Some((
        u16::from_le_bytes([data[0], data[1]]),
        i32::from_le_bytes([data[2], data[3], data[4], data[5]]),
    ))
}

impl Rpdo1 {
    pub fn frame(&self, node: u8) -> CanFrame {
        cob::frame(
            cob::RPDO1_BASE,
            node,
            &word_and_position(self.controlword, self.target),
        )
    }

    /// The RPDO1 of `node`, if `frame` is one with the mapped length.
    pub fn decode(node: u8, frame: &CanFrame) -> Option<Self> {
        if Cob::of(frame) != Cob::Rpdo1(node) {
            return None;
        }
        split(frame.payload()).map(|(controlword, target)| Self {
            controlword,
            target,
        })
    }
}

impl Tpdo1 {
    pub fn frame(&self, node: u8) -> CanFrame {
        cob::frame(
            cob::TPDO1_BASE,
            node,
            &word_and_position(self.statusword, self.actual),
        )
    }

    /// (node, TPDO1) if `frame` is a TPDO1 with the mapped length.
    pub fn decode(frame: &CanFrame) -> Option<(u8, Self)> {
        let Cob::Tpdo1(node) = Cob::of(frame) else {
            return None;
        };
        split(frame.payload()).map(|(statusword, actual)| (node, Self { statusword, actual }))
    }
}

/// The SYNC frame, without counter (DLC 0).
pub fn sync_frame() -> CanFrame {
    cob::frame(cob::SYNC, 0, &[])
}

/// An emergency message (CiA 301 §7.2.7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Emergency {
    /// The error code; 0x0000 means "error reset or no error".
    pub code: u16,
    /// Object 0x1001 at the time of the error.
    pub register: u8,
    pub vendor: [u8; 5],
}

impl Emergency {
    pub fn frame(&self, node: u8) -> CanFrame {
        let mut data = [0u8; 8];
        data[..2].copy_from_slice(&self.code.to_le_bytes());
        data[2] = self.register;
        data[3..].copy_from_slice(&self.vendor);
        cob::frame(cob::EMCY_BASE, node, &data)
    }

    /// (node, emergency) if `frame` is an 8-byte EMCY.
    pub fn decode(frame: &CanFrame) -> Option<(u8, Self)> {
        let Cob::Emergency(node) = Cob::of(frame) else {
            return None;
        };
        let data = <[u8; 8]>::try_from(frame.payload()).ok()?;
        let mut vendor = [0u8; 5];
        vendor.copy_from_slice(&data[3..]);
        Some((
            node,
            Self {
                code: u16::from_le_bytes([data[0], data[1]]),
                register: data[2],
                vendor,
            },
        ))
    }

    /// The error class of the code's high byte (CiA 301 table 21).
    pub fn class(&self) -> &'static str {
        match self.code >> 8 {
            0x00 => "error reset or no error",
            0x10 => "generic error",
            0x20..=0x23 => "current",
            0x30..=0x33 => "voltage",
            0x40..=0x42 => "temperature",
            0x50 => "device hardware",
            0x60..=0x63 => "device software",
            0x70 => "additional modules",
            0x80..=0x86 => "monitoring (communication, control, following error)",
            0x90 => "external error",
            0xf0 => "additional functions",
            0xff => "device specific",
            _ => "reserved",
        }
    }

    /// The code in words: the CiA 301 / CiA 402 meaning of the codes drives commonly send,
    /// else the class of its high byte.
    pub fn description(&self) -> &'static str {
        match self.code {
            0x0000 => "error reset or no error",
            0x1000 => "generic error",
            0x2310 => "continuous over-current",
            0x2320 => "short circuit",
            0x2330 => "earth leakage",
            0x3110 => "mains over-voltage",
            0x3120 => "mains under-voltage",
            0x3210 => "DC link over-voltage",
            0x3220 => "DC link under-voltage",
            0x4210 => "excess temperature of the device",
            0x4310 => "excess temperature of the drive",
            0x5000 => "device hardware",
            0x6010 => "software reset (watchdog)",
            0x6100 => "internal software",
            0x6320 => "parameter error",
            0x7121 => "motor blocked",
            0x7300 => "sensor",
            0x7305 => "incremental sensor 1 fault",
            0x7500 => "communication",
            0x8110 => "CAN overrun (objects lost)",
            0x8120 => "CAN in error passive mode",
            0x8130 => "life guard or heartbeat error",
            0x8140 => "recovered from bus off",
            0x8150 => "CAN-ID collision",
            0x8210 => "PDO not processed due to length error",
            0x8220 => "PDO length exceeded",
            0x8240 => "unexpected SYNC data length",
            0x8250 => "RPDO time-out",
            0x8611 => "following error",
            0x8612 => "reference limit",
            0x9000 => "external error",
            _ => self.class(),
        }
    }
}

/// The CiA 301 error register (0x1001) bits set in `register`, by name, without allocating.
pub fn error_register_names(register: u8) -> impl Iterator<Item = &'static str> {
    const NAMES: [&str; 8] = [
        "generic",
        "current",
        "voltage",
        "temperature",
        "communication",
        "device profile",
        "reserved",
        "manufacturer",
    ];
    (0..8)
        .filter(move |bit| register & (1 << bit) != 0)
        .map(|bit| NAMES[bit])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn emergencies_are_described_by_code_then_by_class() {
        let emcy = |code| Emergency {
            code,
            register: 0,
            vendor: [0; 5],
        };
        assert_eq!(emcy(0x2310).description(), "continuous over-current");
        assert_eq!(emcy(0x8130).description(), "life guard or heartbeat error");
        assert_eq!(emcy(0x8611).description(), "following error");
        assert_eq!(emcy(0x2399).description(), "current", "the class");
        assert_eq!(emcy(0x3399).description(), "voltage");
        let names: Vec<_> = error_register_names(0x83).collect();
        assert_eq!(names, ["generic", "current", "manufacturer"]);
    }

    #[test]
    fn pdos_have_the_mapped_layout() {
        let rpdo = Rpdo1 {
            controlword: 0x000f,
            target: -100_000,
        };
        let frame = rpdo.frame(2);
        assert_eq!(frame.id().unwrap().raw(), 0x202);
        assert_eq!(frame.dlc(), PDO1_LEN);
        assert_eq!(frame.payload()[..2], [0x0f, 0x00]);
        assert_eq!(Rpdo1::decode(2, &frame), Some(rpdo));
        assert_eq!(Rpdo1::decode(3, &frame), None);
        let tpdo = Tpdo1 {
            statusword: 0x1237,
            actual: 42,
        };
        assert_eq!(tpdo.frame(2).id().unwrap().raw(), 0x182);
        assert_eq!(Tpdo1::decode(&tpdo.frame(2)), Some((2, tpdo)));
        assert_eq!(Tpdo1::decode(&cob::frame(0x180, 2, &[0; 5])), None);
    }

    #[test]
    fn emergencies_decode() {
        let emcy = Emergency {
            code: 0x8611,
            register: 0x80,
            vendor: [1, 2, 3, 4, 5],
        };
        let frame = emcy.frame(4);
        assert_eq!(frame.id().unwrap().raw(), 0x084);
        assert_eq!(frame.payload(), &[0x11, 0x86, 0x80, 1, 2, 3, 4, 5]);
        assert_eq!(Emergency::decode(&frame), Some((4, emcy)));
        assert!(emcy.class().starts_with("monitoring"));
        assert_eq!(sync_frame().id().unwrap().raw(), 0x080);
        assert_eq!(Emergency::decode(&sync_frame()), None);
    }
}
