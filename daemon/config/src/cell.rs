//! The cell description (`config/cells/*.toml`): one file per cell, read by every process.
//!
//! ```toml
//! name = "CRS A465 cell"
//! robot = "../robots/crs-a465.toml"    # the arm: DH table, joint limits, servo lag
//! [bus]
//! interface = "can0"                  # SocketCAN, or "user:<name>" (shared-memory bus)
//! [drives]                            # the joint interface (crate::drives)
//! cycle_ms = 5
//! [drives.timeouts] ...  [drives.heartbeat] ...  [drives.stream] ...
//! [[drives.joints]]                   # one per robot joint, base to tip
//! name = "waist"
//! node_id = 1
//! ...
//! [camera]                            # intrinsics (cm) and Brown–Conrady distortion
//! [hand_eye]                          # T_EC: position (cm), rpy = [φ, α, ψ] (rad)
//! [[object.holes]]                    # the object's holes, object frame (cm)
//! [sim]                               # only a simulated cell: the simulation's truth
//! ```
//!
//! A simulated cell is usually `based_on` the real one and changes the bus and adds `[sim]`.
//! Each concept is checked once, here; every error names the file, line and key.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector3};
use serde::Deserialize;
use vservo_math::MAX_FEATURES;
use vservo_math::camera::{Camera, Distortion, Intrinsics};
use vservo_math::circle::Circle;
use vservo_math::robot::{PoseConfig, Robot, RobotConfig, RobotModel, SerialArm};

use crate::drives::{ConfigError as DrivesError, DrivesSection, JointsConfig};
use crate::file::{ConfigFileError, Document, Origin, Override};

/// The keys of a cell file that are paths (relative to the file that sets them).
const PATH_KEYS: [&str; 1] = ["robot"];

/// `[camera]` as written: lengths in cm (only F/P matters), pixels, K1 K2 P1 P2.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    pub focal_length: f64,
    pub pixel_pitch: [f64; 2],
    pub resolution: [u32; 2],
    pub principal_point: [f64; 2],
    #[serde(default)]
    pub distortion: [f64; 4],
}

impl CameraSection {
    /// The checked camera model; `Err((key, problem))` with the key below `[camera]`.
    pub fn check(&self) -> Result<Camera, (&'static str, String)> {
        if !(self.focal_length.is_finite() && self.focal_length > 0.0) {
            return Err(("focal_length", "must be a positive length".into()));
        }
        if !self.pixel_pitch.iter().all(|p| p.is_finite() && *p > 0.0) {
            return Err(("pixel_pitch", "must be two positive lengths".into()));
        }
        if self.resolution.contains(&0) {
            return Err(("resolution", "must be at least one pixel each way".into()));
        }
        if !self.principal_point.iter().all(|v| v.is_finite()) {
            return Err(("principal_point", "must be finite".into()));
        }
        if !self.distortion.iter().all(|v| v.is_finite()) {
            return Err(("distortion", "must be finite".into()));
        }
        Ok(Camera::new(
            Intrinsics {
                focal_length: self.focal_length,
                pixel_pitch: self.pixel_pitch,
                resolution: self.resolution,
                principal_point: self.principal_point,
            },
            Distortion::from_array(self.distortion),
        ))
    }
}

/// One `[[object.holes]]`: a circle in the object frame (cm); the normal defaults to +z.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoleSection {
    pub centre: [f64; 3],
    #[serde(default = "facing_z")]
    pub normal: [f64; 3],
    pub radius: f64,
}

fn facing_z() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

/// `[object]` as written.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSection {
    pub holes: Vec<HoleSection>,
}

