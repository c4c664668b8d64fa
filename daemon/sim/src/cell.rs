//! The simulated cell as a process (`vservo-sim-cell`): the arm's simulated CiA 402
//! amplifiers on a CAN bus, so that `vservo-joints` drives them exactly as it drives a real
//! cell, and the ground truth the `sim` camera renders.
//!
//! Every cycle of its own absolute-deadline timer (CLOCK_MONOTONIC) the cell reads the
//! drives' actual positions, computes the camera pose by forward kinematics × hand-eye, and
//! publishes the object in the camera frame as [`SimTruth`]. The object sits still in the
//! base frame or moves at a constant velocity. See docs/sim-cell.md.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Isometry3, Translation3, Vector3, Vector6};
use serde::Deserialize;
use vservo_can::{CanError, CanTransport, open_transport};
use vservo_joints::clock::{Clock, CycleTimer, MonotonicClock};
use vservo_joints::config::JointsConfig;
use vservo_math::pose::isometry_from_pose_vector;
use vservo_math::robot::{IkOptions, JointLag, JointVector, KinematicsError, SerialArm};
use vservo_messages::{MAX_JOINTS, MessageError, Services, SimTruth, open_node};
use vservo_runtime::{
    ConfigFileError, RealtimeConfig, SupervisionError, Supervisor, apply_realtime,
};

use crate::amplifier::cell::SimulatedJoints;
use vservo_runtime::config_file::{Overrides, ProcessFile};

