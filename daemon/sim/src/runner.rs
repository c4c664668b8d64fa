//! The single-process closed loop: plant, camera, estimator, law, joint increments.
//!
//! Step k at `t = k·T`: the camera images the object at its true pose (distortion, noise,
//! border clipping), the EKF predicts and updates, the law computes a screw, and the plant
//! applies it over the next period. Row k of the trace is the state at `t`.

use crate::SimError;
use crate::arm::{ArmPlant, load_robot};
use crate::plant::{FreeCamera, Plant};
use crate::scenario::Scenario;
use crate::trace::{MAX_JOINTS, TraceRow};
use nalgebra::{Isometry3, Point2, Translation3, Vector2};
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;
use std::time::Instant;
use vservo_math::MAX_FEATURES;
use vservo_math::ekf::PoseEkf;
use vservo_math::features::ImagePoints;
use vservo_math::figures::{retreat, settled};
use vservo_math::ibvs::Screw;
use vservo_math::pnp::{PnpOptions, pose_from_points};
use vservo_math::pose::{isometry_from_pose_vector, theta_u};
use vservo_math::robot::RobotModel;
use vservo_math::servo::{Estimate, Goal, LawKind, ServoTask};

/// `summary.json`: exactly these keys.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub law: String,
    pub robot: String,
    pub converged: bool,
    pub settle_time_s: Option<f64>,
    pub final_pixel_rms: f64,
    pub final_translation_error_cm: f64,
    pub final_rotation_error_rad: f64,
    pub max_retreat_cm: f64,
    pub min_visible_features: usize,
    pub steps: usize,
    pub mean_step_us: f64,
}

/// Everything one run produced.
#[derive(Clone, Debug)]
pub struct SimRun {
    pub summary: Summary,
    pub rows: Vec<TraceRow>,
    /// Noise-free pixels of the goal features.
    pub goal_pixels: [[f64; 2]; MAX_FEATURES],
}

/// Pixel RMS below which a run has converged, and below which it has settled.
const CONVERGED_PX: f64 = 0.5;
const SETTLED_PX: f64 = 1.0;

/// Runs the scenario under `law`.
pub fn run(scenario: &Scenario, law: LawKind) -> Result<SimRun, SimError> {
    let free = || Box::new(FreeCamera::new(Isometry3::identity()));
    let mut plant: Box<dyn Plant> = match scenario.file.robot.model.as_str() {
        "free" => free(),
        _ => match load_robot(&scenario.robot_file())? {
            RobotModel::Free => free(),
            RobotModel::Arm(arm) => Box::new(ArmPlant::new(arm, scenario)?),
        },
    };
    run_with_plant(scenario, law, plant.as_mut())
}

