//! `vservo sim` and `vservo demo` run the simulator's tools `vservo-sim` and `vservo-demo`
//! (found next to `vservo`, else on PATH) with the rest of the command line, in `vservo`'s
//! place: their output and exit status are the command's. A copy of `vservo` in a folder
//! that is not cargo's (so nothing is built) with stand-in tools beside it.

use std::os::unix::fs::PermissionsExt;
use std::path::PathBuf;
use std::process::Command;
use std::sync::{Mutex, MutexGuard, PoisonError};

/// One test at a time: an executable written by one test while the other forks a child is
/// open for writing in that child until it execs, and running it fails ("Text file busy").
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

struct Folder {
    dir: PathBuf,
    _one_at_a_time: MutexGuard<'static, ()>,
}

impl Folder {
    fn new(tag: &str) -> Self {
        let guard = ONE_AT_A_TIME.lock().unwrap_or_else(PoisonError::into_inner);
        let dir = std::env::temp_dir().join(format!("vservo-tools-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("temp dir");
        std::fs::copy(env!("CARGO_BIN_EXE_vservo"), dir.join("vservo")).expect("copy vservo");
        Self {
            dir,
            _one_at_a_time: guard,
        }
    }

    fn tool(&self, name: &str, exit: i32) {
        let path = self.dir.join(name);
        std::fs::write(
            &path,
            format!("#!/bin/sh\necho \"{name} got: $*\"\nexit {exit}\n"),
        )
        .expect("write the stand-in");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
            .expect("make it executable");
    }

    fn vservo(&self, args: &[&str]) -> (Option<i32>, String, String) {
        let output = Command::new(self.dir.join("vservo"))
            .args(args)
            .env("PATH", "/nonexistent")
            .env_remove("CARGO")
            .output()
            .expect("vservo runs");
        (
            output.status.code(),
            String::from_utf8_lossy(&output.stdout).into_owned(),
            String::from_utf8_lossy(&output.stderr).into_owned(),
        )
    }
}

impl Drop for Folder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[test]
fn sim_and_demo_run_the_tool_next_to_vservo_with_every_argument() {
    let folder = Folder::new("run");
    folder.tool("vservo-sim", 0);
    folder.tool("vservo-demo", 3);
    let (status, stdout, stderr) =
        folder.vservo(&["sim", "--scenario", "s.toml", "--law", "ibvs", "--help"]);
    assert_eq!(status, Some(0), "{stderr}");
    assert_eq!(
        stdout,
        "vservo-sim got: --scenario s.toml --law ibvs --help\n"
    );
    let (status, stdout, stderr) = folder.vservo(&["demo", "--quick"]);
    assert_eq!(status, Some(3), "the tool's exit status: {stderr}");
    assert_eq!(stdout, "vservo-demo got: --quick\n");
}

#[test]
fn a_missing_tool_is_one_line_naming_it_and_the_build_command() {
    let folder = Folder::new("missing");
    let (status, stdout, stderr) = folder.vservo(&["sim", "--scenario", "s.toml"]);
    assert_eq!(status, Some(1));
    assert!(stdout.is_empty(), "{stdout}");
    assert!(
        stderr.lines().count() == 1
            && stderr.starts_with("vservo sim: ")
            && stderr.contains("`vservo-sim`")
            && stderr.contains("cargo build --release --bin vservo-sim"),
        "{stderr}"
    );
}
