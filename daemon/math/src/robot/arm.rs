//! Serial revolute arm from a standard (distal) Denavit–Hartenberg table.
//!
//! Link i's frame follows from link i−1's by
//!
//! ```text
//! T_i(q_i) = Rz(q_i + theta_offset_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i)
//! ```
//!
//! so joint i turns about the z-axis of frame i−1 (frame 0 = the arm's base frame). The full
//! chain is `T_BE(q) = base · T_1(q_1) ··· T_n(q_n) · flange`, with `base` the pose of frame 0
//! in the robot base/world frame {B} and `flange` the tool (end-effector {E}) frame in the last
//! link frame. Lengths in cm, angles in rad.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use super::dls::{Damping, DlsSolution, damped_least_squares};
use super::error::{KinematicsError, ModelError, Problem};
use super::lag::JointLag;
use super::limits::{JointLimit, JointLimits};
use super::{Jacobian, JointVector, MAX_JOINTS, Screw};

/// One row of a standard DH table (cm, rad).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct DhLink {
    pub a: f64,
    pub alpha: f64,
    pub d: f64,
    pub theta_offset: f64,
}

impl DhLink {
    /// `Rz(q + offset)·Tz(d)·Tx(a)·Rx(alpha)` as a rigid transform.
    pub fn transform(&self, q: f64) -> Isometry3<f64> {
        let theta = q + self.theta_offset;
        let (s, c) = theta.sin_cos();
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.alpha);
        Isometry3::from_parts(Translation3::new(self.a * c, self.a * s, self.d), rotation)
    }

    fn validate(&self, joint: usize) -> Result<(), ModelError> {
        for (field, value) in [
            ("a", self.a),
            ("alpha", self.alpha),
            ("d", self.d),
            ("theta_offset", self.theta_offset),
        ] {
            if !value.is_finite() {
                return Err(ModelError::joint(joint, field, Problem::NotFinite));
            }
        }
        Ok(())
    }
}

/// A joint of the arm: its DH row and its limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmJoint {
    pub dh: DhLink,
    pub limit: JointLimit,
}

/// Options of the iterative inverse kinematics ([`SerialArm::inverse_kinematics`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkOptions {
    pub max_iterations: usize,
    pub position_tolerance_cm: f64,
    pub rotation_tolerance_rad: f64,
    /// Largest joint step per iteration (rad), keeps the Newton steps in the linear region.
    pub max_step_rad: f64,
    pub damping: Damping,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            position_tolerance_cm: 1e-9,
            rotation_tolerance_rad: 1e-11,
            max_step_rad: 0.2,
            damping: Damping::Adaptive {
                max: 0.05,
                threshold: 0.05,
            },
        }
    }
}

/// A serial arm of up to [`MAX_JOINTS`] revolute joints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SerialArm {
    links: [DhLink; MAX_JOINTS],
    limits: JointLimits,
    dof: usize,
    base: Isometry3<f64>,
    flange: Isometry3<f64>,
    lag: JointLag,
    damping: Damping,
}

impl SerialArm {
    /// An arm with identity base and flange, no servo lag and the default damping.
    pub fn new(joints: &[ArmJoint]) -> Result<Self, ModelError> {
        if joints.is_empty() {
            return Err(ModelError::arm("joints", Problem::NoJoints));
        }
        if joints.len() > MAX_JOINTS {
            return Err(ModelError::arm(
                "joints",
                Problem::TooManyJoints {
                    count: joints.len(),
                    max: MAX_JOINTS,
                },
            ));
        }
        let n = joints.len();
        let mut links = [DhLink::default(); MAX_JOINTS];
        let mut limits = [JointLimit {
            lower: 0.0,
            upper: 0.0,
            max_velocity: 0.0,
        }; MAX_JOINTS];
        for (i, joint) in joints.iter().enumerate() {
            joint.dh.validate(i)?;
            joint.limit.validate(i)?;
            links[i] = joint.dh;
            limits[i] = joint.limit;
        }
        let limits = JointLimits::new(&limits[..n])?;
        Ok(Self {
            links,
            limits,
            dof: n,
            base: Isometry3::identity(),
            flange: Isometry3::identity(),
            lag: JointLag::NONE,
            damping: Damping::default(),
        })
    }