impl ObjectSection {
    /// The checked holes; `Err((key, problem))` with the key below `[object]`.
    pub fn check(&self) -> Result<Vec<Circle>, (String, String)> {
        if !(1..=MAX_FEATURES).contains(&self.holes.len()) {
            return Err((
                "holes".into(),
                format!("needs 1 to {MAX_FEATURES} holes, got {}", self.holes.len()),
            ));
        }
        let mut holes = Vec::with_capacity(self.holes.len());
        for (index, hole) in self.holes.iter().enumerate() {
            if !(hole.radius.is_finite() && hole.radius > 0.0) {
                return Err((format!("holes[{index}].radius"), "must be positive".into()));
            }
            if !hole.centre.iter().all(|v| v.is_finite()) {
                return Err((format!("holes[{index}].centre"), "must be finite".into()));
            }
            let normal = Vector3::from(hole.normal);
            if !(normal.norm().is_finite() && normal.norm() > 0.0) {
                return Err((
                    format!("holes[{index}].normal"),
                    "must be finite and non-zero".into(),
                ));
            }
            holes.push(Circle {
                centre: Point3::from(hole.centre),
                normal: normal.normalize(),
                radius: hole.radius,
            });
        }
        Ok(holes)
    }
}

/// `[bus]` as written.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusSection {
    /// `can0`, `vcan0` (SocketCAN) or `user:<name>` (the shared-memory user-space bus).
    pub interface: String,
}

/// How the rendered scene looks (grey levels 0..255).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// Background brightness at the image centre.
    pub background_level: f64,
    /// Relative change of the illumination from the left to the right edge and from the top to
    /// the bottom edge (0.2: 20 % brighter on the right than on the left).
    pub illumination_gradient: [f64; 2],
    /// Brightness of a hole relative to the lit surface around it.
    pub hole_albedo: f64,
    /// Standard deviation of the optical blur, px (0: a perfectly sharp lens).
    pub blur_sigma_px: f64,
    /// Sensor noise, grey levels.
    pub noise_sigma: f64,
    pub seed: u64,
    /// The object's plate, whose four corners are corner features; none by default.
    pub plate: Option<Plate>,
}

/// A rectangular plate in the object's z = 0 plane, centred on its origin, lit brighter (or
/// darker) than the background; the holes lie on it.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plate {
    /// Half sizes along the object's x and y, cm.
    pub half_size: [f64; 2],
    /// Brightness relative to the background (1.2: 20 % brighter).
    pub brightness: f64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            background_level: 190.0,
            illumination_gradient: [0.2, -0.1],
            hole_albedo: 0.2,
            blur_sigma_px: 0.6,
            noise_sigma: 2.0,
            seed: 1,
            plate: None,
        }
    }
}

fn default_rate_hz() -> f64 {
    100.0
}

/// `[sim.start]`: where the simulated drives power on.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimStart {
    /// Joint angles (rad), one per joint.
    pub joints: Vec<f64>,
    /// The object in the camera at start, W0 = (X, Y, Z, φ, α, ψ) (cm, rad).
    pub object_in_camera: [f64; 6],
}

/// `[sim.object]`: the simulated object's motion.
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimObject {
    /// The object in the base frame (X, Y, Z, φ, α, ψ); then the start joints follow by IK.
    pub pose_in_base: Option<[f64; 6]>,
    /// Constant velocity in the base frame, cm/s.
    #[serde(default)]
    pub velocity: [f64; 3],
}

/// `[sim]`: the simulation's truth, for a simulated cell only.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSection {
    /// Ground-truth rate = rendered frame rate (Hz).
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// First-order time constant of each simulated amplifier's position loop (s); default
    /// the robot file's `lag_time_constant_s`.
    pub servo_lag_s: Option<f64>,
    pub start: SimStart,
    #[serde(default)]
    pub object: SimObject,
    #[serde(default)]
    pub render: RenderConfig,
}

/// A cell file as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CellFile {
    name: String,
    robot: PathBuf,
    bus: BusSection,
    drives: DrivesSection,
    camera: CameraSection,
    #[serde(default)]
    hand_eye: PoseConfig,
    object: ObjectSection,
    sim: Option<SimSection>,
}

