//! The checks a retarget's goal passes before it is taken: the whole object in view at the
//! goal, and the goal reachable from the measured joints (docs/controller.md, "retarget").

use nalgebra::{Isometry3, Point2};
use thiserror::Error;
use vservo_math::MAX_FEATURES;
use vservo_math::pnp::{PnpError, PnpOptions, pose_from_points};
use vservo_math::pose::isometry_from_pose_vector;
use vservo_math::robot::{IkOptions, KinematicsError};
use vservo_math::servo::Goal;
use vservo_messages::GoalKind;

use super::Controller;
use super::reason::JointsProblem;
use super::requests::GoalRequest;

/// Why a retarget's goal is refused.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum GoalRefusal {
    #[error("teach needs all {needed} features tracked, {tracked} are")]
    TeachIncomplete { needed: usize, tracked: usize },
    #[error("goal pose is not finite")]
    PoseNotFinite,
    #[error("{given} goal features given, the object has {object}")]
    FeatureCount { given: usize, object: usize },
    /// A goal pixel is not finite or not `margin` px inside the image.
    #[error(
        "out of view: goal feature {feature} at ({u:.1}, {v:.1}) px is not {margin} px inside the image"
    )]
    GoalFeatureOutOfView {
        feature: usize,
        u: f64,
        v: f64,
        margin: f64,
    },
    #[error("goal features fit no object pose: {0:?}")]
    NoPoseFits(PnpError),
    #[error("out of view: feature {feature} is behind the camera at the goal")]
    BehindCamera { feature: usize },
    /// At the goal pose a feature images at (u, v), not `margin` px inside the image.
    #[error("out of view: feature {feature} images at ({u:.0}, {v:.0}) px, not {margin} px inside")]
    OutOfView {
        feature: usize,
        u: f64,
        v: f64,
        margin: f64,
    },
    #[error("cannot check reachability: {0}")]
    ReachabilityUnknown(JointsProblem),
    #[error("cannot check reachability: no pose estimate of the object")]
    NoPoseEstimate,
    /// The inverse kinematics found no joints for the goal.
    #[error("unreachable goal: {0}")]
    Unreachable(KinematicsError),
    /// The joints of the goal lie outside `[lower, upper]`, the range minus the margin
    /// (`joint` counts from 1).
    #[error(
        "unreachable goal: joint {joint} would be at {at:.3} rad, outside [{lower:.3}, {upper:.3}] with margin"
    )]
    JointOutOfRange {
        joint: usize,
        at: f64,
        lower: f64,
        upper: f64,
    },
}

impl Controller {
    /// Checks a retarget: in view at the goal, and reachable from the measured joints.
    pub(super) fn validate_goal(
        &self,
        request: &GoalRequest,
        now_ns: u64,
    ) -> Result<(Goal, GoalKind), GoalRefusal> {
        let model = self.config.model();
        let n = model.len();
        match request {
            GoalRequest::Teach => {
                if !(self.features_tracking && self.pose_valid) || self.points.valid_count() < n {
                    return Err(GoalRefusal::TeachIncomplete {
                        needed: n,
                        tracked: self.points.valid_count(),
                    });
                }
                let mut goal = Goal::from_pose(self.pose, model);
                goal.features = self.points;
                Ok((goal, GoalKind::Teach))
            }
            GoalRequest::Pose(w) => {
                if !w.iter().all(|v| v.is_finite()) {
                    return Err(GoalRefusal::PoseNotFinite);
                }
                let pose = isometry_from_pose_vector(&(*w).into());
                self.check_in_view(&pose)?;
                self.check_reachable(&pose, now_ns)?;
                Ok((Goal::from_pose(pose, model), GoalKind::Pose))
            }
            GoalRequest::Features(pixels, count) => {
                if *count != n {
                    return Err(GoalRefusal::FeatureCount {
                        given: *count,
                        object: n,
                    });
                }
                let margin = self.config.retarget.view_margin_px;
                let mut image = [Point2::origin(); MAX_FEATURES];
                for j in 0..n {
                    let uv = Point2::new(pixels[j][0], pixels[j][1]);
                    if !(uv.x.is_finite()
                        && uv.y.is_finite()
                        && self.config.camera.in_image(&uv, margin))
                    {
                        return Err(GoalRefusal::GoalFeatureOutOfView {
                            feature: j,
                            u: uv.x,
                            v: uv.y,
                            margin,
                        });
                    }
                    image[j] = Point2::from(self.config.camera.normalised_from_pixel(&uv));
                }
                let solution = pose_from_points(model, &image[..n], &PnpOptions::default())
                    .map_err(GoalRefusal::NoPoseFits)?;
                self.check_in_view(&solution.pose)?;
                self.check_reachable(&solution.pose, now_ns)?;
                let mut goal = Goal::from_pose(solution.pose, model);
                for (j, x) in image[..n].iter().enumerate() {
                    goal.features.set(j, x.coords);
                }
                Ok((goal, GoalKind::Features))
            }
        }
    }

