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
use std::time::{Duration, Instant};

use vservo_can::{ShmBusMember, bus_path};
use vservo_joints::clock::MonotonicClock;
use vservo_joints::config::JointsConfig;
use vservo_math::robot::JointLag;
use vservo_messages::{
    JointSetpoint, JointState, JointStreamState, Services, Shutdown, Stamp, Wake, monotonic_now_ns,
    open_node, wait, waitset,
};
use vservo_sim::amplifier::cell::SimulatedJoints;

/// Only reached when the exchange is broken; never an assertion on timing.
const PATIENCE: Duration = Duration::from_secs(60);
const SET_POINTS: u64 = 20;
const INCREMENT_RAD: f64 = 0.0025;
/// Stream supervision of the test configuration (cycles of 10 ms).
const STALE_CYCLES: u64 = 30;
const JOINTS: usize = 5;

/// crs-a255.toml with time-outs that survive a loaded two-core machine, and the process file
/// naming it (relative path) on the user-space bus `bus`.
fn write_config(directory: &Path, bus: &str) -> PathBuf {
    let original = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/joints/crs-a255.toml");
    let mut text = std::fs::read_to_string(&original).unwrap();
    for (from, to) in [
        ("tpdo_window_ms = 5", "tpdo_window_ms = 200".to_owned()),
        (
            "drive_consumer_ms = 150",
            "drive_consumer_ms = 2000".to_owned(),
        ),
        (
            "master_consumer_ms = 150",
            "master_consumer_ms = 2000".to_owned(),
        ),
        ("stale_cycles = 5", format!("stale_cycles = {STALE_CYCLES}")),
        ("stop_after_ms = 200", "stop_after_ms = 500".to_owned()),
    ] {
        assert!(text.contains(from), "{original:?} has no `{from}`");
        text = text.replace(from, &to);
    }
    std::fs::create_dir_all(directory.join("joints")).unwrap();
    std::fs::write(directory.join("joints/a255.toml"), text).unwrap();
    let process = format!(
        "joints = \"joints/a255.toml\"\n\
         [service]\nnamespace = \"overridden-by-the-option\"\n\
         [bus]\ninterface = \"user:{bus}\"\n"
    );
    let path = directory.join("joints.toml");
    std::fs::write(&path, process).unwrap();
    path
}

/// One test's user-space bus, namespace, configuration files and simulated amplifiers (at mid
/// range), ready for a `vservo-joints` on that bus.
struct Rig {
    bus: String,
    namespace: String,
    directory: PathBuf,
    config_path: PathBuf,
    joints_config: JointsConfig,
    initial: Vec<f64>,
    drives: SimulatedJoints,
}

