//! Accuracy and robustness on rendered 640×480 sequences with ground truth (sensor noise
//! σ = 2 grey levels).
//!
//! Centroid ground truth: the coverage-weighted centroid of each hole as the renderer drew it
//! (noise-free, distorted pixels). That is what a perfect centroid measurement returns. It is
//! not the image of the hole's centre: perspective moves the ellipse's centre away from it (the
//! test `perspective_bias_is_measured_and_corrected` quantifies that), and the tracker
//! subtracts that bias, predicted from the pose, before the EKF sees the feature.

mod common;

use common::{Scene, camera, holes, pose};
use nalgebra::Vector6;
use vservo_math::ibvs::Screw;
use vservo_math::pose::{exp_twist, pose_vector_from_isometry};
use vservo_tracker::{FrameRef, Rejection, TrackStatus, Tracker, TrackerConfig, TrackerError};

fn tracker() -> Tracker {
    Tracker::new(camera(), &holes(), TrackerConfig::default()).unwrap()
}

/// Poses along a slow general motion: translation, tilt and roll.
fn wander(k: usize) -> [f64; 6] {
    let t = k as f64 * 0.01;
    [
        2.0 * (0.7 * t).sin(),
        -1.5 * (0.5 * t).sin(),
        30.0 + 3.0 * (0.3 * t).sin(),
        0.3 * (0.4 * t).sin(),
        0.25 * (0.6 * t).sin(),
        -0.2 * (0.8 * t).sin(),
    ]
}

#[test]
fn centroids_are_within_a_tenth_of_a_pixel_rms() {
    let mut scene = Scene::new(3);
    let mut tracker = tracker();
    let mut sum_sq = 0.0;
    let mut count = 0usize;
    let mut worst: f64 = 0.0;
    let mut pose_errors = [0.0f64; 2];
    for k in 0..400 {
        // 100 rad/s-free motion: the EKF does not know it (no commanded screw).
        let truth_pose = pose(wander(k * 5));
        let (truth, frame) = scene.render(&truth_pose, &[]);
        let out = tracker.process(&frame, &Screw::zeros()).unwrap();
        assert!(
            matches!(out.status, TrackStatus::Acquired | TrackStatus::Tracking),
            "frame {k}: {:?}",
            out.status
        );
        for j in 0..5 {
            let f = &out.features[j];
            assert!(f.valid, "frame {k} feature {j}: {:?}", f.rejection);
            let err = (f.pixel - truth.holes[j].rendered_centroid_px).norm();
            sum_sq += err * err;
            worst = worst.max(err);
            count += 1;
        }
        if k >= 50 {
            let e = out.pose.inverse() * truth_pose;
            pose_errors[0] = pose_errors[0].max(e.translation.vector.norm());
            pose_errors[1] = pose_errors[1].max(e.rotation.angle());
        }
    }
    let rms = (sum_sq / count as f64).sqrt();
    println!("centroid RMS {rms:.4} px, worst {worst:.3} px over {count} measurements");
    println!(
        "pose error after settling: ≤ {:.3} cm, ≤ {:.4} rad",
        pose_errors[0], pose_errors[1]
    );
    assert!(rms <= 0.1, "centroid RMS {rms} px");
    assert!(worst < 0.4, "worst {worst} px");
    // For the laws: translation within 0.3 cm and rotation within 0.01 rad (0.6°) at 30 cm,
    // well inside the goal tolerances of the servo scenarios (0.5 px ≈ 0.03 cm at the goal).
    assert!(pose_errors[0] < 0.3, "{pose_errors:?}");
    assert!(pose_errors[1] < 0.01, "{pose_errors:?}");
    assert_eq!(tracker.output().acquisitions, 1);
}

