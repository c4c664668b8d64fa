//! A kinematic cell for in-process controller tests: the A465 with the joint driver's goal
//! accumulating the increments and the joints following with the arm's servo lag, the object
//! fixed in the base frame, and a perfect tracker (features and pose from the true relative
//! pose, in the messages the real tracker publishes).

#![allow(dead_code, reason = "each test file uses a different part")]

use std::path::Path;

use nalgebra::{Isometry3, Vector2, Vector6};
use vservo_controller::{Controller, ControllerConfig};
use vservo_math::pose::{isometry_from_pose_vector, pose_vector_from_isometry};
use vservo_math::robot::{JointLag, JointVector};
use vservo_messages::{
    DrivesMode, Feature, JointSetpoint, JointState, JointStreamState, OperatorCommand,
    OperatorRequest, PoseEstimate, Stamp, TrackedFeatures, TrackingState,
};

/// The A465's start joints: camera 30 cm above the object, looking down.
pub const JOINTS_START: [f64; 6] = [
    -0.0797818382,
    -0.3406548877,
    -0.4620178002,
    0.0,
    0.8026726879,
    0.0,
];

/// The seed general-motion goal (scenario seed-general / a465-general).
pub const SEED_GOAL: [f64; 6] = [0.5, -0.5, 35.0, -0.3, 0.3, 0.0];

pub fn shipped_config() -> ControllerConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/controller.toml");
    ControllerConfig::load(path, &Default::default())
        .expect("the shipped controller config is valid")
}

pub fn joints(values: &[f64]) -> JointVector {
    let mut q = JointVector::zeros();
    q.as_mut_slice()[..values.len()].copy_from_slice(values);
    q
}

pub struct Cell {
    pub config: ControllerConfig,
    lag: JointLag,
    /// Actual joint positions.
    pub q: JointVector,
    /// The joint driver's goal.
    pub goal: JointVector,
    pub object_in_base: Isometry3<f64>,
    pub sequence: u64,
    pub now_ns: u64,
    /// Features the tracker reports as missing.
    pub hidden: [bool; 8],
    pub tracking_state: TrackingState,
    pub position_sigma_cm: f64,
}

impl Cell {
    /// The arm at `q0`, the object at `start` (W) in front of the camera.
    pub fn new(config: &ControllerConfig, q0: &[f64], start: [f64; 6]) -> Self {
        let q = joints(q0);
        let camera = config.arm.forward_kinematics(&q) * config.hand_eye;
        Self {
            config: config.clone(),
            lag: *config.arm.lag(),
            q,
            goal: q,
            object_in_base: camera * isometry_from_pose_vector(&Vector6::from(start)),
            sequence: 1,
            now_ns: 1_000_000_000,
            hidden: [false; 8],
            tracking_state: TrackingState::Tracking,
            position_sigma_cm: 0.01,
        }
    }

    pub fn at_start(config: &ControllerConfig) -> Self {
        Self::new(config, &JOINTS_START, [0.0, 0.0, 30.0, 0.0, 0.0, 0.0])
    }

    pub fn period_ns(&self) -> u64 {
        (self.config.period_s * 1e9) as u64
    }

    /// The object in the camera frame now.
    pub fn truth(&self) -> Isometry3<f64> {
        (self.config.arm.forward_kinematics(&self.q) * self.config.hand_eye).inverse()
            * self.object_in_base
    }

