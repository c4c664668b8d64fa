//! The simulated cell on the in-process user bus: its amplifiers are brought up and driven by
//! the real CiA 402 master (`vservo-joints`), and its ground truth follows the drives.
// Joint indices address several parallel arrays (config, truth, driver states) at once.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector3};
use vservo_can::{CanError, UserBus, UserBusMember};
use vservo_joints::MAX_JOINTS;
use vservo_joints::clock::MonotonicClock;
use vservo_joints::driver::{JointDriver, JointStates, SetPoint};
use vservo_joints::master::{Master, MasterMode};
use vservo_messages::{Inlet, Services, SimTruth, open_node};
use vservo_sim::cell::{CellConfig, CellError, CellStats, pose_from_array, run_on};
use vservo_test_support::unique_name;

const PATIENCE: Duration = Duration::from_secs(20);

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
}

/// The shipped configuration with the overrides `set` (`--set` arguments).
fn config(set: &[String]) -> Result<CellConfig, CellError> {
    let overrides = vservo_runtime::Overrides {
        cell: None,
        set: set.iter().map(|text| text.parse().unwrap()).collect(),
    };
    CellConfig::load(config_dir().join("sim-cell.toml"), &overrides)
}

fn in_namespace(namespace: &str) -> String {
    format!("service.namespace={namespace}")
}

struct RunningCell {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Result<CellStats, CellError>>,
}

impl RunningCell {
    fn start(config: CellConfig, bus: &UserBus) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (bus, stop) = (bus.clone(), stop.clone());
            std::thread::spawn(move || {
                run_on(
                    &config,
                    || Ok::<_, CanError>(bus.join()),
                    || stop.load(Ordering::SeqCst),
                )
            })
        };
        Self { stop, thread }
    }

    fn finish(self) -> CellStats {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.join().unwrap().unwrap()
    }
}

