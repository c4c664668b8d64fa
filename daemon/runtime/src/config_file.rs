//! Reading a process's TOML configuration file. Every error names the file, and a value that
//! parses but is out of range names its key too (`[section].key`), so an operator can fix
//! the file without reading code.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Errors reading or checking a configuration file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    #[error("cannot read {path:?}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// toml's message names the key and shows the line.
    #[error("{path:?}: {source}")]
    Parse {
        path: PathBuf,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("{path:?}: key `{key}`: {problem}")]
    Invalid {
        path: PathBuf,
        key: String,
        problem: String,
    },
}

impl ConfigFileError {
    /// A value of `path` that parsed but is not acceptable.
    pub fn invalid(path: &Path, key: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.to_owned(),
            key: key.into(),
            problem: problem.into(),
        }
    }
}

/// What is wrong with an iceoryx2 service namespace (it prefixes every service name), if
/// anything: it must be non-empty and without whitespace.
pub fn namespace_problem(namespace: &str) -> Option<String> {
    (namespace.is_empty() || namespace.contains(char::is_whitespace))
        .then(|| "must be non-empty without spaces".to_owned())
}

/// Reads and parses `path` as `T`.
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigFileError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigFileError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_toml(&text, path)
}

/// Parses `text`, reporting errors against `path`.
pub fn parse_toml<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T, ConfigFileError> {
    toml::from_str(text).map_err(|source| ConfigFileError::Parse {
        path: path.to_owned(),
        source: Box::new(source),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Example {
        rate_hz: u32,
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let path = Path::new("/etc/vservo/example.toml");
        let error = parse_toml::<Example>("rate_hz = \"fast\"", path).unwrap_err();
        let text = error.to_string();
        assert!(
            text.contains("example.toml") && text.contains("rate_hz"),
            "{text}"
        );

        let error = parse_toml::<Example>("rate = 3", path).unwrap_err();
        assert!(error.to_string().contains("rate"), "{error}");

        let missing = read_toml::<Example>(Path::new("/nonexistent/vservo.toml")).unwrap_err();
        assert!(matches!(missing, ConfigFileError::Read { .. }));

        let invalid = ConfigFileError::invalid(path, "realtime.priority", "1..=99");
        assert_eq!(
            invalid.to_string(),
            "\"/etc/vservo/example.toml\": key `realtime.priority`: 1..=99"
        );
    }
}
