//! The object-dictionary subset of the simulated amplifier and its SDO server side.

use vservo_canopen::pdo;
use vservo_canopen::sdo::{AbortCode, Address, Value};

/// The objects a CSP drive needs (CiA 301 communication + CiA 402 profile).
#[derive(Clone, Debug, PartialEq)]
pub struct Dictionary {
    pub node: u8,
    pub error_register: u8,
    pub consumer: u32,
    pub producer_ms: u16,
    pub rpdo_cob: u32,
    pub rpdo_type: u8,
    pub rpdo_map: [u32; 2],
    pub rpdo_count: u8,
    pub tpdo_cob: u32,
    pub tpdo_type: u8,
    pub tpdo_map: [u32; 2],
    pub tpdo_count: u8,
    pub controlword: u16,
    pub statusword: u16,
    pub mode: i8,
    pub target: i32,
    pub actual: i32,
    pub velocity: i32,
    pub interpolation_value: u8,
    pub interpolation_exponent: i8,
    /// 0x1006, the communication cycle period (µs).
    pub cycle_period_us: u32,
    pub position_min: i32,
    pub position_max: i32,
    pub following_window: u32,
    pub following_timeout_ms: u16,
    pub quick_stop_option: i16,
    pub abort_connection_option: i16,
    /// 0x6085, counts/s².
    pub quick_stop_deceleration: u32,
    /// 0x1401-0x1403 and 0x1801-0x1803 sub 1: the unused PDOs' COB-IDs (valid at power-on,
    /// as the predefined connection set has them).
    pub other_rpdo_cobs: [u32; 3],
    pub other_tpdo_cobs: [u32; 3],
    /// 0x607C home offset, 0x6098 homing method, 0x6099 homing speeds, 0x609A homing
    /// acceleration.
    pub home_offset: i32,
    pub homing_method: i8,
    pub homing_speeds: [u32; 2],
    pub homing_acceleration: u32,
}

/// 0x1018: this simulated drive's identity. Not a CiA-assigned vendor id: "VSRV".
pub const VENDOR_ID: u32 = 0x5653_5256;
pub const PRODUCT_CODE: u32 = 0x0000_0402;
const REVISION: u32 = 0x0001_0000;
/// 0x6502: cyclic synchronous position (bit 7) and homing (bit 5).
const SUPPORTED_MODES: u32 = 1 << 7 | 1 << 5;
/// Modes of operation (0x6060): homing, cyclic synchronous position.
pub const MODE_HOMING: i8 = 6;
pub const MODE_CSP: i8 = 8;
/// The homing methods this drive runs: on the current position (CiA 402-2 method 37, and
/// 35, its number in earlier editions). Any other fails with the homing error bit.
pub const HOMING_ON_CURRENT_POSITION: [i8; 2] = [35, 37];

/// CiA 402 device type: drive profile 402, servo.
const DEVICE_TYPE: u32 = 0x0002_0192;
const PDO_DISABLED: u32 = 0x8000_0000;
/// COB-ID bit 30: no RTR allowed on this PDO.
const PDO_NO_RTR: u32 = 0x4000_0000;

impl Dictionary {
    /// The power-on values: PDOs at their default COB-IDs but disabled until configured.
    pub fn new(node: u8, actual: i32, following_window: u32) -> Self {
        Self {
            node,
            error_register: 0,
            consumer: 0,
            producer_ms: 0,
            rpdo_cob: PDO_DISABLED | (0x200 + u32::from(node)),
            rpdo_type: 0xff,
            rpdo_map: [0; 2],
            rpdo_count: 0,
            tpdo_cob: PDO_DISABLED | PDO_NO_RTR | (0x180 + u32::from(node)),
            tpdo_type: 0xff,
            tpdo_map: [0; 2],
            tpdo_count: 0,
            controlword: 0,
            statusword: 0,
            mode: 0,
            target: actual,
            actual,
            velocity: 0,
            interpolation_value: 10,
            interpolation_exponent: -3,
            cycle_period_us: 0,
            position_min: i32::MIN,
            position_max: i32::MAX,
            following_window,
            following_timeout_ms: 20,
            quick_stop_option: 2,
            abort_connection_option: 3,
            quick_stop_deceleration: 1_000_000,
            other_rpdo_cobs: [0x300, 0x400, 0x500].map(|base| base + u32::from(node)),
            other_tpdo_cobs: [0x280, 0x380, 0x480]
                .map(|base| PDO_NO_RTR | (base + u32::from(node))),
            home_offset: 0,
            homing_method: 0,
            homing_speeds: [0; 2],
            homing_acceleration: 0,
        }
    }