fn next_truth(inlet: &Inlet<SimTruth, ()>) -> SimTruth {
    let start = Instant::now();
    loop {
        if let Some(sample) = inlet.subscriber.receive().unwrap() {
            return *sample.payload();
        }
        assert!(start.elapsed() < PATIENCE, "no truth within {PATIENCE:?}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

fn drain(inlet: &Inlet<SimTruth, ()>, into: &mut Vec<SimTruth>) {
    while let Some(sample) = inlet.subscriber.receive().unwrap() {
        into.push(*sample.payload());
    }
}

fn translation_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
}

fn rotation_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    a.rotation.angle_to(&b.rotation)
}

/// The object's base pose implied by one truth: `T_BE(q)·T_EC·T_CO`.
fn object_in_base(config: &CellConfig, truth: &SimTruth) -> Isometry3<f64> {
    let q = &truth.joint_positions[..truth.joint_count as usize];
    config.camera_in_base(q) * pose_from_array(&truth.object_in_camera)
}

/// One bus cycle with a set point towards `goal`, as the visual loop sends every frame.
fn track(driver: &mut JointDriver<UserBusMember>, goal: &[f64]) -> JointStates {
    let states = *driver.states();
    let config = driver.master().config();
    let mut increments = [0.0; MAX_JOINTS];
    // Spread over enough cycles to be within every joint's velocity limit.
    let mut cycles: f64 = 1.0;
    for joint in 0..states.joints {
        // Increments add to where the driver's goal is going (docs/joints.md).
        increments[joint] = goal[joint] - (states.goal[joint] + states.remaining[joint]);
        let per_cycle = config.joints[joint].max_velocity * config.cycle_s();
        cycles = cycles.max((increments[joint].abs() / per_cycle).ceil());
    }
    let capture_time_ns = driver.now_ns();
    driver.submit(SetPoint {
        session: 0,
        session_start_ns: 0,
        sequence: states.last_sequence.map_or(1, |s| s + 1),
        capture_time_ns,
        span_ns: cycles as u64 * config.cycle_ns(),
        increments,
    });
    *driver.cycle().unwrap()
}

#[test]
fn the_truth_follows_the_drives_moved_by_the_joint_master() {
    let namespace = unique_name("sim-cell", "follows");
    let config = config(&[in_namespace(&namespace)]).unwrap();
    let (node, _) = open_node("sim-cell-test-follows").unwrap();
    let services = Services::new(&node, &namespace);
    let inlet = services.sim_truth().unwrap().inlet().unwrap();
    let bus = UserBus::new();
    // The master's endpoint first, so it sees every boot-up.
    let master_bus = bus.join();
    let cell = RunningCell::start(config.clone(), &bus);

    // At start: the configured pose, the drives at the configured joints.
    let first = next_truth(&inlet);
    let start_pose = pose_from_array(&first.object_in_camera);
    assert!(
        translation_error(&start_pose, &config.start_object_in_camera) < 1e-6,
        "{start_pose}"
    );
    assert!(rotation_error(&start_pose, &config.start_object_in_camera) < 1e-9);
    assert_eq!(first.joint_count, 6);
    for joint in 0..6 {
        assert!((first.joint_positions[joint] - config.start_joints[joint]).abs() < 1e-12);
    }

    let mut joints = config.joints.clone();
    // Wall-clock windows, generous for a loaded host (the TPDO window is only waited out
    // when a TPDO is late; a descheduled drive thread must not look like a lost drive).
    joints.timeouts.tpdo_window_ms = 50;
    joints.timeouts.sdo_ms = 500;
    joints.heartbeat.drive_consumer_ms = 1000;
    joints.heartbeat.master_consumer_ms = 1000;
    let mut master = Master::bring_up(joints, master_bus, Box::new(MonotonicClock)).unwrap();
    master.run_until_enabled().unwrap();
    let mut driver = JointDriver::new(master);
    assert_eq!(driver.states().mode, MasterMode::Operational);

    // Tool roll only: the camera turns about its own optical axis, on which the object sits,
    // so the object stays at (0, 0, 30) and turns by the same angle about z.
    let roll = 0.3;
    let mut goal = config.start_joints.clone();
    goal[5] += roll;
    // 1.2 s of cycles: the move and the servo lag's settling.
    let cycles = (1.2 / driver.master().config().cycle_s()).ceil() as usize;
    for _ in 0..cycles {
        let states = track(&mut driver, &goal);
        assert_eq!(states.fault, None, "{states:?}");
    }
    drain(&inlet, &mut Vec::new());
    let rolled = next_truth(&inlet);
    assert!(
        (rolled.joint_positions[5] - goal[5]).abs() < 2e-5,
        "{:?}",
        rolled.joint_positions
    );
    let rolled_pose = pose_from_array(&rolled.object_in_camera);
    assert!(
        (rolled_pose.translation.vector - Vector3::new(0.0, 0.0, 30.0)).norm() < 1e-6,
        "{rolled_pose}"
    );
    let angle = rolled_pose.rotation.angle();
    assert!((angle - roll).abs() < 2e-5, "turned by {angle}");
    let axis = rolled_pose.rotation.axis().unwrap();
    assert!(axis.z.abs() > 1.0 - 1e-9, "axis {axis:?}");

    // Every joint: each truth during the motion is the forward kinematics of its own joint
    // positions (the object stays put in the base frame), and the camera view changes.
    let goal: Vec<f64> = config
        .start_joints
        .iter()
        .zip([0.1, -0.08, 0.06, 0.1, -0.1, 0.3])
        .map(|(q, dq)| q + dq)
        .collect();
    let mut truths = Vec::new();
    for _ in 0..150 {
        let states = track(&mut driver, &goal);
        assert_eq!(states.fault, None, "{states:?}");
        drain(&inlet, &mut truths);
    }
    assert!(truths.len() > 50, "{} truths in 1.5 s", truths.len());
    for truth in &truths {
        let base = object_in_base(&config, truth);
        assert!(
            translation_error(&base, &config.object_in_base) < 1e-9,
            "{truth:?}"
        );
        assert!(
            rotation_error(&base, &config.object_in_base) < 1e-9,
            "{truth:?}"
        );
    }
    let last = truths.last().unwrap();
    let states = *driver.states();
    for joint in 0..6 {
        assert!(
            (last.joint_positions[joint] - goal[joint]).abs() < 2e-5,
            "joint {joint}"
        );
        assert_eq!(
            last.joint_positions[joint], states.position[joint],
            "joint {joint}"
        );
    }
    let moved = pose_from_array(&last.object_in_camera);
    assert!(translation_error(&moved, &start_pose) > 1.0, "{moved}");

    let stats = cell.finish();
    assert!(stats.cycles >= truths.len() as u64);
}

#[test]
fn a_moving_target_moves_at_the_configured_velocity() {
    let namespace = unique_name("sim-cell", "moving");
    let velocity = Vector3::new(2.0, -1.0, 0.5);
    let config = config(&[
        in_namespace(&namespace),
        format!(
            "cell.sim.object.velocity=[{}, {}, {}]",
            velocity.x, velocity.y, velocity.z
        ),
    ])
    .unwrap();
    assert_eq!(config.object_velocity, velocity);
    let (node, _) = open_node("sim-cell-test-moving").unwrap();
    let services = Services::new(&node, &namespace);
    let inlet = services.sim_truth().unwrap().inlet().unwrap();
    let bus = UserBus::new();
    let cell = RunningCell::start(config.clone(), &bus);
    let mut truths = vec![next_truth(&inlet)];
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(500) {
        drain(&inlet, &mut truths);
        std::thread::sleep(Duration::from_millis(2));
    }
    let stats = cell.finish();
    assert!(truths.len() >= 20, "{} truths in 0.5 s", truths.len());
    let period = config.period_ns;
    assert_eq!(period, 10_000_000);
    for pair in truths.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        assert!(b.sequence > a.sequence);
        // Absolute deadlines: the time stamps are the cell's deadlines, whole periods apart.
        assert_eq!(
            b.time_ns - a.time_ns,
            (b.sequence - a.sequence) * period,
            "{a:?} {b:?}"
        );
        let dt = (b.time_ns - a.time_ns) as f64 * 1e-9;
        let moved = object_in_base(&config, b).translation.vector
            - object_in_base(&config, a).translation.vector;
        assert!(
            (moved - velocity * dt).norm() < 1e-9,
            "moved {moved} in {dt} s"
        );
        let turned = rotation_error(&object_in_base(&config, a), &object_in_base(&config, b));
        assert!(turned < 1e-9);
    }
    // The drives stay where they powered on (nobody enabled them).
    for truth in &truths {
        assert_eq!(&truth.joint_positions[..6], &config.start_joints[..]);
    }
    assert!(stats.cycles >= truths.len() as u64);
}

