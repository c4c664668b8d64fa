//! `config/controller.toml`: the service names, the loop period, the law with its gains, the
//! initial goal, and the safety limits and time-outs; and the cell description it names, for
//! the robot, the hand-eye transform, the camera and the object model. Every error names the
//! file, the line and the key.

use std::path::Path;
use std::time::Duration;

use nalgebra::{Isometry3, Point3, Vector6};
use serde::Deserialize;
use vservo_math::MAX_FEATURES;
use vservo_math::camera::Camera;
use vservo_math::hvs::HvsConfig;
use vservo_math::ibvs::IbvsConfig;
use vservo_math::pbvs::PbvsConfig;
use vservo_math::pose::isometry_from_pose_vector;
use vservo_math::robot::{JointVector, SerialArm};
use vservo_math::servo::{LawKind, LawSettings};
use vservo_runtime::RealtimeConfig;
use vservo_runtime::config_file::{Overrides, ProcessFile};

/// Errors name the file and the key (shared by every process's configuration).
pub use vservo_runtime::ConfigFileError as ConfigError;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    service: RawService,
    #[serde(rename = "loop")]
    loop_: RawLoop,
    #[serde(default)]
    law: RawLaw,
    goal: RawGoal,
    #[serde(default)]
    safety: SafetyConfig,
    #[serde(default)]
    retarget: RetargetConfig,
    #[serde(default)]
    realtime: RealtimeConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawService {
    namespace: String,
    node_name: String,
}

impl Default for RawService {
    fn default() -> Self {
        Self {
            namespace: vservo_messages::DEFAULT_NAMESPACE.to_owned(),
            node_name: "controller".to_owned(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLoop {
    period_s: f64,
    #[serde(default = "default_stale_periods")]
    stale_periods: u32,
}

fn default_stale_periods() -> u32 {
    5
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLaw {
    #[serde(default)]
    kind: LawKind,
    #[serde(default)]
    pbvs: PbvsConfig,
    #[serde(default)]
    ibvs: IbvsConfig,
    #[serde(default)]
    hvs: HvsConfig,
    /// Standard deviation of the tracker's object-velocity estimate (cm/s, rad/s): the PBVS
    /// feed-forward keeps only motion beyond `pbvs.feed_forward_significance` of these.
    #[serde(default = "default_object_velocity_sigma")]
    object_velocity_sigma: [f64; 6],
}

impl Default for RawLaw {
    fn default() -> Self {
        Self {
            kind: LawKind::default(),
            pbvs: PbvsConfig::default(),
            ibvs: IbvsConfig::default(),
            hvs: HvsConfig::default(),
            object_velocity_sigma: default_object_velocity_sigma(),
        }
    }
}

fn default_object_velocity_sigma() -> [f64; 6] {
    [0.5, 0.5, 0.5, 0.02, 0.02, 0.02]
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGoal {
    /// W* = (X, Y, Z, φ, α, ψ), cm and rad: the object in the desired camera frame.
    pose: [f64; 6],
}

/// The safety limits the controller enforces before anything is published.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// No increment may take a joint closer than this to its range end (rad).
    pub position_margin_rad: f64,
    /// Fraction of each joint's `max_velocity` (robot file) the controller may command.
    pub velocity_scale: f64,
    /// Largest joint acceleration, rad/s², one value per joint (the last repeats).
    pub max_acceleration: [f64; 6],
    /// Condition number of the arm Jacobian (linear rows divided by
    /// `characteristic_length_cm`) above which the motion is slowed down linearly …
    pub singularity_slowdown: f64,
    /// … reaching zero here: above it the controller stops (MoveIt Servo's two thresholds).
    pub singularity_halt: f64,
    /// Length (cm) that makes the Jacobian dimensionless for the condition number.
    pub characteristic_length_cm: f64,
    /// Fewer valid features than this is "features lost".
    pub min_features: usize,
    /// Largest standard deviation of the pose translation (cm) / rotation (rad) accepted.
    pub max_position_sigma_cm: f64,
    pub max_rotation_sigma_rad: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            position_margin_rad: 0.05,
            velocity_scale: 0.5,
            max_acceleration: [6.0; 6],
            singularity_slowdown: 60.0,
            singularity_halt: 120.0,
            characteristic_length_cm: 30.0,
            min_features: 4,
            max_position_sigma_cm: 1.0,
            max_rotation_sigma_rad: 0.05,
        }
    }
}

/// How a retarget is checked before it is accepted.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RetargetConfig {
    /// The IK towards the goal camera pose must end within these.
    pub position_tolerance_cm: f64,
    pub rotation_tolerance_rad: f64,
    pub max_iterations: usize,
    /// Every object feature must image at least this far inside the image border (px).
    pub view_margin_px: f64,
}

impl Default for RetargetConfig {
    fn default() -> Self {
        Self {
            position_tolerance_cm: 0.05,
            rotation_tolerance_rad: 0.002,
            max_iterations: 300,
            view_margin_px: 10.0,
        }
    }
}

/// The checked configuration of the controller.
#[derive(Debug, Clone)]
pub struct ControllerConfig {
    pub namespace: String,
    pub node_name: String,
    /// One frame = one bus cycle.
    pub period_s: f64,
    /// Inputs older than this many periods are stale.
    pub stale_periods: u32,
    pub robot_name: String,
    pub arm: SerialArm,
    pub hand_eye: Isometry3<f64>,
    pub camera: Camera,
    pub model: [Point3<f64>; MAX_FEATURES],
    pub model_len: usize,
    pub law: LawKind,
    pub laws: LawSettings,
    pub object_velocity_sigma: Vector6<f64>,
    pub goal_pose: Isometry3<f64>,
    pub safety: SafetyConfig,
    /// `safety.max_acceleration` spread over the arm's joints.
    pub max_acceleration: JointVector,
    pub retarget: RetargetConfig,
    pub realtime: RealtimeConfig,
}

impl ControllerConfig {
    /// Reads and checks `path` and the cell it names, with `overrides`.
    pub fn load(path: impl AsRef<Path>, overrides: &Overrides) -> Result<Self, ConfigError> {
        Self::from_file(ProcessFile::read(path.as_ref(), overrides)?)
    }

    /// Parses `text` as if read from `path` (which anchors the cell's path).
    pub fn parse(text: &str, path: &Path, overrides: &Overrides) -> Result<Self, ConfigError> {
        Self::from_file(ProcessFile::parse(text, path, overrides)?)
    }

    /// The object model's points.
    pub fn model(&self) -> &[Point3<f64>] {
        &self.model[..self.model_len]
    }

    /// The stale time-out: `stale_periods × period_s`.
    pub fn stale_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.period_s * f64::from(self.stale_periods))
    }

