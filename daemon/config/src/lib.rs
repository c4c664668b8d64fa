//! The configuration of a vservo cell.
//!
//! - [`file`]: how every configuration file is read — `based_on` layers, `--set` overrides,
//!   unknown keys refused, errors naming the file, line and key;
//! - [`cell`]: the cell description every process reads (`config/cells/*.toml`);
//! - [`drives`]: the joint interface inside it (bus cycle, time-outs, heartbeats, the
//!   set-point stream, one amplifier per joint).

pub mod cell;
pub mod drives;
pub mod file;

pub use cell::Cell;
pub use file::{ConfigFileError, Document, Override, Overrides, ProcessFile};
