//! The state machine (docs/controller.md): Idle → Servoing on `start`; Servoing → Stopping
//! on `stop` or a safety reason, Stopping → Idle or Holding once at rest; Fault on a fault,
//! left by `fault-reset` at rest. One step per frame, a tick when no frame came, and the
//! outputs they publish.

use vservo_math::robot::{JointVector, base_screw_to_end_effector, end_effector_screw_to_camera};
use vservo_math::servo::{Estimate, LawKind, ServoTask};
use vservo_messages::{
    CameraVelocity, ControllerState, DrivesMode, JointSetpoint, PoseEstimate, Stamp,
    TrackedFeatures,
};

use super::reason::{Reason, Refusal};
use super::requests::Command;
use super::status::state_name;
use super::{Controller, Output};
use crate::safety::decelerate;

impl Controller {
    pub(super) fn transition(&mut self, to: ControllerState, reason: Reason) {
        tracing::info!(
            from = state_name(self.state),
            to = state_name(to),
            reason = %reason,
            "controller state"
        );
        self.state = to;
        self.last_reason = reason;
    }

    /// Starts a controlled stop that ends in `ends_in`.
    fn begin_stop(&mut self, reason: Reason, ends_in: ControllerState) {
        self.stop_ends_in = ends_in;
        self.transition(ControllerState::Stopping, reason);
    }

    /// Enters Fault (e.g. the process saw a peer die in a way it cannot recover from);
    /// the increments still ramp down within the acceleration limit.
    pub fn fault(&mut self, reason: Reason) {
        if self.state != ControllerState::Fault {
            self.transition(ControllerState::Fault, reason);
        }
    }

    /// Carries out one command, or refuses it.
    pub fn command(&mut self, command: Command, now_ns: u64) -> Result<(), Refusal> {
        match command {
            Command::Status => Ok(()),
            Command::Start(law) => self.start_servoing(law, now_ns),
            Command::Stop => {
                match self.state {
                    ControllerState::Servoing => {
                        self.begin_stop(Reason::OperatorStop, ControllerState::Idle)
                    }
                    ControllerState::Stopping => self.stop_ends_in = ControllerState::Idle,
                    ControllerState::Holding => {
                        self.transition(ControllerState::Idle, Reason::OperatorStop)
                    }
                    ControllerState::Idle | ControllerState::Fault => {}
                }
                Ok(())
            }
            Command::FaultReset => match self.state {
                ControllerState::Fault if self.previous.iter().any(|v| *v != 0.0) => {
                    Err(Refusal::StillDecelerating)
                }
                ControllerState::Fault => {
                    self.transition(ControllerState::Idle, Reason::FaultReset);
                    Ok(())
                }
                _ => Ok(()),
            },
            Command::Retarget(goal) => {
                let (goal, kind) = self.validate_goal(&goal, now_ns)?;
                self.task.set_goal(goal);
                self.goal_kind = kind;
                self.update_goal_pixels();
                tracing::info!(
                    kind = ?kind,
                    state = state_name(self.state),
                    "goal accepted"
                );
                Ok(())
            }
        }
    }

    fn start_servoing(&mut self, law: Option<LawKind>, now_ns: u64) -> Result<(), Refusal> {
        match self.state {
            ControllerState::Fault => return Err(Refusal::InFault(self.last_reason)),
            ControllerState::Stopping => return Err(Refusal::StillStopping),
            _ => {}
        }
        if let Some(kind) = law
            && kind != self.task.kind()
        {
            let goal = *self.task.goal();
            self.task = ServoTask::new(kind, &self.config.laws, goal, self.config.model());
        }
        if self.state == ControllerState::Servoing {
            return Ok(());
        }
        if let Some(problem) = self.joints_problem(now_ns) {
            return Err(problem.into());
        }
        if let Some(mode) = self.drives_not_operational() {
            let action = match DrivesMode::from_code(self.joints.drives_mode) {
                Some(DrivesMode::Fault) => "vservoctl fault-reset, then enable",
                Some(DrivesMode::NotReferenced) => "vservoctl home, then enable",
                _ => "vservoctl enable first",
            };
            return Err(Refusal::DrivesNotEnabled { mode, action });
        }
        let frame_age = self
            .last_capture_ns
            .map_or(u64::MAX, |c| now_ns.saturating_sub(c));
        if frame_age > self.stale_ns() {
            return Err(Refusal::NoRecentFrame);
        }
        if !self.pose_valid || self.points.valid_count() < self.config.safety.min_features {
            return Err(Refusal::FeaturesLost {
                valid: self.points.valid_count(),
                needed: self.config.safety.min_features,
            });
        }
        self.q_command = self.measured_joints();
        self.previous = JointVector::zeros();
        self.task.reset();
        self.session = new_session(self.session, now_ns);
        self.session_start_ns = now_ns;
        self.transition(
            ControllerState::Servoing,
            Reason::OperatorStart(self.task.kind()),
        );
        Ok(())
    }

