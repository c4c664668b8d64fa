//! The cell's process behaviour (own test binary: SIGTERM goes to the whole process): a
//! signal ends the run cleanly, and a start-up failure is one line and exit code 1.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use vservo_can::{CanError, UserBus};
use vservo_messages::{Services, Shutdown, open_node};
use vservo_sim::cell::{CellConfig, run_on};
use vservo_test_support::unique_name;

fn shipped() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim-cell.toml")
}

#[test]
fn sigterm_ends_the_cell_cleanly() {
    let namespace = unique_name("sim-cell", "sigterm");
    let mut config = CellConfig::load(shipped(), &vservo_runtime::Overrides::default()).unwrap();
    config.namespace = namespace.clone();
    let shutdown = Shutdown::install().unwrap();
    let pid = std::process::id();
    // The signal comes once the cell publishes (from another thread: nodes are not Send).
    let signaller = std::thread::spawn(move || {
        let (node, _) = open_node("sim-cell-test-sigterm").unwrap();
        let inlet = Services::new(&node, &namespace)
            .sim_truth()
            .unwrap()
            .inlet()
            .unwrap();
        let start = Instant::now();
        let mut received = 0;
        while received < 5 {
            assert!(start.elapsed() < Duration::from_secs(20), "no truth");
            while inlet.subscriber.receive().unwrap().is_some() {
                received += 1;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        // SAFETY: kill(2) on this process.
        unsafe { libc::kill(pid as i32, libc::SIGTERM) };
        Instant::now()
    });
    let bus = UserBus::new();
    let stats = run_on(
        &config,
        || Ok::<_, CanError>(bus.join()),
        || shutdown.requested(),
    )
    .unwrap();
    let ended = Instant::now();
    let signalled = signaller.join().unwrap();
    // The signal is seen at the next deadline: within a period or two.
    assert!(ended.duration_since(signalled) < Duration::from_millis(200));
    assert!(stats.cycles >= 5, "{stats}");
}

#[test]
fn a_start_up_failure_is_one_line_and_exit_code_1() {
    let exe = env!("CARGO_BIN_EXE_vservo-sim-cell");
    let missing = Command::new(exe)
        .args(["--config", "/nonexistent/cell.toml"])
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("/nonexistent/cell.toml"), "{stderr}");

    let no_bus = Command::new(exe)
        .arg("--config")
        .arg(shipped())
        .args([
            "--set",
            "cell.bus.interface=vservo-no-such-can",
            "--namespace",
        ])
        .arg(unique_name("sim-cell", "nobus"))
        .env("RUST_LOG", "off")
        .output()
        .unwrap();
    assert_eq!(no_bus.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&no_bus.stderr);
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(stderr.contains("vservo-no-such-can"), "{stderr}");
}
