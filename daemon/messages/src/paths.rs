//! Where the processes meet: the iceoryx2 root directory (node and service files, event
//! sockets) and the prefix of its shared-memory segments in `/dev/shm`, the same for every
//! process and for `vservoctl`, so that nothing depends on iceoryx2's default root under
//! `/tmp` (which `PrivateTmp=` hides per unit).
//!
//! Looked up once per process, first match wins:
//! 1. `VSERVO_IPC_ROOT` (and optionally `VSERVO_IPC_PREFIX`) in the environment — ignored in
//!    a set-user-ID process (`vservoctl` as installed on the cell PC), whose environment
//!    belongs to the caller;
//! 2. [`SYSTEM_FILE`] (`/etc/vservo/ipc.toml`, installed by the package) with `root` and
//!    `prefix`;
//! 3. otherwise iceoryx2's own configuration (default root `/tmp/iceoryx2/`), as on a
//!    development machine and in the tests.
//!
//! iceoryx2 0.10 (without its `dev_permissions` feature, as here) creates every shared-memory
//! segment and event socket owner-only (0600), and its directories without write access for
//! others, so only processes of the same user can connect: on the cell PC that is the
//! `vservo` user, and `vservoctl` runs set-user-ID `vservo` for the members of group
//! `vservo` (docs/cell-pc.md, "Who may operate").

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use iceoryx2::prelude::{
    Config, FileName, LogLevel, Path as IoxPath, SemanticString, set_log_level_from_env_or,
};
use serde::Deserialize;

/// The system-wide IPC settings of an installed vservo.
pub const SYSTEM_FILE: &str = "/etc/vservo/ipc.toml";
/// Environment override of the root directory (ignored when set-user-ID).
pub const ROOT_ENV: &str = "VSERVO_IPC_ROOT";
/// Environment override of the shared-memory prefix (ignored when set-user-ID).
pub const PREFIX_ENV: &str = "VSERVO_IPC_PREFIX";

/// The settings of [`SYSTEM_FILE`] (or of the environment).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IpcSettings {
    /// Absolute directory, ending in `/`, for iceoryx2's node and service files.
    pub root: String,
    /// Prefix of every shared-memory segment and file (iceoryx2's default: `iox2_`).
    #[serde(default)]
    pub prefix: Option<String>,
}

/// A bad IPC setting, naming where it came from and the key.
#[derive(Debug, thiserror::Error)]
pub enum IpcConfigError {
    #[error("cannot read {path:?}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("{origin}: key `{key}`: {problem}")]
    Invalid {
        origin: String,
        key: &'static str,
        problem: String,
    },
}

impl IpcSettings {
    /// Parses the text of an IPC settings file at `path` (for the errors).
    pub fn parse(text: &str, path: &Path) -> Result<Self, IpcConfigError> {
        toml::from_str(text).map_err(|error| IpcConfigError::Parse {
            origin: format!("{path:?}"),
            message: error.to_string(),
        })
    }

    /// The iceoryx2 configuration: `base` with this root and prefix, checked. `origin` names
    /// the file or variable in errors.
    pub fn apply(&self, mut base: Config, origin: &str) -> Result<Config, IpcConfigError> {
        let invalid = |key, problem: &str| IpcConfigError::Invalid {
            origin: origin.to_owned(),
            key,
            problem: problem.to_owned(),
        };
        if !self.root.starts_with('/') || !self.root.ends_with('/') {
            return Err(invalid(
                "root",
                "must be an absolute directory ending in `/`",
            ));
        }
        let root = IoxPath::new(self.root.as_bytes())
            .map_err(|error| invalid("root", &format!("not a usable path ({error:?})")))?;
        base.global.set_root_path(&root);
        if let Some(prefix) = &self.prefix {
            base.global.prefix = FileName::new(prefix.as_bytes()).map_err(|error| {
                invalid("prefix", &format!("not a usable file name ({error:?})"))
            })?;
        }
        Ok(base)
    }
}

/// Whether the *real* user of this process may use the configured root (`access(2)` checks
/// the real user and groups, so a set-user-ID `vservoctl` answers for its caller): `Err`
/// names the directory when it exists and the caller may not enter it. With iceoryx2's
/// default root there is nothing to check.
pub fn check_caller_access() -> Result<(), &'static Path> {
    static ROOT: OnceLock<Option<PathBuf>> = OnceLock::new();
    let root = ROOT.get_or_init(|| {
        let config = ipc_config().ok()?;
        let root = PathBuf::from(config.global.root_path().to_string());
        let default = Config::default().global.root_path().to_string();
        (root != Path::new(&default)).then_some(root)
    });
    let Some(root) = root else {
        return Ok(());
    };
    let Ok(c_root) = std::ffi::CString::new(root.as_os_str().as_encoded_bytes()) else {
        return Ok(());
    };
    // SAFETY: a NUL-terminated path.
    let rc = unsafe { libc::access(c_root.as_ptr(), libc::R_OK | libc::X_OK) };
    if rc == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::ENOENT) {
        Ok(())
    } else {
        Err(root.as_path())
    }
}