    pub fn with_base(mut self, base: Isometry3<f64>) -> Self {
        self.base = base;
        self
    }

    pub fn with_flange(mut self, flange: Isometry3<f64>) -> Self {
        self.flange = flange;
        self
    }

    pub fn with_lag(mut self, lag: JointLag) -> Self {
        self.lag = lag;
        self
    }

    pub fn with_damping(mut self, damping: Damping) -> Self {
        self.damping = damping;
        self
    }

    pub fn dof(&self) -> usize {
        self.dof
    }

    pub fn links(&self) -> &[DhLink] {
        &self.links[..self.dof]
    }

    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    pub fn base(&self) -> &Isometry3<f64> {
        &self.base
    }

    pub fn flange(&self) -> &Isometry3<f64> {
        &self.flange
    }

    pub fn lag(&self) -> &JointLag {
        &self.lag
    }

    pub fn damping(&self) -> &Damping {
        &self.damping
    }

    /// `T_BE(q)`: the end-effector (flange/tool) pose in the base frame.
    pub fn forward_kinematics(&self, q: &JointVector) -> Isometry3<f64> {
        let mut t = self.base;
        for i in 0..self.dof {
            t *= self.links[i].transform(q[i]);
        }
        t * self.flange
    }

    /// The geometric Jacobian in the base frame at the end-effector origin: column i is
    /// `[z_{i−1} × (p_E − p_{i−1}); z_{i−1}]`, rows `[linear (cm/rad); angular (rad/rad)]`.
    /// Columns past the arm's joints are zero.
    pub fn jacobian(&self, q: &JointVector) -> Jacobian {
        self.forward_kinematics_and_jacobian(q).1
    }

    /// `T_BE(q)` and the base-frame Jacobian from one pass over the chain.
    pub fn forward_kinematics_and_jacobian(&self, q: &JointVector) -> (Isometry3<f64>, Jacobian) {
        let mut axes = [Vector3::zeros(); MAX_JOINTS];
        let mut origins = [Point3::origin(); MAX_JOINTS];
        let mut t = self.base;
        for i in 0..self.dof {
            axes[i] = t.rotation * Vector3::z();
            origins[i] = Point3::from(t.translation.vector);
            t *= self.links[i].transform(q[i]);
        }
        let t_be = t * self.flange;
        let p_e = Point3::from(t_be.translation.vector);
        let mut j = Jacobian::zeros();
        for i in 0..self.dof {
            let linear = axes[i].cross(&(p_e - origins[i]));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&axes[i]);
        }
        (t_be, j)
    }

    /// Joint increments for an end-effector velocity screw `[v_E; ω_E]` given in the
    /// end-effector frame (cm/s, rad/s), held over `period_s` (15.19/15.25):
    /// `Δq = DLS(J, blockdiag(R_BE, R_BE)·[v_E; ω_E]·T)`. For a 5-axis arm this is the
    /// least-squares motion; the part of the screw it cannot make is left out.
    pub fn increment_from_end_effector_screw(
        &self,
        q: &JointVector,
        screw_e: &Screw,
        period_s: f64,
    ) -> Result<DlsSolution, KinematicsError> {
        let (t_be, j) = self.forward_kinematics_and_jacobian(q);
        let screw_b = end_effector_screw_to_base(&t_be.rotation, screw_e);
        self.solve(&j, &screw_b, period_s)
    }

    /// As [`Self::increment_from_end_effector_screw`] with the screw already in the base frame
    /// (linear velocity of the end-effector origin and angular velocity, both in {B}).
    pub fn increment_from_base_screw(
        &self,
        q: &JointVector,
        screw_b: &Screw,
        period_s: f64,
    ) -> Result<DlsSolution, KinematicsError> {
        let j = self.jacobian(q);
        self.solve(&j, screw_b, period_s)
    }

    fn solve(
        &self,
        j: &Jacobian,
        screw_b: &Screw,
        period_s: f64,
    ) -> Result<DlsSolution, KinematicsError> {
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(KinematicsError::NonPositivePeriod { period_s });
        }
        damped_least_squares(j, self.dof, &(screw_b * period_s), &self.damping)
    }

    /// Joint positions that put the end-effector at `target`, by damped Newton iterations
    /// from `seed` (a configuration-time helper, e.g. to derive a scenario's start joints).
    /// The target must be reachable; for a 5-axis arm the orientation must be one it can
    /// make. Joint limits are not enforced here: check the result with [`JointLimits`].
    pub fn inverse_kinematics(
        &self,
        target: &Isometry3<f64>,
        seed: &JointVector,
        options: &IkOptions,
    ) -> Result<JointVector, KinematicsError> {
        let mut q = *seed;
        let mut position_error_cm = f64::INFINITY;
        let mut rotation_error_rad = f64::INFINITY;
        for _ in 0..options.max_iterations {
            let (t, j) = self.forward_kinematics_and_jacobian(&q);
            let dp = target.translation.vector - t.translation.vector;
            let dr = (target.rotation * t.rotation.inverse()).scaled_axis();
            position_error_cm = dp.norm();
            rotation_error_rad = dr.norm();
            if !(position_error_cm.is_finite() && rotation_error_rad.is_finite()) {
                return Err(KinematicsError::NonFiniteInput);
            }
            if position_error_cm <= options.position_tolerance_cm
                && rotation_error_rad <= options.rotation_tolerance_rad
            {
                return Ok(q);
            }
            let error = Screw::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let mut dq = damped_least_squares(&j, self.dof, &error, &options.damping)?.dq;
            let largest = dq.amax();
            if largest > options.max_step_rad {
                dq *= options.max_step_rad / largest;
            }
            q += dq;
        }
        Err(KinematicsError::NotConverged {
            position_error_cm,
            rotation_error_rad,
        })
    }
}