/// A checked cell.
#[derive(Clone, Debug)]
pub struct Cell {
    pub name: String,
    /// The robot file, resolved.
    pub robot_path: PathBuf,
    pub robot: Robot,
    /// The CAN interface of the amplifiers.
    pub interface: String,
    /// The joint interface: the drives with the robot's limits.
    pub joints: JointsConfig,
    pub camera: Camera,
    /// `T_EC`: the camera in the flange frame.
    pub hand_eye: Isometry3<f64>,
    /// The object's holes, in the order the tracker reports them.
    pub holes: Vec<Circle>,
    /// The simulation's truth, for a simulated cell.
    pub sim: Option<SimSection>,
    document: Document,
}

impl Cell {
    /// Reads and checks the cell file at `path` (and what it is based on) with `overrides`
    /// (keys as in the file: `bus.interface=vcan0`).
    pub fn load(path: &Path, overrides: &[Override]) -> Result<Self, ConfigFileError> {
        Self::from_document(Document::read(path, overrides, &PATH_KEYS)?)
    }

    /// As [`Cell::load`], the file's text given.
    pub fn parse(text: &str, path: &Path, overrides: &[Override]) -> Result<Self, ConfigFileError> {
        Self::from_document(Document::parse(text, path, overrides, &PATH_KEYS)?)
    }

    fn from_document(document: Document) -> Result<Self, ConfigFileError> {
        let file: CellFile = document.deserialize()?;
        let invalid = |key: &str, problem: String| document.invalid(key, problem);
        if file.name.trim().is_empty() {
            return Err(invalid("name", "must not be empty".into()));
        }
        if file.bus.interface.trim().is_empty() {
            return Err(invalid(
                "bus.interface",
                "must name a SocketCAN interface (can0) or a user-space bus (user:<name>)".into(),
            ));
        }
        let camera = file
            .camera
            .check()
            .map_err(|(key, problem)| invalid(&format!("camera.{key}"), problem))?;
        let holes = file
            .object
            .check()
            .map_err(|(key, problem)| invalid(&format!("object.{key}"), problem))?;
        for (field, values) in [
            ("position", file.hand_eye.position),
            ("rpy", file.hand_eye.rpy),
        ] {
            if !values.iter().all(|v| v.is_finite()) {
                return Err(invalid(
                    &format!("hand_eye.{field}"),
                    "must be finite".into(),
                ));
            }
        }
        let robot_path = file.robot.clone();
        let robot = load_robot(&robot_path)?;
        let arm = robot_arm(&robot).ok_or_else(|| {
            invalid(
                "robot",
                format!(
                    "{} is a free camera; a cell needs an arm",
                    robot_path.display()
                ),
            )
        })?;
        if file.drives.joints.len() != arm.dof() {
            return Err(invalid(
                "drives.joints",
                format!(
                    "{} drives for the {} joints of {}",
                    file.drives.joints.len(),
                    arm.dof(),
                    robot_path.display()
                ),
            ));
        }
        let limits: Vec<(f64, f64, f64)> = (0..arm.dof())
            .filter_map(|i| arm.limits().get(i))
            .map(|limit| (limit.lower, limit.upper, limit.max_velocity))
            .collect();
        let joints = JointsConfig::new(&file.name, file.drives, &limits);
        joints.validate().map_err(|error| match error {
            DrivesError::Cell { key, problem } => {
                invalid(&format!("drives.{key}"), problem.to_string())
            }
            DrivesError::ProfileInit {
                profile,
                entry,
                problem,
            } => invalid(
                &format!("drives.profiles.{profile}.init[{entry}]"),
                problem.to_string(),
            ),
            DrivesError::Profile {
                profile,
                key,
                problem,
            } => invalid(
                &format!("drives.profiles.{profile}.{key}"),
                problem.to_string(),
            ),
            DrivesError::Joint {
                joint,
                key,
                problem,
            } => {
                let index = joints.joints.iter().position(|j| j.name == joint);
                let key = match (key, index) {
                    // Limits that do not fit in counts: the drive's scale is what to check.
                    (_, Some(i)) if problem == crate::drives::Problem::CountsOverflow => {
                        format!("drives.joints[{i}].counts_per_rad")
                    }
                    ("lower" | "upper" | "max_velocity", Some(i)) => {
                        // The limits are the robot file's.
                        return ConfigFileError::Key {
                            origin: Origin::File(robot_path.clone()),
                            line: None,
                            key: format!("joints[{i}].{key}"),
                            problem: format!("joint {joint:?}: {problem}"),
                        };
                    }
                    (_, Some(i)) => format!("drives.joints[{i}].{key}"),
                    (_, None) => "drives.joints".to_owned(),
                };
                invalid(&key, problem.to_string())
            }
        })?;
        if let Some(sim) = &file.sim {
            check_sim(sim, arm.dof()).map_err(|(key, problem)| invalid(&key, problem))?;
        }
        Ok(Self {
            name: file.name,
            robot_path,
            robot,
            interface: file.bus.interface,
            joints,
            camera,
            hand_eye: file.hand_eye.to_isometry(),
            holes,
            sim: file.sim,
            document,
        })
    }