    /// The tracker's messages for the current frame.
    pub fn frame(&self) -> (TrackedFeatures, PoseEstimate) {
        let truth = self.truth();
        let stamp = Stamp {
            sequence: self.sequence,
            capture_time_ns: self.now_ns,
        };
        let mut features = TrackedFeatures {
            stamp,
            frame_publish_time_ns: self.now_ns + 100_000,
            publish_time_ns: self.now_ns + 400_000,
            tracking_state: self.tracking_state as u32,
            count: self.config.model_len as u32,
            ..TrackedFeatures::default()
        };
        for (j, p) in self.config.model().iter().enumerate() {
            let pc = truth * p;
            let x = Vector2::new(pc.x / pc.z, pc.y / pc.z);
            let uv = self.config.camera.pixel_from_normalised(&x);
            let visible = pc.z > 0.0 && self.config.camera.in_image(&uv, 0.0) && !self.hidden[j];
            features.features[j] = Feature {
                pixel: [uv.x, uv.y],
                normalised: [x.x, x.y],
                valid: u32::from(visible),
                ..Feature::default()
            };
        }
        let w = pose_vector_from_isometry(&truth);
        let mut covariance = [[0.0; 6]; 6];
        for (i, row) in covariance.iter_mut().enumerate() {
            row[i] = if i < 3 {
                self.position_sigma_cm.powi(2)
            } else {
                1e-6
            };
        }
        let pose = PoseEstimate {
            stamp,
            frame_publish_time_ns: features.frame_publish_time_ns,
            publish_time_ns: features.publish_time_ns,
            tracking_state: self.tracking_state as u32,
            features_used: features.count,
            pose: w.into(),
            covariance,
            object_velocity: [0.0; 6],
        };
        (features, pose)
    }

    pub fn joint_state(&self) -> JointState {
        let mut positions = [0.0; 6];
        positions.copy_from_slice(&self.q.as_slice()[..6]);
        JointState {
            sample_time_ns: self.now_ns,
            count: self.config.arm.dof() as u32,
            // This cell's driver follows every set point it is given.
            stream_state: JointStreamState::Fresh as u32,
            // Enabled by the operator.
            drives_mode: DrivesMode::Operational as u32,
            positions,
            ..JointState::default()
        }
    }

    /// The joint driver takes the set point; one period passes.
    pub fn apply(&mut self, setpoint: &JointSetpoint) {
        for i in 0..setpoint.count as usize {
            self.goal[i] += setpoint.increments[i];
        }
        self.advance();
    }

    /// One period passes without a set point.
    pub fn advance(&mut self) {
        self.q = self.lag.step(&self.q, &self.goal, self.config.period_s);
        self.now_ns += self.period_ns();
        self.sequence += 1;
    }

    /// One full frame: joint state, features and pose in, set point applied. Returns it.
    pub fn cycle(&mut self, controller: &mut Controller) -> JointSetpoint {
        controller.observe_joints(&self.joint_state());
        let (features, pose) = self.frame();
        let setpoint = controller.step(&features, &pose, self.now_ns).setpoint;
        self.apply(&setpoint);
        setpoint
    }

    /// |t − t*| (cm) and |θu| (rad) of the true pose against `goal` (W*).
    pub fn error(&self, goal: &[f64; 6]) -> (f64, f64) {
        let e = vservo_math::pbvs::pose_error(
            &self.truth(),
            &isometry_from_pose_vector(&Vector6::from(*goal)),
        );
        (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm())
    }
}

pub fn request(command: OperatorCommand) -> OperatorRequest {
    OperatorRequest {
        command: command as u32,
        ..OperatorRequest::default()
    }
}

/// Asserts the per-joint velocity and acceleration limits between two increments.
pub fn assert_within_limits(config: &ControllerConfig, previous: &[f64; 6], now: &[f64; 6]) {
    let t = config.period_s;
    for i in 0..config.arm.dof() {
        let vmax = config.arm.limits().max_velocity()[i] * config.safety.velocity_scale;
        assert!(
            now[i].abs() <= vmax * t * (1.0 + 1e-9),
            "joint {i}: increment {} beyond the velocity limit {}",
            now[i],
            vmax * t
        );
        let step = (now[i] - previous[i]).abs();
        let amax = config.max_acceleration[i] * t * t;
        assert!(
            step <= amax * (1.0 + 1e-9) + 1e-15,
            "joint {i}: increment change {step} beyond the acceleration limit {amax}"
        );
    }
}
