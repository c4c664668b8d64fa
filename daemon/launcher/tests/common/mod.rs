//! A bench for launcher tests: a temporary folder with stand-in process configurations, a
//! vservo.toml listing them, a unique iceoryx2 namespace and the stand-ins' events file.

#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use vservo_launcher::LauncherConfig;
use vservo_messages::iceoryx2::node::NodeView;
use vservo_messages::iceoryx2::prelude::*;
use vservo_test_support::{ScratchDir, unique_name};

pub const STANDIN: &str = env!("CARGO_BIN_EXE_vservo-standin");

pub struct Bench {
    pub dir: ScratchDir,
    pub namespace: String,
    pub events: PathBuf,
}

/// One line of the events file: (what, process name, pid).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Event {
    pub what: String,
    pub name: String,
    pub pid: u32,
    /// Wall-clock time of the event, µs since 1970.
    pub micros: u128,
    /// `publish`: the publisher's port id (names its data segment in /dev/shm).
    pub port: Option<u128>,
}

impl Bench {
    pub fn new(tag: &str) -> Self {
        static COUNT: AtomicUsize = AtomicUsize::new(0);
        let n = COUNT.fetch_add(1, Ordering::SeqCst);
        let test = format!("{tag}-{n}");
        let namespace = unique_name("launcher", &test);
        let dir = ScratchDir::new("launcher", &test);
        let events = dir.join("events.log");
        Self {
            dir,
            namespace,
            events,
        }
    }

    /// Writes the stand-in configuration `<name>.toml` (`extra`: more behaviour keys).
    pub fn standin(&self, name: &str, extra: &str) {
        let text = format!(
            "name = \"{name}\"\nevents = \"{}\"\n{extra}\n",
            self.events.display()
        );
        std::fs::write(self.dir.join(format!("{name}.toml")), text).expect("write stand-in config");
    }

    /// A `[[process]]` entry running the stand-in `name` (`keys`: restart, ready, ...).
    pub fn entry(&self, name: &str, keys: &str) -> String {
        format!(
            "[[process]]\nname = \"{name}\"\nbinary = \"{STANDIN}\"\nconfig = \"{name}.toml\"\n{keys}\n"
        )
    }

    /// Writes vservo.toml with `entries` and loads it.
    pub fn config(&self, entries: &[String]) -> LauncherConfig {
        let text = format!(
            "namespace = \"{}\"\n\n{}",
            self.namespace,
            entries.join("\n")
        );
        let path = self.dir.join("vservo.toml");
        std::fs::write(&path, text).expect("write vservo.toml");
        LauncherConfig::load(&path).expect("valid vservo.toml")
    }

    pub fn events(&self) -> Vec<Event> {
        std::fs::read_to_string(&self.events)
            .unwrap_or_default()
            .lines()
            .map(|line| {
                let mut parts = line.split(' ');
                Event {
                    what: parts.next().unwrap_or_default().to_owned(),
                    name: parts.next().unwrap_or_default().to_owned(),
                    pid: parts.next().and_then(|p| p.parse().ok()).unwrap_or(0),
                    micros: parts.next().and_then(|t| t.parse().ok()).unwrap_or(0),
                    port: parts.next().and_then(|p| p.parse().ok()),
                }
            })
            .collect()
    }

    /// "what name" of every event, in order.
    pub fn event_names(&self) -> Vec<String> {
        self.events()
            .into_iter()
            .map(|e| format!("{} {}", e.what, e.name))
            .collect()
    }

    pub fn pids(&self) -> Vec<u32> {
        self.events()
            .into_iter()
            .filter(|e| e.what == "start")
            .map(|e| e.pid)
            .collect()
    }

    /// Names of the iceoryx2 services of this bench's namespace that still exist.
    pub fn services_left(&self) -> Vec<String> {
        let prefix = format!("{}/", self.namespace);
        let mut left = Vec::new();
        <ipc::Service as vservo_messages::iceoryx2::service::Service>::list(
            vservo_messages::ipc_config().expect("iceoryx2 paths"),
            |service| {
                let name = service.static_details.name().to_string();
                if name.starts_with(&prefix) {
                    left.push(name);
                }
                CallbackProgression::Continue
            },
        )
        .expect("list iceoryx2 services");
        left
    }

    /// The ids that name this namespace's files in /dev/shm: each service's unique id (its
    /// dynamic config `iox2_…_<id>.dynamic`) and each stand-in publisher's port id (its data
    /// segment `iox2_…_<id>.data`). Collect while the stack runs.
    pub fn shm_ids(&self) -> Vec<u128> {
        let prefix = format!("{}/", self.namespace);
        let mut ids: Vec<u128> = self.events().iter().filter_map(|e| e.port).collect();
        <ipc::Service as vservo_messages::iceoryx2::service::Service>::list(
            vservo_messages::ipc_config().expect("iceoryx2 paths"),
            |service| {
                if service
                    .static_details
                    .name()
                    .to_string()
                    .starts_with(&prefix)
                {
                    ids.push(service.static_details.unique_service_id().value());
                }
                CallbackProgression::Continue
            },
        )
        .expect("list iceoryx2 services");
        ids
    }

    /// Files in /dev/shm named after one of `ids`.
    pub fn shm_files(ids: &[u128]) -> Vec<String> {
        std::fs::read_dir("/dev/shm")
            .expect("read /dev/shm")
            .filter_map(|entry| entry.ok()?.file_name().into_string().ok())
            .filter(|file| {
                file.rsplit_once('_')
                    .and_then(|(_, tail)| tail.split('.').next()?.parse::<u128>().ok())
                    .is_some_and(|id| ids.contains(&id))
            })
            .collect()
    }

    /// iceoryx2 nodes (alive or dead) that belong to one of `pids`.
    pub fn nodes_of(&self, pids: &[u32]) -> usize {
        let mut count = 0;
        Node::<ipc::Service>::list(
            vservo_messages::ipc_config().expect("iceoryx2 paths"),
            |state| {
                let details = match &state {
                    NodeState::Alive(view) => view.details().clone(),
                    NodeState::Dead(view) => view.details().clone(),
                    _ => None,
                };
                if details.is_some_and(|d| {
                    u32::try_from(d.process_id().value()).is_ok_and(|pid| pids.contains(&pid))
                }) {
                    count += 1;
                }
                CallbackProgression::Continue
            },
        )
        .expect("list iceoryx2 nodes");
        count
    }
}

/// Whether `pid` is a live process (a zombie counts as dead).
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| {
        stat.rsplit_once(')')
            .and_then(|(_, rest)| rest.trim_start().chars().next())
            .is_some_and(|state| state != 'Z' && state != 'X')
    })
}

/// Polls `condition` every 5 ms until it holds or `timeout` passes.
pub fn eventually(timeout: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    loop {
        if condition() {
            return true;
        }
        if Instant::now() > deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