#[test]
fn the_start_joints_follow_from_the_object_pose_by_inverse_kinematics() {
    let shipped = config(&[]).unwrap();
    let base = vservo_math::pose::pose_vector_from_isometry(&shipped.object_in_base);
    let by_ik = config(&[
        format!(
            "cell.sim.object.pose_in_base=[{}, {}, {}, {}, {}, {}]",
            base[0], base[1], base[2], base[3], base[4], base[5]
        ),
        // A seed near, not at, the solution: it picks the elbow-up, wrist-not-flipped branch.
        "cell.sim.start.joints=[0.0, -0.3, -0.5, 0.05, 0.7, 0.05]".into(),
    ])
    .unwrap();
    for joint in 0..6 {
        assert!(
            (by_ik.start_joints[joint] - shipped.start_joints[joint]).abs() < 1e-5,
            "joint {joint}: {} vs {}",
            by_ik.start_joints[joint],
            shipped.start_joints[joint]
        );
    }
    // On the drives' count grid (1e-5 rad) the start view is W0 within a few µm.
    let seen = by_ik.object_in_camera(&by_ik.start_joints, 0.0);
    assert!(
        translation_error(&seen, &by_ik.start_object_in_camera) < 1e-3,
        "{seen}"
    );
    assert!(rotation_error(&seen, &by_ik.start_object_in_camera) < 1e-4);
}

#[test]
fn configuration_errors_name_the_key() {
    let error_of = |set: &str| {
        let error = config(&[set.to_owned()]).unwrap_err();
        vservo_runtime::shell::error_chain(&error)
    };
    let error = error_of("cell.sim.start.joints=[0.0, 0.0]");
    assert!(
        error.contains("sim.start.joints") && error.contains("needs 6"),
        "{error}"
    );
    let error = error_of("cell.sim.start.joints[1]=-1.9");
    assert!(error.contains("sim.start.joints"), "{error}");
    let error = error_of("cell.sim.start.object_in_camera=[0.0, 0.0, -30.0, 0.0, 0.0, 0.0]");
    assert!(
        error.contains("sim.start.object_in_camera") && error.contains("Z"),
        "{error}"
    );
    let error = error_of("cell.sim.rate_hz=0.0");
    assert!(error.contains("sim.rate_hz"), "{error}");
    let error = error_of("cell.sim.servo_lag_s=-1.0");
    assert!(error.contains("sim.servo_lag_s"), "{error}");
    let robot = config_dir().join("robots/crs-a255.toml");
    let error = error_of(&format!("cell.robot={robot:?}"));
    assert!(
        error.contains("drives.joints") && error.contains("5 joints"),
        "{error}"
    );
    let error = error_of("cell.robot=\"missing.toml\"");
    assert!(error.contains("missing.toml"), "{error}");
    let error = error_of("cell.sim.speed=3");
    assert!(error.contains("speed"), "{error}");
    let error = error_of("cell.sim.object.pose_in_base=[500.0, 0.0, 0.0, 0.0, 0.0, 0.0]");
    assert!(error.contains("sim.object.pose_in_base"), "{error}");
    // A process file naming a cell without the simulation's truth.
    let overrides = vservo_runtime::Overrides {
        cell: Some(config_dir().join("cells/crs-a465.toml")),
        set: Vec::new(),
    };
    let error = CellConfig::load(config_dir().join("sim-cell.toml"), &overrides).unwrap_err();
    assert!(error.to_string().contains("`sim`"), "{error}");
}