/// Whether this process runs set-user-ID or set-group-ID (the kernel's AT_SECURE): then the
/// environment comes from a less privileged caller and is not trusted.
pub fn running_privileged() -> bool {
    // SAFETY: getauxval reads the process's auxiliary vector.
    unsafe { libc::getauxval(libc::AT_SECURE) != 0 }
}

/// Resolves the settings as described in the module documentation: `None` means iceoryx2's
/// own configuration. Returns the settings and where they came from.
pub fn resolve_settings(
    environment: impl Fn(&str) -> Option<String>,
    system_file: &Path,
) -> Result<Option<(IpcSettings, String)>, IpcConfigError> {
    if let Some(root) = environment(ROOT_ENV) {
        let settings = IpcSettings {
            root,
            prefix: environment(PREFIX_ENV),
        };
        return Ok(Some((settings, format!("${ROOT_ENV}"))));
    }
    match std::fs::read_to_string(system_file) {
        Ok(text) => Ok(Some((
            IpcSettings::parse(&text, system_file)?,
            format!("{system_file:?}"),
        ))),
        Err(error) if error.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(IpcConfigError::Read {
            path: system_file.to_owned(),
            source,
        }),
    }
}

/// The iceoryx2 configuration every node of this process uses (resolved once).
pub fn ipc_config() -> Result<&'static Config, &'static IpcConfigError> {
    static CONFIG: OnceLock<Result<Config, IpcConfigError>> = OnceLock::new();
    CONFIG
        .get_or_init(|| {
            // Before iceoryx2 looks for its config files (and warns when there is none).
            set_log_level_from_env_or(LogLevel::Error);
            let privileged = running_privileged();
            let environment = |name: &str| {
                if privileged {
                    None
                } else {
                    std::env::var(name).ok().filter(|value| !value.is_empty())
                }
            };
            match resolve_settings(environment, Path::new(SYSTEM_FILE))? {
                // Not iceoryx2's global config: that one also reads `config/iceoryx2.toml`
                // below the working directory, which a set-user-ID process must not.
                Some((settings, origin)) => settings.apply(Config::default(), &origin),
                None if privileged => Ok(Config::default()),
                None => Ok(Config::global_config().clone()),
            }
        })
        .as_ref()
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_test_support::ScratchDir;

    #[test]
    fn the_environment_wins_then_the_file_then_iceoryx2() {
        let directory = ScratchDir::new("messages", "ipc-settings");
        let file = directory.join("ipc.toml");
        std::fs::write(
            &file,
            "root = \"/run/vservo/iceoryx2/\"\nprefix = \"vservo_\"\n",
        )
        .unwrap();

        let none = |_: &str| None;
        let (settings, origin) = resolve_settings(none, &file).unwrap().unwrap();
        assert_eq!(settings.root, "/run/vservo/iceoryx2/");
        assert_eq!(settings.prefix.as_deref(), Some("vservo_"));
        assert!(origin.contains("ipc.toml"), "{origin}");
        let config = settings.apply(Config::default(), &origin).unwrap();
        assert_eq!(
            config.global.root_path().to_string(),
            "/run/vservo/iceoryx2/"
        );
        assert_eq!(config.global.prefix.to_string(), "vservo_");

        let environment = |name: &str| (name == ROOT_ENV).then(|| "/tmp/elsewhere/".to_owned());
        let (settings, origin) = resolve_settings(environment, &file).unwrap().unwrap();
        assert_eq!(settings.root, "/tmp/elsewhere/");
        assert_eq!(settings.prefix, None);
        assert_eq!(origin, "$VSERVO_IPC_ROOT");

        assert!(
            resolve_settings(none, &directory.join("missing.toml"))
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn bad_settings_name_the_origin_and_the_key() {
        let path = Path::new("/etc/vservo/ipc.toml");
        let relative = IpcSettings {
            root: "run/vservo/".into(),
            prefix: None,
        };
        let error = relative
            .apply(Config::default(), "\"/etc/vservo/ipc.toml\"")
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("ipc.toml") && error.contains("`root`"),
            "{error}"
        );
        let bad_prefix = IpcSettings {
            root: "/run/vservo/".into(),
            prefix: Some("a/b".into()),
        };
        let error = bad_prefix
            .apply(Config::default(), "x")
            .unwrap_err()
            .to_string();
        assert!(error.contains("`prefix`"), "{error}");
        let error = IpcSettings::parse("rooot = \"/x/\"", path)
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("ipc.toml") && error.contains("rooot"),
            "{error}"
        );
    }
}
