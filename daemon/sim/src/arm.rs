//! A serial arm carrying the camera: DH kinematics, damped-least-squares joint increments,
//! velocity and position limits, and the amplifiers' position loops as a first-order lag.

use crate::plant::Plant;
use crate::scenario::Scenario;
use crate::{ScenarioError, SimError};
use nalgebra::{Isometry3, Vector6};
use std::path::Path;
use vservo_math::ibvs::Screw;
use vservo_math::pose::isometry_from_pose_vector;
use vservo_math::robot::{JointLag, JointVector, MAX_JOINTS, RobotConfig, RobotModel, SerialArm};

/// The arm plant: set points accumulate the increments; the joints follow them with a lag.
#[derive(Clone, Debug)]
pub struct ArmPlant {
    arm: SerialArm,
    /// `T_EC`: the camera in the end-effector frame.
    hand_eye: Isometry3<f64>,
    lag: JointLag,
    q: JointVector,
    set_point: JointVector,
    q_out: [f64; MAX_JOINTS],
}

/// Reads and checks a robot file; errors name the file and the key.
pub fn load_robot(path: &Path) -> Result<RobotModel, ScenarioError> {
    let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
        path: path.to_owned(),
        source,
    })?;
    let config: RobotConfig = toml::from_str(&text).map_err(|e| ScenarioError::Parse {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    let robot = config.validate().map_err(|e| ScenarioError::Invalid {
        path: path.to_owned(),
        field: e.path.clone(),
        reason: e.problem.to_string(),
    })?;
    Ok(robot.model)
}

impl ArmPlant {
    /// The arm of the scenario's robot file at `robot.joints_start`.
    pub fn new(arm: SerialArm, scenario: &Scenario) -> Result<Self, SimError> {
        let invalid = |field: &str, reason: String| {
            SimError::Scenario(ScenarioError::Invalid {
                path: scenario.path.clone(),
                field: field.to_owned(),
                reason,
            })
        };
        let start = scenario.file.robot.joints_start.as_deref().unwrap_or(&[]);
        if start.len() != arm.dof() {
            return Err(invalid(
                "robot.joints_start",
                format!(
                    "the arm has {} joints, {} values given",
                    arm.dof(),
                    start.len()
                ),
            ));
        }
        let mut q = JointVector::zeros();
        for (i, v) in start.iter().enumerate() {
            q[i] = *v;
        }
        arm.limits()
            .check_position(&q)
            .map_err(|e| invalid("robot.joints_start", e.to_string()))?;
        let lag = match scenario.file.robot.lag_time_constant_s {
            Some(tau) => JointLag::new(tau)
                .map_err(|e| invalid("robot.lag_time_constant_s", e.to_string()))?,
            None => *arm.lag(),
        };
        let hand_eye = scenario
            .file
            .robot
            .hand_eye
            .map_or(Isometry3::identity(), |w| {
                isometry_from_pose_vector(&Vector6::from_row_slice(&w))
            });
        let mut plant = Self {
            arm,
            hand_eye,
            lag,
            q,
            set_point: q,
            q_out: [0.0; MAX_JOINTS],
        };
        plant.publish_joints();
        Ok(plant)
    }

    fn publish_joints(&mut self) {
        for i in 0..MAX_JOINTS {
            self.q_out[i] = self.q[i];
        }
    }
}

/// Moved to `vservo_math::robot` (the controller needs it too); re-exported for callers.
pub use vservo_math::robot::camera_screw_to_end_effector;

impl Plant for ArmPlant {
    fn camera_in_world(&self) -> Isometry3<f64> {
        self.arm.forward_kinematics(&self.q) * self.hand_eye
    }

    fn command(&mut self, screw: &Screw, dt: f64) -> Result<(), SimError> {
        let screw_e = camera_screw_to_end_effector(&self.hand_eye, screw);
        let solution = self
            .arm
            .increment_from_end_effector_screw(&self.q, &screw_e, dt)
            .map_err(SimError::Kinematics)?;
        let scaled = self
            .arm
            .limits()
            .scale_to_velocity_limits(&solution.dq, dt)
            .map_err(SimError::Limits)?;
        let clamped = self
            .arm
            .limits()
            .clamp_position(&(self.set_point + scaled.dq))
            .map_err(SimError::Limits)?;
        self.set_point = clamped.q;
        self.q = self.lag.step(&self.q, &self.set_point, dt);
        self.publish_joints();
        Ok(())
    }

    fn joints(&self) -> &[f64] {
        &self.q_out[..self.arm.dof()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_math::pose::exp_twist;

    #[test]
    fn camera_screw_maps_to_the_same_rigid_motion_of_the_end_effector() {
        let hand_eye = isometry_from_pose_vector(&Vector6::new(2.0, -1.0, 5.0, 0.3, -0.2, 0.1));
        let screw_c = Vector6::new(1.0, 2.0, -0.5, 0.2, -0.4, 0.3);
        let screw_e = camera_screw_to_end_effector(&hand_eye, &screw_c);
        // Moving E by exp(screw_e·dt) must move C by exp(screw_c·dt).
        let dt = 0.01;
        let e_after = exp_twist(&screw_e, dt);
        let c_after = exp_twist(&screw_c, dt);
        let via_e = e_after * hand_eye;
        let direct = hand_eye * c_after;
        assert!((via_e.translation.vector - direct.translation.vector).norm() < 1e-9);
        assert!(via_e.rotation.angle_to(&direct.rotation) < 1e-9);
    }
}
