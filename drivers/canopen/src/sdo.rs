//! Expedited SDO transfers (CiA 301 §7.2.4): the request and response frames, abort codes,
//! and the matching of a response to its request. The waiting lives in the master, which
//! keeps handling heartbeats and emergencies while a transfer is outstanding.

use vservo_can::CanFrame;

use crate::cob::{self, Cob};

/// An object dictionary address.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Address {
    pub index: u16,
    pub sub: u8,
}

impl Address {
    pub const fn new(index: u16, sub: u8) -> Self {
        Self { index, sub }
    }
}

impl std::fmt::Display for Address {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#06x}:{}", self.index, self.sub)
    }
}

/// Up to four data bytes of an expedited transfer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Value {
    bytes: [u8; 4],
    len: u8,
}

impl Value {
    /// The first `len` (1..=4) bytes of `bytes`.
    pub fn new(bytes: &[u8]) -> Option<Self> {
        if bytes.is_empty() || bytes.len() > 4 {
            return None;
        }
        let mut value = Self {
            bytes: [0; 4],
            len: bytes.len() as u8,
        };
        value.bytes[..bytes.len()].copy_from_slice(bytes);
        Some(value)
    }
    pub fn u8(v: u8) -> Self {
        Self::new(&[v]).unwrap_or_default()
    }
    pub fn u16(v: u16) -> Self {
        Self::new(&v.to_le_bytes()).unwrap_or_default()
    }
    pub fn u32(v: u32) -> Self {
        Self::new(&v.to_le_bytes()).unwrap_or_default()
    }
    pub fn i8(v: i8) -> Self {
        Self::u8(v as u8)
    }
    pub fn i16(v: i16) -> Self {
        Self::u16(v as u16)
    }
    pub fn i32(v: i32) -> Self {
        Self::u32(v as u32)
    }
    pub fn bytes(&self) -> &[u8] {
        &self.bytes[..usize::from(self.len)]
    }
    /// The value as little-endian unsigned, zero-extended.
    pub fn as_u32(&self) -> u32 {
        u32::from_le_bytes(self.bytes)
    }
    /// The value sign-extended from its length.
    pub fn as_i32(&self) -> i32 {
        let shift = 32 - 8 * u32::from(self.len.max(1));
        ((self.as_u32() << shift) as i32) >> shift
    }
}

/// A CiA 301 SDO abort code, with the standard meaning when known.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TIMEOUT: Self = Self(0x0504_0000);
    pub const UNKNOWN_COMMAND: Self = Self(0x0504_0001);
    pub const UNSUPPORTED_ACCESS: Self = Self(0x0601_0000);
    pub const WRITE_ONLY: Self = Self(0x0601_0001);
    pub const READ_ONLY: Self = Self(0x0601_0002);
    pub const NO_OBJECT: Self = Self(0x0602_0000);
    pub const NOT_MAPPABLE: Self = Self(0x0604_0041);
    pub const LENGTH_MISMATCH: Self = Self(0x0607_0010);
    pub const NO_SUBINDEX: Self = Self(0x0609_0011);
    pub const VALUE_RANGE: Self = Self(0x0609_0030);
    pub const GENERAL: Self = Self(0x0800_0000);
    pub const DEVICE_STATE: Self = Self(0x0800_0022);

    /// The standard text of the code (CiA 301 table 22), or "unknown abort code".
    pub fn meaning(self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "client/server command specifier not valid or unknown",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write only object",
            0x0601_0002 => "attempt to write a read only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => "number and length of objects to be mapped exceeds PDO length",
            0x0604_0043 => "general parameter incompatibility",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application",
            0x0800_0021 => "data cannot be transferred because of local control",
            0x0800_0022 => "data cannot be transferred because of the present device state",
            _ => "unknown abort code",
        }
    }
}

impl std::fmt::Display for AbortCode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:#010x} ({})", self.0, self.meaning())
    }
}

/// One expedited transfer: a write (download) or a read (upload).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Request {
    Write(Address, Value),
    Read(Address),
}

impl Request {
    pub fn address(&self) -> Address {
        match self {
            Self::Write(address, _) | Self::Read(address) => *address,
        }
    }

    /// The request frame to `node` (COB-ID 0x600 + node).
    pub fn frame(&self, node: u8) -> CanFrame {
        let mut data = [0u8; 8];
        let address = self.address();
        data[1..3].copy_from_slice(&address.index.to_le_bytes());
        data[3] = address.sub;
        match self {
            Self::Write(_, value) => {
                // ccs=1, expedited, size indicated, n = unused bytes.
                data[0] = 0x23 | ((4 - value.len) << 2);
                data[4..4 + usize::from(value.len)].copy_from_slice(value.bytes());
            }
            Self::Read(_) => data[0] = 0x40,
        }
        cob::frame(cob::SDO_REQUEST_BASE, node, &data)
    }

    /// Decodes a request frame as a server sees it; `Err` carries the abort to answer.
    pub fn decode(payload: &[u8]) -> Result<Self, (Address, AbortCode)> {
        let Ok(data) = <[u8; 8]>::try_from(payload) else {
            return Err((Address::new(0, 0), AbortCode::UNKNOWN_COMMAND));
        };
        let address = Address::new(u16::from_le_bytes([data[1], data[2]]), data[3]);
        match data[0] & 0xe0 {
            0x20 if data[0] & 0x02 != 0 => {
                // Expedited; without the size bit the whole four bytes count.
                let len = if data[0] & 0x01 != 0 {
                    4 - ((data[0] >> 2) & 0x03)
                } else {
                    4
                };
                Value::new(&data[4..4 + usize::from(len)])
                    .map(|value| Self::Write(address, value))
                    .ok_or((address, AbortCode::LENGTH_MISMATCH))
            }
            0x40 => Ok(Self::Read(address)),
            // Segmented and block transfers are not part of this subset.
            _ => Err((address, AbortCode::UNKNOWN_COMMAND)),
        }
    }
}

