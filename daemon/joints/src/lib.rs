//! The joint interface: a CANopen CiA 301 / CiA 402 master driving one amplifier per joint
//! in cyclic synchronous position mode over any [`vservo_can::CanTransport`], and the
//! [`driver::JointDriver`] that turns a stream of set-point increments into safe cycles.
//!
//! The protocol itself (COB-IDs, NMT, SDO, PDO, the CiA 402 state machine) is the I/O-free
//! crate `vservo_canopen` (drivers/canopen), shared with the simulated amplifiers. Here:
//! [`motion`] (safety limiter), [`clock`] (absolute deadlines), [`config`], [`master`],
//! [`driver`], and the process ([`process`], [`process_config`]). See docs/joints.md.

pub mod clock;
/// The joint interface's configuration: the cell description's `[drives]` with the robot's
/// limits (`vservo_config::drives`).
pub use vservo_config::drives as config;
pub mod driver;
pub mod master;
pub mod motion;
pub mod process;
pub mod process_config;

/// Joints per arm (the A465 has six).
pub use vservo_config::drives::MAX_JOINTS;
