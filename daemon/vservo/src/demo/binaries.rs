//! The stack's executables next to `vservo`. `cargo run -p vservo` builds only `vservo`
//! itself, so when the demo runs under cargo (cargo sets `CARGO` for what it runs) it builds
//! the other binaries through the same cargo and profile first — fresh every run, a no-op
//! when nothing changed. Outside cargo a missing binary is an error that names them all and
//! the exact command that builds them.

use std::path::{Path, PathBuf};
use std::process::Command;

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

/// The cargo profile whose output folder `dir` is (`target/release` → `release`); `None`
/// for a folder that is not cargo's (an install folder).
fn profile_of(dir: &Path) -> Option<String> {
    let name = dir.file_name()?.to_str()?;
    let in_target = dir
        .parent()
        .and_then(Path::file_name)
        .is_some_and(|parent| parent == "target");
    (matches!(name, "debug" | "release") || in_target).then(|| name.to_owned())
}

/// Next to `vservo` or on PATH, as the launcher looks for it.
fn found(name: &str, dir: Option<&Path>) -> bool {
    let path_dirs: Vec<PathBuf> = std::env::var_os("PATH")
        .map(|paths| std::env::split_paths(&paths).collect())
        .unwrap_or_default();
    dir.map(Path::to_owned)
        .into_iter()
        .chain(path_dirs)
        .any(|d| d.join(name).is_file())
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

/// The directory of the running executable.
pub fn own_dir() -> Option<PathBuf> {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_owned))
}

/// Makes sure every binary of the stack is next to `vservo` (see the module comment).
pub fn ensure(config: &LauncherConfig, allow_build: bool) -> Result<(), DemoError> {
    let binaries = stack_binaries(config);
    let dir = own_dir();
    let command = build_command(&binaries, dir.as_deref());
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../Cargo.toml");
    if allow_build
        && let Some(cargo) = std::env::var_os("CARGO")
        && workspace.is_file()
    {
        println!("building the stack: {}", command.join(" "));
        let status = Command::new(cargo)
            .args(&command[1..])
            .arg("--manifest-path")
            .arg(&workspace)
            .status()
            .map_err(|source| DemoError::Io {
                path: workspace.clone(),
                source,
            })?;
        if !status.success() {
            return Err(DemoError::Build {
                command: command.join(" "),
                status: status.to_string(),
            });
        }
    }
    let missing: Vec<String> = binaries
        .iter()
        .filter(|name| !found(name, dir.as_deref()))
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
