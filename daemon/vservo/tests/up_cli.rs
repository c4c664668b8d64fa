//! `vservo up` as an operator runs it, with shell-script stand-ins for the processes: exit
//! codes, the `[name]` prefix, stop order on SIGTERM, no child left after SIGKILL of the
//! launcher, a `never` process's death, a missing binary.

use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use vservo_test_support::{KillOnDrop, ScratchDir, signal, unique_name, wait_for_exit};

/// Records start and stop in events.log next to its `--config` file (named `<name>.conf`);
/// `crash` in that file: exit 7 after 0.3 s; `slow-stop`: takes 1 s to stop.
const STANDIN: &str = r#"#!/bin/sh
name=$(basename "$2" .conf)
events="$(dirname "$2")/events.log"
if grep -q slow-stop "$2"; then
  trap 'sleep 1; echo "stop $name $$" >> "$events"; exit 0' TERM
else
  trap 'echo "stop $name $$" >> "$events"; exit 0' TERM
fi
echo "start $name $$" >> "$events"
echo "$name up in $4"
echo "$name on stderr" >&2
if grep -q crash "$2"; then sleep 0.3; exit 7; fi
while :; do sleep 0.05; done
"#;

/// Only reached when the launcher does not exit; never an assertion on timing.
const PATIENCE: Duration = Duration::from_secs(60);

struct Bench {
    dir: ScratchDir,
    namespace: String,
}

impl Bench {
    /// A folder with the stand-in script, one `.conf` per process and vservo.toml.
    fn new(tag: &str, processes: &[(&str, &str, &str)]) -> Self {
        let namespace = unique_name("up", tag);
        let dir = ScratchDir::new("up", tag);
        let script = dir.join("standin.sh");
        std::fs::write(&script, STANDIN).expect("script");
        std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        let mut toml = format!("namespace = \"{namespace}\"\n");
        for (name, restart, mode) in processes {
            std::fs::write(dir.join(format!("{name}.conf")), mode).expect("conf");
            toml.push_str(&format!(
                "\n[[process]]\nname = \"{name}\"\nbinary = \"./standin.sh\"\n\
                 config = \"{name}.conf\"\nrestart = \"{restart}\"\nready_after_s = 0.1\n"
            ));
        }
        std::fs::write(dir.join("vservo.toml"), toml).expect("vservo.toml");
        Self { dir, namespace }
    }

    /// `vservo up` on the bench (killed if the test ends before it does).
    fn up(&self) -> KillOnDrop {
        KillOnDrop(
            Command::new(env!("CARGO_BIN_EXE_vservo"))
                .arg("up")
                .arg("--config")
                .arg(self.dir.join("vservo.toml"))
                .arg("--namespace")
                .arg(&self.namespace)
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .expect("vservo up starts"),
        )
    }

    fn events(&self) -> Vec<String> {
        std::fs::read_to_string(self.dir.join("events.log"))
            .unwrap_or_default()
            .lines()
            .map(str::to_owned)
            .collect()
    }

    fn pids(&self) -> Vec<u32> {
        self.events()
            .iter()
            .filter(|e| e.starts_with("start "))
            .filter_map(|e| e.rsplit(' ').next()?.parse().ok())
            .collect()
    }

    fn wait_for_starts(&self, count: usize) {
        assert!(
            eventually(Duration::from_secs(10), || self.pids().len() >= count),
            "{:?}",
            self.events()
        );
    }
}

fn eventually(timeout: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if condition() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    condition()
}

/// A live process (zombies count as dead).
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rsplit_once(')')
            .and_then(|(_, rest)| rest.trim_start().chars().next())
            .is_some_and(|state| state != 'Z' && state != 'X')
    })
}

/// Waits for `child` and returns (exit code, stdout, stderr).
fn finish(mut child: KillOnDrop) -> (Option<i32>, String, String) {
    let exited = wait_for_exit(&mut child, PATIENCE);
    (exited.status.code(), exited.stdout, exited.stderr)
}

#[test]
fn sigterm_stops_every_process_in_reverse_order_and_exits_0() {
    stops_every_process_in_reverse_order_on(libc::SIGTERM, "sigterm");
}

#[test]
fn sigint_stops_every_process_in_reverse_order_and_exits_0() {
    stops_every_process_in_reverse_order_on(libc::SIGINT, "sigint");
}

