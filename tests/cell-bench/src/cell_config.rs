//! The configuration the bench runs the cell with: a temporary copy of the directory of
//! vservo.toml in which every user-space CAN bus (`interface = "user:…"`) gets a name of the
//! bench's own (two cells on one bus file would drive each other's arms) and, for the
//! real-time configuration, each process's `[realtime] priority` is set.

use std::path::{Path, PathBuf};

use vservo_launcher::LauncherConfig;
use vservo_runtime::ConfigFileError;

#[derive(Debug, thiserror::Error)]
pub enum CellConfigError {
    #[error("cannot copy {from:?} to {to:?}")]
    Copy {
        from: PathBuf,
        to: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Config(#[from] ConfigFileError),
    #[error("{path:?} is not valid TOML")]
    Parse {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    #[error("cannot write {path:?}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// What to change in the copy.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Overrides {
    /// The user-space bus every `user:` interface is renamed to (without `user:`).
    pub bus: String,
    /// `[realtime] priority` per process name of vservo.toml; processes not listed keep theirs.
    pub priorities: Vec<(String, u32)>,
}

/// Copies the directory of `vservo_toml` into `destination` (created), applies `overrides`
/// to the `--sim` configuration file of each process, and returns the copied vservo.toml.
pub fn prepare(
    vservo_toml: &Path,
    destination: &Path,
    overrides: &Overrides,
) -> Result<PathBuf, CellConfigError> {
    let source_dir = vservo_toml.parent().unwrap_or(Path::new("."));
    copy_dir(source_dir, destination)?;
    let copied = destination.join(vservo_toml.file_name().unwrap_or("vservo.toml".as_ref()));
    let launcher = LauncherConfig::load(&copied)?;
    for process in &launcher.processes {
        let priority = overrides
            .priorities
            .iter()
            .find(|(name, _)| *name == process.name)
            .map(|(_, priority)| *priority);
        rewrite(process.config_for(true), &overrides.bus, priority)?;
    }
    Ok(copied)
}

/// Applies the bus name and priority to one process configuration file.
fn rewrite(path: &Path, bus: &str, priority: Option<u32>) -> Result<(), CellConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| CellConfigError::Copy {
        from: path.to_owned(),
        to: path.to_owned(),
        source,
    })?;
    let mut table: toml::Table = text.parse().map_err(|source| CellConfigError::Parse {
        path: path.to_owned(),
        source,
    })?;
    let mut changed = false;
    for (_, value) in table.iter_mut() {
        if let toml::Value::Table(section) = value
            && let Some(toml::Value::String(interface)) = section.get_mut("interface")
            && interface.starts_with("user:")
        {
            *interface = format!("user:{bus}");
            changed = true;
        }
    }
    if let Some(priority) = priority
        && let Some(toml::Value::Table(realtime)) = table.get_mut("realtime")
    {
        realtime.insert("priority".into(), toml::Value::Integer(i64::from(priority)));
        changed = true;
    }
    if changed {
        std::fs::write(path, table.to_string()).map_err(|source| CellConfigError::Write {
            path: path.to_owned(),
            source,
        })?;
    }
    Ok(())
}

fn copy_dir(from: &Path, to: &Path) -> Result<(), CellConfigError> {
    let error = |source| CellConfigError::Copy {
        from: from.to_owned(),
        to: to.to_owned(),
        source,
    };
    std::fs::create_dir_all(to).map_err(error)?;
    for entry in std::fs::read_dir(from).map_err(error)? {
        let entry = entry.map_err(error)?;
        let target = to.join(entry.file_name());
        if entry.file_type().map_err(error)?.is_dir() {
            copy_dir(&entry.path(), &target)?;
        } else {
            std::fs::copy(entry.path(), &target).map_err(|source| CellConfigError::Copy {
                from: entry.path(),
                to: target.clone(),
                source,
            })?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_test_support::ScratchDir;

    fn workspace_config() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml")
    }

    fn read(path: &Path) -> toml::Table {
        std::fs::read_to_string(path).unwrap().parse().unwrap()
    }

    #[test]
    fn the_copy_has_a_private_bus_and_the_requested_priorities_only() {
        let destination = ScratchDir::new("cell-bench", "config");
        let overrides = Overrides {
            bus: "bench-test".into(),
            priorities: vec![("joints".into(), 80), ("camera".into(), 70)],
        };
        let copied = prepare(&workspace_config(), &destination, &overrides).unwrap();
        let launcher = LauncherConfig::load(&copied).unwrap();
        let config_of = |name: &str| {
            read(
                launcher
                    .processes
                    .iter()
                    .find(|p| p.name == name)
                    .unwrap()
                    .config_for(true),
            )
        };
        let joints = config_of("joints");
        assert_eq!(joints["bus"]["interface"].as_str(), Some("user:bench-test"));
        assert_eq!(joints["realtime"]["priority"].as_integer(), Some(80));
        let cell = config_of("sim-cell");
        assert_eq!(cell["cell"]["interface"].as_str(), Some("user:bench-test"));
        assert_eq!(cell["realtime"]["priority"].as_integer(), Some(0));
        assert_eq!(
            config_of("camera")["realtime"]["priority"].as_integer(),
            Some(70)
        );
        assert_eq!(
            config_of("tracker")["realtime"]["priority"].as_integer(),
            Some(0)
        );
        // The original is untouched.
        let original = read(&workspace_config().with_file_name("joints-sim.toml"));
        assert_eq!(
            original["bus"]["interface"].as_str(),
            Some("user:vservo-cell")
        );
    }
}
