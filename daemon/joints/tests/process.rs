//! The joint-driver process on the host: the `vservo-joints` binary, configured by a process
//! file, drives simulated amplifiers running in this test process over the shared-memory
//! user-space bus (so every CAN frame crosses a process boundary), while this test publishes
//! set points over iceoryx2 in a namespace of its own. Bring-up, the set points applied in
//! full, a stale stream holding and then stopping (later set points ignored), and SIGTERM →
//! controlled stop, exit 0. Assertions go by received joint states, never by wall time.

#![allow(clippy::needless_range_loop)] // joint indices address parallel arrays

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use vservo_can::{ShmBusMember, bus_path};
use vservo_canopen::state::DriveState;
use vservo_joints::clock::MonotonicClock;
use vservo_joints::config::JointsConfig;
use vservo_joints_rig::{Children, Controller, Stream, follow_hold_stop};
use vservo_math::robot::JointLag;
use vservo_messages::{DrivesMode, JointState, JointStreamState, monotonic_now_ns};
use vservo_sim::amplifier::cell::SimulatedJoints;
use vservo_test_support::{ScratchDir, unique_name};

/// Only reached when the exchange is broken; never an assertion on timing.
const PATIENCE: Duration = Duration::from_secs(60);
const SET_POINTS: u64 = 20;
const INCREMENT_RAD: f64 = 0.0025;
/// Stream supervision of the test configuration (cycles of 10 ms).
const STALE_CYCLES: u64 = 30;
const JOINTS: usize = 5;

/// The shipped A255 cell on the user-space bus `bus` with time-outs that survive a loaded
/// two-core machine (a file `based_on` the shipped one: no copy), and the process file naming
/// it (relative path).
fn write_config(directory: &Path, bus: &str) -> PathBuf {
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a255.toml");
    std::fs::create_dir_all(directory).unwrap();
    let cell = format!(
        "based_on = {shipped:?}\n\
         [bus]\ninterface = \"user:{bus}\"\n\
         [drives.timeouts]\ntpdo_window_ms = 200\n\
         [drives.heartbeat]\ndrive_consumer_ms = 2000\nmaster_consumer_ms = 2000\n\
         [drives.stream]\nstale_cycles = {STALE_CYCLES}\nstop_after_ms = 500\n"
    );
    std::fs::write(directory.join("a255.toml"), cell).unwrap();
    let process = "cell = \"a255.toml\"\n\
         [service]\nnamespace = \"overridden-by-the-option\"\n";
    let path = directory.join("joints.toml");
    std::fs::write(&path, process).unwrap();
    path
}

/// One test's user-space bus, namespace, configuration files and simulated amplifiers (at mid
/// range), ready for a `vservo-joints` on that bus.
struct Rig {
    bus: String,
    namespace: String,
    /// The configuration files (removed when the rig is dropped).
    _directory: ScratchDir,
    config_path: PathBuf,
    joints_config: JointsConfig,
    initial: Vec<f64>,
    drives: SimulatedJoints,
}

impl Rig {
    fn new(name: &str) -> Self {
        let bus = unique_name("joints", name);
        let directory = ScratchDir::new("joints", name);
        let config_path = write_config(&directory, &bus);
        let joints_config = vservo_config::Cell::load(&directory.join("a255.toml"), &[])
            .unwrap()
            .joints;
        let initial: Vec<f64> = joints_config
            .joints
            .iter()
            .map(|joint| 0.5 * (joint.lower + joint.upper))
            .collect();
        let drives = SimulatedJoints::spawn(
            &joints_config,
            &initial,
            JointLag::new(0.02).unwrap(),
            Arc::new(MonotonicClock),
            || ShmBusMember::open(&bus),
        )
        .unwrap();
        Self {
            namespace: unique_name("joints", name),
            bus,
            _directory: directory,
            config_path,
            joints_config,
            initial,
            drives,
        }
    }

    /// A `vservo-joints` process on the rig's bus and namespace.
    fn start_driver(&self) -> Child {
        Command::new(env!("CARGO_BIN_EXE_vservo-joints"))
            .arg("--config")
            .arg(&self.config_path)
            .args(["--namespace", &self.namespace])
            .stdout(Stdio::piped())
            .spawn()
            .expect("start vservo-joints")
    }
}

