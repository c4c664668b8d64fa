//! What `vservo up` will start: the processes selected for `--sim` or not, each with its
//! executable found and its configuration file checked — all before anything starts, so a
//! typo never leaves half a stack running.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use vservo_runtime::config_file::{CELL_PREFIX, Override};

use crate::config::{BinarySpec, LauncherConfig, ProcessSpec, Readiness};
use crate::{LaunchError, readiness};

/// The options of `vservo up`.
#[derive(Debug, Clone, Default)]
pub struct UpOptions {
    /// Include the `sim_only` processes and use `sim_config` files.
    pub sim: bool,
    /// Overrides vservo.toml's namespace (tests run stacks in parallel this way).
    pub namespace: Option<String>,
    /// Where bare binary names are looked up before PATH; `None`: the directory of the running
    /// executable (the cargo target dir or the install dir of `vservo`).
    pub bin_dir: Option<PathBuf>,
    /// `--set PROCESS.KEY=VALUE` (a key of that process's file) and `--set cell.KEY=VALUE`
    /// (of the cell description, for every process).
    pub set: Vec<Override>,
    /// Every process at its `realtime_priority` (SCHED_FIFO), as on the cell PC: sets its
    /// `realtime.priority` before `set` (which may still change it).
    pub realtime: bool,
}

/// One process to start.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedProcess {
    pub spec: ProcessSpec,
    pub executable: PathBuf,
    /// The `--config` it gets.
    pub config: PathBuf,
    /// The `--cell` it gets, if vservo.toml names one.
    pub cell: Option<PathBuf>,
    /// The `--set` overrides it gets (keys of its own file, and `cell.` keys).
    pub set: Vec<Override>,
}

impl PlannedProcess {
    pub fn name(&self) -> &str {
        &self.spec.name
    }
}

/// The processes to start, in order, in one namespace.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub namespace: String,
    pub processes: Vec<PlannedProcess>,
}

impl Plan {
    /// Selects and resolves the processes of `config`; the first missing binary or
    /// configuration file is the error.
    pub fn new(config: &LauncherConfig, options: &UpOptions) -> Result<Self, LaunchError> {
        let namespace = options
            .namespace
            .clone()
            .unwrap_or_else(|| config.namespace.clone());
        let bin_dir = match &options.bin_dir {
            Some(dir) => Some(dir.clone()),
            None => std::env::current_exe()
                .ok()
                .and_then(|exe| exe.parent().map(Path::to_owned)),
        };
        for item in &options.set {
            let known = item.strip_prefix(CELL_PREFIX).is_some()
                || config
                    .processes
                    .iter()
                    .any(|p| item.strip_prefix(&p.name).is_some());
            if !known {
                return Err(LaunchError::UnknownOverride {
                    text: item.text.clone(),
                });
            }
        }
        let mut processes = Vec::new();
        for spec in config
            .processes
            .iter()
            .filter(|p| options.sim || !p.sim_only)
        {
            let executable = find_binary(spec, spec.binary_for(options.sim), bin_dir.as_deref())?;
            let child_config = spec.config_for(options.sim).to_owned();
            if !child_config.is_file() {
                return Err(LaunchError::ChildConfigMissing {
                    process: spec.name.clone(),
                    path: child_config,
                });
            }
            if let Readiness::Service(service) = &spec.ready {
                let full = format!("{namespace}/{service}");
                if !readiness::valid_service_name(&full) {
                    return Err(LaunchError::BadServiceName {
                        process: spec.name.clone(),
                        service: full,
                    });
                }
            }
            let realtime = spec
                .realtime_priority
                .filter(|_| options.realtime)
                .map(|priority| Override::new("realtime.priority", i64::from(priority)));
            let set = realtime
                .into_iter()
                .chain(options.set.iter().filter_map(|item| {
                    if item.strip_prefix(CELL_PREFIX).is_some() {
                        Some(item.clone())
                    } else {
                        item.strip_prefix(&spec.name)
                    }
                }))
                .collect::<Vec<_>>();
            processes.push(PlannedProcess {
                spec: spec.clone(),
                executable,
                config: child_config,
                cell: config.cell_for(options.sim).map(Path::to_owned),
                set,
            });
        }
        Ok(Self {
            namespace,
            processes,
        })
    }
}

fn is_executable(path: &Path) -> bool {
    path.metadata()
        .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// `binary` of `spec`: next to the running executable, then on PATH; an explicit path must
/// exist as such.
fn find_binary(
    spec: &ProcessSpec,
    binary: &BinarySpec,
    bin_dir: Option<&Path>,
) -> Result<PathBuf, LaunchError> {
    let not_found = |binary: String, searched: String| LaunchError::BinaryNotFound {
        process: spec.name.clone(),
        binary,
        searched,
    };
    match binary {
        BinarySpec::Path(path) => {
            if is_executable(path) {
                Ok(path.clone())
            } else {
                Err(not_found(
                    path.display().to_string(),
                    "the path given in the configuration".into(),
                ))
            }
        }
        BinarySpec::Name(name) => {
            let path_dirs: Vec<PathBuf> = std::env::var_os("PATH")
                .map(|paths| std::env::split_paths(&paths).collect())
                .unwrap_or_default();
            let candidates = bin_dir.map(Path::to_owned).into_iter().chain(path_dirs);
            let mut searched = Vec::new();
            for dir in candidates {
                let candidate = dir.join(name);
                if is_executable(&candidate) {
                    return Ok(candidate);
                }
                searched.push(dir.display().to_string());
            }
            let searched = match bin_dir {
                Some(dir) => format!("{} and on PATH", dir.display()),
                None => format!("PATH ({})", searched.join(":")),
            };
            Err(not_found(name.clone(), searched))
        }
    }
}
