//! Harness of the closed-loop tests: the whole simulated cell (`vservo up --sim`: cell,
//! joint driver, rendered camera, tracker, controller as separate processes) started by the
//! launcher library in a private iceoryx2 namespace on a private user-space CAN bus (so that
//! tests run side by side) or on a SocketCAN interface (the HIL guest's `vcan0`); a recorder thread that keeps the cell's ground truth, the joint
//! states and the set points; the operator commands through `vservo_ctl::run`. The analysis
//! functions ([`analysis`]) turn the records into the figures the tests assert on.

pub mod analysis;
mod recorder;
pub mod scenarios;
mod settings;

pub use recorder::{FrameSample, Record, Recorder, SetpointSample, StateSample, TruthSample};
pub use settings::{CellBus, CellSettings, CellSetup, realtime_by_default};

use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use vservo_launcher::{LaunchError, Plan, Stack, StopFlag, StopReport, UpOptions};

/// Everything that can go wrong while setting up or driving a cell.
#[derive(Debug, thiserror::Error)]
pub enum HarnessError {
    #[error("{path:?}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path:?}: {message}")]
    Toml { path: PathBuf, message: String },
    #[error(transparent)]
    Config(#[from] vservo_runtime::ConfigFileError),
    #[error(transparent)]
    Launch(#[from] LaunchError),
    #[error(transparent)]
    Messages(#[from] vservo_messages::MessageError),
    #[error("vservoctl {args}: {source}")]
    Ctl {
        args: String,
        #[source]
        source: vservo_ctl::CtlError,
    },
    #[error("vservoctl status --json is not JSON: {0}")]
    StatusJson(#[from] serde_json::Error),
    #[error("no process `{0}` is running")]
    NoSuchProcess(String),
    #[error("kill({pid}) failed: {source}")]
    Kill {
        pid: u32,
        #[source]
        source: std::io::Error,
    },
    #[error("the recorder thread failed: {0}")]
    Recorder(String),
    #[error("{what}")]
    NotConverged { what: String },
    #[error("timed out after {after:?} waiting for {what}")]
    Timeout { what: String, after: Duration },
}

/// The workspace root (configs are copied from its `config/`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Where the process binaries are: `$VSERVO_BIN_DIR`, else the profile directory of the
/// running test binary (`target/<profile>/deps/..`), so `cargo test --release` uses the
/// release binaries.
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os("VSERVO_BIN_DIR") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    let deps = exe.parent().unwrap_or(Path::new("."));
    deps.parent().unwrap_or(deps).to_owned()
}

/// CLOCK_MONOTONIC now (ns): the clock of `SimTruth::time_ns`.
pub fn monotonic_ns() -> u64 {
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
    now.tv_sec as u64 * 1_000_000_000 + now.tv_nsec as u64
}

/// Cells of this test binary running at once: `$VSERVO_CLOSED_LOOP_CELLS`, default 1. Each
/// cell is five processes on 100 Hz timers; more than a few at once on a small machine makes
/// every one miss deadlines, which tests the machine instead of vservo.
fn max_cells() -> usize {
    std::env::var("VSERVO_CLOSED_LOOP_CELLS")
        .ok()
        .and_then(|n| n.parse().ok())
        .filter(|n| *n > 0)
        .unwrap_or(1)
}

static RUNNING_CELLS: Mutex<usize> = Mutex::new(0);
static CELL_FINISHED: Condvar = Condvar::new();

/// One of the [`max_cells`] slots, held for a cell's life.
struct CellSlot;

impl CellSlot {
    fn acquire() -> Self {
        let mut running = RUNNING_CELLS.lock().unwrap_or_else(|e| e.into_inner());
        while *running >= max_cells() {
            running = CELL_FINISHED
                .wait(running)
                .unwrap_or_else(|e| e.into_inner());
        }
        *running += 1;
        Self
    }
}

impl Drop for CellSlot {
    fn drop(&mut self) {
        let mut running = RUNNING_CELLS.lock().unwrap_or_else(|e| e.into_inner());
        *running -= 1;
        CELL_FINISHED.notify_one();
    }
}

/// A running simulated cell with its recorder. Dropping it stops the processes.
pub struct Cell {
    // Field order is drop order: the recorder's node goes before the stack's processes.
    recorder: Recorder,
    stack: Option<Stack>,
    settings: CellSettings,
    started: Instant,
    _slot: CellSlot,
}

impl Cell {
    /// Starts every process with the test's overrides on the shipped configuration
    /// (returns once each is ready) and starts recording.
    pub fn up(setup: &CellSetup) -> Result<Self, HarnessError> {
        let slot = CellSlot::acquire();
        let settings = CellSettings::new(setup)?;
        let plan = Plan::new(
            &settings.launcher,
            &UpOptions {
                sim: true,
                namespace: Some(settings.namespace.clone()),
                bin_dir: Some(settings.bin_dir.clone()),
                set: settings.set.clone(),
                realtime: settings.realtime,
            },
        )?;
        let stack = vservo_launcher::start(plan, StopFlag::new())?;
        let recorder = Recorder::start(&settings.namespace)?;
        Ok(Self {
            recorder,
            stack: Some(stack),
            settings,
            started: Instant::now(),
            _slot: slot,
        })
    }

    pub fn namespace(&self) -> &str {
        &self.settings.namespace
    }

    pub fn settings(&self) -> &CellSettings {
        &self.settings
    }

    /// When the stack was up.
    pub fn started(&self) -> Instant {
        self.started
    }

    fn stack(&self) -> &Stack {
        self.stack.as_ref().expect("the stack lives until stop")
    }

    /// `vservoctl --namespace NS <args>`; the output text.
    pub fn ctl(&self, args: &[&str]) -> Result<String, HarnessError> {
        let mut argv = vec!["vservoctl", "--namespace", self.namespace()];
        argv.extend_from_slice(args);
        vservo_ctl::run(argv)
            .map(|output| output.text)
            .map_err(|source| HarnessError::Ctl {
                args: args.join(" "),
                source,
            })
    }

    /// `vservoctl status --json`, parsed.
    pub fn status(&self) -> Result<serde_json::Value, HarnessError> {
        Ok(serde_json::from_str(&self.ctl(&["status", "--json"])?)?)
    }

    /// The controller's state name (`idle`, `servoing`, ...).
    pub fn controller_state(&self) -> Result<String, HarnessError> {
        let status = self.status()?;
        Ok(status["state"].as_str().unwrap_or("unknown").to_owned())
    }

    /// The pid of the running process `name`.
    pub fn pid(&self, name: &str) -> Option<u32> {
        self.stack()
            .pids()
            .into_iter()
            .find_map(|(n, pid)| (n == name).then_some(pid))
    }

    /// How often the launcher restarted `name`.
    pub fn restarts(&self, name: &str) -> Option<u32> {
        self.stack().restarts(name)
    }

    /// Whether the stack ended by itself (a `never` process died).
    pub fn has_ended(&self) -> bool {
        self.stack().has_ended()
    }

    /// SIGKILLs the process `name`; its pid.
    pub fn kill(&self, name: &str) -> Result<u32, HarnessError> {
        let pid = self
            .pid(name)
            .ok_or_else(|| HarnessError::NoSuchProcess(name.to_owned()))?;
        // SAFETY: kill(2) on a child of this process's launcher, by its pid.
        if unsafe { libc::kill(pid as i32, libc::SIGKILL) } != 0 {
            return Err(HarnessError::Kill {
                pid,
                source: std::io::Error::last_os_error(),
            });
        }
        Ok(pid)
    }

    /// The recording so far (the recorder keeps appending while the guard is not held).
    pub fn record(&self) -> Result<MutexGuard<'_, Record>, HarnessError> {
        self.recorder.record()
    }

    /// Polls `check` on the record every 10 ms until it returns `Some`, at most `timeout`.
    pub fn wait_for<T>(
        &self,
        what: &str,
        timeout: Duration,
        mut check: impl FnMut(&Record) -> Option<T>,
    ) -> Result<T, HarnessError> {
        let start = Instant::now();
        loop {
            if let Some(value) = check(&*self.record()?) {
                return Ok(value);
            }
            if start.elapsed() > timeout {
                return Err(HarnessError::Timeout {
                    what: what.to_owned(),
                    after: timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Waits until `name` runs again with a pid other than `old_pid` and the launcher counted
    /// the restart.
    pub fn wait_for_restart(
        &self,
        name: &str,
        old_pid: u32,
        restarts_before: u32,
        timeout: Duration,
    ) -> Result<u32, HarnessError> {
        let start = Instant::now();
        loop {
            if let Some(pid) = self.pid(name)
                && pid != old_pid
                && self.restarts(name).unwrap_or(0) > restarts_before
            {
                return Ok(pid);
            }
            if start.elapsed() > timeout {
                return Err(HarnessError::Timeout {
                    what: format!("`{name}` to be restarted"),
                    after: timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The operator's `vservoctl enable` then `vservoctl <start_args>` (`start`, with a law
    /// perhaps), each retried until accepted within `timeout`: the drives wait in Switched
    /// On until enabled, and `start` is refused until they are operational.
    pub fn enable_and_start(
        &self,
        start_args: &[&str],
        timeout: Duration,
    ) -> Result<String, HarnessError> {
        self.ctl_until_accepted(&["enable"], timeout)?;
        self.ctl_until_accepted(start_args, timeout)
    }

    /// Sends a command until the controller accepts it or `timeout` passes (after a restart
    /// the controller needs fresh inputs before it accepts `start`).
    pub fn ctl_until_accepted(
        &self,
        args: &[&str],
        timeout: Duration,
    ) -> Result<String, HarnessError> {
        let start = Instant::now();
        loop {
            match self.ctl(args) {
                Ok(text) => return Ok(text),
                Err(error) if start.elapsed() > timeout => return Err(error),
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }

    /// Stops the recorder, then the processes (reverse order).
    pub fn stop(mut self) -> Result<StopReport, HarnessError> {
        self.recorder.stop()?;
        let stack = self.stack.take().expect("the stack lives until stop");
        Ok(stack.stop()?)
    }
}