    fn from_file(file: ProcessFile<RawFile>) -> Result<Self, ConfigError> {
        let ProcessFile {
            document,
            file: raw,
            cell,
        } = file;
        let invalid = |key: &str, problem: String| document.invalid(key, problem);
        let positive = |key: &str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(invalid(key, "must be a positive number".into()))
            }
        };
        document.check_service(&raw.service.namespace, &raw.service.node_name)?;
        positive("loop.period_s", raw.loop_.period_s)?;
        if raw.loop_.stale_periods < 2 {
            return Err(invalid("loop.stale_periods", "must be at least 2".into()));
        }

        let arm = *cell.arm();
        let camera = cell.camera;
        let points: Vec<Point3<f64>> = cell.holes.iter().map(|hole| hole.centre).collect();
        if points.len() < 4 {
            return Err(cell.invalid(
                "object.holes",
                format!(
                    "the controller's pose needs at least 4 holes, got {}",
                    points.len()
                ),
            ));
        }
        let mut model = [Point3::origin(); MAX_FEATURES];
        for (slot, p) in model.iter_mut().zip(&points) {
            *slot = *p;
        }

        let law = &raw.law;
        positive("law.pbvs.gain", law.pbvs.gain)?;
        positive("law.ibvs.gain", law.ibvs.gain)?;
        positive("law.hvs.gain", law.hvs.gain)?;
        if !(0.0..1.0).contains(&law.pbvs.derivative_gain) {
            return Err(invalid(
                "law.pbvs.derivative_gain",
                "must be in [0, 1)".into(),
            ));
        }
        if !law
            .object_velocity_sigma
            .iter()
            .all(|s| s.is_finite() && *s >= 0.0)
        {
            return Err(invalid(
                "law.object_velocity_sigma",
                "must be finite and >= 0".into(),
            ));
        }
        if !raw.goal.pose.iter().all(|v| v.is_finite()) || raw.goal.pose[2] <= 0.0 {
            return Err(invalid(
                "goal.pose",
                "must be finite with the object in front of the camera (Z > 0)".into(),
            ));
        }

        let s = &raw.safety;
        if !(s.position_margin_rad.is_finite() && s.position_margin_rad >= 0.0) {
            return Err(invalid("safety.position_margin_rad", "must be >= 0".into()));
        }
        if !(s.velocity_scale > 0.0 && s.velocity_scale <= 1.0) {
            return Err(invalid("safety.velocity_scale", "must be in (0, 1]".into()));
        }
        for a in &s.max_acceleration {
            positive("safety.max_acceleration", *a)?;
        }
        positive("safety.singularity_slowdown", s.singularity_slowdown)?;
        if s.singularity_halt.partial_cmp(&s.singularity_slowdown)
            != Some(std::cmp::Ordering::Greater)
        {
            return Err(invalid(
                "safety.singularity_halt",
                "must be > safety.singularity_slowdown".into(),
            ));
        }
        positive(
            "safety.characteristic_length_cm",
            s.characteristic_length_cm,
        )?;
        if s.min_features < 3 || s.min_features > points.len() {
            return Err(invalid(
                "safety.min_features",
                format!("must be in 3..={}", points.len()),
            ));
        }
        positive("safety.max_position_sigma_cm", s.max_position_sigma_cm)?;
        positive("safety.max_rotation_sigma_rad", s.max_rotation_sigma_rad)?;
        for i in 0..arm.dof() {
            let limit = arm.limits().get(i).expect("joint within dof");
            if limit.upper - limit.lower <= 2.0 * s.position_margin_rad {
                return Err(invalid(
                    "safety.position_margin_rad",
                    format!("leaves no range for joint {i}"),
                ));
            }
        }
        let r = &raw.retarget;
        positive("retarget.position_tolerance_cm", r.position_tolerance_cm)?;
        positive("retarget.rotation_tolerance_rad", r.rotation_tolerance_rad)?;
        if r.max_iterations == 0 {
            return Err(invalid(
                "retarget.max_iterations",
                "must be at least 1".into(),
            ));
        }
        if !(r.view_margin_px.is_finite() && r.view_margin_px >= 0.0) {
            return Err(invalid("retarget.view_margin_px", "must be >= 0".into()));
        }
        if let Err((key, problem)) = raw.realtime.check() {
            return Err(invalid(key, problem));
        }

        let mut max_acceleration = JointVector::zeros();
        for i in 0..arm.dof() {
            max_acceleration[i] = s.max_acceleration[i.min(5)];
        }
        Ok(Self {
            namespace: raw.service.namespace,
            node_name: raw.service.node_name,
            period_s: raw.loop_.period_s,
            stale_periods: raw.loop_.stale_periods,
            robot_name: cell.robot.name.clone(),
            arm,
            hand_eye: cell.hand_eye,
            camera,
            model,
            model_len: points.len(),
            law: law.kind,
            laws: LawSettings {
                pbvs: law.pbvs,
                ibvs: law.ibvs,
                hvs: law.hvs,
            },
            object_velocity_sigma: Vector6::from(law.object_velocity_sigma),
            goal_pose: isometry_from_pose_vector(&Vector6::from(raw.goal.pose)),
            safety: raw.safety,
            max_acceleration,
            retarget: raw.retarget,
            realtime: raw.realtime,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped_path() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/controller.toml")
    }

    fn error_of(replace: &str, with: &str) -> String {
        let path = shipped_path();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains(replace), "{replace}");
        ControllerConfig::parse(
            &text.replacen(replace, with, 1),
            &path,
            &Overrides::default(),
        )
        .unwrap_err()
        .to_string()
    }

    #[test]
    fn the_shipped_config_is_valid() {
        let config = ControllerConfig::load(shipped_path(), &Overrides::default()).unwrap();
        assert_eq!(config.namespace, vservo_messages::DEFAULT_NAMESPACE);
        assert_eq!(config.arm.dof(), 6);
        assert_eq!(config.model_len, 5);
        assert_eq!(config.camera.intrinsics.resolution, [640, 480]);
        assert_eq!(config.law, LawKind::Pbvs);
        assert_eq!(config.stale_timeout(), Duration::from_millis(50));
        assert_eq!(config.max_acceleration[5], 8.0);
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        for (replace, with, key) in [
            ("period_s = 0.01", "period_s = 0.0", "loop.period_s"),
            (
                "stale_periods = 5",
                "stale_periods = 1",
                "loop.stale_periods",
            ),
            (
                "singularity_halt = 120.0",
                "singularity_halt = 10.0",
                "safety.singularity_halt",
            ),
            (
                "velocity_scale = 0.5",
                "velocity_scale = 1.5",
                "safety.velocity_scale",
            ),
            (
                "min_features = 4",
                "min_features = 9",
                "safety.min_features",
            ),
            ("priority = 0", "priority = 120", "realtime.priority"),
            (
                "view_margin_px = 10.0",
                "view_margin_px = -1.0",
                "retarget.view_margin_px",
            ),
        ] {
            let error = error_of(replace, with);
            assert!(
                error.contains("controller.toml") && error.contains(key),
                "{key}: {error}"
            );
        }
        let error = error_of("min_features = 4", "min_feature = 4");
        assert!(error.contains("min_feature"), "{error}");
        let error = error_of("cells/crs-a465.toml", "cells/nonexistent.toml");
        assert!(error.contains("nonexistent.toml"), "{error}");
        // The cell's values are checked where they are written.
        let overrides = Overrides {
            cell: None,
            set: vec!["cell.camera.focal_length=-0.4".parse().unwrap()],
        };
        let error = ControllerConfig::load(shipped_path(), &overrides)
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("cell.camera.focal_length=-0.4")
                && error.contains("camera.focal_length"),
            "{error}"
        );
    }
}
