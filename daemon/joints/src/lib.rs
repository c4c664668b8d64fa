//! The joint interface: a CANopen CiA 301 / CiA 402 master driving one amplifier per joint
//! in cyclic synchronous position mode over any [`vservo_can::CanTransport`], and the
//! [`driver::JointDriver`] that turns a stream of set-point increments into safe cycles.
//!
//! Modules follow the protocol layers: [`cob`] (identifiers), [`nmt`], [`sdo`], [`pdo`],
//! [`state`] (CiA 402 state machine), [`motion`] (safety limiter), [`clock`] (absolute
//! deadlines), [`config`], [`master`], [`driver`]. See docs/joints.md.

pub mod clock;
pub mod cob;
pub mod config;
pub mod driver;
pub mod master;
pub mod motion;
pub mod nmt;
pub mod pdo;
pub mod process;
pub mod process_config;
pub mod sdo;
pub mod state;

/// Joints per arm (the A465 has six).
pub const MAX_JOINTS: usize = 6;