/// `blockdiag(R_BE, R_BE) · [v_E; ω_E]`: an end-effector-frame screw expressed in {B}.
pub fn end_effector_screw_to_base(r_be: &UnitQuaternion<f64>, screw_e: &Screw) -> Screw {
    let v = r_be * screw_e.fixed_rows::<3>(0).into_owned();
    let w = r_be * screw_e.fixed_rows::<3>(3).into_owned();
    Screw::new(v.x, v.y, v.z, w.x, w.y, w.z)
}

/// The end-effector screw (E frame) that moves the camera, mounted at `T_EC = (R, t)`, with
/// the camera screw (C frame): `ω_E = R·ω_C`, `v_E = R·v_C − ω_E × t`.
pub fn camera_screw_to_end_effector(hand_eye: &Isometry3<f64>, screw_c: &Screw) -> Screw {
    let r = hand_eye.rotation;
    let t = hand_eye.translation.vector;
    let w_e = r * screw_c.fixed_rows::<3>(3).into_owned();
    let v_c_in_e = r * screw_c.fixed_rows::<3>(0).into_owned();
    // The end-effector origin is at −t from the camera: v_E = v_C + ω × (−t).
    let v_e = v_c_in_e - w_e.cross(&t);
    Screw::new(v_e.x, v_e.y, v_e.z, w_e.x, w_e.y, w_e.z)
}

/// The inverse of [`camera_screw_to_end_effector`]: the camera screw (C frame) an
/// end-effector screw (E frame) makes, `ω_C = Rᵀ·ω_E`, `v_C = Rᵀ·(v_E + ω_E × t)`.
pub fn end_effector_screw_to_camera(hand_eye: &Isometry3<f64>, screw_e: &Screw) -> Screw {
    let r_inv = hand_eye.rotation.inverse();
    let t = hand_eye.translation.vector;
    let w_e = screw_e.fixed_rows::<3>(3).into_owned();
    let v_e = screw_e.fixed_rows::<3>(0).into_owned();
    let w_c = r_inv * w_e;
    let v_c = r_inv * (v_e + w_e.cross(&t));
    Screw::new(v_c.x, v_c.y, v_c.z, w_c.x, w_c.y, w_c.z)
}

/// `blockdiag(R_BEᵀ, R_BEᵀ) · [v_B; ω_B]`: a base-frame screw expressed in {E}.
pub fn base_screw_to_end_effector(r_be: &UnitQuaternion<f64>, screw_b: &Screw) -> Screw {
    end_effector_screw_to_base(&r_be.inverse(), screw_b)
}
