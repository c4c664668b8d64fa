//! What every vservo process shell shares, so that each binary stays a thin wrapper around
//! its library: logging, the one-line error report and the configuration options of every
//! command line ([`shell`]), reading a configuration file ([`config_file`], the cell's loader
//! `vservo_config::file`), and the
//! real-time options (SCHED_FIFO, CPU affinity, mlockall) read from that file ([`realtime`]),
//! and the service manager's readiness, status and watchdog protocol ([`supervision`]).

/// Reading configuration files: `vservo_config::file`, where the cell's loader lives.
pub use vservo_config::file as config_file;
pub mod realtime;
pub mod shell;
pub mod supervision;

pub use realtime::{RealtimeConfig, RealtimeReport, apply_realtime, sched_fifo_permitted};
pub use supervision::{
    FAULT_INJECTION_BUILT, FAULT_INJECTION_ENV, Heartbeat, STALL_LOOP_ON_SIGUSR2, StatusLine,
    SupervisionError, Supervisor, Watchdog, notify_ready, notify_status, notify_stopping,
};
pub use vservo_config::file::{ConfigFileError, Overrides, read_toml};
