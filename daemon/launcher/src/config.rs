//! `vservo.toml`: the cell's namespace and the processes to start, in start (data-flow) order.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use vservo_runtime::{ConfigFileError, read_toml};

/// What to do when a process dies without being asked to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Restart after a failure (non-zero exit or killed by a signal), after
    /// `restart_backoff_s`, at most `max_restarts` times.
    OnFailure,
    /// Never restart: the death stops the whole stack. A joint driver must never come back
    /// and move the arm by itself, and a restarted simulated cell would teleport the arm.
    Never,
}

/// One process entry as written in the file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProcessEntry {
    name: String,
    binary: String,
    #[serde(default)]
    sim_binary: Option<String>,
    config: PathBuf,
    #[serde(default)]
    sim_config: Option<PathBuf>,
    #[serde(default)]
    sim_only: bool,
    restart: RestartPolicy,
    #[serde(default = "default_backoff")]
    restart_backoff_s: f64,
    #[serde(default = "default_max_restarts")]
    max_restarts: u32,
    #[serde(default)]
    ready_service: Option<String>,
    #[serde(default)]
    ready_after_s: Option<f64>,
    #[serde(default = "default_ready_timeout")]
    ready_timeout_s: f64,
    #[serde(default = "default_stop_timeout")]
    stop_timeout_s: f64,
    /// The SCHED_FIFO priority of the process on the cell PC (`vservo up --realtime`).
    #[serde(default)]
    realtime_priority: Option<u8>,
}

fn default_backoff() -> f64 {
    1.0
}
fn default_max_restarts() -> u32 {
    3
}
fn default_ready_timeout() -> f64 {
    10.0
}
fn default_stop_timeout() -> f64 {
    3.0
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileFormat {
    namespace: String,
    /// The cell description every process gets (`--cell`), relative to this file.
    #[serde(default)]
    cell: Option<PathBuf>,
    /// The one they get with `--sim`.
    #[serde(default)]
    sim_cell: Option<PathBuf>,
    #[serde(rename = "process")]
    processes: Vec<ProcessEntry>,
}

/// When a started process counts as ready, so the next one may start.
#[derive(Debug, Clone, PartialEq)]
pub enum Readiness {
    /// The iceoryx2 publish-subscribe service `<namespace>/<name>` exists and a node of the
    /// child's own process is attached to it (so a service left by a predecessor or opened
    /// by a subscriber does not count).
    Service(String),
    /// The process is still running after this long (for processes that publish nothing).
    AliveFor(Duration),
}

/// How to find a process's executable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BinarySpec {
    /// A bare name: next to the running executable, else on PATH.
    Name(String),
    /// A path (contains `/`), relative to the directory of vservo.toml unless absolute.
    Path(PathBuf),
}

/// One process of the stack, checked and with paths resolved against vservo.toml.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessSpec {
    pub name: String,
    pub binary: BinarySpec,
    /// The executable started instead with `--sim` (e.g. the simulated cell's camera, which
    /// renders its frames: the production binary has no simulator in it).
    pub sim_binary: Option<BinarySpec>,
    /// Its configuration file.
    pub config: PathBuf,
    /// The configuration file used instead with `--sim` (e.g. the camera's `sim` source).
    pub sim_config: Option<PathBuf>,
    pub sim_only: bool,
    pub restart: RestartPolicy,
    pub restart_backoff: Duration,
    pub max_restarts: u32,
    pub ready: Readiness,
    pub ready_timeout: Duration,
    /// How long to wait after SIGTERM before SIGKILL.
    pub stop_timeout: Duration,
    /// Its SCHED_FIFO priority on the cell PC: what `vservo up --realtime` sets as its
    /// `realtime.priority` (the systemd units' `LimitRTPRIO=` allow exactly this).
    pub realtime_priority: Option<u8>,
}

/// The checked contents of vservo.toml.
#[derive(Debug, Clone, PartialEq)]
pub struct LauncherConfig {
    pub path: PathBuf,
    pub namespace: String,
    /// The cell description passed to every process (`--cell`); `None`: each reads its own.
    pub cell: Option<PathBuf>,
    /// The one passed with `--sim`.
    pub sim_cell: Option<PathBuf>,
    /// All entries in start order, sim-only ones included.
    pub processes: Vec<ProcessSpec>,
}

impl LauncherConfig {
    /// Reads and checks `path`; relative paths inside are resolved against its directory.
    pub fn load(path: &Path) -> Result<Self, ConfigFileError> {
        let file: FileFormat = read_toml(path)?;
        Self::from_file(file, path)
    }

