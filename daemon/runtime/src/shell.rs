//! What every process binary does around its library loop: log through tracing (journald or
//! stderr), check a `--namespace` override, and end with its counters or one error line.

use std::fmt::Display;
use std::io::IsTerminal;
use std::process::ExitCode;

use tracing_subscriber::EnvFilter;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

/// Logs at `info` unless `RUST_LOG` says otherwise: to journald (structured fields kept)
/// when systemd connected stderr to the journal (`JOURNAL_STREAM`), else to stderr, with
/// colours only on a terminal.
pub fn init_logging() {
    let filter = || EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    if std::env::var_os("JOURNAL_STREAM").is_some()
        && let Ok(journald) = tracing_journald::layer()
    {
        tracing_subscriber::registry()
            .with(filter())
            .with(journald)
            .init();
        return;
    }
    tracing_subscriber::fmt()
        .with_env_filter(filter())
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

/// The error and its causes on one line.
pub fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}

/// The options of every process's command line that change its configuration without a
/// copy of the files: `--cell` and `--set` (flattened into each binary's arguments).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ConfigOptions {
    /// The cell description, instead of the one the configuration file names.
    #[arg(long, value_name = "FILE")]
    pub cell: Option<std::path::PathBuf>,
    /// KEY=VALUE on top of the configuration file (KEY dotted, `name[i]` for an array
    /// element; `cell.KEY` sets a key of the cell description); repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<vservo_config::Override>,
}

impl ConfigOptions {
    pub fn overrides(&self) -> vservo_config::Overrides {
        vservo_config::Overrides {
            cell: self.cell.clone(),
            set: self.set.clone(),
        }
    }
}

/// A `--namespace` override: non-empty and without whitespace (it prefixes iceoryx2 service
/// names).
pub fn namespace_override(namespace: &str) -> Result<String, String> {
    match crate::config_file::namespace_problem(namespace) {
        Some(problem) => Err(format!("--namespace {namespace:?}: {problem}")),
        None => Ok(namespace.to_owned()),
    }
}

/// How every process ends, prefixed with its name: its counters on stdout and success, or
/// its error on one stderr line and failure.
pub fn exit_report<S: Display>(name: &str, result: Result<S, String>) -> ExitCode {
    match result {
        Ok(stats) => {
            println!("{name}: {stats}");
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("{name}: {error}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_namespace_override_is_non_empty_without_spaces() {
        assert_eq!(namespace_override("cell-2").as_deref(), Ok("cell-2"));
        for bad in ["", "a b", "tab\there"] {
            let error = namespace_override(bad).unwrap_err();
            assert!(error.starts_with("--namespace"), "{error}");
        }
    }
}
