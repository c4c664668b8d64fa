//! The process configuration of `vservo-joints` (`config/joints.toml`): the service
//! namespace, the bus interface, which joints file to drive, and the real-time options.
//! The joints file (`config/joints/*.toml`: cycle, time-outs, stream supervision, per-joint
//! limits) describes the robot and is shared with the simulated drives; this file describes
//! one running instance.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use vservo_runtime::{ConfigFileError, RealtimeConfig};

use crate::config::JointsConfig;
use crate::process::ProcessError;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    /// The joints file, relative to this file.
    joints: PathBuf,
    #[serde(default)]
    service: RawService,
    bus: RawBus,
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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBus {
    interface: String,
}

/// The checked configuration of one joint-driver process.
#[derive(Clone, Debug, PartialEq)]
pub struct ProcessConfig {
    /// iceoryx2 service namespace (see docs/messages.md).
    pub namespace: String,
    pub node_name: String,
    /// `can0` / `vcan0` (SocketCAN) or `user:<name>` (the shared-memory bus).
    pub interface: String,
    /// The joints file, resolved against the process file's directory.
    pub joints_path: PathBuf,
    pub joints: JointsConfig,
    pub realtime: RealtimeConfig,
}

fn check_namespace(namespace: &str) -> Result<(), String> {
    vservo_runtime::config_file::namespace_problem(namespace).map_or(Ok(()), Err)
}

impl ProcessConfig {
    /// Reads and checks `path` and the joints file it names.
    pub fn load(path: &Path) -> Result<Self, ProcessError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses `text` as if read from `path` (which also anchors the joints file's path).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ProcessError> {
        let raw: RawFile = vservo_runtime::config_file::parse_toml(text, path)?;
        let invalid = |key: &str, problem: String| ConfigFileError::invalid(path, key, problem);
        check_namespace(&raw.service.namespace)
            .map_err(|problem| invalid("service.namespace", problem))?;
        if raw.service.node_name.is_empty() {
            return Err(invalid("service.node_name", "must not be empty".into()).into());
        }
        if raw.bus.interface.is_empty() {
            return Err(invalid(
                "bus.interface",
                "must name a SocketCAN interface (can0) or a user-space bus (user:<name>)".into(),
            )
            .into());
        }
        raw.realtime
            .check()
            .map_err(|(key, problem)| invalid(key, problem))?;
        let joints_path = path
            .parent()
            .unwrap_or_else(|| Path::new(""))
            .join(&raw.joints);
        let joints = JointsConfig::load(&joints_path).map_err(|source| ProcessError::Config {
            path: joints_path.clone(),
            source,
        })?;
        Ok(Self {
            namespace: raw.service.namespace,
            node_name: raw.service.node_name,
            interface: raw.bus.interface,
            joints_path,
            joints,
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

    #[test]
    fn the_shipped_file_loads_with_its_joints_file_relative_to_it() {
        let config = ProcessConfig::load(&config_dir().join("joints.toml")).unwrap();
        assert_eq!(config.interface, "can0");
        assert_eq!(config.namespace, "vservo");
        assert_eq!(config.joints.joints.len(), 6);
        assert!(config.joints_path.ends_with("joints/crs-a465.toml"));
    }

    fn error_of(text: &str) -> String {
        let path = config_dir().join("test-joints.toml");
        vservo_runtime::shell::error_chain(&ProcessConfig::parse(text, &path).unwrap_err())
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let base = "joints = \"joints/crs-a255.toml\"\n[bus]\ninterface = \"user:cell\"\n";
        let path = config_dir().join("test-joints.toml");
        let config = ProcessConfig::parse(base, &path).unwrap();
        assert_eq!(config.interface, "user:cell");
        assert_eq!(config.joints.joints.len(), 5);

        let error = error_of(&format!("{base}[service]\nnamespace = \"a b\"\n"));
        assert!(
            error.contains("test-joints.toml") && error.contains("service.namespace"),
            "{error}"
        );
        let error = error_of(&format!("{base}[realtime]\npriority = 120\n"));
        assert!(error.contains("realtime.priority"), "{error}");
        let error = error_of("joints = \"joints/crs-a255.toml\"\n[bus]\ninterface = \"\"\n");
        assert!(error.contains("bus.interface"), "{error}");
        let error = error_of(&format!("{base}[bus]\nbitrate = 1\n"));
        assert!(error.contains("test-joints.toml"), "{error}");
        let error = error_of("joints = \"joints/missing.toml\"\n[bus]\ninterface = \"can0\"\n");
        assert!(error.contains("joints/missing.toml"), "{error}");
    }

    #[test]
    fn the_namespace_override_is_checked() {
        let mut config = ProcessConfig::load(&config_dir().join("joints.toml")).unwrap();
        config.override_namespace("test-7").unwrap();
        assert_eq!(config.namespace, "test-7");
        assert!(matches!(
            config.override_namespace(""),
            Err(ProcessError::Namespace { .. })
        ));
    }
}
