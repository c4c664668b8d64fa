//! Arm kinematics for the visual loop: a serial revolute arm from a standard DH table, its
//! forward kinematics `T_BE(q)` and base-frame geometric Jacobian, joint increments from a
//! Cartesian velocity screw by damped least squares (chapter 15.19/15.25), conditioning
//! measures, joint limits, the joint-servo lag, and the robot-file types.
//!
//! Fixed-size storage throughout: joint vectors are [`JointVector`] (6 entries, the unused ones
//! zero) and Jacobians are 6×6 with zero columns past the arm's [`SerialArm::dof`], so nothing
//! in the per-frame path allocates. Lengths in cm, angles in rad; screws are `[v; ω]`.
//!
//! # The chapter's start pose on the shipped arms
//!
//! Camera = flange (hand-eye identity) at (33.02, −2.64, 30.38) cm in the base frame, 30 cm
//! above the object at (33.02, −2.64, 0.38), z_E pointing straight down and x_E along the arm's
//! horizontal radial direction, i.e. `R_BE = Rz(q1)·Rx(π)` with `q1 = atan2(−2.64, 33.02)`.
//! Elbow-up solutions (checked by `tests/robot_kinematics.rs`):
//!
//! | arm | joints_start (rad) |
//! |---|---|
//! | `crs-a255.toml` | [−0.0797818382, −0.4549422506, −0.0712258099, 0.5261680605, 0.0] |
//! | `crs-a465.toml` | [−0.0797818382, −0.3406548877, −0.4620178002, 0.0, 0.8026726879, 0.0] |
//!
//! At the A255 start the waist and tool-roll axes are both vertical and the shoulder, elbow and
//! wrist-pitch axes are horizontal and perpendicular to the arm's plane, so the one screw the
//! five joints cannot make is a pure rotation about the horizontal radial axis, which is the
//! flange (camera) x-axis. Translations and rotations about y_E and z_E are exact.

mod arm;
mod config;
mod dls;
mod error;
mod free;
mod lag;
mod limits;

use nalgebra::{SMatrix, SVector};

pub use arm::{
    ArmJoint, DhLink, IkOptions, SerialArm, base_screw_to_end_effector,
    camera_screw_to_end_effector, end_effector_screw_to_base, end_effector_screw_to_camera,
};
pub use config::{
    DampingConfig, JointConfig, ModelKind, PoseConfig, Robot, RobotConfig, RobotModel,
};
pub use dls::{
    Conditioning, Damping, DlsSolution, conditioning, damped_least_squares, scale_linear_rows,
    singular_values,
};
pub use error::{ConfigError, KinematicsError, LimitError, ModelError, Problem};
pub use free::integrate_end_effector_screw;
pub use lag::JointLag;
pub use limits::{JointLimit, JointLimits, PositionClamp, VelocityScaled};

/// Most joints an arm may have.
pub const MAX_JOINTS: usize = 6;

/// Joint positions or increments (rad); entries past the arm's dof are zero.
pub type JointVector = SVector<f64, MAX_JOINTS>;

/// Geometric Jacobian, rows `[linear; angular]`, one column per joint (unused columns zero).
pub type Jacobian = SMatrix<f64, 6, MAX_JOINTS>;

/// A velocity screw `[v; ω]` (cm/s, rad/s) or, times a period, a displacement `[ΔT; Δθ]`.
pub type Screw = SVector<f64, 6>;