impl Rig {
    fn new(name: &str) -> Self {
        let id = std::process::id();
        let bus = format!("joints-{name}-{id}");
        let directory = std::env::temp_dir().join(format!("vservo-joints-{name}-{id}"));
        let config_path = write_config(&directory, &bus);
        let joints_config = JointsConfig::load(&directory.join("joints/a255.toml")).unwrap();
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
            namespace: format!("vservo-test-joints-{name}-{id}"),
            bus,
            directory,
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

fn terminate(child: &Child) {
    // SAFETY: kill(2) on a child this test started.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
}

/// Waits for `child` to exit (SIGKILL and panic after the patience).
fn exit_of(mut child: Child) -> (std::process::ExitStatus, String) {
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
            panic!("vservo-joints did not exit after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Kills the child if the test fails half-way.
struct KillOnDrop(Option<Child>);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Some(child) = &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

#[test]
fn joint_process_follows_set_points_stops_on_a_stale_stream_and_exits_on_sigterm() {
    let rig = Rig::new("process");
    let Rig {
        ref bus,
        ref namespace,
        ref directory,
        ref joints_config,
        ref initial,
        ..
    } = rig;
    let (node, _) = open_node("joints-test-controller").expect("node");
    let services = Services::new(&node, namespace);
    let states = services.joint_states().unwrap().inlet().unwrap();
    let set_points = services.joint_setpoints().unwrap().outlet().unwrap();
    let shutdown = Shutdown::install().unwrap();
    let waitset = waitset().unwrap();
    let _states_guard = waitset.attach_notification(&states.listener).unwrap();
    let _signal_guard = waitset.attach_notification(&shutdown).unwrap();
    let mut joints = KillOnDrop(Some(rig.start_driver()));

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
    assert_eq!(first.count, JOINTS as u32);
    assert_eq!(
        JointStreamState::from_code(first.stream_state),
        Some(JointStreamState::Waiting)
    );
    for joint in 0..JOINTS {
        assert!(
            (first.positions[joint] - initial[joint]).abs() < 1e-4,
            "joint {joint}"
        );
    }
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
            count: JOINTS as u32,
            ..JointSetpoint::default()
        };
        set_point.increments[..JOINTS].fill(INCREMENT_RAD);
        set_points.send_copy(set_point).unwrap();
    };
    let mut sent = 0;
    while sent < SET_POINTS {
        if received.last().unwrap().applied.sequence == sent {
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
    assert_eq!(fresh.end_to_end.samples, SET_POINTS);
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
            .all(|s| *s == JointStreamState::Fresh)
    );

    // The increments are integrated into the goal, so the joints moved by their full sum
    // (the command arrives well within the stale limit; the servo lag has settled by now).
    let settled = received.len() + 20;
    while received.len() < settled {
        next(&mut received);
    }
    let at_stop = *received.last().unwrap();
    let expected = SET_POINTS as f64 * INCREMENT_RAD;
    for joint in 0..JOINTS {
        let moved = at_stop.positions[joint] - initial[joint];
        assert!(
            (moved - expected).abs() < 1e-4,
            "joint {joint} moved {moved} rad, increments sum to {expected}"
        );
        assert_eq!(at_stop.fault_bits[joint], 0);
    }

    // After the stop a set point is ignored: the joints do not move.
    publish(SET_POINTS + 1);
    let later = received.len() + 20;
    while received.len() < later {
        next(&mut received);
    }
    let ignored = *received.last().unwrap();
    assert_eq!(ignored.applied.sequence, SET_POINTS);
    assert_eq!(
        JointStreamState::from_code(ignored.stream_state),
        Some(JointStreamState::Stopped)
    );
    for joint in 0..JOINTS {
        assert!((ignored.positions[joint] - at_stop.positions[joint]).abs() < 1e-5);
    }

    // SIGTERM: a controlled stop, exit 0; the drives still hold, enabled, where it left them.
    let child = joints.0.take().unwrap();
    terminate(&child);
    let (status, stdout) = exit_of(child);
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    assert!(stdout.contains("vservo-joints: cycles="), "{stdout}");
    for (joint, amplifier) in rig.drives.amplifiers.into_iter().enumerate() {
        let status = amplifier.status();
        let actual = joints_config.joints[joint].to_rad(status.actual);
        assert!(
            (actual - at_stop.positions[joint]).abs() < 1e-4,
            "joint {joint}"
        );
        amplifier.shut_down().unwrap();
    }
    assert!(
        !bus_path(bus).exists(),
        "the last member removed the bus file"
    );
    let _ = std::fs::remove_dir_all(directory);
}

/// A bad process file: one line naming the file and key on stderr, exit code 1.
#[test]
fn a_bad_config_is_one_line_and_exit_1() {
    let directory = std::env::temp_dir().join(format!("vservo-joints-bad-{}", std::process::id()));
    std::fs::create_dir_all(&directory).unwrap();
    let path = directory.join("joints.toml");
    std::fs::write(
        &path,
        "joints = \"nowhere.toml\"\n[bus]\ninterface = \"user:x\"\n[realtime]\npriority = 200\n",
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
    let _ = std::fs::remove_dir_all(&directory);
}

/// Set points at the camera's steady 100 Hz, as the controller publishes them: the process
/// runs its cycle on their arrival, so capture → CAN write (the `end_to_end` it publishes) is
/// the wake-up and the RPDO writes, not the wait for a free-running timer. Figures printed;
/// the assertion (p50 below half a period) stays robust on a loaded machine.
#[test]
fn steady_set_points_are_written_within_a_fraction_of_a_period() {
    const STEADY: u64 = 150;
    let rig = Rig::new("steady");
    let Rig {
        ref namespace,
        ref directory,
        ref joints_config,
        ..
    } = rig;
    let period = joints_config.cycle_ns();

    let (node, _) = open_node("joints-steady-controller").expect("node");
    let services = Services::new(&node, namespace);
    let states = services.joint_states().unwrap().inlet().unwrap();
    let set_points = services.joint_setpoints().unwrap().outlet().unwrap();
    let mut joints = KillOnDrop(Some(rig.start_driver()));
    let mut received: Vec<JointState> = Vec::new();
    let collect = |received: &mut Vec<JointState>| {
        while let Some(sample) = states.subscriber.receive().unwrap() {
            received.push(*sample.payload());
        }
    };
    let start = Instant::now();
    while received.is_empty() {
        assert!(start.elapsed() < PATIENCE, "no joint states");
        std::thread::sleep(Duration::from_millis(2));
        collect(&mut received);
    }

    let clock = MonotonicClock;
    let mut next = monotonic_now_ns() + 4_300_000;
    let mut published = vec![0u64; STEADY as usize + 1];
    for sequence in 1..=STEADY {
        vservo_joints::clock::Clock::sleep_until_ns(&clock, next);
        let now = monotonic_now_ns();
        let mut set_point = JointSetpoint {
            stamp: Stamp {
                sequence,
                capture_time_ns: now,
            },
            setpoint_sequence: sequence,
            publish_time_ns: now,
            count: JOINTS as u32,
            ..JointSetpoint::default()
        };
        set_point.increments[..JOINTS].fill(INCREMENT_RAD / 5.0);
        set_points.send_copy(set_point).unwrap();
        published[sequence as usize] = now;
        next += period;
        collect(&mut received);
    }
    let settle = Instant::now();
    while received.last().unwrap().applied.sequence != STEADY {
        assert!(
            settle.elapsed() < PATIENCE,
            "the last set point was never applied"
        );
        std::thread::sleep(Duration::from_millis(2));
        collect(&mut received);
    }
    let last = *received.last().unwrap();
    let mut latencies: Vec<u64> = (2..=STEADY)
        .filter_map(|sequence| {
            received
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
    assert!(quantile(0.5) < period / 2, "{latencies:?}");
    assert!(last.end_to_end.p50_ns < period / 2, "{:?}", last.end_to_end);

    let child = joints.0.take().unwrap();
    terminate(&child);
    let (status, stdout) = exit_of(child);
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    println!("{}", stdout.trim());
    for amplifier in rig.drives.amplifiers {
        amplifier.shut_down().unwrap();
    }
    let _ = std::fs::remove_dir_all(directory);
}

/// Restart safety (docs/operations.md, "Faults and recovery"): a controller keeps streaming
/// set points of its servoing session while the joint driver is killed (SIGKILL) and started
/// again; the new driver follows none of them — it holds, waiting, and the joints do not move
/// — until a session that began after it took over (the operator's next `start`), which it
/// follows at once.
#[test]
fn a_restarted_joint_driver_ignores_the_running_session_until_a_new_start() {
    const HELD_STATES: usize = 100;
    let rig = Rig::new("restart");
    let Rig {
        ref namespace,
        ref directory,
        ref initial,
        ..
    } = rig;

    let (node, _) = open_node("joints-restart-controller").expect("node");
    let services = Services::new(&node, namespace);
    let states = services.joint_states().unwrap().inlet().unwrap();
    let set_points = services.joint_setpoints().unwrap().outlet().unwrap();
    let shutdown = Shutdown::install().unwrap();
    let waitset = waitset().unwrap();
    let _states_guard = waitset.attach_notification(&states.listener).unwrap();
    let _signal_guard = waitset.attach_notification(&shutdown).unwrap();
    let start_driver = || rig.start_driver();

    // The controller's stream: one set point every 10 ms, whatever the driver does.
    let publish = |session: u32, session_start_ns: u64, sequence: u64| {
        let now = monotonic_now_ns();
        let mut set_point = JointSetpoint {
            stamp: Stamp {
                sequence,
                capture_time_ns: now,
            },
            setpoint_sequence: sequence,
            publish_time_ns: now,
            count: JOINTS as u32,
            session,
            session_start_ns,
            ..JointSetpoint::default()
        };
        set_point.increments[..JOINTS].fill(INCREMENT_RAD / 4.0);
        set_points.send_copy(set_point).unwrap();
    };
    let started = Instant::now();
    // Session 0: listen only.
    let stream_for = |received: &mut Vec<JointState>,
                      session: u32,
                      session_start_ns: u64,
                      sequence: &mut u64,
                      until: &dyn Fn(&[JointState]) -> bool| {
        while !until(received) {
            assert!(
                started.elapsed() < PATIENCE * 2,
                "stuck: {:?}",
                received.last()
            );
            if session != 0 {
                *sequence += 1;
                publish(session, session_start_ns, *sequence);
            }
            if let Wake::Shutdown = wait(
                &waitset,
                &[&states.listener],
                &shutdown,
                Duration::from_millis(10),
            )
            .unwrap()
            {
                panic!("the test itself was interrupted");
            }
            while let Some(sample) = states.subscriber.receive().unwrap() {
                received.push(*sample.payload());
            }
        }
    };
    let stream = |state: &JointState| JointStreamState::from_code(state.stream_state);

    // Session 7, begun once the first driver runs (its first state): it follows it.
    let mut first = KillOnDrop(Some(start_driver()));
    let mut sequence = 0;
    let mut received = Vec::new();
    stream_for(&mut received, 0, 0, &mut sequence, &|states| {
        !states.is_empty()
    });
    let session_7_start = monotonic_now_ns();
    stream_for(
        &mut received,
        7,
        session_7_start,
        &mut sequence,
        &|states| {
            states.last().is_some_and(|s| {
                s.applied.sequence >= 20 && stream(s) == Some(JointStreamState::Fresh)
            })
        },
    );
    let moved = received.last().unwrap().positions[0] - initial[0];
    assert!(moved > 0.001, "the first driver moved only {moved} rad");

    // SIGKILL: no controlled stop; then a new driver while session 7 streams on.
    let mut child = first.0.take().unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    // States the first driver published before it died are not the second one's.
    while states.subscriber.receive().unwrap().is_some() {}
    let mut second = KillOnDrop(Some(start_driver()));
    let mut after_restart = Vec::new();
    stream_for(
        &mut after_restart,
        7,
        session_7_start,
        &mut sequence,
        &|states| states.len() >= HELD_STATES,
    );
    let held_at = after_restart[0].positions;
    for state in &after_restart {
        assert_eq!(
            stream(state),
            Some(JointStreamState::Waiting),
            "the restarted driver took up the old session: {state:?}"
        );
        assert_eq!(state.applied.sequence, 0, "applied a set point: {state:?}");
        for joint in 0..JOINTS {
            assert!(
                (state.positions[joint] - held_at[joint]).abs() < 1e-5,
                "joint {joint} moved before start: {} → {}",
                held_at[joint],
                state.positions[joint]
            );
        }
    }

    // The operator's `start`: session 8 begins now, its sequence from 1; the driver follows.
    let session_8_start = monotonic_now_ns();
    let mut sequence_8 = 0;
    let mut resumed = Vec::new();
    stream_for(
        &mut resumed,
        8,
        session_8_start,
        &mut sequence_8,
        &|states| {
            states.last().is_some_and(|s| {
                s.applied.sequence >= 20 && stream(s) == Some(JointStreamState::Fresh)
            })
        },
    );
    let resumed_by = resumed.last().unwrap().positions[0] - held_at[0];
    assert!(
        resumed_by > 0.001,
        "moved only {resumed_by} rad after start"
    );
    println!(
        "restart: first driver moved {moved:.4} rad; {} states held after the restart while session 7 streamed; session 8 moved {resumed_by:.4} rad",
        after_restart.len()
    );

    let child = second.0.take().unwrap();
    terminate(&child);
    let (status, stdout) = exit_of(child);
    assert!(status.success(), "vservo-joints: {status:?} {stdout}");
    for amplifier in rig.drives.amplifiers {
        amplifier.shut_down().unwrap();
    }
    let _ = std::fs::remove_dir_all(directory);
}
