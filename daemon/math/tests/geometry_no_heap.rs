//! The pose and homography functions run per frame (fast HVS, EKF re-initialisation), so
//! they must not touch the heap. A counting global allocator proves it.

use nalgebra::{Isometry3, Point2, Point3, Rotation3, UnitQuaternion, Vector3};
use vservo_math::homography::{
    decompose_homography, depth_ratio, estimate_homography, normalise_euclidean_homography,
    select_by_normal,
};
use vservo_math::pnp::{PnpOptions, pose_from_points, pose_from_points_with_guess};
use vservo_test_support::counting;

vservo_test_support::count_allocations!();

fn project(pose: &Isometry3<f64>, model: &[Point3<f64>]) -> [Point2<f64>; 5] {
    let mut out = [Point2::origin(); 5];
    for (o, p) in out.iter_mut().zip(model) {
        let c = pose * p;
        *o = Point2::new(c.x / c.z, c.y / c.z);
    }
    out
}

#[test]
fn pose_from_points_does_not_allocate() {
    let pyramid = [
        Point3::new(5.0, 5.0, 0.0),
        Point3::new(5.0, -5.0, 0.0),
        Point3::new(-5.0, 5.0, 0.0),
        Point3::new(-5.0, -5.0, 0.0),
        Point3::new(0.0, 0.0, 3.0),
    ];
    let pose = Isometry3::from_parts(
        Vector3::new(2.0, -3.0, 35.0).into(),
        UnitQuaternion::from_euler_angles(0.4, -0.5, 0.3),
    );
    let image = project(&pose, &pyramid);
    let options = PnpOptions::default();

    let (result, count) = counting(|| pose_from_points(&pyramid, &image, &options));
    assert!(result.is_ok());
    assert_eq!(count, 0, "cold start, non-coplanar");

    let (result, count) = counting(|| pose_from_points(&pyramid[..4], &image[..4], &options));
    assert!(result.is_ok());
    assert_eq!(count, 0, "cold start, coplanar");

    let (result, count) =
        counting(|| pose_from_points_with_guess(&pyramid, &image, &pose, &options));
    assert!(result.is_ok());
    assert_eq!(count, 0, "warm start");

    let tight = PnpOptions {
        max_iterations: 1,
        ..PnpOptions::default()
    };
    let (result, count) = counting(|| pose_from_points(&pyramid, &image, &tight));
    assert!(result.is_err());
    assert_eq!(count, 0, "error path");
}

#[test]
fn homography_functions_do_not_allocate() {
    let rotation = Rotation3::from_euler_angles(0.2, -0.3, 0.5);
    let translation = Vector3::new(4.0, -2.0, 6.0);
    let normal = Vector3::new(0.1, -0.2, 1.0).normalize();
    let distance = 40.0;
    let image_1 = [
        Point2::new(-0.2, -0.15),
        Point2::new(0.25, -0.1),
        Point2::new(0.2, 0.2),
        Point2::new(-0.15, 0.25),
        Point2::new(0.02, 0.05),
    ];
    let mut image_2 = [Point2::origin(); 5];
    for (x2, x1) in image_2.iter_mut().zip(&image_1) {
        let m = x1.to_homogeneous();
        let p1 = m * (distance / normal.dot(&m));
        let p2 = rotation * p1 + translation;
        *x2 = Point2::new(p2.x / p2.z, p2.y / p2.z);
    }

    let (h, count) = counting(|| estimate_homography(&image_1, &image_2));
    let h = h.expect("homography");
    assert_eq!(count, 0, "estimate_homography");

    let (decomposition, count) = counting(|| decompose_homography(&h));
    assert_eq!(count, 0, "decompose_homography");

    let (chosen, count) = counting(|| select_by_normal(&decomposition, &normal, &image_1));
    assert!(chosen.is_some());
    assert_eq!(count, 0, "select_by_normal");

    let (ratio, count) = counting(|| {
        let h = normalise_euclidean_homography(&h).expect("finite");
        depth_ratio(&h, &image_1[0])
    });
    assert!(ratio > 0.0);
    assert_eq!(count, 0, "depth_ratio");

    let collinear = [Point2::new(0.0, 0.0); 5];
    let (result, count) = counting(|| estimate_homography(&collinear, &image_2));
    assert!(result.is_err());
    assert_eq!(count, 0, "error path");
}