#[test]
fn perspective_bias_is_measured_and_corrected() {
    // A strongly tilted view, where the ellipse centres move furthest from the centres' images.
    let w = [1.0, -1.0, 28.0, 0.2, 0.6, -0.5];
    let truth_pose = pose(w);
    let mut biases = [0.0; 2];
    for (i, correct) in [false, true].into_iter().enumerate() {
        let mut scene = Scene::new(11);
        let config = TrackerConfig {
            correct_centroid_bias: correct,
            ..TrackerConfig::default()
        };
        let mut tracker = Tracker::new(camera(), &holes(), config).unwrap();
        let mut largest_bias: f64 = 0.0;
        for _ in 0..200 {
            let (truth, frame) = scene.render(&truth_pose, &[]);
            for h in &truth.holes[..5] {
                largest_bias = largest_bias.max((h.rendered_centroid_px - h.centre_px).norm());
            }
            tracker.process(&frame, &Screw::zeros()).unwrap();
        }
        if i == 0 {
            println!("largest centroid − centre-image offset: {largest_bias:.3} px");
            assert!(largest_bias > 0.1, "the bias is real: {largest_bias}");
        }
        let e = pose_vector_from_isometry(&tracker.output().pose) - Vector6::from_row_slice(&w);
        biases[i] = e.fixed_rows::<3>(0).norm();
        println!(
            "correct_centroid_bias = {correct}: translation error {:.4} cm, angles {:.5} rad",
            biases[i],
            e.fixed_rows::<3>(3).norm()
        );
    }
    assert!(biases[1] < biases[0], "{biases:?}");
}

