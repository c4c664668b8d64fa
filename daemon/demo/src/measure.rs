//! What a demo move achieved, measured on the cell's ground truth (never on the tracker's
//! estimate, so a biased estimate cannot make a run look good).

use nalgebra::Isometry3;
use serde::Serialize;
use vservo_math::figures::{retreat, settled};
use vservo_math::pose::{isometry_from_pose_vector, pose_vector_from_isometry};

/// Within this of the goal a run has settled (the chapter's tolerance).
pub const POSITION_TOLERANCE_CM: f64 = 0.1;
pub const ROTATION_TOLERANCE_RAD: f64 = 0.005;

/// One ground-truth sample of a move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Seconds since the move's goal was sent.
    pub t: f64,
    /// The object in the camera, W = (X, Y, Z, φ, α, ψ) (cm, rad).
    pub object_in_camera: [f64; 6],
    /// The camera origin in the object frame (cm): the camera path around the object.
    pub camera_in_object: [f64; 3],
    /// |t − t*| (cm).
    pub position_error_cm: f64,
    /// Angle of R*ᵀR (rad).
    pub rotation_error_rad: f64,
    pub joints: [f64; 6],
}

impl Sample {
    /// The sample of `object_in_camera` (truth) against the goal W*.
    pub fn new(
        t: f64,
        object_in_camera: &Isometry3<f64>,
        goal: &[f64; 6],
        joints: [f64; 6],
    ) -> Self {
        let goal = isometry_from_pose_vector(&(*goal).into());
        let position_error_cm =
            (object_in_camera.translation.vector - goal.translation.vector).norm();
        let rotation_error_rad = goal.rotation.angle_to(&object_in_camera.rotation);
        let w = pose_vector_from_isometry(object_in_camera);
        let camera = object_in_camera.inverse().translation.vector;
        Self {
            t,
            object_in_camera: [w[0], w[1], w[2], w[3], w[4], w[5]],
            camera_in_object: [camera.x, camera.y, camera.z],
            position_error_cm,
            rotation_error_rad,
            joints,
        }
    }

    pub fn within_tolerance(&self) -> bool {
        self.position_error_cm <= POSITION_TOLERANCE_CM
            && self.rotation_error_rad <= ROTATION_TOLERANCE_RAD
    }
}

/// The settle time (s since the goal was sent, `vservo_math::figures::settled`): when the
/// error last entered the tolerance and stayed; `None` if the last sample is outside (or
/// there is none).
pub fn settle_time(samples: &[Sample]) -> Option<f64> {
    settled(samples, |s| s.t, Sample::within_tolerance).map(|s| s.time)
}

/// How long the samples have been within tolerance at their end (s).
pub fn time_settled(samples: &[Sample]) -> f64 {
    settled(samples, |s| s.t, Sample::within_tolerance).map_or(0.0, |s| s.held)
}

/// How far the camera backed away along its optical axis beyond the start and goal depths
/// (cm, ≥ 0, `vservo_math::figures::retreat`), the start being the first sample.
pub fn largest_retreat(samples: &[Sample], goal_depth: f64) -> f64 {
    let Some(first) = samples.first() else {
        return 0.0;
    };
    retreat(
        samples.iter().map(|s| s.object_in_camera[2]),
        first.object_in_camera[2],
        goal_depth,
    )
}

/// Mean and largest position and rotation error over the samples with `t >= from`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SteadyError {
    pub from_s: f64,
    pub mean_position_cm: f64,
    pub max_position_cm: f64,
    pub mean_rotation_rad: f64,
    pub max_rotation_rad: f64,
}

pub fn steady_error(samples: &[Sample], from: f64) -> Option<SteadyError> {
    let tail: Vec<&Sample> = samples.iter().filter(|s| s.t >= from).collect();
    if tail.is_empty() {
        return None;
    }
    let n = tail.len() as f64;
    Some(SteadyError {
        from_s: from,
        mean_position_cm: tail.iter().map(|s| s.position_error_cm).sum::<f64>() / n,
        max_position_cm: tail.iter().map(|s| s.position_error_cm).fold(0.0, f64::max),
        mean_rotation_rad: tail.iter().map(|s| s.rotation_error_rad).sum::<f64>() / n,
        max_rotation_rad: tail
            .iter()
            .map(|s| s.rotation_error_rad)
            .fold(0.0, f64::max),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t: f64, z: f64, yaw: f64) -> Sample {
        let pose = isometry_from_pose_vector(&[0.0, 0.0, z, yaw, 0.0, 0.0].into());
        Sample::new(t, &pose, &[0.0, 0.0, 30.0, 0.0, 0.0, 0.0], [0.0; 6])
    }

    #[test]
    fn errors_are_distance_and_angle_to_the_goal() {
        let s = at(0.0, 32.0, 0.3);
        assert!((s.position_error_cm - 2.0).abs() < 1e-12);
        assert!((s.rotation_error_rad - 0.3).abs() < 1e-12);
        assert!((s.object_in_camera[3] - 0.3).abs() < 1e-12);
        // The camera sits 32 cm in front of the object, on its axis.
        assert!((s.camera_in_object[2] + 32.0).abs() < 1e-12);
    }

    #[test]
    fn settle_time_is_when_the_error_last_entered_the_tolerance() {
        let samples = [
            at(0.0, 31.0, 0.0),
            at(0.1, 30.05, 0.0),
            at(0.2, 30.2, 0.0),
            at(0.3, 30.05, 0.0),
            at(0.4, 30.0, 0.001),
        ];
        assert_eq!(settle_time(&samples), Some(0.3));
        assert!((time_settled(&samples) - 0.1).abs() < 1e-12);
        assert_eq!(settle_time(&samples[..3]), None);
        assert_eq!(time_settled(&samples[..3]), 0.0);
        assert_eq!(settle_time(&[]), None);
    }

    #[test]
    fn retreat_counts_only_depth_beyond_start_and_goal() {
        let samples = [at(0.0, 35.0, 0.0), at(0.1, 38.5, 0.4), at(0.2, 35.0, 0.78)];
        assert!((largest_retreat(&samples, 35.0) - 3.5).abs() < 1e-12);
        // Approaching (start deeper than goal, never beyond the start): no retreat.
        let approach = [at(0.0, 35.0, 0.0), at(0.1, 32.0, 0.0)];
        assert_eq!(largest_retreat(&approach, 30.0), 0.0);
    }

    #[test]
    fn steady_error_averages_the_tail() {
        let samples = [at(0.0, 35.0, 0.0), at(1.0, 30.2, 0.0), at(2.0, 30.4, 0.0)];
        let steady = steady_error(&samples, 1.0).expect("tail");
        assert!((steady.mean_position_cm - 0.3).abs() < 1e-9);
        assert!((steady.max_position_cm - 0.4).abs() < 1e-9);
        assert!(steady_error(&samples, 5.0).is_none());
    }
}