#[test]
fn joint_process_follows_set_points_stops_on_a_stale_stream_and_exits_on_sigterm() {
    let rig = Rig::new("process");
    let mut controller = Controller::open("joints-test-controller", &rig.namespace, PATIENCE);
    let mut children = Children::default();
    children.push("vservo-joints", rig.start_driver());
    let run = follow_hold_stop(
        &mut controller,
        &Stream {
            joints: JOINTS,
            set_points: SET_POINTS,
            increment_rad: INCREMENT_RAD,
            tolerance_rad: 1e-4,
            settle_states: 20,
        },
    );
    for joint in 0..JOINTS {
        assert!(
            (run.first.positions[joint] - rig.initial[joint]).abs() < 1e-4,
            "joint {joint}"
        );
    }

    // SIGTERM: a controlled stop, then Shutdown: exit 0, the drives hold where it left them
    // with their power stages off (Ready to Switch On), not left enabled.
    let (status, stdout) = children.terminate("vservo-joints", PATIENCE);
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    assert!(
        stdout.contains("vservo-joints: cycles=") && stdout.contains("disabled=true"),
        "{stdout}"
    );
    for (joint, amplifier) in rig.drives.amplifiers.into_iter().enumerate() {
        let status = amplifier.status();
        assert_eq!(status.state, DriveState::ReadyToSwitchOn, "joint {joint}");
        let actual = rig.joints_config.joints[joint].to_rad(status.actual);
        assert!(
            (actual - run.at_stop.positions[joint]).abs() < 1e-4,
            "joint {joint}"
        );
        amplifier.shut_down().unwrap();
    }
    assert!(
        !bus_path(&rig.bus).exists(),
        "the last member removed the bus file"
    );
}

/// A bad process file: one line naming the file and key on stderr, exit code 1.
#[test]
fn a_bad_config_is_one_line_and_exit_1() {
    let directory = ScratchDir::new("joints", "bad-config");
    let path = directory.join("joints.toml");
    std::fs::write(
        &path,
        format!(
            "cell = {:?}\n[realtime]\npriority = 200\n",
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a255.toml")
        ),
    )
    .unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_vservo-joints"))
        .arg("--config")
        .arg(&path)
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    let last = stderr.lines().last().unwrap_or_default();
    assert!(
        last.contains("joints.toml") && last.contains("realtime.priority"),
        "{stderr}"
    );
}

/// Set points at the camera's steady 100 Hz, as the controller publishes them: the process
/// takes them at each deadline of its own bus cycle, so capture → CAN write (the
/// `end_to_end` it publishes) is at most one bus period plus the RPDO writes — half a
/// period on average, since the camera's phase is unrelated. Figures printed; the assertion
/// (p50 below one bus period) stays robust on a loaded machine.
#[test]
fn steady_set_points_are_written_within_one_bus_period() {
    const STEADY: u64 = 150;
    let rig = Rig::new("steady");
    let Rig {
        ref namespace,
        ref joints_config,
        ..
    } = rig;
    let period = joints_config.cycle_ns();
    let frame_ns = 10_000_000;

    let mut controller = Controller::open("joints-steady-controller", namespace, PATIENCE);
    let mut children = Children::default();
    children.push("vservo-joints", rig.start_driver());
    while !controller.receive(Duration::from_secs(5)) {}
    controller.enable();

    let clock = MonotonicClock;
    let mut next = monotonic_now_ns() + 3_700_000;
    let mut published = vec![0u64; STEADY as usize + 1];
    for sequence in 1..=STEADY {
        vservo_joints::clock::Clock::sleep_until_ns(&clock, next);
        published[sequence as usize] =
            controller.publish_over((0, 0), sequence, JOINTS, INCREMENT_RAD / 5.0, frame_ns);
        next += frame_ns;
        controller.collect();
    }
    while controller.last().applied.sequence != STEADY {
        controller.receive(Duration::from_secs(5));
    }
    let last = controller.last();
    let mut latencies: Vec<u64> = (2..=STEADY)
        .filter_map(|sequence| {
            controller
                .received
                .iter()
                .find(|state| state.applied.sequence == sequence)
                .map(|state| state.write_time_ns - published[sequence as usize])
        })
        .collect();
    latencies.sort_unstable();
    let quantile = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
    println!(
        "capture → CAN write over {} set points at 100 Hz: p50 {:.3} ms p99 {:.3} ms max {:.3} ms; \
         published end_to_end (last 128): p50 {:.3} ms p99 {:.3} ms max {:.3} ms; missed cycles {}",
        latencies.len(),
        quantile(0.5) as f64 * 1e-6,
        quantile(0.99) as f64 * 1e-6,
        *latencies.last().unwrap() as f64 * 1e-6,
        last.end_to_end.p50_ns as f64 * 1e-6,
        last.end_to_end.p99_ns as f64 * 1e-6,
        last.end_to_end.max_ns as f64 * 1e-6,
        last.bus.missed_cycles,
    );
    assert!(
        latencies.len() as u64 >= STEADY - 10,
        "most set points are applied: {}",
        latencies.len()
    );
    assert!(quantile(0.5) < period, "{latencies:?}");
    assert!(last.end_to_end.p50_ns < period, "{:?}", last.end_to_end);

    let (status, stdout) = children.terminate("vservo-joints", PATIENCE);
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    println!("{}", stdout.trim());
    for amplifier in rig.drives.amplifiers {
        amplifier.shut_down().unwrap();
    }
}

