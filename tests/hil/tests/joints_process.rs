//! The joint-driver process (`vservo-joints`) and the simulated drives (`vservo-sim-drives`)
//! as separate processes on vcan0, with this test as the set-point publisher over iceoryx2:
//! the joints move by the increments, a stale stream holds and then stops (and ignores set
//! points afterwards), SIGTERM ends both processes cleanly. Assertions go by received
//! joint states and stream-state events, never by wall time (the TCG guest stalls).

#![allow(clippy::needless_range_loop)] // joint indices address parallel arrays

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use vservo_hil_tests::{BUS_A, exclusive_devices, require_can};
use vservo_messages::{
    JointSetpoint, JointState, JointStreamState, Services, Shutdown, Stamp, Wake, monotonic_now_ns,
    open_node, wait, waitset,
};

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

/// crs-a255.toml with time-outs that survive TCG stalls (a wide TPDO window, long heartbeat
/// consumer times and a stale limit of 300 ms, stop 1 s later), and the process file of
/// `vservo-joints` naming it.
fn write_config(directory: &Path) -> PathBuf {
    let original = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/joints/crs-a255.toml");
    let text = std::fs::read_to_string(&original).unwrap();
    let mut replaced = text.clone();
    for (from, to) in [
        ("tpdo_window_ms = 5", "tpdo_window_ms = 1000".to_owned()),
        (
            "drive_consumer_ms = 150",
            "drive_consumer_ms = 2000".to_owned(),
        ),
        (
            "master_consumer_ms = 150",
            "master_consumer_ms = 2000".to_owned(),
        ),
        ("stale_cycles = 5", format!("stale_cycles = {STALE_CYCLES}")),
        ("stop_after_ms = 200", "stop_after_ms = 1000".to_owned()),
    ] {
        assert!(replaced.contains(from), "{original:?} has no `{from}`");
        replaced = replaced.replace(from, &to);
    }
    std::fs::write(directory.join("a255.toml"), replaced).unwrap();
    // The process file: the joints file relative to it, the bus, a namespace the test's
    // --namespace overrides.
    let path = directory.join("joints.toml");
    std::fs::write(
        &path,
        format!(
            "joints = \"a255.toml\"\n[service]\nnamespace = \"overridden\"\n\
             [bus]\ninterface = \"{BUS_A}\"\n"
        ),
    )
    .unwrap();
    path
}

fn terminate(child: &Child) {
    // SAFETY: kill(2) on a child this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
}

