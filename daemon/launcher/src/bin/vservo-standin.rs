//! A stand-in for a vservo process, for the launcher's tests: takes the same
//! `--config FILE --namespace NS` and behaves as the file says — publish an iceoryx2 service,
//! crash after a while (the first few starts only, if asked), ignore SIGTERM, write its
//! start and stop to an events file, print a line on stdout and stderr.
//!
//! ```toml
//! name = "camera"
//! events = "/tmp/test/events.log"  # lines "start|publish|stop|exit camera <pid> <µs since 1970> [publisher port id]"
//! publish = "camera/frames"         # optional, below the namespace
//! publish_after_s = 0.1             # delay before publishing
//! exit_after_s = 0.2                # optional: exit by itself after this long ...
//! exit_code = 3                     # ... with this code (0: clean)
//! exit_times = 2                    # ... only while it has started fewer than this many times
//! ignore_sigterm = false            # true: a process that hangs on stop
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Deserialize;
use vservo_messages::iceoryx2::prelude::*;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Behaviour {
    name: String,
    events: PathBuf,
    #[serde(default)]
    publish: Option<String>,
    #[serde(default)]
    publish_after_s: f64,
    #[serde(default)]
    exit_after_s: Option<f64>,
    #[serde(default)]
    exit_code: u8,
    #[serde(default)]
    exit_times: Option<usize>,
    #[serde(default)]
    ignore_sigterm: bool,
}

/// Appends `line`, the time in µs since 1970 and `extra` (the publisher's port id).
fn append_event(path: &Path, line: &str, extra: Option<u128>) {
    if let Ok(mut file) = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
    {
        let since_epoch = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        // One write: appends of concurrent stand-ins must not interleave.
        let extra = extra.map_or(String::new(), |value| format!(" {value}"));
        let text = format!("{line} {}{extra}\n", since_epoch.as_micros());
        let _ = file.write_all(text.as_bytes());
    }
}

fn previous_starts(path: &Path, name: &str) -> usize {
    let prefix = format!("start {name} ");
    std::fs::read_to_string(path)
        .map(|text| text.lines().filter(|l| l.starts_with(&prefix)).count())
        .unwrap_or(0)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let value_of = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let (Some(config), Some(namespace)) = (value_of("--config"), value_of("--namespace")) else {
        eprintln!("vservo-standin: usage: vservo-standin --config FILE --namespace NS");
        return ExitCode::FAILURE;
    };
    let behaviour: Behaviour = match vservo_runtime::read_toml(Path::new(&config)) {
        Ok(b) => b,
        Err(error) => {
            eprintln!("vservo-standin: {error}");
            return ExitCode::FAILURE;
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    if behaviour.ignore_sigterm {
        // SAFETY: setting a signal disposition to SIG_IGN has no preconditions.
        unsafe {
            libc::signal(libc::SIGTERM, libc::SIG_IGN);
        }
    } else {
        for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            if signal_hook::flag::register(signal, Arc::clone(&stop)).is_err() {
                return ExitCode::FAILURE;
            }
        }
    }
    let name = &behaviour.name;
    let pid = std::process::id();
    let starts = previous_starts(&behaviour.events, name);
    append_event(&behaviour.events, &format!("start {name} {pid}"), None);
    println!("{name} running in {namespace}");
    eprintln!("{name} says hello on stderr");

    let started = Instant::now();
    let exits = behaviour
        .exit_after_s
        .filter(|_| behaviour.exit_times.is_none_or(|times| starts < times));
    let mut published = None;
    loop {
        if stop.load(Ordering::SeqCst) {
            append_event(&behaviour.events, &format!("stop {name} {pid}"), None);
            return ExitCode::SUCCESS;
        }
        let elapsed = started.elapsed().as_secs_f64();
        if exits.is_some_and(|after| elapsed >= after) {
            append_event(&behaviour.events, &format!("exit {name} {pid}"), None);
            return ExitCode::from(behaviour.exit_code);
        }
        if published.is_none()
            && elapsed >= behaviour.publish_after_s
            && let Some(service) = &behaviour.publish
        {
            match publish(name, &format!("{namespace}/{service}")) {
                Ok(ports) => {
                    append_event(
                        &behaviour.events,
                        &format!("publish {name} {pid}"),
                        Some(ports.1.id().value()),
                    );
                    published = Some(ports);
                }
                Err(error) => {
                    eprintln!("vservo-standin: {error}");
                    return ExitCode::FAILURE;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

type Ports = (
    Node<ipc::Service>,
    vservo_messages::iceoryx2::port::publisher::Publisher<ipc::Service, u64, ()>,
);

fn publish(name: &str, service: &str) -> Result<Ports, Box<dyn std::error::Error>> {
    let (node, _) = vservo_messages::open_node(name)?;
    let publisher = node
        .service_builder(&ServiceName::new(service)?)
        .publish_subscribe::<u64>()
        .open_or_create()?
        .publisher_builder()
        .create()?;
    Ok((node, publisher))
}
