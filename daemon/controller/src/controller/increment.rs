//! One law screw turned into the joint increment to publish: camera screw → base screw →
//! DLS joint increment, then the safety chain of [`crate::safety`] (singularity slow-down,
//! velocity limits, position margins, acceleration limit), each scaling the whole increment.

use vservo_math::ibvs::Screw;
use vservo_math::robot::{
    JointVector, camera_screw_to_end_effector, conditioning, damped_least_squares,
    end_effector_screw_to_base, scale_linear_rows,
};

use super::reason::Reason;
use super::{Controller, SafetyReport};
use crate::safety::{limit_acceleration, margin_factor, singularity_factor};

impl Controller {
    /// The safety chain for one law screw; an error is a reason to stop. A fault (measured
    /// joints out of range, a drive's fault bits, no kinematic solution) enters Fault and
    /// gives a zero increment.
    pub(super) fn servo_increment(&mut self, screw_c: &Screw) -> Result<JointVector, Reason> {
        let arm = &self.config.arm;
        let safety = &self.config.safety;
        let period = self.config.period_s;
        let q = self.measured_joints();
        if let Err(e) = arm.limits().check_position(&q) {
            self.fault(Reason::MeasuredJoints(e));
            return Ok(JointVector::zeros());
        }
        if let Some(drive) = self.joints.fault_bits[..arm.dof()]
            .iter()
            .position(|b| *b != 0)
        {
            self.fault(Reason::DriveFault {
                drive: drive + 1,
                bits: self.joints.fault_bits[drive],
            });
            return Ok(JointVector::zeros());
        }
        let (t_be, jacobian) = arm.forward_kinematics_and_jacobian(&q);
        let scaled = scale_linear_rows(&jacobian, safety.characteristic_length_cm);
        let condition_number = conditioning(&scaled, arm.dof()).condition_number;
        let slow = singularity_factor(
            condition_number,
            safety.singularity_slowdown,
            safety.singularity_halt,
        );
        self.report = SafetyReport {
            condition_number,
            singularity_factor: slow,
            velocity_factor: 1.0,
            margin_factor: 1.0,
            acceleration_limited: false,
        };
        if slow == 0.0 {
            return Err(Reason::Singularity {
                condition_number,
                halt: safety.singularity_halt,
            });
        }
        let screw_e = camera_screw_to_end_effector(&self.config.hand_eye, screw_c);
        let screw_b = end_effector_screw_to_base(&t_be.rotation, &screw_e);
        let solution =
            match damped_least_squares(&jacobian, arm.dof(), &(screw_b * period), arm.damping()) {
                Ok(solution) => solution,
                Err(e) => {
                    self.fault(Reason::Kinematics(e));
                    return Ok(JointVector::zeros());
                }
            };
        let dq = solution.dq * slow;
        let velocity = match arm
            .limits()
            .scale_to_velocity_limits(&dq, period * safety.velocity_scale)
        {
            Ok(velocity) => velocity,
            Err(e) => {
                self.fault(Reason::Limits(e));
                return Ok(JointVector::zeros());
            }
        };
        self.report.velocity_factor = velocity.factor;
        let margin = margin_factor(
            &self.q_command,
            &velocity.dq,
            arm.limits(),
            safety.position_margin_rad,
            &self.config.max_acceleration,
            period,
        );
        self.report.margin_factor = margin;
        let (limited, changed) = limit_acceleration(
            &self.previous,
            &(velocity.dq * margin),
            &self.config.max_acceleration,
            period,
            arm.dof(),
        );
        self.report.acceleration_limited = changed;
        // The acceleration fallback may turn the direction: the margin has the last word.
        let last = margin_factor(
            &self.q_command,
            &limited,
            arm.limits(),
            safety.position_margin_rad,
            &self.config.max_acceleration,
            period,
        );
        Ok(limited * last)
    }
}
