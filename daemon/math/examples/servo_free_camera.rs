//! A servo task in a few lines: PBVS drives a free-flying camera from 30 cm above the seed
//! object to the seed goal, 100 steps a second, with the pose known exactly (in the cell the
//! tracker's EKF gives it). `LawKind::Ibvs` or `LawKind::Hvs` run the same way.
//!
//!   cargo run -p vservo-math --example servo_free_camera

use nalgebra::{Isometry3, Point3, Vector2, Vector6};
use vservo_math::features::ImagePoints;
use vservo_math::pose::isometry_from_pose_vector;
use vservo_math::robot::integrate_end_effector_screw;
use vservo_math::servo::{Estimate, Goal, LawKind, LawSettings, ServoTask};

fn main() {
    let model: Vec<Point3<f64>> = [
        [5., 5., 0.],
        [5., -5., 0.],
        [-5., 5., 0.],
        [-5., -5., 0.],
        [0., 0., 3.],
    ]
    .iter()
    .map(|p| Point3::from(*p))
    .collect();
    // W* = (X, Y, Z, φ, α, ψ): the object in the desired camera frame (cm, rad).
    let goal = isometry_from_pose_vector(&Vector6::new(0.5, -0.5, 35.0, -0.3, 0.3, 0.0));
    let mut task = ServoTask::new(
        LawKind::Pbvs,
        &LawSettings::default(),
        Goal::from_pose(goal, &model),
        &model,
    );
    // The object at the world origin; the camera 30 cm in front of it.
    let mut camera =
        isometry_from_pose_vector(&Vector6::new(0.0, 0.0, 30.0, 0.0, 0.0, 0.0)).inverse();
    for _ in 0..300 {
        let pose: Isometry3<f64> = camera.inverse();
        let mut measured = ImagePoints::empty(model.len());
        for (i, p) in model.iter().map(|p| pose * p).enumerate() {
            measured.set(i, Vector2::new(p.x / p.z, p.y / p.z));
        }
        let estimate = Estimate {
            pose,
            object_velocity: Vector6::zeros(),
            object_velocity_sigma: Vector6::zeros(),
        };
        let screw = task.compute(&estimate, &measured).expect("a valid view");
        camera = integrate_end_effector_screw(&camera, &screw, 0.01).expect("a finite screw");
    }
    let error = (camera.inverse() * goal.inverse())
        .translation
        .vector
        .norm();
    println!("after 3 s: {error:.4} cm from the goal pose");
}
