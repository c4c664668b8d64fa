//! The `vservo-controller` binary under a stand-in service manager: this test is the
//! `NOTIFY_SOCKET` (a Unix datagram socket) and sets `WATCHDOG_USEC`/`WATCHDOG_PID` as systemd
//! does. The process reports `READY=1` with a status line, pings `WATCHDOG=1` while its loop
//! runs, stops pinging once the fault-injection hook stalls the loop (SIGUSR2), and says
//! `STOPPING=1` on SIGTERM (docs/cell-pc.md).

use std::os::unix::net::UnixDatagram;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Manager {
    socket: UnixDatagram,
    path: std::path::PathBuf,
}

impl Manager {
    fn new(name: &str) -> Self {
        let path =
            std::env::temp_dir().join(format!("vservo-notify-{}-{name}.sock", std::process::id()));
        let _ = std::fs::remove_file(&path);
        let socket = UnixDatagram::bind(&path).unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        Self { socket, path }
    }

    /// Starts the controller with the watchdog at `watchdog` and the stall hook armed.
    fn start(&self, namespace: &str, watchdog: Duration) -> Child {
        let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/controller.toml");
        // WATCHDOG_PID must be the service's own pid: the shell's, kept by exec.
        Command::new("sh")
            .arg("-c")
            .arg(format!(
                "WATCHDOG_PID=$$ exec {} --config {config} --namespace {namespace}",
                env!("CARGO_BIN_EXE_vservo-controller")
            ))
            .env("NOTIFY_SOCKET", &self.path)
            .env("WATCHDOG_USEC", watchdog.as_micros().to_string())
            .env("VSERVO_FAULT_INJECTION", "stall-loop-on-sigusr2")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    }

    /// Every message received within `span`, with its arrival time.
    fn collect(&self, span: Duration) -> Vec<(Instant, String)> {
        let end = Instant::now() + span;
        let mut messages = Vec::new();
        let mut buffer = [0u8; 4096];
        while Instant::now() < end {
            if let Ok(length) = self.socket.recv(&mut buffer) {
                messages.push((
                    Instant::now(),
                    String::from_utf8_lossy(&buffer[..length]).into_owned(),
                ));
            }
        }
        messages
    }
}

impl Drop for Manager {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn signal(child: &Child, signal: i32) {
    // SAFETY: kill(2) on a child this test started.
    unsafe { libc::kill(child.id() as i32, signal) };
}

fn pings(messages: &[(Instant, String)]) -> usize {
    messages
        .iter()
        .filter(|(_, text)| text.lines().any(|line| line == "WATCHDOG=1"))
        .count()
}

#[test]
fn ready_then_watchdog_pings_that_stop_when_the_loop_stalls() {
    let manager = Manager::new("stall");
    let namespace = format!("vservo-notify-stall-{}", std::process::id());
    let mut child = manager.start(&namespace, Duration::from_millis(400));
    let start = manager.collect(Duration::from_secs(3));
    let ready = start
        .iter()
        .find(|(_, text)| text.lines().any(|line| line == "READY=1"))
        .unwrap_or_else(|| panic!("no READY=1: {start:?}"));
    assert!(
        ready.1.contains("STATUS=idle; law "),
        "status with READY: {:?}",
        ready.1
    );
    // Pings every 200 ms while the loop runs (the idle loop wakes on its stale time-out).
    let alive = pings(&start);
    assert!(alive >= 5, "{alive} pings in 3 s: {start:?}");

    signal(&child, libc::SIGUSR2);
    // The ping already due may still go out; after that, none.
    let _ = manager.collect(Duration::from_millis(600));
    let stalled = manager.collect(Duration::from_secs(2));
    assert_eq!(pings(&stalled), 0, "pinged while stalled: {stalled:?}");
    assert!(
        child.try_wait().unwrap().is_none(),
        "the process must live on"
    );
    child.kill().unwrap();
    child.wait().unwrap();
}

#[test]
fn sigterm_says_stopping_and_exits_0() {
    let manager = Manager::new("term");
    let namespace = format!("vservo-notify-term-{}", std::process::id());
    let mut child = manager.start(&namespace, Duration::from_secs(2));
    let start = manager.collect(Duration::from_secs(2));
    assert!(
        start.iter().any(|(_, text)| text.contains("READY=1")),
        "{start:?}"
    );
    signal(&child, libc::SIGTERM);
    let stop = manager.collect(Duration::from_secs(2));
    assert!(
        stop.iter()
            .any(|(_, text)| text.lines().any(|line| line == "STOPPING=1")),
        "no STOPPING=1: {stop:?}"
    );
    assert!(child.wait().unwrap().success());
}
