//! What every vservo process shell shares, so that each binary stays a thin wrapper around
//! its library: logging and the one-line error report ([`shell`]), reading a TOML
//! configuration file with errors that name the file and the key ([`config_file`]), and the
//! real-time options (SCHED_FIFO, CPU affinity, mlockall) read from that file ([`realtime`]),
//! and the service manager's readiness, status and watchdog protocol ([`supervision`]).

pub mod config_file;
pub mod realtime;
pub mod shell;
pub mod supervision;

pub use config_file::{ConfigFileError, read_toml};
pub use realtime::{RealtimeConfig, RealtimeReport, apply_realtime};
pub use supervision::{
    FAULT_INJECTION_BUILT, FAULT_INJECTION_ENV, Heartbeat, STALL_LOOP_ON_SIGUSR2, StatusLine,
    SupervisionError, Supervisor, Watchdog, notify_ready, notify_status, notify_stopping,
};