/// The camera translates and turns at a known (commanded) rate: the holes sweep 10 px per frame.
#[test]
fn tracking_holds_through_ten_pixels_per_frame() {
    let mut scene = Scene::new(5);
    let mut tracker = tracker();
    let mut truth_pose = pose([-6.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
    let fx = camera().fx();
    // 10 px/frame for the farthest hole (the post's, Z = 33 cm) at 100 Hz, 11 px for the rest.
    let vx = -10.0 * 33.0 / (fx * 0.01);
    let screw = Screw::new(vx, 0.0, 0.0, 0.0, 0.0, 0.05);
    let mut screw_last = Screw::zeros();
    let mut moved: f64 = 0.0;
    for k in 0..22 {
        let (truth, frame) = scene.render(&truth_pose, &[]);
        let out = tracker.process(&frame, &(screw_last * 0.01)).unwrap();
        assert!(
            matches!(out.status, TrackStatus::Acquired | TrackStatus::Tracking),
            "{k}: {:?} {:?}",
            out.status,
            out.features.map(|f| (f.rejection, f.window, f.pixel))
        );
        for j in 0..5 {
            let f = &out.features[j];
            assert!(f.valid, "frame {k} feature {j}: {:?}", f.rejection);
            assert!((f.pixel - truth.holes[j].rendered_centroid_px).norm() < 0.3);
        }
        let before = truth.holes[4].centre_px;
        truth_pose = exp_twist(&screw, 0.01).inverse() * truth_pose;
        screw_last = screw;
        let after = camera()
            .project(&(truth_pose * nalgebra::Point3::new(0.0, 0.0, 3.0)))
            .unwrap();
        moved = moved.max((after - before).norm());
    }
    assert!(moved >= 9.5, "image motion {moved} px/frame");
    assert_eq!(tracker.output().acquisitions, 1);
}

/// The camera moves 12 px per frame as commanded, but not always in the frame it was
/// commanded for: every third increment reaches the arm one frame late (a late bus cycle),
/// so that frame shows no motion and the next twice as much — a misprediction of a whole
/// frame's motion either way. The windows widen with the commanded image motion, so the
/// track holds; still, they stay small.
#[test]
fn tracking_holds_when_the_arm_moves_a_frame_late() {
    let mut scene = Scene::new(7);
    let mut tracker = tracker();
    let mut truth_pose = pose([-7.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
    let fx = camera().fx();
    let period = 0.01;
    // 12 px/frame for the farthest hole (Z = 33 cm).
    let screw = Screw::new(-12.0 * 33.0 / (fx * period), 0.0, 0.0, 0.0, 0.0, 0.04);
    let mut commanded = Screw::zeros();
    let mut late = 0;
    let mut widest: u32 = 0;
    // 24 frames: the object crosses about 300 px, staying in the image.
    for k in 0..24 {
        let (_, frame) = scene.render(&truth_pose, &[]);
        let out = tracker.process(&frame, &commanded).unwrap();
        assert!(
            matches!(out.status, TrackStatus::Acquired | TrackStatus::Tracking),
            "{k}: {:?} {:?}",
            out.status,
            out.features.map(|f| (f.rejection, f.window))
        );
        assert!(
            out.features[..5].iter().all(|f| f.valid),
            "{k}: {:?}",
            out.features
        );
        // After the first tracked frame (acquisition leaves a wide covariance).
        if k >= 3 {
            widest = widest.max(
                out.features[..5]
                    .iter()
                    .map(|f| f.window.width())
                    .max()
                    .unwrap(),
            );
        }
        // From frame 2 on (locked and moving) the commanded increment of this period...
        commanded = if k >= 1 {
            screw * period
        } else {
            Screw::zeros()
        };
        // ...reaches the arm now, or (every third) together with the next one.
        let applied = if k < 1 {
            0
        } else if k % 3 == 0 {
            late += 1;
            0
        } else if k % 3 == 1 && k > 1 {
            2
        } else {
            1
        };
        truth_pose = exp_twist(&screw, period * applied as f64).inverse() * truth_pose;
    }
    println!("{late} increments a frame late; widest window {widest} px");
    assert!(late >= 7);
    // A frame's motion on each side, not the clamp (2 × max_half_px + 1 = 121 px).
    assert!(widest < 90, "{widest}");
}

/// The object itself speeds up to 10 px per frame over 0.4 s and keeps going, unknown to the tracker
/// (no commanded screw): the EKF's rate states follow it.
#[test]
fn tracking_holds_through_unannounced_motion_of_ten_pixels_per_frame() {
    let mut scene = Scene::new(6);
    let mut tracker = tracker();
    let fx = camera().fx();
    let step = 10.0 * 30.0 / fx; // cm per frame along X
    let mut x = -11.3;
    let mut speed: f64 = 0.0;
    for k in 0..60 {
        speed = (speed + step / 40.0).min(step);
        x += speed;
        let (_, frame) = scene.render(&pose([x, 0.0, 30.0, 0.0, 0.0, 0.0]), &[]);
        let out = tracker.process(&frame, &Screw::zeros()).unwrap();
        assert!(
            matches!(out.status, TrackStatus::Acquired | TrackStatus::Tracking),
            "{k}: {:?} {:?}",
            out.status,
            out.features.map(|f| (f.rejection, f.window, f.pixel))
        );
        assert!(out.points.valid_count() >= 4, "frame {k}");
    }
    assert_eq!(tracker.output().acquisitions, 1);
}

#[test]
fn one_occluded_feature_is_dropped_and_recovered_without_reacquisition() {
    let mut scene = Scene::new(7);
    let mut tracker = tracker();
    for k in 0..40 {
        let hidden = (10..20).contains(&k);
        let (_, frame) = scene.render(&pose(wander(k * 5)), &[false, false, hidden]);
        let out = tracker.process(&frame, &Screw::zeros()).unwrap();
        assert!(
            matches!(out.status, TrackStatus::Acquired | TrackStatus::Tracking),
            "{k}: {:?} {:?}",
            out.status,
            out.features.map(|f| (f.rejection, f.window, f.pixel))
        );
        assert_eq!(out.features[2].valid, !hidden, "frame {k}");
        if hidden {
            assert_eq!(out.features[2].rejection, Some(Rejection::Empty));
            assert_eq!(out.points.valid_count(), 4);
        }
    }
    assert_eq!(tracker.output().acquisitions, 1);
    assert!(tracker.teach().is_some());
}

#[test]
fn all_occluded_means_loss_then_reacquisition() {
    let mut scene = Scene::new(8);
    let mut tracker = tracker();
    let all = [true; 5];
    let mut statuses = Vec::new();
    for k in 0..30 {
        let hidden = (10..15).contains(&k);
        let (_, frame) = scene.render(&pose(wander(k * 5)), if hidden { &all } else { &[] });
        statuses.push(tracker.process(&frame, &Screw::zeros()).unwrap().status);
    }
    println!("{statuses:?}");
    assert_eq!(statuses[0], TrackStatus::Acquired);
    assert!(statuses[1..10].iter().all(|s| *s == TrackStatus::Tracking));
    assert_eq!(
        &statuses[10..13],
        &[1, 2, 3].map(|frames| TrackStatus::Coasting { frames })
    );
    assert_eq!(statuses[13], TrackStatus::Lost);
    assert_eq!(statuses[14], TrackStatus::Searching);
    assert_eq!(statuses[15], TrackStatus::Acquired);
    assert!(statuses[16..].iter().all(|s| *s == TrackStatus::Tracking));
    assert_eq!(tracker.output().acquisitions, 2);
    assert!(tracker.teach().is_some());
}

#[test]
fn bad_frames_are_errors_not_panics() {
    let mut scene = Scene::new(9);
    let mut tracker = tracker();
    let (_, frame) = scene.render(&pose([0.0, 0.0, 30.0, 0.0, 0.0, 0.0]), &[]);
    let short = FrameRef {
        pixels: &frame.pixels[..1000],
        ..frame
    };
    assert!(matches!(
        tracker.process(&short, &Screw::zeros()),
        Err(TrackerError::ShortBuffer { .. })
    ));
    let wrong = FrameRef {
        width: 320,
        height: 240,
        ..frame
    };
    assert!(matches!(
        tracker.process(&wrong, &Screw::zeros()),
        Err(TrackerError::WrongSize { .. })
    ));
    let stride = FrameRef {
        stride: 100,
        ..frame
    };
    assert!(matches!(
        tracker.process(&stride, &Screw::zeros()),
        Err(TrackerError::StrideTooSmall { .. })
    ));
    let empty = vec![0u8; 640 * 480];
    let black = FrameRef {
        pixels: &empty,
        ..frame
    };
    assert_eq!(
        tracker.process(&black, &Screw::zeros()).unwrap().status,
        TrackStatus::Searching
    );
    assert_eq!(
        tracker.process(&frame, &Screw::zeros()).unwrap().status,
        TrackStatus::Acquired
    );
}

/// With the plate drawn (brighter than the background, its corners in view) acquisition
/// still picks out the holes and tracking keeps its accuracy.
#[test]
fn the_plate_does_not_disturb_acquisition_or_tracking() {
    let config = vservo_sim::render::RenderConfig {
        plate: Some(vservo_sim::render::Plate {
            half_size: [8.0, 8.0],
            brightness: 1.2,
        }),
        seed: 12,
        ..vservo_sim::render::RenderConfig::default()
    };
    let mut scene = Scene::with_config(config);
    let mut tracker = tracker();
    let mut sum_sq = 0.0;
    for k in 0..100 {
        let (truth, frame) = scene.render(&pose(wander(k * 5)), &[]);
        assert!(truth.corners_px.is_some());
        let out = tracker.process(&frame, &Screw::zeros()).unwrap();
        assert!(
            matches!(out.status, TrackStatus::Acquired | TrackStatus::Tracking),
            "{k}: {:?}",
            out.status
        );
        for j in 0..5 {
            assert!(
                out.features[j].valid,
                "{k}/{j}: {:?}",
                out.features[j].rejection
            );
            sum_sq += (out.features[j].pixel - truth.holes[j].rendered_centroid_px).norm_squared();
        }
    }
    let rms = (sum_sq / 500.0).sqrt();
    println!("with the plate: centroid RMS {rms:.4} px");
    assert!(rms <= 0.1, "{rms}");
    assert_eq!(tracker.output().acquisitions, 1);
}