    /// RPDO1 is valid, synchronous and mapped as controlword + target.
    pub fn rpdo_active(&self) -> bool {
        self.rpdo_cob & PDO_DISABLED == 0
            && self.rpdo_count == 2
            && self.rpdo_map == pdo::RPDO1_MAPPING
    }

    /// TPDO1 is valid, sent on every SYNC and mapped as statusword + actual position.
    pub fn tpdo_active(&self) -> bool {
        self.tpdo_cob & PDO_DISABLED == 0
            && self.tpdo_type == 1
            && self.tpdo_count == 2
            && self.tpdo_map == pdo::TPDO1_MAPPING
    }

    fn other_pdo_cob(&self, index: u16) -> u32 {
        match index {
            0x1401..=0x1403 => self.other_rpdo_cobs[usize::from(index - 0x1401)],
            _ => self.other_tpdo_cobs[usize::from(index - 0x1801)],
        }
    }

    /// Whether every PDO besides RPDO1 and TPDO1 is invalid (bit 31 of its COB-ID).
    pub fn other_pdos_disabled(&self) -> bool {
        self.other_rpdo_cobs
            .iter()
            .chain(&self.other_tpdo_cobs)
            .all(|cob| cob & PDO_DISABLED != 0)
    }

    /// The interpolation period (s) of 0x60C2.
    pub fn cycle_s(&self) -> f64 {
        f64::from(self.interpolation_value) * 10f64.powi(i32::from(self.interpolation_exponent))
    }

    pub fn read(&self, address: Address) -> Result<Value, AbortCode> {
        let Address { index, sub } = address;
        let only_sub0 = |value| {
            if sub == 0 {
                Ok(value)
            } else {
                Err(AbortCode::NO_SUBINDEX)
            }
        };
        match index {
            0x1000 => only_sub0(Value::u32(DEVICE_TYPE)),
            0x1018 => match sub {
                0 => Ok(Value::u8(4)),
                1 => Ok(Value::u32(VENDOR_ID)),
                2 => Ok(Value::u32(PRODUCT_CODE)),
                3 => Ok(Value::u32(REVISION)),
                4 => Ok(Value::u32(u32::from(self.node))),
                _ => Err(AbortCode::NO_SUBINDEX),
            },
            0x1401..=0x1403 | 0x1801..=0x1803 => {
                let cob = self.other_pdo_cob(index);
                match sub {
                    0 => Ok(Value::u8(2)),
                    1 => Ok(Value::u32(cob)),
                    2 => Ok(Value::u8(0xff)),
                    _ => Err(AbortCode::NO_SUBINDEX),
                }
            }
            0x6502 => only_sub0(Value::u32(SUPPORTED_MODES)),
            0x6085 => only_sub0(Value::u32(self.quick_stop_deceleration)),
            0x1001 => only_sub0(Value::u8(self.error_register)),
            0x1016 => match sub {
                0 => Ok(Value::u8(1)),
                1 => Ok(Value::u32(self.consumer)),
                _ => Err(AbortCode::NO_SUBINDEX),
            },
            0x1006 => only_sub0(Value::u32(self.cycle_period_us)),
            0x1017 => only_sub0(Value::u16(self.producer_ms)),
            0x1400 | 0x1800 => {
                let (cob, kind) = if index == 0x1400 {
                    (self.rpdo_cob, self.rpdo_type)
                } else {
                    (self.tpdo_cob, self.tpdo_type)
                };
                match sub {
                    0 => Ok(Value::u8(2)),
                    1 => Ok(Value::u32(cob)),
                    2 => Ok(Value::u8(kind)),
                    _ => Err(AbortCode::NO_SUBINDEX),
                }
            }
            0x1600 | 0x1a00 => {
                let (map, count) = if index == 0x1600 {
                    (self.rpdo_map, self.rpdo_count)
                } else {
                    (self.tpdo_map, self.tpdo_count)
                };
                match sub {
                    0 => Ok(Value::u8(count)),
                    1 | 2 => Ok(Value::u32(map[usize::from(sub) - 1])),
                    _ => Err(AbortCode::NO_SUBINDEX),
                }
            }
            0x6040 => only_sub0(Value::u16(self.controlword)),
            0x6041 => only_sub0(Value::u16(self.statusword)),
            0x6060 | 0x6061 => only_sub0(Value::i8(self.mode)),
            0x6064 => only_sub0(Value::i32(self.actual)),
            0x606c => only_sub0(Value::i32(self.velocity)),
            0x607a => only_sub0(Value::i32(self.target)),
            0x607d => match sub {
                0 => Ok(Value::u8(2)),
                1 => Ok(Value::i32(self.position_min)),
                2 => Ok(Value::i32(self.position_max)),
                _ => Err(AbortCode::NO_SUBINDEX),
            },
            0x607c => only_sub0(Value::i32(self.home_offset)),
            0x6098 => only_sub0(Value::i8(self.homing_method)),
            0x6099 => match sub {
                0 => Ok(Value::u8(2)),
                1 | 2 => Ok(Value::u32(self.homing_speeds[usize::from(sub) - 1])),
                _ => Err(AbortCode::NO_SUBINDEX),
            },
            0x609a => only_sub0(Value::u32(self.homing_acceleration)),
            0x6065 => only_sub0(Value::u32(self.following_window)),
            0x6066 => only_sub0(Value::u16(self.following_timeout_ms)),
            0x605a => only_sub0(Value::i16(self.quick_stop_option)),
            0x6007 => only_sub0(Value::i16(self.abort_connection_option)),
            0x60c2 => match sub {
                0 => Ok(Value::u8(2)),
                1 => Ok(Value::u8(self.interpolation_value)),
                2 => Ok(Value::i8(self.interpolation_exponent)),
                _ => Err(AbortCode::NO_SUBINDEX),
            },
            _ => Err(AbortCode::NO_OBJECT),
        }
    }

