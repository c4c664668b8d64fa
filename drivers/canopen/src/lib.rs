//! The CANopen protocol as plain values: frames in, frames out, no I/O, no threads, no clock.
//! Modules follow the protocol layers: [`cob`] (the CiA 301 predefined connection set),
//! [`nmt`] (network management and heartbeats), [`sdo`] (expedited SDO requests, responses
//! and abort codes), [`pdo`] (the PDO1 mappings, SYNC, EMCY) and [`state`] (the CiA 402 drive
//! state machine). The joint driver's master (daemon/joints) and the simulated amplifiers
//! (daemon/sim) both speak it; docs/joints.md describes the protocol as used.

pub mod cob;
pub mod nmt;
pub mod pdo;
pub mod sdo;
pub mod state;