/// Restart safety (docs/cell-pc.md, "Faults and recovery"): a controller keeps streaming
/// set points of its servoing session while the joint driver is killed (SIGKILL) and started
/// again; the new driver follows none of them — it holds, waiting, and the joints do not move
/// — until a session that began after it took over (the operator's next `start`), which it
/// follows at once.
#[test]
fn a_restarted_joint_driver_ignores_the_running_session_until_a_new_start() {
    const HELD_STATES: usize = 100;
    let rig = Rig::new("restart");
    let mut controller =
        Controller::open("joints-restart-controller", &rig.namespace, PATIENCE * 2);
    let mut children = Children::default();

    // The controller's stream: one set point every 10 ms of `session` (0: listen only),
    // whatever the driver does, until the states received from `from` on satisfy `until`.
    let stream_for = |controller: &mut Controller,
                      from: usize,
                      session: (u32, u64),
                      sequence: &mut u64,
                      until: &dyn Fn(&[JointState]) -> bool| {
        while !until(&controller.received[from..]) {
            if session.0 != 0 {
                *sequence += 1;
                controller.publish(session, *sequence, JOINTS, INCREMENT_RAD / 4.0);
            }
            controller.receive(Duration::from_millis(10));
        }
    };
    let stream = |state: &JointState| JointStreamState::from_code(state.stream_state);
    let fresh_after_20 = |states: &[JointState]| {
        states
            .last()
            .is_some_and(|s| s.applied.sequence >= 20 && stream(s) == Some(JointStreamState::Fresh))
    };

    // Session 7, begun once the first driver runs (its first state): it follows it.
    children.push("first driver", rig.start_driver());
    let mut sequence = 0;
    stream_for(&mut controller, 0, (0, 0), &mut sequence, &|states| {
        !states.is_empty()
    });
    controller.enable();
    let session_7 = (7, monotonic_now_ns());
    stream_for(
        &mut controller,
        0,
        session_7,
        &mut sequence,
        &fresh_after_20,
    );
    let moved = controller.last().positions[0] - rig.initial[0];
    assert!(moved > 0.001, "the first driver moved only {moved} rad");

    // SIGKILL: no controlled stop; then a new driver while session 7 streams on.
    children.kill("first driver");
    // States the first driver published before it died are not the second one's.
    controller.discard_waiting();
    children.push("vservo-joints", rig.start_driver());
    let restarted = controller.received.len();
    stream_for(
        &mut controller,
        restarted,
        session_7,
        &mut sequence,
        &|states| states.len() >= HELD_STATES,
    );
    let after_restart = &controller.received[restarted..];
    let held_at = after_restart[0].positions;
    for state in after_restart {
        assert_eq!(
            stream(state),
            Some(JointStreamState::Waiting),
            "the restarted driver took up the old session: {state:?}"
        );
        assert_eq!(state.applied.sequence, 0, "applied a set point: {state:?}");
        assert_ne!(
            state.drives_mode,
            DrivesMode::Operational as u32,
            "the restarted driver enabled the drives by itself"
        );
        for joint in 0..JOINTS {
            assert!(
                (state.positions[joint] - held_at[joint]).abs() < 1e-5,
                "joint {joint} moved before start: {} → {}",
                held_at[joint],
                state.positions[joint]
            );
        }
    }
    let held_states = after_restart.len();

    // The operator's `enable` and `start`: session 8 begins now, its sequence from 1; the
    // driver follows.
    controller.enable();
    let session_8 = (8, monotonic_now_ns());
    let mut sequence_8 = 0;
    let resumed = controller.received.len();
    stream_for(
        &mut controller,
        resumed,
        session_8,
        &mut sequence_8,
        &fresh_after_20,
    );
    let resumed_by = controller.last().positions[0] - held_at[0];
    assert!(
        resumed_by > 0.001,
        "moved only {resumed_by} rad after start"
    );
    println!(
        "restart: first driver moved {moved:.4} rad; {held_states} states held after the restart while session 7 streamed; session 8 moved {resumed_by:.4} rad"
    );

    let (status, stdout) = children.terminate("vservo-joints", PATIENCE);
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    for amplifier in rig.drives.amplifiers {
        amplifier.shut_down().unwrap();
    }
}