    /// An SDO write; `pre_operational` gates the PDO configuration like real drives do.
    pub fn write(&mut self, address: Address, value: Value) -> Result<(), AbortCode> {
        let Address { index, sub } = address;
        // The length must match the object's type (probe it by reading).
        let current = self.read(address)?;
        if current.bytes().len() != value.bytes().len() {
            return Err(AbortCode::LENGTH_MISMATCH);
        }
        let (u, i) = (value.as_u32(), value.as_i32());
        match (index, sub) {
            (0x1006, 0) => self.cycle_period_us = u,
            (0x1401..=0x1403, 1) => self.other_rpdo_cobs[usize::from(index - 0x1401)] = u,
            (0x1801..=0x1803, 1) => self.other_tpdo_cobs[usize::from(index - 0x1801)] = u,
            (0x6085, 0) => self.quick_stop_deceleration = u,
            (0x1016, 1) => self.consumer = u,
            (0x1017, 0) => self.producer_ms = u as u16,
            (0x1400, 1) => self.rpdo_cob = pdo_cob(u, self.rpdo_cob)?,
            (0x1800, 1) => self.tpdo_cob = pdo_cob(u, self.tpdo_cob)?,
            (0x1400, 2) => self.rpdo_type = u as u8,
            (0x1800, 2) => {
                if !matches!(u, 0..=240 | 0xfe | 0xff) {
                    return Err(AbortCode::VALUE_RANGE);
                }
                self.tpdo_type = u as u8
            }
            (0x1600, _) => write_mapping(
                &mut self.rpdo_map,
                &mut self.rpdo_count,
                self.rpdo_cob,
                sub,
                u,
            )?,
            (0x1a00, _) => write_mapping(
                &mut self.tpdo_map,
                &mut self.tpdo_count,
                self.tpdo_cob,
                sub,
                u,
            )?,
            (0x6040, 0) => self.controlword = u as u16,
            (0x6060, 0) => {
                // This drive implements cyclic synchronous position and homing only.
                if i != i32::from(MODE_CSP) && i != i32::from(MODE_HOMING) {
                    return Err(AbortCode::VALUE_RANGE);
                }
                self.mode = i as i8
            }
            (0x607c, 0) => self.home_offset = i,
            (0x6098, 0) => self.homing_method = i as i8,
            (0x6099, 1 | 2) => self.homing_speeds[usize::from(sub) - 1] = u,
            (0x609a, 0) => self.homing_acceleration = u,
            (0x607a, 0) => self.target = i.clamp(self.position_min, self.position_max),
            (0x607d, 1) => self.position_min = i,
            (0x607d, 2) => self.position_max = i,
            (0x6065, 0) => self.following_window = u,
            (0x6066, 0) => self.following_timeout_ms = u as u16,
            (0x605a, 0) => self.quick_stop_option = i as i16,
            (0x6007, 0) => self.abort_connection_option = i as i16,
            (0x60c2, 1) => self.interpolation_value = u as u8,
            (0x60c2, 2) => self.interpolation_exponent = i as i8,
            _ => return Err(AbortCode::READ_ONLY),
        }
        Ok(())
    }
}