    fn check_in_view(&self, pose: &Isometry3<f64>) -> Result<(), GoalRefusal> {
        let margin = self.config.retarget.view_margin_px;
        for (j, p) in self.config.model().iter().enumerate() {
            let pc = pose * p;
            match self.config.camera.project(&pc) {
                None => return Err(GoalRefusal::BehindCamera { feature: j }),
                Some(uv) if !self.config.camera.in_image(&uv, margin) => {
                    return Err(GoalRefusal::OutOfView {
                        feature: j,
                        u: uv.x,
                        v: uv.y,
                        margin,
                    });
                }
                Some(_) => {}
            }
        }
        Ok(())
    }

    /// IK by iterated DLS from the measured joints to the camera pose that sees the object
    /// (where the newest estimate puts it) at `goal`; the result must lie within the joint
    /// ranges minus the margin.
    fn check_reachable(&self, goal: &Isometry3<f64>, now_ns: u64) -> Result<(), GoalRefusal> {
        if let Some(problem) = self.joints_problem(now_ns) {
            return Err(GoalRefusal::ReachabilityUnknown(problem));
        }
        if !self.pose_valid {
            return Err(GoalRefusal::NoPoseEstimate);
        }
        let arm = &self.config.arm;
        let q = self.measured_joints();
        let hand_eye = self.config.hand_eye;
        let object_in_base = arm.forward_kinematics(&q) * hand_eye * self.pose;
        let flange_goal = object_in_base * goal.inverse() * hand_eye.inverse();
        let retarget = &self.config.retarget;
        let options = IkOptions {
            max_iterations: retarget.max_iterations,
            position_tolerance_cm: retarget.position_tolerance_cm,
            rotation_tolerance_rad: retarget.rotation_tolerance_rad,
            max_step_rad: 0.1,
            damping: *arm.damping(),
        };
        let solution = arm
            .inverse_kinematics(&flange_goal, &q, &options)
            .map_err(GoalRefusal::Unreachable)?;
        let margin = self.config.safety.position_margin_rad;
        for i in 0..arm.dof() {
            let limit = arm.limits().get(i).expect("joint within dof");
            if solution[i] < limit.lower + margin || solution[i] > limit.upper - margin {
                return Err(GoalRefusal::JointOutOfRange {
                    joint: i + 1,
                    at: solution[i],
                    lower: limit.lower + margin,
                    upper: limit.upper - margin,
                });
            }
        }
        Ok(())
    }

    /// The goal's pixels (for the status and the feature error), NaN where the goal has no
    /// valid feature.
    pub(super) fn update_goal_pixels(&mut self) {
        let goal = *self.task.goal();
        for j in 0..MAX_FEATURES {
            self.goal_pixels[j] = if j < goal.features.len && goal.features.valid[j] {
                let uv = self
                    .config
                    .camera
                    .pixel_from_normalised(&goal.features.points[j]);
                [uv.x, uv.y]
            } else {
                [f64::NAN; 2]
            };
        }
    }
}
