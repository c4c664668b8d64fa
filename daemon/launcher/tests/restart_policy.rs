//! One restart policy per process, whoever supervises it: `vservo up` (config/vservo.toml
//! `restart`, `restart_backoff_s`) and systemd on the cell PC (systemd/*.service `Restart=`,
//! `RestartSec=`). Every unit runs a binary that vservo.toml lists (as `binary` or
//! `sim_binary`), every listed binary has a unit, and their policies agree: `never` is
//! `Restart=no` (the joint driver, which fault-resets and re-enables the drives when it
//! starts, and the simulated cell), `on-failure` is `Restart=on-failure` with `RestartSec=`
//! equal to the backoff. Their SCHED_FIFO priorities agree too: each unit's `LimitRTPRIO=` is
//! the process's `realtime_priority`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use vservo_launcher::{BinarySpec, LauncherConfig, ProcessSpec, RestartPolicy};

fn repository() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A unit's `[Service]` keys (the last value of each; systemd's own defaults otherwise).
struct Unit {
    name: String,
    keys: BTreeMap<String, String>,
}

impl Unit {
    fn read(path: &Path) -> Self {
        let text = std::fs::read_to_string(path).expect("read the unit");
        let mut section = String::new();
        let mut keys = BTreeMap::new();
        for line in text.lines().map(str::trim) {
            if line.starts_with('#') || line.is_empty() {
                continue;
            }
            if line.starts_with('[') {
                section = line.to_owned();
            } else if section == "[Service]"
                && let Some((key, value)) = line.split_once('=')
            {
                keys.insert(key.trim().to_owned(), value.trim().to_owned());
            }
        }
        Self {
            name: path.file_name().unwrap().to_string_lossy().into_owned(),
            keys,
        }
    }

    /// The executable's file name (`ExecStart=/usr/bin/vservo-joints --config …`).
    fn binary(&self) -> String {
        let exec = self.keys.get("ExecStart").expect("ExecStart=");
        let program = exec.split_whitespace().next().expect("a program");
        let program = program.trim_start_matches(['@', '-', ':', '+', '!']);
        Path::new(program)
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned()
    }

    /// `Restart=`, `no` when absent (systemd's default).
    fn restart(&self) -> &str {
        self.keys.get("Restart").map_or("no", String::as_str)
    }

    /// `RestartSec=` (plain seconds or `Ns`/`Nms`), 100 ms when absent (systemd's default).
    fn restart_sec(&self) -> Duration {
        let Some(value) = self.keys.get("RestartSec") else {
            return Duration::from_millis(100);
        };
        if let Some(ms) = value.strip_suffix("ms") {
            Duration::from_millis(ms.parse().expect("RestartSec=Nms"))
        } else {
            let seconds = value.strip_suffix('s').unwrap_or(value);
            Duration::from_secs_f64(seconds.parse().expect("RestartSec=Ns"))
        }
    }
}

fn units() -> Vec<Unit> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(repository().join("systemd"))
        .expect("systemd/")
        .map(|entry| entry.expect("entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "service"))
        .collect();
    paths.sort();
    paths.iter().map(|path| Unit::read(path)).collect()
}

fn binary_names(process: &ProcessSpec) -> Vec<String> {
    [Some(&process.binary), process.sim_binary.as_ref()]
        .into_iter()
        .flatten()
        .map(|binary| match binary {
            BinarySpec::Name(name) => name.clone(),
            BinarySpec::Path(path) => path.file_name().unwrap().to_string_lossy().into_owned(),
        })
        .collect()
}

#[test]
fn every_unit_restarts_its_process_as_vservo_toml_says() {
    let launcher =
        LauncherConfig::load(&repository().join("config/vservo.toml")).expect("config/vservo.toml");
    let units = units();
    assert!(units.len() >= launcher.processes.len(), "systemd/*.service");
    let mut problems = Vec::new();
    for unit in &units {
        let binary = unit.binary();
        let Some(process) = launcher
            .processes
            .iter()
            .find(|process| binary_names(process).contains(&binary))
        else {
            problems.push(format!(
                "systemd/{} runs {binary}, which config/vservo.toml does not list (binary or sim_binary)",
                unit.name
            ));
            continue;
        };
        let (expected, backoff) = match process.restart {
            RestartPolicy::Never => ("no", None),
            RestartPolicy::OnFailure => ("on-failure", Some(process.restart_backoff)),
        };
        if unit.restart() != expected {
            problems.push(format!(
                "systemd/{} has Restart={}, but config/vservo.toml process `{}` has restart = {:?} (Restart={expected})",
                unit.name,
                unit.restart(),
                process.name,
                process.restart
            ));
        }
        // The cell PC's SCHED_FIFO priority: vservo.toml's, allowed by the unit.
        let limit = unit
            .keys
            .get("LimitRTPRIO")
            .and_then(|v| v.parse::<u8>().ok());
        if limit != process.realtime_priority {
            problems.push(format!(
                "systemd/{} has LimitRTPRIO={limit:?}, but config/vservo.toml process `{}` has realtime_priority = {:?}",
                unit.name, process.name, process.realtime_priority
            ));
        }
        if let Some(backoff) = backoff
            && unit.restart_sec() != backoff
        {
            problems.push(format!(
                "systemd/{} has RestartSec={:?}, but config/vservo.toml process `{}` has restart_backoff_s = {}",
                unit.name,
                unit.restart_sec(),
                process.name,
                backoff.as_secs_f64()
            ));
        }
    }
    for process in &launcher.processes {
        for binary in binary_names(process) {
            if !units.iter().any(|unit| unit.binary() == binary) {
                problems.push(format!(
                    "config/vservo.toml process `{}` runs {binary}, which no systemd/*.service starts",
                    process.name
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_joint_driver_never_comes_back_by_itself() {
    let launcher =
        LauncherConfig::load(&repository().join("config/vservo.toml")).expect("config/vservo.toml");
    let joints = launcher
        .processes
        .iter()
        .find(|process| process.name == "joints")
        .expect("a joints process");
    assert_eq!(joints.restart, RestartPolicy::Never);
    let unit = Unit::read(&repository().join("systemd/vservo-joints.service"));
    assert_eq!(unit.restart(), "no");
}
