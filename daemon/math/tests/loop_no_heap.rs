//! The estimator and the three laws run every frame: after construction they must not touch
//! the heap. A counting global allocator proves it.

use nalgebra::{Point3, Vector2, Vector6};
use vservo_math::ekf::{EkfConfig, PoseEkf};
use vservo_math::features::ImagePoints;
use vservo_math::hvs::{HvsConfig, HvsSource};
use vservo_math::pose::{exp_twist, isometry_from_pose_vector};
use vservo_math::servo::{Estimate, Goal, LawKind, LawSettings, ServoTask};
use vservo_test_support::counting;

vservo_test_support::count_allocations!();

const F: f64 = 1.723 / 0.006;

fn model() -> [Point3<f64>; 5] {
    [
        Point3::new(5.0, 5.0, 0.0),
        Point3::new(5.0, -5.0, 0.0),
        Point3::new(-5.0, 5.0, 0.0),
        Point3::new(-5.0, -5.0, 0.0),
        Point3::new(0.0, 0.0, 3.0),
    ]
}

#[test]
fn estimator_and_laws_do_not_allocate_per_step() {
    let model = model();
    let goal_pose = isometry_from_pose_vector(&Vector6::new(0.5, -0.5, 35.0, -0.3, 0.3, 0.0));
    let goal = Goal::from_pose(goal_pose, &model);
    let settings_hvs_h = LawSettings {
        hvs: HvsConfig {
            source: HvsSource::Homography,
            ..HvsConfig::default()
        },
        ..LawSettings::default()
    };
    let mut tasks = [
        ServoTask::new(LawKind::Pbvs, &LawSettings::default(), goal, &model),
        ServoTask::new(LawKind::Ibvs, &LawSettings::default(), goal, &model),
        ServoTask::new(LawKind::Hvs, &LawSettings::default(), goal, &model),
        ServoTask::new(LawKind::Hvs, &settings_hvs_h, goal, &model),
    ];
    let mut ekf = PoseEkf::new(&model, F, F, EkfConfig::default()).unwrap();
    let mut truth = isometry_from_pose_vector(&Vector6::new(0.0, 0.0, 30.0, 0.0, 0.0, 0.0));
    ekf.initialise(&truth);
    let mut total = 0;
    for step in 0..50 {
        let mut measured = ImagePoints::empty(model.len());
        for (j, p) in model.iter().enumerate() {
            // The off-plane feature goes missing now and then: a variable-size update.
            if j == 4 && step % 7 == 0 {
                continue;
            }
            let pc = truth * p;
            measured.set(j, Vector2::new(pc.x / pc.z, pc.y / pc.z));
        }
        let ((), allocations) = counting(|| {
            ekf.predict(0.01, tasks[0].last_screw());
            ekf.update(&measured).unwrap();
            let windows = ekf.predicted_features();
            assert!(windows[0].is_some());
            for task in tasks.iter_mut() {
                let estimate = Estimate::from_ekf(&ekf, task.last_screw());
                task.compute(&estimate, &measured).unwrap();
            }
        });
        total += allocations;
        let screw = tasks[0].last_screw();
        truth = exp_twist(screw, 0.01).inverse() * truth;
    }
    assert_eq!(
        total, 0,
        "heap allocations in 50 steps of EKF + PBVS/IBVS/HVS"
    );
}
