//! What every vservo process shell shares, so that each binary stays a thin wrapper around
//! its library: logging and the one-line error report ([`shell`]), reading a TOML
//! configuration file with errors that name the file and the key ([`config_file`]), and the
//! real-time options (SCHED_FIFO, CPU affinity, mlockall) read from that file ([`realtime`]).

pub mod config_file;
pub mod realtime;
pub mod shell;

pub use config_file::{ConfigFileError, read_toml};
pub use realtime::{RealtimeConfig, RealtimeReport, apply_realtime};