/// Why the cell cannot start or ended with an error.
#[derive(Debug, thiserror::Error)]
pub enum CellError {
    #[error(transparent)]
    Config(#[from] ConfigFileError),
    #[error("CAN interface {interface:?}: {source}")]
    Can {
        interface: String,
        #[source]
        source: CanError,
    },
    #[error("simulated drive of joint {joint:?} failed: {source}")]
    Drive {
        joint: String,
        #[source]
        source: CanError,
    },
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error(transparent)]
    Supervision(#[from] SupervisionError),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    service: RawService,
    #[serde(default)]
    realtime: RealtimeConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawService {
    namespace: String,
    node_name: String,
}

impl Default for RawService {
    fn default() -> Self {
        Self {
            namespace: vservo_messages::DEFAULT_NAMESPACE.to_owned(),
            node_name: "sim-cell".to_owned(),
        }
    }
}

/// The checked configuration of the simulated cell: its process file (`config/sim-cell.toml`)
/// and the simulated cell description it names (`[sim]` of `config/cells/sim-a465.toml`).
#[derive(Debug, Clone)]
pub struct CellConfig {
    pub namespace: String,
    pub node_name: String,
    /// CAN interface of the simulated amplifiers.
    pub interface: String,
    /// Period of the truth timer (ns).
    pub period_ns: u64,
    pub arm: SerialArm,
    /// Node ids, scales and limits of the drives: the cell's, as `vservo-joints` reads them.
    pub joints: JointsConfig,
    /// `T_EC`: the camera in the end-effector (flange) frame.
    pub hand_eye: Isometry3<f64>,
    /// Each amplifier's position loop.
    pub servo: JointLag,
    /// Where the drives power on (rad), already on the drives' count grid, so the truth at
    /// start is exactly what the configuration says.
    pub start_joints: Vec<f64>,
    /// The object in the camera at start, as configured.
    pub start_object_in_camera: Isometry3<f64>,
    /// The object in the base frame at t = 0.
    pub object_in_base: Isometry3<f64>,
    /// Constant object velocity in the base frame (cm/s).
    pub object_velocity: Vector3<f64>,
    pub realtime: RealtimeConfig,
}

impl CellConfig {
    /// Reads and checks the process file `path` and the simulated cell it names, with
    /// `overrides`.
    pub fn load(path: impl AsRef<Path>, overrides: &Overrides) -> Result<Self, CellError> {
        Self::from_file(ProcessFile::read(path.as_ref(), overrides)?)
    }

    /// Parses `text` as if read from `path`.
    pub fn parse(text: &str, path: &Path, overrides: &Overrides) -> Result<Self, CellError> {
        Self::from_file(ProcessFile::parse(text, path, overrides)?)
    }

    fn from_file(file: ProcessFile<RawFile>) -> Result<Self, CellError> {
        let ProcessFile {
            document,
            file: raw,
            cell,
        } = file;
        document.check_service(&raw.service.namespace, &raw.service.node_name)?;
        if let Err((key, problem)) = raw.realtime.check() {
            return Err(document.invalid(key, problem).into());
        }
        let Some(sim) = cell.sim.clone() else {
            return Err(cell
                .invalid(
                    "sim",
                    "the simulated cell needs a cell description with a [sim] table",
                )
                .into());
        };
        let invalid = |key: &str, problem: String| cell.invalid(key, problem);
        let arm = *cell.arm();
        let joints = cell.joints.clone();
        let servo = match sim.servo_lag_s {
            Some(tau) => {
                JointLag::new(tau).map_err(|error| invalid("sim.servo_lag_s", error.to_string()))?
            }
            None => *arm.lag(),
        };
        let hand_eye = cell.hand_eye;
        let start_object_in_camera =
            isometry_from_pose_vector(&Vector6::from(sim.start.object_in_camera));
        let configured_object = sim
            .object
            .pose_in_base
            .map(|pose| isometry_from_pose_vector(&Vector6::from(pose)));

        // With the object's base pose given, the start joints are where the camera sees it at
        // `start.object_in_camera` (inverse kinematics seeded by `start.joints`).
        let mut q = joint_vector(&sim.start.joints);
        let joints_key = if let Some(object) = configured_object {
            let flange = object * start_object_in_camera.inverse() * hand_eye.inverse();
            q = arm
                .inverse_kinematics(&flange, &q, &IkOptions::default())
                .map_err(|error: KinematicsError| {
                    invalid(
                        "sim.object.pose_in_base",
                        format!(
                            "no arm pose sees the object at sim.start.object_in_camera: {error}"
                        ),
                    )
                })?;
            "sim.object.pose_in_base"
        } else {
            "sim.start.joints"
        };
        arm.limits()
            .check_position(&q)
            .map_err(|error| invalid(joints_key, error.to_string()))?;
        let mut start_joints = Vec::with_capacity(arm.dof());
        for (i, joint) in joints.joints.iter().enumerate() {
            if !(joint.lower..=joint.upper).contains(&q[i]) {
                return Err(invalid(
                    joints_key,
                    format!(
                        "joint {} at {} rad is outside {}..={} of {}",
                        joint.name,
                        q[i],
                        joint.lower,
                        joint.upper,
                        cell.robot_path.display()
                    ),
                )
                .into());
            }
            // The drives hold whole counts: start exactly on that grid.
            start_joints.push(joint.to_rad(joint.to_counts(q[i])));
        }
        let object_in_base = configured_object.unwrap_or_else(|| {
            arm.forward_kinematics(&joint_vector(&start_joints)) * hand_eye * start_object_in_camera
        });
        Ok(Self {
            namespace: raw.service.namespace,
            node_name: raw.service.node_name,
            interface: cell.interface.clone(),
            period_ns: (1e9 / sim.rate_hz).round() as u64,
            arm,
            joints,
            hand_eye,
            servo,
            start_joints,
            start_object_in_camera,
            object_in_base,
            object_velocity: Vector3::from(sim.object.velocity),
            realtime: raw.realtime,
        })
    }

    /// The object in the base frame `t_s` seconds after the cell started.
    pub fn object_in_base_at(&self, t_s: f64) -> Isometry3<f64> {
        Translation3::from(self.object_velocity * t_s) * self.object_in_base
    }

    /// The camera in the base frame at joint positions `q`: `T_BE(q)·T_EC`.
    pub fn camera_in_base(&self, q: &[f64]) -> Isometry3<f64> {
        self.arm.forward_kinematics(&joint_vector(q)) * self.hand_eye
    }

    /// The object in the camera frame at joint positions `q`, `t_s` after start.
    pub fn object_in_camera(&self, q: &[f64], t_s: f64) -> Isometry3<f64> {
        self.camera_in_base(q).inverse() * self.object_in_base_at(t_s)
    }
}

/// Joint values into the arm's fixed-size vector (entries past the slice stay zero).
fn joint_vector(q: &[f64]) -> JointVector {
    let mut v = JointVector::zeros();
    for (i, value) in q.iter().take(MAX_JOINTS).enumerate() {
        v[i] = *value;
    }
    v
}

/// `SimTruth::object_in_camera`: translation (cm) then unit quaternion `[i, j, k, w]`.
pub fn pose_array(pose: &Isometry3<f64>) -> [f64; 7] {
    let t = pose.translation.vector;
    let q = pose.rotation.coords;
    [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
}

/// The pose a `SimTruth::object_in_camera` array describes.
pub fn pose_from_array(values: &[f64; 7]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(values[0], values[1], values[2]),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            values[6], values[3], values[4], values[5],
        )),
    )
}

