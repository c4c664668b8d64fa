//! The process configuration of `vservo-joints` (`config/joints.toml`): the service
//! namespace and the real-time options, and the cell description it names — the bus
//! interface and the joint interface (`[drives]` with the robot's limits), shared with the
//! simulated drives. This file describes one running instance; the cell, the hardware.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use vservo_runtime::RealtimeConfig;
use vservo_runtime::config_file::{Overrides, ProcessFile};

use crate::config::JointsConfig;
use crate::process::ProcessError;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    service: RawService,
    #[serde(default)]
    realtime: RealtimeConfig,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawService {
    namespace: String,
    node_name: String,
}

impl Default for RawService {
    fn default() -> Self {
        Self {
            namespace: vservo_messages::DEFAULT_NAMESPACE.to_owned(),
            node_name: "joints".to_owned(),
        }
    }
}

/// The checked configuration of one joint-driver process.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcessConfig {
    /// iceoryx2 service namespace (see docs/messages.md).
    pub namespace: String,
    pub node_name: String,
    /// `can0` / `vcan0` (SocketCAN) or `user:<name>` (the shared-memory bus): the cell's.
    pub interface: String,
    /// The cell description the joints come from.
    pub cell_path: PathBuf,
    pub joints: JointsConfig,
    pub realtime: RealtimeConfig,
}

fn check_namespace(namespace: &str) -> Result<(), String> {
    vservo_runtime::config_file::namespace_problem(namespace).map_or(Ok(()), Err)
}

impl ProcessConfig {
    /// Reads and checks `path` and the cell it names, with `overrides`.
    pub fn load(path: &Path, overrides: &Overrides) -> Result<Self, ProcessError> {
        Self::from_file(ProcessFile::read(path, overrides)?)
    }

    /// Parses `text` as if read from `path` (which also anchors the cell's path).
    pub fn parse(text: &str, path: &Path, overrides: &Overrides) -> Result<Self, ProcessError> {
        Self::from_file(ProcessFile::parse(text, path, overrides)?)
    }

    fn from_file(file: ProcessFile<RawFile>) -> Result<Self, ProcessError> {
        let ProcessFile {
            document,
            file: raw,
            cell,
        } = file;
        let invalid = |key: &str, problem: String| document.invalid(key, problem);
        document.check_service(&raw.service.namespace, &raw.service.node_name)?;
        raw.realtime
            .check()
            .map_err(|(key, problem)| invalid(key, problem))?;
        Ok(Self {
            namespace: raw.service.namespace,
            node_name: raw.service.node_name,
            interface: cell.interface.clone(),
            cell_path: cell.path().to_owned(),
            joints: cell.joints,
            realtime: raw.realtime,
        })
    }

    /// Replaces the file's namespace (the `--namespace` option), checked like the key.
    pub fn override_namespace(&mut self, namespace: &str) -> Result<(), ProcessError> {
        check_namespace(namespace).map_err(|problem| ProcessError::Namespace {
            namespace: namespace.to_owned(),
            problem,
        })?;
        self.namespace = namespace.to_owned();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
    }

    fn a255() -> Overrides {
        Overrides {
            cell: Some(config_dir().join("cells/crs-a255.toml")),
            set: Vec::new(),
        }
    }

    #[test]
    fn the_shipped_file_loads_its_cell_relative_to_it() {
        let config =
            ProcessConfig::load(&config_dir().join("joints.toml"), &Overrides::default()).unwrap();
        assert_eq!(config.interface, "can0");
        assert_eq!(config.namespace, "vservo");
        assert_eq!(config.joints.joints.len(), 6);
        assert!(config.cell_path.ends_with("cells/crs-a465.toml"));
    }

    fn error_of(text: &str, overrides: &Overrides) -> String {
        let path = config_dir().join("test-joints.toml");
        vservo_runtime::shell::error_chain(
            &ProcessConfig::parse(text, &path, overrides).unwrap_err(),
        )
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let base = "[service]\nnode_name = \"joints\"\n";
        let path = config_dir().join("test-joints.toml");
        let mut overrides = a255();
        overrides
            .set
            .push("cell.bus.interface=user:cell".parse().unwrap());
        let config = ProcessConfig::parse(base, &path, &overrides).unwrap();
        assert_eq!(config.interface, "user:cell");
        assert_eq!(config.joints.joints.len(), 5);

        let error = error_of(&format!("{base}namespace = \"a b\"\n"), &a255());
        assert!(
            error.contains("test-joints.toml") && error.contains("service.namespace"),
            "{error}"
        );
        let error = error_of(&format!("{base}[realtime]\npriority = 120\n"), &a255());
        assert!(error.contains("realtime.priority"), "{error}");
        let mut empty = a255();
        empty.set.push("cell.bus.interface=\"\"".parse().unwrap());
        let error = error_of(base, &empty);
        assert!(error.contains("bus.interface"), "{error}");
        let error = error_of(&format!("{base}[bus]\nbitrate = 1\n"), &a255());
        assert!(
            error.contains("test-joints.toml") && error.contains("line 3"),
            "{error}"
        );
        let error = error_of("cell = \"cells/missing.toml\"\n", &Overrides::default());
        assert!(error.contains("cells/missing.toml"), "{error}");
    }

    #[test]
    fn the_namespace_override_is_checked() {
        let mut config =
            ProcessConfig::load(&config_dir().join("joints.toml"), &Overrides::default()).unwrap();
        config.override_namespace("test-7").unwrap();
        assert_eq!(config.namespace, "test-7");
        assert!(matches!(
            config.override_namespace(""),
            Err(ProcessError::Namespace { .. })
        ));
    }
}
