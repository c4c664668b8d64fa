//! The joint-driver process (`vservo-joints`) and the simulated drives (`vservo-sim-drives`)
//! as separate processes on vcan0, with this test as the set-point publisher over iceoryx2:
//! the joints move by the increments, a stale stream holds and then stops (and ignores set
//! points afterwards), SIGTERM ends both processes cleanly. Assertions go by received
//! joint states and stream-state events, never by wall time (the TCG guest stalls).

#![allow(clippy::needless_range_loop)] // joint indices address parallel arrays

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use vservo_hil_tests::{BUS_A, exclusive_devices, require_can};
use vservo_joints_rig::{Children, Controller, Stream, follow_hold_stop};

/// Only reached when the exchange is broken; never an assertion on timing.
const PATIENCE: Duration = Duration::from_secs(90);
const SET_POINTS: u64 = 20;
const INCREMENT_RAD: f64 = 0.0025;
/// Stream supervision of the test configuration (cycles of 10 ms).
const STALE_CYCLES: u64 = 30;

/// A binary next to the running test binary (target/<profile>/), built by run-suite.
fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let path = exe
        .parent()
        .and_then(Path::parent)
        .expect("test binary in target/<profile>/deps")
        .join(name);
    assert!(
        path.exists(),
        "{path:?} is missing: tests/hil/run-suite builds it (HIL_BINARIES)"
    );
    path
}

/// The shipped A255 cell on the guest's bus with time-outs that survive TCG stalls (a wide
/// TPDO window, long heartbeat consumer times and a stale limit of 300 ms, stop 1 s later) —
/// a file `based_on` the shipped one, no copy — and the process file of `vservo-joints`
/// naming it.
fn write_config(directory: &Path) -> PathBuf {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a255.toml");
    std::fs::write(
        directory.join("a255.toml"),
        format!(
            "based_on = {shipped:?}\n\
             [bus]\ninterface = \"{BUS_A}\"\n\
             [drives.timeouts]\ntpdo_window_ms = 1000\n\
             [drives.heartbeat]\ndrive_consumer_ms = 2000\nmaster_consumer_ms = 2000\n\
             [drives.stream]\nstale_cycles = {STALE_CYCLES}\nstop_after_ms = 1000\n"
        ),
    )
    .unwrap();
    // The process file: the cell relative to it, a namespace the test's --namespace
    // overrides.
    let path = directory.join("joints.toml");
    std::fs::write(
        &path,
        "cell = \"a255.toml\"\n[service]\nnamespace = \"overridden\"\n",
    )
    .unwrap();
    path
}

#[test]
fn joint_process_follows_set_points_stops_on_a_stale_stream_and_exits_on_sigterm() {
    if !require_can(BUS_A) {
        return;
    }
    let _devices = exclusive_devices();
    let directory = std::env::temp_dir().join(format!("vservo-hil-joints-{}", std::process::id()));
    std::fs::create_dir_all(&directory).unwrap();
    let config = write_config(&directory);
    let namespace = format!("vservo-hil-joints-{}", std::process::id());

    let mut controller = Controller::open("joints-test-controller", &namespace, PATIENCE);
    let mut children = Children::default();
    let mut drives = Command::new(binary("vservo-sim-drives"))
        .arg("--cell")
        .arg(directory.join("a255.toml"))
        .stdout(Stdio::piped())
        .spawn()
        .expect("start vservo-sim-drives");
    let mut ready = String::new();
    BufReader::new(drives.stdout.as_mut().unwrap())
        .read_line(&mut ready)
        .unwrap();
    children.push("vservo-sim-drives", drives);
    assert!(ready.contains("5 drives on"), "{ready:?}");
    let joints = Command::new(binary("vservo-joints"))
        .arg("--config")
        .arg(&config)
        .args(["--namespace", &namespace])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start vservo-joints");
    children.push("vservo-joints", joints);

    follow_hold_stop(
        &mut controller,
        &Stream {
            joints: 5,
            set_points: SET_POINTS,
            increment_rad: INCREMENT_RAD,
            tolerance_rad: 1e-3,
            settle_states: 30,
        },
    );

    // SIGTERM: the joint driver stops under control and exits 0, then the drives.
    let (status, stdout) = children.terminate("vservo-joints", PATIENCE);
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    assert!(stdout.contains("vservo-joints: cycles="), "{stdout}");
    let (status, stdout) = children.terminate("vservo-sim-drives", PATIENCE);
    assert!(status.success(), "vservo-sim-drives: {status:?} {stdout}");
    let _ = std::fs::remove_dir_all(&directory);
}