    /// The cell's arm (a cell's robot always is one).
    pub fn arm(&self) -> &SerialArm {
        robot_arm(&self.robot).expect("checked at load: the robot is an arm")
    }

    /// The cell file asked for.
    pub fn path(&self) -> &Path {
        self.document.path()
    }

    /// A value of the cell that is not acceptable to a process: names where it was set.
    pub fn invalid(&self, key: &str, problem: impl Into<String>) -> ConfigFileError {
        self.document.invalid(key, problem)
    }
}

fn robot_arm(robot: &Robot) -> Option<&SerialArm> {
    match &robot.model {
        RobotModel::Arm(arm) => Some(arm),
        RobotModel::Free => None,
    }
}

/// Reads and checks a robot file (`config/robots/*.toml`).
pub fn load_robot(path: &Path) -> Result<Robot, ConfigFileError> {
    let document = Document::read(path, &[], &[])?;
    let config: RobotConfig = document.deserialize()?;
    config
        .validate()
        .map_err(|error| document.invalid(&error.path, error.problem.to_string()))
}

fn check_sim(sim: &SimSection, dof: usize) -> Result<(), (String, String)> {
    let finite = |values: &[f64]| values.iter().all(|v| v.is_finite());
    let bad = |key: &str, problem: String| Err((format!("sim.{key}"), problem));
    if !(sim.rate_hz.is_finite() && sim.rate_hz > 0.0 && sim.rate_hz <= 10_000.0) {
        return bad(
            "rate_hz",
            format!("must be in (0, 10000] Hz, got {}", sim.rate_hz),
        );
    }
    if let Some(tau) = sim.servo_lag_s
        && !(tau.is_finite() && tau >= 0.0)
    {
        return bad("servo_lag_s", format!("must be >= 0 s, got {tau}"));
    }
    if sim.start.joints.len() != dof || !finite(&sim.start.joints) {
        return bad(
            "start.joints",
            format!(
                "needs {dof} finite values (one per joint), got {}",
                sim.start.joints.len()
            ),
        );
    }
    if !finite(&sim.start.object_in_camera) {
        return bad("start.object_in_camera", "must be finite".into());
    }
    if sim.start.object_in_camera[2] <= 0.0 {
        return bad(
            "start.object_in_camera",
            format!(
                "Z must be in front of the camera (> 0), got {}",
                sim.start.object_in_camera[2]
            ),
        );
    }
    if !finite(&sim.object.velocity) {
        return bad("object.velocity", "must be finite".into());
    }
    if sim.object.pose_in_base.is_some_and(|pose| !finite(&pose)) {
        return bad("object.pose_in_base", "must be finite".into());
    }
    Ok(())
}
