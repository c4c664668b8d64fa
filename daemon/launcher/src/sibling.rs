//! Executables that live next to the running one: the processes a vservo.toml names by a bare
//! `binary` (docs/configuration.md) and the tools `vservo` hands a subcommand to
//! (`vservo sim`, `vservo demo`). `cargo run -p vservo` builds only `vservo` itself, so a
//! program run by cargo (cargo sets `CARGO` for what it runs) from this workspace's target
//! folder can build the others through the same cargo and profile first ([`cargo_build`]) —
//! a no-op when nothing changed.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Why [`cargo_build`] failed.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("cannot run `{command}`")]
    Spawn {
        command: String,
        #[source]
        source: std::io::Error,
    },
    #[error("`{command}` failed ({status})")]
    Failed { command: String, status: String },
}

/// The directory of the running executable.
pub fn own_dir() -> Option<PathBuf> {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_owned))
}

/// The cargo profile whose output folder `dir` is (`target/release` → `release`); `None`
/// for a folder that is not cargo's (an install folder).
pub fn profile_of(dir: &Path) -> Option<String> {
    let name = dir.file_name()?.to_str()?;
    let in_target = dir
        .parent()
        .and_then(Path::file_name)
        .is_some_and(|parent| parent == "target");
    (matches!(name, "debug" | "release") || in_target).then(|| name.to_owned())
}

/// `name` in `dir` (the running executable's folder), else on PATH, as the launcher looks
/// for a bare binary name.
pub fn find(name: &str, dir: Option<&Path>) -> Option<PathBuf> {
    let path_dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|paths| std::env::split_paths(&paths).collect())
        .unwrap_or_default();
    dir.map(Path::to_owned)
        .into_iter()
        .chain(path_dirs)
        .map(|d| d.join(name))
        .find(|candidate| candidate.is_file())
}

/// The cargo command that builds `binaries` into `bin_dir`.
pub fn build_command(binaries: &[String], bin_dir: Option<&Path>) -> Vec<String> {
    let mut args = vec!["cargo".to_owned(), "build".to_owned()];
    match bin_dir.and_then(profile_of).as_deref() {
        Some("debug") => {}
        Some("release") | None => args.push("--release".into()),
        Some(other) => {
            args.push("--profile".into());
            args.push(other.into());
        }
    }
    for binary in binaries {
        args.push("--bin".into());
        args.push(binary.clone());
    }
    args
}

/// Builds `binaries` into `bin_dir` through the cargo that runs this program, if one does
/// and this workspace is there: `Ok(true)` once built, `Ok(false)` when not run by cargo
/// (nothing to do: the binaries must be installed). `announce` gets the command first.
pub fn cargo_build(
    binaries: &[String],
    bin_dir: Option<&Path>,
    announce: impl FnOnce(&str),
) -> Result<bool, BuildError> {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../Cargo.toml");
    let Some(cargo) = std::env::var_os("CARGO") else {
        return Ok(false);
    };
    if !workspace.is_file() {
        return Ok(false);
    }
    let command = build_command(binaries, bin_dir);
    let shown = command.join(" ");
    announce(&shown);
    let status = Command::new(cargo)
        .args(&command[1..])
        .arg("--manifest-path")
        .arg(&workspace)
        .status()
        .map_err(|source| BuildError::Spawn {
            command: shown.clone(),
            source,
        })?;
    if status.success() {
        Ok(true)
    } else {
        Err(BuildError::Failed {
            command: shown,
            status: status.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_build_command_matches_the_profile_folder() {
        let bins = vec!["vservo-joints".to_owned(), "vservo-camera".to_owned()];
        assert_eq!(
            build_command(&bins, Some(Path::new("/w/target/release"))).join(" "),
            "cargo build --release --bin vservo-joints --bin vservo-camera"
        );
        assert_eq!(
            build_command(&bins, Some(Path::new("/w/target/debug"))).join(" "),
            "cargo build --bin vservo-joints --bin vservo-camera"
        );
        assert_eq!(
            build_command(&bins[..1], Some(Path::new("/w/target/bench"))).join(" "),
            "cargo build --profile bench --bin vservo-joints"
        );
        assert_eq!(
            build_command(&bins[..1], Some(Path::new("/usr/local/bin"))).join(" "),
            "cargo build --release --bin vservo-joints"
        );
    }

    #[test]
    fn only_cargo_folders_have_a_profile() {
        assert_eq!(
            profile_of(Path::new("/w/target/release")).as_deref(),
            Some("release")
        );
        assert_eq!(profile_of(Path::new("/usr/bin")), None);
    }
}