fn stops_every_process_in_reverse_order_on(stop_signal: i32, tag: &str) {
    let bench = Bench::new(
        tag,
        &[
            ("plant", "never", ""),
            ("joints", "never", ""),
            ("camera", "on-failure", ""),
        ],
    );
    let up = bench.up();
    bench.wait_for_starts(3);
    std::thread::sleep(Duration::from_millis(200));
    signal(&up, stop_signal);
    let (code, stdout, stderr) = finish(up);
    assert_eq!(code, Some(0), "{stderr}");
    for name in ["plant", "joints", "camera"] {
        assert!(
            stdout.contains(&format!("[{name}] {name} up in {}", bench.namespace)),
            "{stdout}"
        );
        assert!(
            stderr.contains(&format!("[{name}] {name} on stderr")),
            "{stderr}"
        );
    }
    let stops: Vec<String> = bench
        .events()
        .into_iter()
        .filter(|e| e.starts_with("stop "))
        .map(|e| e.split(' ').nth(1).unwrap_or_default().to_owned())
        .collect();
    assert_eq!(stops, ["camera", "joints", "plant"]);
    assert!(bench.pids().iter().all(|&pid| !alive(pid)));
}

#[test]
fn sigkill_of_the_launcher_leaves_no_child_alive() {
    let bench = Bench::new(
        "sigkill",
        &[("joints", "never", ""), ("camera", "on-failure", "")],
    );
    let up = bench.up();
    bench.wait_for_starts(2);
    let pids = bench.pids();
    assert!(pids.iter().all(|&pid| alive(pid)));
    signal(&up, libc::SIGKILL);
    let (code, _, _) = finish(up);
    assert_eq!(code, None, "killed by a signal");
    assert!(
        eventually(Duration::from_secs(3), || pids
            .iter()
            .all(|&pid| !alive(pid))),
        "children still alive after the launcher was killed: {pids:?}"
    );
    // PR_SET_PDEATHSIG delivered SIGTERM: each stand-in ran its stop handler.
    assert_eq!(
        bench
            .events()
            .iter()
            .filter(|e| e.starts_with("stop "))
            .count(),
        2,
        "{:?}",
        bench.events()
    );
}

#[test]
fn a_second_signal_during_a_slow_stop_exits_at_once() {
    let bench = Bench::new("twice", &[("joints", "never", "slow-stop")]);
    let up = bench.up();
    bench.wait_for_starts(1);
    std::thread::sleep(Duration::from_millis(200));
    signal(&up, libc::SIGTERM);
    std::thread::sleep(Duration::from_millis(200));
    let began = Instant::now();
    signal(&up, libc::SIGTERM);
    let (code, _, _) = finish(up);
    assert_eq!(code, Some(1));
    assert!(
        began.elapsed() < Duration::from_millis(500),
        "{:?}",
        began.elapsed()
    );
    // The joint driver still finishes its own stop.
    let pids = bench.pids();
    assert!(eventually(Duration::from_secs(3), || pids
        .iter()
        .all(|&pid| !alive(pid))));
    assert!(bench.events().iter().any(|e| e.starts_with("stop joints")));
}

#[test]
fn the_death_of_a_never_process_exits_non_zero_naming_it() {
    let bench = Bench::new(
        "never",
        &[("joints", "never", "crash"), ("camera", "on-failure", "")],
    );
    let up = bench.up();
    let (code, _, stderr) = finish(up);
    assert_eq!(code, Some(1));
    assert!(
        stderr.contains("vservo up: `joints` died (exit 7)"),
        "{stderr}"
    );
    assert!(bench.events().iter().any(|e| e.starts_with("stop camera")));
    assert!(bench.pids().iter().all(|&pid| !alive(pid)));
}

#[test]
fn a_missing_binary_is_one_line_naming_it_and_starts_nothing() {
    let bench = Bench::new("missing", &[("joints", "never", "")]);
    let toml = bench.dir.join("vservo.toml");
    let text = std::fs::read_to_string(&toml).expect("read").replace(
        "binary = \"./standin.sh\"",
        "binary = \"vservo-no-such-joints\"",
    );
    std::fs::write(&toml, text).expect("write");
    let (code, _, stderr) = finish(bench.up());
    assert_eq!(code, Some(1));
    let last = stderr.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("vservo up: process `joints`: binary `vservo-no-such-joints` not found"),
        "{stderr}"
    );
    assert!(bench.events().is_empty());
}