/// What one run did, printed by the binary at exit.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct CellStats {
    /// Truth messages published.
    pub cycles: u64,
    /// Deadlines skipped because a cycle ran late.
    pub overruns: u64,
    /// Largest wake-up delay after a deadline (ns).
    pub max_late_ns: u64,
}

impl std::fmt::Display for CellStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycles={} overruns={} max_late_us={:.1}",
            self.cycles,
            self.overruns,
            self.max_late_ns as f64 / 1e3
        )
    }
}

/// The process: the amplifiers on `config.interface` (SocketCAN) and the truth timer, until
/// SIGTERM/SIGINT.
pub fn run(
    config: &CellConfig,
    shutdown: &vservo_messages::Shutdown,
) -> Result<CellStats, CellError> {
    run_on(
        config,
        || open_transport(&config.interface),
        || shutdown.requested(),
    )
}

/// [`run`] on any transport: `open` gives one bus endpoint per drive (tests pass an
/// in-process bus); the cell stops at the first cycle where `stop()` is true.
pub fn run_on<T: CanTransport + Send + 'static>(
    config: &CellConfig,
    open: impl FnMut() -> Result<T, CanError>,
    stop: impl Fn() -> bool,
) -> Result<CellStats, CellError> {
    let mut supervisor = Supervisor::start()?;
    apply_realtime(&config.realtime);
    let (node, cleaned) = open_node(&config.node_name)?;
    if cleaned > 0 {
        tracing::info!(cleaned, "removed the resources of dead iceoryx2 nodes");
    }
    let services = Services::new(&node, &config.namespace);
    let truth_out = services.sim_truth()?.outlet()?;
    let clock = Arc::new(MonotonicClock);
    let drives = SimulatedJoints::spawn(
        &config.joints,
        &config.start_joints,
        config.servo,
        clock.clone(),
        open,
    )
    .map_err(|source| CellError::Can {
        interface: config.interface.clone(),
        source,
    })?;
    tracing::info!(
        drives = drives.amplifiers.len(),
        interface = config.interface,
        truth = truth_out.service(),
        "simulated cell running"
    );
    // Ready: the truth service is open and every simulated drive is on the bus.
    let overruns = Arc::new(AtomicU64::new(0));
    {
        let overruns = overruns.clone();
        let drives = drives.amplifiers.len();
        supervisor.ready(
            &format!(
                "simulated cell: {drives} drives on {}; publishing the truth",
                config.interface
            ),
            Box::new(move |rate| {
                format!(
                    "simulated cell: {drives} drives; {rate:.0} Hz; {} overruns",
                    overruns.load(Ordering::Relaxed)
                )
            }),
        );
    }
    let start_ns = clock.now_ns();
    let mut timer = CycleTimer::new(config.period_ns, start_ns);
    let mut stats = CellStats::default();
    let count = config.joints.joints.len();
    let mut q = [0.0; MAX_JOINTS];
    while !stop() {
        supervisor.beat();
        overruns.store(timer.overruns(), Ordering::Relaxed);
        let deadline = timer.wait(clock.as_ref());
        stats.max_late_ns = stats
            .max_late_ns
            .max(clock.now_ns().saturating_sub(deadline));
        for ((joint, amplifier), position) in config
            .joints
            .joints
            .iter()
            .zip(&drives.amplifiers)
            .zip(q.iter_mut())
        {
            *position = joint.to_rad(amplifier.status().actual);
        }
        let t_s = (deadline - start_ns) as f64 * 1e-9;
        let truth = SimTruth {
            // Periods since start: a deadline skipped under load leaves a gap, as a
            // dropped camera frame does.
            sequence: (deadline - start_ns) / config.period_ns,
            time_ns: deadline,
            object_in_camera: pose_array(&config.object_in_camera(&q[..count], t_s)),
            joint_positions: q,
            joint_count: count as u32,
            reserved: 0,
        };
        truth_out.send_copy(truth)?;
        stats.cycles += 1;
    }
    supervisor.stopping();
    stats.overruns = timer.overruns();
    let mut failure = None;
    for (joint, amplifier) in config.joints.joints.iter().zip(drives.amplifiers) {
        if let Err(source) = amplifier.shut_down() {
            failure.get_or_insert(CellError::Drive {
                joint: joint.name.clone(),
                source,
            });
        }
    }
    match failure {
        Some(error) => Err(error),
        None => Ok(stats),
    }
}
