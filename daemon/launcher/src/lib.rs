//! The launcher behind `vservo up` (and `vservo demo`): starts the processes listed in
//! vservo.toml in data-flow order, waits until each one is ready before starting the next,
//! supervises them (restart per policy, a `never` process's death stops everything), forwards
//! their output with a `[name]` prefix, and stops them in reverse order — SIGTERM, a time-out,
//! then SIGKILL. Children get `PR_SET_PDEATHSIG(SIGTERM)` so a killed launcher leaves no
//! orphans, and stale iceoryx2 resources of dead nodes are removed at start, after every
//! child death and at exit.
//!
//! ```no_run
//! use vservo_launcher::{LauncherConfig, Plan, StopFlag, UpOptions, start};
//! let config = LauncherConfig::load("config/vservo.toml".as_ref())?;
//! let plan = Plan::new(&config, &UpOptions { sim: true, ..UpOptions::default() })?;
//! let stack = start(plan, StopFlag::on_signals()?)?; // returns once every process is ready
//! // ... talk to the stack (vservoctl, a demo) ...
//! let report = stack.stop()?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod config;
mod plan;
mod readiness;
pub mod sibling;
mod stack;
mod stop;

pub use config::{BinarySpec, LauncherConfig, ProcessSpec, Readiness, RestartPolicy};
pub use plan::{Plan, PlannedProcess, UpOptions};
pub use readiness::service_published_by;
pub use stack::{ChildStop, Stack, StopReport, StoppedChild, start};
pub use stop::StopFlag;

use std::path::PathBuf;
use std::time::Duration;

/// Everything that stops the launcher, each naming the process concerned.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error(transparent)]
    Config(#[from] vservo_runtime::ConfigFileError),
    #[error("process `{process}`: binary `{binary}` not found (looked in {searched})")]
    BinaryNotFound {
        process: String,
        binary: String,
        searched: String,
    },
    #[error("--set {text:?}: the key must start with a process name of vservo.toml or `cell.`")]
    UnknownOverride { text: String },
    #[error("process `{process}`: configuration file {path:?} does not exist")]
    ChildConfigMissing { process: String, path: PathBuf },
    #[error("process `{process}`: `{service}` is not a valid iceoryx2 service name")]
    BadServiceName { process: String, service: String },
    #[error("cannot start `{process}` ({path:?})")]
    Spawn {
        process: String,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("`{process}` was not ready within {after:?} ({criterion})")]
    NotReady {
        process: String,
        after: Duration,
        criterion: String,
    },
    #[error("`{process}` exited during start-up ({status})")]
    ExitedDuringStart { process: String, status: String },
    #[error("`{process}` died ({status}); its restart policy is `never`, so the stack was stopped")]
    Died { process: String, status: String },
    #[error("`{process}` exited by itself ({status}); the stack cannot run without it")]
    ExitedOnItsOwn { process: String, status: String },
    #[error("`{process}` failed again ({status}) after {restarts} restarts; the stack was stopped")]
    GaveUp {
        process: String,
        status: String,
        restarts: u32,
    },
    #[error("stop requested during start-up")]
    StopRequested,
    #[error("installing the SIGTERM/SIGINT handlers failed")]
    Signals(#[source] std::io::Error),
    #[error(transparent)]
    Messages(#[from] vservo_messages::MessageError),
    #[error("cannot start the supervisor thread")]
    Thread(#[source] std::io::Error),
    #[error("the supervisor thread panicked")]
    SupervisorPanicked,
}