/// Waits for `child` to exit (SIGKILL and panic after the patience).
fn exit_of(mut child: Child, what: &str) -> (std::process::ExitStatus, String) {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut out = String::new();
            if let Some(mut stdout) = child.stdout.take() {
                std::io::Read::read_to_string(&mut stdout, &mut out).unwrap();
            }
            return (status, out);
        }
        if start.elapsed() > PATIENCE {
            let _ = child.kill();
            panic!("{what} did not exit after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Kills the children if the test fails half-way.
struct Children(Vec<Child>);

impl Drop for Children {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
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

    let (node, _) = open_node("joints-test-controller").expect("node");
    let services = Services::new(&node, &namespace);
    let states = services.joint_states().unwrap().inlet().unwrap();
    let set_points = services.joint_setpoints().unwrap().outlet().unwrap();
    let shutdown = Shutdown::install().unwrap();
    let waitset = waitset().unwrap();
    let _states_guard = waitset.attach_notification(&states.listener).unwrap();
    let _signal_guard = waitset.attach_notification(&shutdown).unwrap();

    let mut drives = Command::new(binary("vservo-sim-drives"))
        .arg("--joints")
        .arg(directory.join("a255.toml"))
        .args(["--interface", BUS_A])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start vservo-sim-drives");
    let mut ready = String::new();
    BufReader::new(drives.stdout.as_mut().unwrap())
        .read_line(&mut ready)
        .unwrap();
    assert!(ready.contains("5 drives on"), "{ready:?}");
    let joints = Command::new(binary("vservo-joints"))
        .arg("--config")
        .arg(&config)
        .args(["--namespace", &namespace])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start vservo-joints");
    let mut children = Children(vec![drives, joints]);

    // Every received state, in order.
    let mut received: Vec<JointState> = Vec::new();
    let start = Instant::now();
    let next = |received: &mut Vec<JointState>| {
        assert!(start.elapsed() < PATIENCE, "no joint states: {received:?}");
        match wait(
            &waitset,
            &[&states.listener],
            &shutdown,
            Duration::from_secs(5),
        )
        .unwrap()
        {
            Wake::Shutdown => panic!("the test itself was interrupted"),
            _ => {
                let before = received.len();
                while let Some(sample) = states.subscriber.receive().unwrap() {
                    received.push(*sample.payload());
                }
                received.len() > before
            }
        }
    };
    while !next(&mut received) {}
    let first = received[0];
    assert_eq!(first.count, 5);
    assert_eq!(
        JointStreamState::from_code(first.stream_state),
        Some(JointStreamState::Waiting)
    );
    let initial = first.positions;

    // One set point at a time: the next only once the previous one is on the bus.
    let publish = |sequence: u64| {
        let mut set_point = JointSetpoint {
            stamp: Stamp {
                sequence,
                capture_time_ns: monotonic_now_ns(),
            },
            setpoint_sequence: sequence,
            publish_time_ns: monotonic_now_ns(),
            count: 5,
            ..JointSetpoint::default()
        };
        set_point.increments[..5].fill(INCREMENT_RAD);
        set_points.send_copy(set_point).unwrap();
    };
    let mut sent = 0;
    while sent < SET_POINTS {
        let applied = received.last().unwrap().applied.sequence;
        if applied == sent {
            sent += 1;
            publish(sent);
        }
        next(&mut received);
    }
    while received.last().unwrap().applied.sequence != SET_POINTS {
        next(&mut received);
    }
    let last_applied = received
        .iter()
        .position(|state| state.applied.sequence == SET_POINTS)
        .unwrap();
    let fresh = received[last_applied];
    assert_eq!(
        JointStreamState::from_code(fresh.stream_state),
        Some(JointStreamState::Fresh)
    );
    assert!(fresh.end_to_end.samples == SET_POINTS && fresh.end_to_end.max_ns > 0);
    assert!(fresh.write_time_ns >= fresh.applied.capture_time_ns);

    // Stale: holding, then the controlled stop.
    while JointStreamState::from_code(received.last().unwrap().stream_state)
        != Some(JointStreamState::Stopped)
    {
        next(&mut received);
    }
    let after: Vec<_> = received[last_applied..]
        .iter()
        .map(|state| JointStreamState::from_code(state.stream_state).unwrap())
        .collect();
    let holding = after
        .iter()
        .position(|state| *state == JointStreamState::Holding)
        .expect("a stale stream holds before it stops");
    let stopped = after
        .iter()
        .position(|state| *state == JointStreamState::Stopped)
        .unwrap();
    assert!(holding < stopped, "{after:?}");
    assert!(
        after[..holding]
            .iter()
            .all(|state| *state == JointStreamState::Fresh),
        "{after:?}"
    );

    // Let the servo lag settle. The driver integrates the increments into its goal and the
    // command reaches it well within the stale limit, so the joints move by their full sum.
    let settled = received.len() + 30;
    while received.len() < settled {
        next(&mut received);
    }
    let at_stop = *received.last().unwrap();
    for joint in 0..5 {
        let moved = at_stop.positions[joint] - initial[joint];
        let expected = SET_POINTS as f64 * INCREMENT_RAD;
        assert!(
            (moved - expected).abs() < 1e-3,
            "joint {joint} moved {moved} rad, increments sum to {expected}"
        );
        assert_eq!(at_stop.fault_bits[joint], 0);
    }

    // After the stop a set point is ignored: the joints do not move.
    publish(SET_POINTS + 1);
    let later = received.len() + 30;
    while received.len() < later {
        next(&mut received);
    }
    let ignored = *received.last().unwrap();
    assert_eq!(ignored.applied.sequence, SET_POINTS);
    assert_eq!(
        JointStreamState::from_code(ignored.stream_state),
        Some(JointStreamState::Stopped)
    );
    for joint in 0..5 {
        assert!((ignored.positions[joint] - at_stop.positions[joint]).abs() < 1e-4);
    }

    // SIGTERM: the joint driver stops under control and exits 0, then the drives.
    let joints = children.0.pop().unwrap();
    terminate(&joints);
    let (status, stdout) = exit_of(joints, "vservo-joints");
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    assert!(stdout.contains("vservo-joints: cycles="), "{stdout}");
    let drives = children.0.pop().unwrap();
    terminate(&drives);
    let (status, stdout) = exit_of(drives, "vservo-sim-drives");
    assert!(status.success(), "vservo-sim-drives: {status:?} {stdout}");
    let _ = std::fs::remove_dir_all(&directory);
}
