//! A frame's inputs taken into the controller's fixed storage, and the supervision of the
//! inputs: whether the joint state, the joint driver's session and the frame let the law run.

use nalgebra::Vector2;
use vservo_math::features::ImagePoints;
use vservo_math::pbvs::pose_error;
use vservo_math::pose::isometry_from_pose_vector;
use vservo_messages::{
    DrivesMode, JointStreamState, PoseEstimate, TrackedFeatures, TrackingState, drives_mode_name,
};

use super::Controller;
use super::reason::{InputsProblem, JointsProblem, SessionProblem};

impl Controller {
    /// The joint state is usable: the arm's joint count, fresh at `now_ns`.
    pub(super) fn joints_problem(&self, now_ns: u64) -> Option<JointsProblem> {
        if !self.has_joints {
            return Some(JointsProblem::NoJointState);
        }
        if self.joints.count as usize != self.dof() {
            return Some(JointsProblem::JointCount {
                state: self.joints.count,
                arm: self.dof(),
            });
        }
        let age = now_ns.saturating_sub(self.joints.sample_time_ns);
        if age > self.stale_ns() {
            return Some(JointsProblem::Stale {
                age_ms: age as f64 * 1e-6,
            });
        }
        None
    }

    /// While servoing: whether the joint driver follows this session. A driver that still
    /// waits for a session, or has stopped the stream, a stale period after the `start` —
    /// restarted meanwhile (it refuses sessions older than itself), or stopped — moves
    /// nothing: hold, so that the operator's next `start` opens a new session.
    pub(super) fn session_problem(&self) -> Option<SessionProblem> {
        if let Some(mode) = self.drives_not_operational() {
            return Some(SessionProblem::DrivesNotOperational { mode });
        }
        let after_start = self
            .joints
            .sample_time_ns
            .saturating_sub(self.session_start_ns);
        if after_start <= self.stale_ns() {
            return None;
        }
        match JointStreamState::from_code(self.joints.stream_state) {
            Some(JointStreamState::Waiting) => Some(SessionProblem::NotFollowed),
            Some(JointStreamState::Stopped) => Some(SessionProblem::StreamStopped),
            Some(JointStreamState::Refused) => Some(SessionProblem::SetPointRefused {
                sequence: self.joints.refused_sequence,
                joint: self.joints.refused_joint + 1,
                increment: self.joints.refused_increment,
                limit: self.joints.refused_limit,
            }),
            _ => None,
        }
    }

    /// The joint driver's drives mode when it is not operational.
    pub(super) fn drives_not_operational(&self) -> Option<&'static str> {
        (self.joints.drives_mode != DrivesMode::Operational as u32)
            .then(|| drives_mode_name(self.joints.drives_mode))
    }

    /// Whether the newest frame's inputs let the law run.
    pub(super) fn inputs_problem(
        &self,
        features: &TrackedFeatures,
        pose: &PoseEstimate,
    ) -> Option<InputsProblem> {
        if features.stamp.sequence != pose.stamp.sequence {
            return Some(InputsProblem::DifferentFrames {
                features: features.stamp.sequence,
                pose: pose.stamp.sequence,
            });
        }
        let tracking = |code| {
            matches!(
                TrackingState::from_code(code),
                Some(TrackingState::Tracking | TrackingState::Coasting)
            )
        };
        if !tracking(features.tracking_state) || !tracking(pose.tracking_state) {
            return Some(InputsProblem::NotTracking(features.tracking_state));
        }
        let valid = self.points.valid_count();
        if valid < self.config.safety.min_features {
            return Some(InputsProblem::TooFewFeatures {
                valid,
                needed: self.config.safety.min_features,
            });
        }
        let c = &pose.covariance;
        let position_sigma = c[0][0].max(c[1][1]).max(c[2][2]).sqrt();
        let rotation_sigma = c[3][3].max(c[4][4]).max(c[5][5]).sqrt();
        if position_sigma.is_nan() || position_sigma > self.config.safety.max_position_sigma_cm {
            return Some(InputsProblem::PositionUncertain(position_sigma));
        }
        if rotation_sigma.is_nan() || rotation_sigma > self.config.safety.max_rotation_sigma_rad {
            return Some(InputsProblem::RotationUncertain(rotation_sigma));
        }
        None
    }

    /// Reads one frame's features and pose into the controller's fixed storage.
    pub(super) fn take_frame(&mut self, features: &TrackedFeatures, pose: &PoseEstimate) {
        let capture = features.stamp.capture_time_ns;
        if let Some(last) = self.last_capture_ns
            && capture > last
        {
            let interval = (capture - last) as f64 * 1e-9;
            self.frame_interval_s = if self.frame_interval_s == 0.0 {
                interval
            } else {
                0.9 * self.frame_interval_s + 0.1 * interval
            };
        }
        self.last_capture_ns = Some(capture);
        self.last_stamp = features.stamp;
        for (window, end) in self.latency[..2]
            .iter_mut()
            .zip([features.frame_publish_time_ns, features.publish_time_ns])
        {
            if capture > 0 && end >= capture {
                window.record(end - capture);
            }
        }
        let n = self.config.model_len;
        self.points = ImagePoints::empty(n);
        let count = (features.count as usize).min(n);
        for j in 0..n {
            self.pixels[j] = [f64::NAN; 2];
        }
        for (j, f) in features.features[..count].iter().enumerate() {
            if f.valid != 0 {
                self.points
                    .set(j, Vector2::new(f.normalised[0], f.normalised[1]));
                self.pixels[j] = f.pixel;
            }
        }
        self.features_tracking = matches!(
            TrackingState::from_code(features.tracking_state),
            Some(TrackingState::Tracking)
        );
        self.pose_valid = matches!(
            TrackingState::from_code(pose.tracking_state),
            Some(TrackingState::Tracking | TrackingState::Coasting)
        ) && pose.pose.iter().all(|v| v.is_finite());
        if self.pose_valid {
            self.pose = isometry_from_pose_vector(&pose.pose.into());
            let e = pose_error(&self.pose, &self.task.goal().pose);
            self.pose_error = e.into();
        }
        let mut squared = 0.0;
        for j in 0..n {
            if self.points.valid[j] {
                let du = self.pixels[j][0] - self.goal_pixels[j][0];
                let dv = self.pixels[j][1] - self.goal_pixels[j][1];
                squared += du * du + dv * dv;
            }
        }
        self.feature_error_norm = squared.sqrt();
    }
}
