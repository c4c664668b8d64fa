//! Scenario files (TOML): the cell, the start and goal poses, noise, robot and law settings.
//!
//! Unknown keys and missing required keys are errors naming the key (serde's
//! `deny_unknown_fields`); values are then checked, each error naming its field.

use crate::ScenarioError;
use nalgebra::{Point3, Vector3, Vector6};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use vservo_math::MAX_FEATURES;
use vservo_math::camera::Camera;
use vservo_math::ekf::EkfConfig;
use vservo_math::hvs::HvsConfig;
use vservo_math::ibvs::IbvsConfig;
use vservo_math::pbvs::PbvsConfig;
use vservo_math::servo::{LawKind, LawSettings};

/// `[camera]`: as a cell description's, checked by the same rules.
pub use vservo_config::cell::CameraSection;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSection {
    /// Feature points in the object frame, cm.
    pub points: Vec<[f64; 3]>,
    /// Constant velocity in the world frame, cm/s.
    pub velocity: [f64; 3],
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSection {
    /// W = (X, Y, Z, φ, α, ψ): the object in the camera frame.
    pub pose: [f64; 6],
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseSection {
    /// Gaussian pixel noise per coordinate, px.
    pub pixel_sigma: f64,
    pub seed: u64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    /// `free`, or the name of a robot file in `config/robots/` (`crs-a255`), or a path to one.
    pub model: String,
    /// Start joint positions (rad) of an arm.
    #[serde(default)]
    pub joints_start: Option<Vec<f64>>,
    /// Hand-eye transform `T_EC` as (X, Y, Z, φ, α, ψ): the camera in the end-effector frame.
    #[serde(default)]
    pub hand_eye: Option<[f64; 6]>,
    /// Overrides the robot file's joint servo time constant, s.
    #[serde(default)]
    pub lag_time_constant_s: Option<f64>,
}

/// The scenario file as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    pub name: String,
    #[serde(default)]
    pub law: LawKind,
    pub rate_hz: f64,
    pub duration_s: f64,
    pub camera: CameraSection,
    pub object: ObjectSection,
    pub start: PoseSection,
    pub goal: PoseSection,
    pub noise: NoiseSection,
    pub robot: RobotSection,
    #[serde(default)]
    pub ekf: EkfConfig,
    #[serde(default)]
    pub pbvs: PbvsConfig,
    #[serde(default)]
    pub ibvs: IbvsConfig,
    #[serde(default)]
    pub hvs: HvsConfig,
}

/// A checked scenario, ready to run.
#[derive(Clone, Debug)]
pub struct Scenario {
    pub file: ScenarioFile,
    /// Where it was read from (robot files are found relative to it).
    pub path: PathBuf,
    pub camera: Camera,
    pub model: Vec<Point3<f64>>,
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and checks scenario text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ScenarioError> {
        let file: ScenarioFile = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        let invalid = |field: &str, reason: String| ScenarioError::Invalid {
            path: path.to_owned(),
            field: field.to_owned(),
            reason,
        };
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be a positive number, got {v}"),
                ))
            }
        };
        positive("rate_hz", file.rate_hz)?;
        positive("duration_s", file.duration_s)?;
        let camera = file
            .camera
            .check()
            .map_err(|(key, problem)| invalid(&format!("camera.{key}"), problem))?;
        let n = file.object.points.len();
        if !(4..=MAX_FEATURES).contains(&n) {
            return Err(invalid(
                "object.points",
                format!("needs 4 to {MAX_FEATURES} points, got {n}"),
            ));
        }
        if !file
            .object
            .points
            .iter()
            .flatten()
            .chain(&file.object.velocity)
            .all(|c| c.is_finite())
        {
            return Err(invalid("object", "coordinates must be finite".into()));
        }
        for (field, pose) in [
            ("start.pose", &file.start.pose),
            ("goal.pose", &file.goal.pose),
        ] {
            if !pose.iter().all(|c| c.is_finite()) {
                return Err(invalid(field, "must be finite".into()));
            }
            if pose[2] <= 0.0 {
                return Err(invalid(
                    field,
                    format!("Z must be in front of the camera (> 0), got {}", pose[2]),
                ));
            }
        }
        if !(file.noise.pixel_sigma.is_finite() && file.noise.pixel_sigma >= 0.0) {
            return Err(invalid("noise.pixel_sigma", "must be ≥ 0".into()));
        }
        for (field, gain) in [
            ("pbvs.gain", file.pbvs.gain),
            ("ibvs.gain", file.ibvs.gain),
            ("hvs.gain", file.hvs.gain),
        ] {
            positive(field, gain)?;
        }
        if file
            .ekf
            .measurement_noise_px2
            .iter()
            .any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err(invalid(
                "ekf.measurement_noise_px2",
                "variances must be positive".into(),
            ));
        }
        if file.robot.model != "free" && file.robot.joints_start.is_none() {
            return Err(invalid(
                "robot.joints_start",
                format!("required for the arm `{}`", file.robot.model),
            ));
        }
        if file.robot.model == "free" && file.robot.joints_start.is_some() {
            return Err(invalid(
                "robot.joints_start",
                "the free robot has no joints".into(),
            ));
        }
        let model = file
            .object
            .points
            .iter()
            .map(|p| Point3::new(p[0], p[1], p[2]))
            .collect();
        Ok(Self {
            file,
            path: path.to_owned(),
            camera,
            model,
        })
    }

    pub fn law_settings(&self) -> LawSettings {
        LawSettings {
            pbvs: self.file.pbvs,
            ibvs: self.file.ibvs,
            hvs: self.file.hvs,
        }
    }

    pub fn period(&self) -> f64 {
        1.0 / self.file.rate_hz
    }

    pub fn steps(&self) -> usize {
        (self.file.duration_s * self.file.rate_hz).round() as usize
    }

    pub fn start_pose(&self) -> Vector6<f64> {
        Vector6::from_row_slice(&self.file.start.pose)
    }

    pub fn goal_pose(&self) -> Vector6<f64> {
        Vector6::from_row_slice(&self.file.goal.pose)
    }

    pub fn object_velocity(&self) -> Vector3<f64> {
        Vector3::from_row_slice(&self.file.object.velocity)
    }

    /// The robot file for an arm model: a name resolves to `../robots/NAME.toml` next to the
    /// scenario's folder; anything with a `/` or `.toml` is a path relative to the scenario.
    pub fn robot_file(&self) -> PathBuf {
        let model = &self.file.robot.model;
        let dir = self.path.parent().unwrap_or(Path::new("."));
        if model.contains('/') || model.ends_with(".toml") {
            dir.join(model)
        } else {
            dir.join("..").join("robots").join(format!("{model}.toml"))
        }
    }
}