/// A server's answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Response {
    Written(Address),
    Read(Address, Value),
    Aborted(Address, AbortCode),
}

impl Response {
    /// The response frame from `node` (COB-ID 0x580 + node).
    pub fn frame(&self, node: u8) -> CanFrame {
        let mut data = [0u8; 8];
        let address = match self {
            Self::Written(a) => {
                data[0] = 0x60;
                a
            }
            Self::Read(a, value) => {
                data[0] = 0x43 | ((4 - value.len) << 2);
                data[4..4 + usize::from(value.len)].copy_from_slice(value.bytes());
                a
            }
            Self::Aborted(a, code) => {
                data[0] = 0x80;
                data[4..8].copy_from_slice(&code.0.to_le_bytes());
                a
            }
        };
        data[1..3].copy_from_slice(&address.index.to_le_bytes());
        data[3] = address.sub;
        cob::frame(cob::SDO_RESPONSE_BASE, node, &data)
    }
}

/// Why a response frame does not complete the request.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SdoError {
    #[error("SDO {address} aborted by the drive: {code}")]
    Aborted { address: Address, code: AbortCode },
    #[error("SDO {address}: no response within the time-out")]
    Timeout { address: Address },
    #[error("SDO {address}: response with command specifier {command:#04x} is not expedited")]
    Unsupported { address: Address, command: u8 },
}

/// Matches `frame` against the outstanding `request` to `node`: `None` when the frame is not
/// the answer (another node, another object, not an SDO response), else the outcome.
pub fn match_response(
    request: &Request,
    node: u8,
    frame: &CanFrame,
) -> Option<Result<Response, SdoError>> {
    if Cob::of(frame) != Cob::SdoResponse(node) {
        return None;
    }
    let data = <[u8; 8]>::try_from(frame.payload()).ok()?;
    let address = Address::new(u16::from_le_bytes([data[1], data[2]]), data[3]);
    if address != request.address() {
        return None;
    }
    let command = data[0];
    if command == 0x80 {
        let code = AbortCode(u32::from_le_bytes([data[4], data[5], data[6], data[7]]));
        return Some(Err(SdoError::Aborted { address, code }));
    }
    Some(match (request, command & 0xe0) {
        (Request::Write(..), 0x60) => Ok(Response::Written(address)),
        (Request::Read(_), 0x40) if command & 0x02 != 0 => {
            let len = if command & 0x01 != 0 {
                4 - ((command >> 2) & 0x03)
            } else {
                4
            };
            match Value::new(&data[4..4 + usize::from(len)]) {
                Some(value) => Ok(Response::Read(address, value)),
                None => Err(SdoError::Unsupported { address, command }),
            }
        }
        _ => Err(SdoError::Unsupported { address, command }),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_request_bytes_follow_cia301() {
        let frame = Request::Write(Address::new(0x6060, 0), Value::i8(8)).frame(3);
        assert_eq!(frame.id().unwrap().raw(), 0x603);
        assert_eq!(frame.payload(), &[0x2f, 0x60, 0x60, 0, 8, 0, 0, 0]);
        let frame = Request::Write(Address::new(0x1017, 0), Value::u16(100)).frame(3);
        assert_eq!(frame.payload(), &[0x2b, 0x17, 0x10, 0, 100, 0, 0, 0]);
        let frame = Request::Write(Address::new(0x607a, 0), Value::i32(-2)).frame(3);
        assert_eq!(
            frame.payload(),
            &[0x23, 0x7a, 0x60, 0, 0xfe, 0xff, 0xff, 0xff]
        );
        let frame = Request::Read(Address::new(0x6041, 0)).frame(3);
        assert_eq!(frame.payload(), &[0x40, 0x41, 0x60, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn requests_decode_as_encoded() {
        for request in [
            Request::Write(Address::new(0x1016, 1), Value::u32(0x007f_012c)),
            Request::Write(Address::new(0x60c2, 2), Value::i8(-3)),
            Request::Write(Address::new(0x6040, 0), Value::u16(0x0f)),
            Request::Read(Address::new(0x6064, 0)),
        ] {
            let frame = request.frame(1);
            assert_eq!(Request::decode(frame.payload()), Ok(request));
        }
    }

    #[test]
    fn responses_match_only_their_request() {
        let address = Address::new(0x6064, 0);
        let request = Request::Read(address);
        let answer = Response::Read(address, Value::i32(-1234)).frame(5);
        let Some(Ok(Response::Read(_, value))) = match_response(&request, 5, &answer) else {
            panic!("read not matched")
        };
        assert_eq!(value.as_i32(), -1234);
        assert_eq!(match_response(&request, 6, &answer), None, "other node");
        let other = Response::Read(Address::new(0x6041, 0), Value::u16(1)).frame(5);
        assert_eq!(match_response(&request, 5, &other), None, "other object");
        let abort = Response::Aborted(address, AbortCode::NO_OBJECT).frame(5);
        assert_eq!(
            match_response(&request, 5, &abort),
            Some(Err(SdoError::Aborted {
                address,
                code: AbortCode::NO_OBJECT
            }))
        );
        assert_eq!(
            AbortCode::NO_OBJECT.to_string(),
            "0x06020000 (object does not exist in the object dictionary)"
        );
    }

    #[test]
    fn values_sign_extend_from_their_length() {
        assert_eq!(Value::i8(-3).as_i32(), -3);
        assert_eq!(Value::i16(-300).as_i32(), -300);
        assert_eq!(Value::u16(0xffff).as_u32(), 0xffff);
    }
}