    /// One frame: the law (when servoing), the safety chain, and the output to publish.
    /// `features` and `pose` must be of the same frame; the joint state is the newest one
    /// given to [`Self::observe_joints`].
    pub fn step(
        &mut self,
        features: &TrackedFeatures,
        pose: &PoseEstimate,
        now_ns: u64,
    ) -> &Output {
        self.take_frame(features, pose);
        let mut dq = JointVector::zeros();
        if self.state == ControllerState::Servoing {
            if let Some(reason) = self
                .joints_problem(now_ns)
                .map(Reason::from)
                .or_else(|| self.session_problem().map(Reason::from))
                .or_else(|| self.inputs_problem(features, pose).map(Reason::from))
            {
                self.begin_stop(reason, ControllerState::Holding);
            } else {
                let estimate = Estimate {
                    pose: self.pose,
                    object_velocity: pose.object_velocity.into(),
                    object_velocity_sigma: self.config.object_velocity_sigma,
                };
                match self.task.compute(&estimate, &self.points) {
                    Ok(screw) => match self.servo_increment(&screw) {
                        Ok(increment) => dq = increment,
                        Err(reason) => self.begin_stop(reason, ControllerState::Holding),
                    },
                    Err(error) => self.begin_stop(Reason::Law(error), ControllerState::Holding),
                }
            }
        }
        if matches!(
            self.state,
            ControllerState::Stopping | ControllerState::Fault
        ) {
            dq = self.stopping_increment();
        }
        self.emit(dq, self.last_stamp, now_ns);
        &self.output
    }

    /// Called when the wait timed out (no frame): detects stale inputs while servoing and
    /// keeps a controlled stop going at the loop period. Returns an output to publish, if any.
    pub fn tick(&mut self, now_ns: u64) -> Option<&Output> {
        if self.state == ControllerState::Servoing {
            let frame_age = self
                .last_capture_ns
                .map_or(u64::MAX, |c| now_ns.saturating_sub(c));
            if frame_age > self.stale_ns() {
                self.begin_stop(
                    Reason::StaleInputs {
                        no_frame_for_ms: frame_age.min(u64::MAX / 2) as f64 * 1e-6,
                    },
                    ControllerState::Holding,
                );
            } else if let Some(reason) = self
                .joints_problem(now_ns)
                .map(Reason::from)
                .or_else(|| self.session_problem().map(Reason::from))
            {
                self.begin_stop(reason, ControllerState::Holding);
            }
        }
        let moving = self.previous.iter().any(|v| *v != 0.0);
        let due = now_ns.saturating_sub(self.last_output_ns) >= self.period_ns() * 9 / 10;
        if matches!(
            self.state,
            ControllerState::Stopping | ControllerState::Fault
        ) && due
            && (moving || self.state == ControllerState::Stopping)
        {
            let dq = self.stopping_increment();
            self.emit(dq, self.last_stamp, now_ns);
            return Some(&self.output);
        }
        None
    }

    /// How long the process may sleep without data: one period during a stop ramp; while
    /// servoing, until the newest frame turns stale (so the stop starts on time); otherwise
    /// the stale time-out.
    pub fn wait_timeout(&self, now_ns: u64) -> core::time::Duration {
        let ns = match self.state {
            ControllerState::Stopping | ControllerState::Fault => self.period_ns(),
            ControllerState::Servoing => self.last_capture_ns.map_or(self.period_ns(), |c| {
                (c + self.stale_ns() + 1)
                    .saturating_sub(now_ns)
                    .clamp(1, self.stale_ns())
            }),
            ControllerState::Idle | ControllerState::Holding => self.stale_ns(),
        };
        core::time::Duration::from_nanos(ns)
    }

    /// One period of the controlled stop; finishing it ends the stop.
    fn stopping_increment(&mut self) -> JointVector {
        let dq = decelerate(
            &self.previous,
            &self.config.max_acceleration,
            self.config.period_s,
            self.dof(),
        );
        if self.state == ControllerState::Stopping && dq.iter().all(|v| *v == 0.0) {
            let to = self.stop_ends_in;
            let reason = self.last_reason;
            self.transition(to, reason);
            self.task.reset();
        }
        dq
    }

    /// Publishes `dq`: the set point, the commanded goal, and the camera screw it makes.
    fn emit(&mut self, dq: JointVector, stamp: Stamp, now_ns: u64) {
        let dof = self.dof();
        let period = self.config.period_s;
        self.previous = dq;
        self.q_command += dq;
        self.setpoint_sequence += 1;
        let mut increments = [0.0; vservo_messages::MAX_JOINTS];
        increments[..dof].copy_from_slice(&dq.as_slice()[..dof]);
        self.output.setpoint = JointSetpoint {
            stamp,
            setpoint_sequence: self.setpoint_sequence,
            publish_time_ns: 0,
            count: dof as u32,
            session: self.session,
            session_start_ns: self.session_start_ns,
            period_ns: (period * 1e9).round() as u64,
            increments,
        };
        let mut screw = [0.0; 6];
        if self.has_joints && dq.iter().any(|v| *v != 0.0) {
            let (t_be, jacobian) = self
                .config
                .arm
                .forward_kinematics_and_jacobian(&self.measured_joints());
            let screw_b = jacobian * dq / period;
            let screw_e = base_screw_to_end_effector(&t_be.rotation, &screw_b);
            let screw_c = end_effector_screw_to_camera(&self.config.hand_eye, &screw_e);
            screw = screw_c.into();
        }
        self.output.camera_velocity = CameraVelocity {
            stamp,
            publish_time_ns: 0,
            screw,
            period_s: period,
        };
        self.last_output_ns = now_ns;
    }
}

/// A session id for a `start` at `now_ns`: non-zero and different from `previous` (a
/// restarted controller, which starts from 0, gets a different one from its predecessor's
/// with overwhelming probability, since it derives from the clock).
fn new_session(previous: u32, now_ns: u64) -> u32 {
    let candidate = ((now_ns / 1_000) as u32).max(1);
    if candidate == previous {
        candidate.wrapping_add(1).max(1)
    } else {
        candidate
    }
}