/// A PDO COB-ID may only change while the PDO is disabled (CiA 301 §7.5.2.35).
fn pdo_cob(new: u32, old: u32) -> Result<u32, AbortCode> {
    let both_valid = new & PDO_DISABLED == 0 && old & PDO_DISABLED == 0;
    if both_valid && (new & 0x7ff) != (old & 0x7ff) {
        return Err(AbortCode::VALUE_RANGE);
    }
    Ok(new)
}

/// Mapping entries may only change with the PDO disabled and the count at zero; this drive
/// maps the CSP objects only.
fn write_mapping(
    map: &mut [u32; 2],
    count: &mut u8,
    cob: u32,
    sub: u8,
    value: u32,
) -> Result<(), AbortCode> {
    if cob & PDO_DISABLED == 0 {
        return Err(AbortCode::DEVICE_STATE);
    }
    match sub {
        0 if value <= 2 => *count = value as u8,
        0 => return Err(AbortCode::VALUE_RANGE),
        1 | 2 if *count == 0 => {
            let allowed =
                pdo::RPDO1_MAPPING.contains(&value) || pdo::TPDO1_MAPPING.contains(&value);
            if !allowed {
                return Err(AbortCode::NOT_MAPPABLE);
            }
            map[usize::from(sub) - 1] = value;
        }
        1 | 2 => return Err(AbortCode::DEVICE_STATE),
        _ => return Err(AbortCode::NO_SUBINDEX),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_objects_and_wrong_lengths_abort() {
        let mut od = Dictionary::new(1, 0, 100);
        assert_eq!(od.read(Address::new(0x2000, 0)), Err(AbortCode::NO_OBJECT));
        assert_eq!(
            od.read(Address::new(0x6041, 1)),
            Err(AbortCode::NO_SUBINDEX)
        );
        assert_eq!(
            od.write(Address::new(0x6060, 0), Value::u16(8)),
            Err(AbortCode::LENGTH_MISMATCH)
        );
        assert_eq!(
            od.write(Address::new(0x6041, 0), Value::u16(0)),
            Err(AbortCode::READ_ONLY)
        );
        od.write(Address::new(0x1400, 1), Value::u32(0x201))
            .unwrap();
        assert_eq!(
            od.write(Address::new(0x1600, 1), Value::u32(0x6040_0010)),
            Err(AbortCode::DEVICE_STATE),
            "mapping while the PDO is valid"
        );
    }

    #[test]
    fn pdo_configuration_sequence_activates_the_pdos() {
        let mut od = Dictionary::new(3, 0, 100);
        let w = |od: &mut Dictionary, i, s, v| od.write(Address::new(i, s), v).unwrap();
        w(&mut od, 0x1800, 1, Value::u32(0x8000_0183));
        w(&mut od, 0x1800, 2, Value::u8(1));
        w(&mut od, 0x1a00, 0, Value::u8(0));
        w(&mut od, 0x1a00, 1, Value::u32(0x6041_0010));
        w(&mut od, 0x1a00, 2, Value::u32(0x6064_0020));
        w(&mut od, 0x1a00, 0, Value::u8(2));
        assert!(!od.tpdo_active());
        w(&mut od, 0x1800, 1, Value::u32(0x183));
        assert!(od.tpdo_active());
    }
}