    /// Parses `text` as if read from `path` (tests, embedded configs).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigFileError> {
        let file: FileFormat = vservo_runtime::config_file::parse_toml(text, path)?;
        Self::from_file(file, path)
    }

    fn from_file(file: FileFormat, path: &Path) -> Result<Self, ConfigFileError> {
        let base = path.parent().unwrap_or(Path::new("."));
        if file.namespace.is_empty() {
            return Err(ConfigFileError::invalid(
                path,
                "namespace",
                "must not be empty",
            ));
        }
        if file.processes.is_empty() {
            return Err(ConfigFileError::invalid(
                path,
                "process",
                "no process listed",
            ));
        }
        let mut processes: Vec<ProcessSpec> = Vec::with_capacity(file.processes.len());
        for (index, entry) in file.processes.into_iter().enumerate() {
            let key = |field: &str| format!("process[{index}].{field}");
            if entry.name.is_empty() || entry.name.contains(char::is_whitespace) {
                return Err(ConfigFileError::invalid(
                    path,
                    key("name"),
                    "must be a non-empty word",
                ));
            }
            if processes.iter().any(|p| p.name == entry.name) {
                return Err(ConfigFileError::invalid(
                    path,
                    key("name"),
                    format!("{:?} is listed twice", entry.name),
                ));
            }
            let seconds = |value: f64, field: &str, allow_zero: bool| {
                if value.is_finite() && (value > 0.0 || (allow_zero && value == 0.0)) {
                    Ok(Duration::from_secs_f64(value))
                } else {
                    Err(ConfigFileError::invalid(
                        path,
                        key(field),
                        format!("must be a duration in seconds > 0, got {value}"),
                    ))
                }
            };
            let ready = match (&entry.ready_service, entry.ready_after_s) {
                (Some(service), None) if !service.is_empty() => Readiness::Service(service.clone()),
                (None, Some(after)) => Readiness::AliveFor(seconds(after, "ready_after_s", true)?),
                _ => {
                    return Err(ConfigFileError::invalid(
                        path,
                        key("ready_service"),
                        "give exactly one of `ready_service` (a service the process publishes) \
                         or `ready_after_s`",
                    ));
                }
            };
            let binary_spec = |binary: &str, field: &str| {
                if binary.contains('/') {
                    Ok(BinarySpec::Path(base.join(binary)))
                } else if binary.is_empty() {
                    Err(ConfigFileError::invalid(
                        path,
                        key(field),
                        "must not be empty",
                    ))
                } else {
                    Ok(BinarySpec::Name(binary.to_owned()))
                }
            };
            let binary = binary_spec(&entry.binary, "binary")?;
            let sim_binary = match &entry.sim_binary {
                Some(_) if entry.sim_only => {
                    return Err(ConfigFileError::invalid(
                        path,
                        key("sim_binary"),
                        "a `sim_only` process is started only with --sim: give its executable \
                         as `binary`",
                    ));
                }
                Some(sim) => Some(binary_spec(sim, "sim_binary")?),
                None => None,
            };
            if let Some(priority) = entry.realtime_priority
                && !(1..=99).contains(&priority)
            {
                return Err(ConfigFileError::invalid(
                    path,
                    key("realtime_priority"),
                    "SCHED_FIFO priorities are 1..=99",
                ));
            }
            processes.push(ProcessSpec {
                binary,
                realtime_priority: entry.realtime_priority,
                sim_binary,
                config: base.join(&entry.config),
                sim_config: entry.sim_config.map(|sim| base.join(sim)),
                sim_only: entry.sim_only,
                restart: entry.restart,
                restart_backoff: seconds(entry.restart_backoff_s, "restart_backoff_s", true)?,
                max_restarts: entry.max_restarts,
                ready,
                ready_timeout: seconds(entry.ready_timeout_s, "ready_timeout_s", false)?,
                stop_timeout: seconds(entry.stop_timeout_s, "stop_timeout_s", false)?,
                name: entry.name,
            });
        }
        if processes
            .iter()
            .any(|p| p.name == vservo_runtime::config_file::CELL_PREFIX)
        {
            return Err(ConfigFileError::invalid(
                path,
                "process",
                "no process may be named \"cell\": `--set cell.KEY=VALUE` sets the cell's keys",
            ));
        }
        Ok(Self {
            path: path.to_owned(),
            namespace: file.namespace,
            cell: file.cell.map(|cell| base.join(cell)),
            sim_cell: file.sim_cell.map(|cell| base.join(cell)),
            processes,
        })
    }
}

impl LauncherConfig {
    /// Whether this process may start the cell with `realtime: true` and have it honoured:
    /// SCHED_FIFO at the highest `realtime_priority` is permitted (root, or an
    /// `RLIMIT_RTPRIO` that allows it); `false` when no process has a priority.
    pub fn realtime_permitted(&self) -> bool {
        self.processes
            .iter()
            .filter_map(|p| p.realtime_priority)
            .max()
            .is_some_and(vservo_runtime::sched_fifo_permitted)
    }

    /// The cell description the processes get with or without `--sim`.
    pub fn cell_for(&self, sim: bool) -> Option<&Path> {
        match (&self.sim_cell, sim) {
            (Some(sim_cell), true) => Some(sim_cell),
            _ => self.cell.as_deref(),
        }
    }
}

impl ProcessSpec {
    /// The executable started with or without `--sim`.
    pub fn binary_for(&self, sim: bool) -> &BinarySpec {
        match (&self.sim_binary, sim) {
            (Some(sim_binary), true) => sim_binary,
            _ => &self.binary,
        }
    }

    /// The configuration file the process gets with or without `--sim`.
    pub fn config_for(&self, sim: bool) -> &Path {
        match (&self.sim_config, sim) {
            (Some(sim_config), true) => sim_config,
            _ => &self.config,
        }
    }
}
