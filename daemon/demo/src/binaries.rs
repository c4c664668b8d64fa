//! The stack's executables next to `vservo-demo` (and `vservo`). Under cargo (`cargo run -p
//! vservo -- demo`, `cargo run -p vservo-demo`) the demo builds the stack's binaries through
//! the same cargo and profile first (`vservo_launcher::sibling`) — fresh every run, a no-op
//! when nothing changed. Outside cargo a missing binary is an error that names them all and
//! the exact command that builds them.

use vservo_launcher::sibling::{self, BuildError};
use vservo_launcher::{BinarySpec, LauncherConfig};

use super::DemoError;

/// The bare binary names of the processes `vservo.toml` starts with `--sim`.
pub fn stack_binaries(config: &LauncherConfig) -> Vec<String> {
    config
        .processes
        .iter()
        .filter_map(|p| match p.binary_for(true) {
            BinarySpec::Name(name) => Some(name.clone()),
            BinarySpec::Path(_) => None,
        })
        .collect()
}

/// Makes sure every binary of the stack is next to the demo (see the module comment).
pub fn ensure(config: &LauncherConfig, allow_build: bool) -> Result<(), DemoError> {
    let binaries = stack_binaries(config);
    let dir = sibling::own_dir();
    let command = sibling::build_command(&binaries, dir.as_deref());
    if allow_build {
        sibling::cargo_build(&binaries, dir.as_deref(), |command| {
            println!("building the stack: {command}");
        })
        .map_err(|error| match error {
            BuildError::Failed { command, status } => DemoError::Build { command, status },
            BuildError::Spawn { command, source } => DemoError::Io {
                path: command.into(),
                source,
            },
        })?;
    }
    let missing: Vec<String> = binaries
        .iter()
        .filter(|name| sibling::find(name, dir.as_deref()).is_none())
        .cloned()
        .collect();
    if missing.is_empty() {
        Ok(())
    } else {
        Err(DemoError::MissingBinaries {
            dir: dir.unwrap_or_default(),
            missing: missing.join(", "),
            command: command.join(" "),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn the_shipped_stack_has_five_binaries_in_start_order() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml");
        let config = LauncherConfig::load(&path).expect("vservo.toml");
        assert_eq!(
            stack_binaries(&config),
            [
                "vservo-sim-cell",
                "vservo-joints",
                "vservo-sim-camera",
                "vservo-tracker",
                "vservo-controller"
            ]
        );
    }
}