fn run_with_plant(
    scenario: &Scenario,
    law: LawKind,
    plant: &mut dyn Plant,
) -> Result<SimRun, SimError> {
    let camera = scenario.camera;
    let model = &scenario.model;
    let n = model.len();
    let dt = scenario.period();
    let steps = scenario.steps();

    // The object's world pose follows from the start: T_wo = T_wc(0) · W0.
    let start = isometry_from_pose_vector(&scenario.start_pose());
    let object_start = plant.camera_in_world() * start;
    let velocity = scenario.object_velocity();
    let goal_pose = isometry_from_pose_vector(&scenario.goal_pose());
    let goal = Goal::from_pose(goal_pose, model);
    let mut goal_pixels = [[f64::NAN; 2]; MAX_FEATURES];
    for (j, p) in model.iter().enumerate() {
        if let Some(uv) = camera.project(&(goal_pose * p)) {
            goal_pixels[j] = [uv.x, uv.y];
        }
    }

    let mut rng = StdRng::seed_from_u64(scenario.file.noise.seed);
    let sigma = scenario.file.noise.pixel_sigma;
    let noise =
        Normal::new(0.0, sigma.max(f64::MIN_POSITIVE)).map_err(|_| SimError::Noise(sigma))?;
    let mut ekf =
        PoseEkf::new(model, camera.fx(), camera.fy(), scenario.file.ekf).map_err(SimError::Ekf)?;
    let mut task = ServoTask::new(law, &scenario.law_settings(), goal, model);

    let mut rows = Vec::with_capacity(steps + 1);
    let start_depth = start.translation.vector.z;
    let goal_depth = goal_pose.translation.vector.z;
    let mut depths = Vec::with_capacity(steps + 1);
    let mut min_visible = n;
    let mut step_time = std::time::Duration::ZERO;
    let mut initialised = false;

    for k in 0..=steps {
        let t = k as f64 * dt;
        let object = Translation3::from(velocity * t) * object_start;
        let truth = plant.camera_in_world().inverse() * object;
        depths.push(truth.translation.vector.z);

        // Image formation: true pixels, then what the tracker would measure.
        let mut true_pixels = [[f64::NAN; 2]; MAX_FEATURES];
        let mut squared = 0.0;
        let mut measured = ImagePoints::empty(n);
        for (j, p) in model.iter().enumerate() {
            let uv = camera.project(&(truth * p));
            if let Some(uv) = uv {
                squared += (uv.x - goal_pixels[j][0]).powi(2) + (uv.y - goal_pixels[j][1]).powi(2);
                if camera.in_image(&uv, 0.0) {
                    true_pixels[j] = [uv.x, uv.y];
                    let noisy = if sigma > 0.0 {
                        Point2::new(uv.x + noise.sample(&mut rng), uv.y + noise.sample(&mut rng))
                    } else {
                        uv
                    };
                    measured.set(j, camera.normalised_from_pixel(&noisy));
                }
            } else {
                squared = f64::INFINITY;
            }
        }
        let pixel_rms = (squared / n as f64).sqrt();
        let visible = measured.valid_count();
        min_visible = min_visible.min(visible);

        // Estimator and law: the part a real cell runs every frame.
        let clock = Instant::now();
        if initialised {
            ekf.predict(dt, task.last_screw());
            ekf.update(&measured).map_err(SimError::Ekf)?;
        } else {
            initialised = initialise(&mut ekf, model, &measured)?;
        }
        // A law that cannot run (too few features) commands nothing.
        let screw = if initialised {
            let estimate = Estimate::from_ekf(&ekf, task.last_screw());
            task.compute(&estimate, &measured)
                .unwrap_or_else(|_| Screw::zeros())
        } else {
            Screw::zeros()
        };
        step_time += clock.elapsed();

        let pose_error = {
            let e_t = truth.translation.vector - goal_pose.translation.vector;
            let r = truth.rotation.to_rotation_matrix()
                * goal_pose.rotation.to_rotation_matrix().inverse();
            let tu = theta_u(&r);
            [e_t.x, e_t.y, e_t.z, tu.x, tu.y, tu.z]
        };
        let mut joints = [0.0; MAX_JOINTS];
        let q = plant.joints();
        joints[..q.len()].copy_from_slice(q);
        let camera_position = plant.camera_in_world().translation.vector;
        rows.push(TraceRow {
            t,
            pose_error,
            pixel_rms,
            features: true_pixels,
            feature_count: n,
            screw: [screw[0], screw[1], screw[2], screw[3], screw[4], screw[5]],
            joints,
            joint_count: q.len(),
            camera_position: [camera_position.x, camera_position.y, camera_position.z],
        });
        if k < steps {
            plant.command(&screw, dt)?;
        }
    }

    let last = rows.last().expect("at least one step");
    let settle_time_s = settle_time(&rows);
    let final_translation_error_cm = Vector2::new(last.pose_error[0], last.pose_error[1])
        .norm()
        .hypot(last.pose_error[2]);
    let final_rotation_error_rad =
        nalgebra::Vector3::new(last.pose_error[3], last.pose_error[4], last.pose_error[5]).norm();
    let final_visible = last.features[..n].iter().all(|f| !f[0].is_nan());
    let summary = Summary {
        law: law.name().to_owned(),
        robot: scenario.file.robot.model.clone(),
        converged: final_visible && last.pixel_rms <= CONVERGED_PX,
        settle_time_s,
        final_pixel_rms: last.pixel_rms,
        final_translation_error_cm,
        final_rotation_error_rad,
        max_retreat_cm: retreat(depths, start_depth, goal_depth),
        min_visible_features: min_visible,
        steps: rows.len(),
        mean_step_us: step_time.as_secs_f64() * 1e6 / rows.len() as f64,
    };
    Ok(SimRun {
        summary,
        rows,
        goal_pixels,
    })
}

/// A one-shot pose from the first frame with ≥ 4 features starts the EKF (rates zero).
fn initialise(
    ekf: &mut PoseEkf,
    model: &[nalgebra::Point3<f64>],
    measured: &ImagePoints,
) -> Result<bool, SimError> {
    let mut object = [nalgebra::Point3::origin(); MAX_FEATURES];
    let mut image = [Point2::origin(); MAX_FEATURES];
    let mut count = 0;
    for (j, x) in measured.iter_valid() {
        object[count] = model[j];
        image[count] = Point2::from(x);
        count += 1;
    }
    if count < 4 {
        return Ok(false);
    }
    let solution = pose_from_points(&object[..count], &image[..count], &PnpOptions::default())
        .map_err(SimError::Pnp)?;
    ekf.initialise(&solution.pose);
    Ok(true)
}

/// The settle time (`vservo_math::figures::settled`): the first time after which the pixel
/// RMS stays ≤ 1 px; `None` if it ends above.
fn settle_time(rows: &[TraceRow]) -> Option<f64> {
    // NaN or infinite (a feature behind the camera) counts as not settled.
    let within = |r: &TraceRow| r.pixel_rms.is_finite() && r.pixel_rms <= SETTLED_PX;
    settled(rows, |r| r.t, within).map(|s| s.time)
}
