//! A rendered cell's scene file (TOML): the camera model, the object's holes and how the
//! scene looks — everything a [`Renderer`] needs, read by the camera process's `sim` source
//! and by `vservo-render`, so the rendered camera and the recorded sequences share one model.
//!
//! ```toml
//! [camera]          # as a scenario's [camera] (CameraSection)
//! focal_length = 0.4
//! pixel_pitch = [0.00074, 0.00074]
//! resolution = [640, 480]
//! principal_point = [319.5, 239.5]
//! distortion = [-0.08, 0.01, 0.0, 0.0]
//! [[holes]]         # as the tracker's [[holes]]: object frame, cm; normal defaults to +z
//! centre = [5.0, 5.0, 0.0]
//! radius = 0.8
//! [render]          # RenderConfig, every key optional
//! noise_sigma = 2.0
//! ```

use std::path::Path;

use nalgebra::{Point3, Vector3};
use serde::Deserialize;
use vservo_math::MAX_FEATURES;
use vservo_math::camera::{Camera, Distortion, Intrinsics};
use vservo_math::circle::Circle;

use crate::ScenarioError;
use crate::render::{RenderConfig, RenderError, Renderer};
use crate::scenario::CameraSection;

/// One hole of the object: a circle in the object frame (cm).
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

/// The scene file as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub camera: CameraSection,
    pub holes: Vec<HoleSection>,
    #[serde(default)]
    pub render: RenderConfig,
}

/// A checked scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub camera: Camera,
    pub holes: Vec<Circle>,
    pub render: RenderConfig,
}

impl Scene {
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses and checks scene text; `path` names it in errors. The renderer is built once
    /// so that a bad render setting is reported here, naming its key.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ScenarioError> {
        let file: SceneFile = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: path.to_owned(),
            message: e.to_string(),
        })?;
        let invalid = |field: &str, reason: String| ScenarioError::Invalid {
            path: path.to_owned(),
            field: field.to_owned(),
            reason,
        };
        let c = &file.camera;
        if !(c.focal_length.is_finite() && c.focal_length > 0.0) {
            return Err(invalid("camera.focal_length", "must be positive".into()));
        }
        if !c.pixel_pitch.iter().all(|p| p.is_finite() && *p > 0.0) {
            return Err(invalid("camera.pixel_pitch", "must be positive".into()));
        }
        if c.resolution.contains(&0) {
            return Err(invalid("camera.resolution", "must be positive".into()));
        }
        if !c
            .distortion
            .iter()
            .chain(&c.principal_point)
            .all(|v| v.is_finite())
        {
            return Err(invalid("camera", "coefficients must be finite".into()));
        }
        if !(1..=MAX_FEATURES).contains(&file.holes.len()) {
            return Err(invalid(
                "holes",
                format!("needs 1 to {MAX_FEATURES} holes, got {}", file.holes.len()),
            ));
        }
        let mut holes = Vec::with_capacity(file.holes.len());
        for (index, hole) in file.holes.iter().enumerate() {
            let normal = Vector3::from(hole.normal);
            if !(hole.radius.is_finite() && hole.radius > 0.0) {
                return Err(invalid(
                    &format!("holes[{index}].radius"),
                    "must be positive".into(),
                ));
            }
            let finite = hole.centre.iter().all(|v| v.is_finite());
            if !(finite && normal.norm().is_finite() && normal.norm() > 0.0) {
                return Err(invalid(
                    &format!("holes[{index}]"),
                    "centre and normal must be finite, the normal non-zero".into(),
                ));
            }
            holes.push(Circle {
                centre: Point3::from(hole.centre),
                normal: normal.normalize(),
                radius: hole.radius,
            });
        }
        let camera = Camera::new(
            Intrinsics {
                focal_length: c.focal_length,
                pixel_pitch: c.pixel_pitch,
                resolution: c.resolution,
                principal_point: c.principal_point,
            },
            Distortion::from_array(c.distortion),
        );
        let scene = Self {
            camera,
            holes,
            render: file.render,
        };
        Renderer::check(&scene.camera, &scene.holes, &scene.render).map_err(
            |error| match error {
                RenderError::BadConfig { field, .. } => {
                    invalid(&format!("render.{field}"), error.to_string())
                }
                other => invalid("render", other.to_string()),
            },
        )?;
        Ok(scene)
    }

    /// A renderer of this scene (allocates its tables: call once, at start-up).
    pub fn renderer(&self) -> Result<Renderer, RenderError> {
        Renderer::new(self.camera, &self.holes, self.render)
    }

    /// Width and height of the rendered frames, px.
    pub fn resolution(&self) -> [u32; 2] {
        self.camera.intrinsics.resolution
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SCENE: &str = r#"
[camera]
focal_length = 0.4
pixel_pitch = [0.00074, 0.00074]
resolution = [640, 480]
principal_point = [319.5, 239.5]
distortion = [-0.08, 0.01, 0.0, 0.0]
[[holes]]
centre = [5.0, 5.0, 0.0]
radius = 0.8
[[holes]]
centre = [0.0, 0.0, 3.0]
normal = [0.0, 0.0, 2.0]
radius = 0.5
[render]
noise_sigma = 1.5
"#;

    fn error_of(text: &str) -> String {
        Scene::parse(text, Path::new("scene.toml"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_scene_parses_with_render_defaults() {
        let scene = Scene::parse(SCENE, Path::new("scene.toml")).unwrap();
        assert_eq!(scene.resolution(), [640, 480]);
        assert_eq!(scene.holes.len(), 2);
        assert_eq!(scene.holes[0].normal, Vector3::z());
        assert_eq!(scene.holes[1].normal, Vector3::z());
        assert_eq!(scene.holes[1].radius, 0.5);
        assert_eq!(scene.render.noise_sigma, 1.5);
        assert_eq!(
            scene.render.background_level,
            RenderConfig::default().background_level
        );
        assert_eq!(scene.camera.distortion.k1, -0.08);
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let error = error_of(&SCENE.replace("radius = 0.5", "radius = 0.0"));
        assert!(
            error.contains("scene.toml") && error.contains("holes[1].radius"),
            "{error}"
        );
        let error = error_of(&SCENE.replace("noise_sigma = 1.5", "noise_sigma = -1.0"));
        assert!(error.contains("render.noise_sigma"), "{error}");
        let error = error_of(&SCENE.replace("noise_sigma", "noise"));
        assert!(error.contains("noise"), "{error}");
        let error = error_of(&SCENE.replace("resolution = [640, 480]", "resolution = [0, 480]"));
        assert!(error.contains("camera.resolution"), "{error}");
    }

    #[test]
    fn the_shipped_scene_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sim-scene.toml");
        let scene = Scene::load(&path).unwrap();
        assert_eq!(scene.resolution(), [640, 480]);
        assert_eq!(scene.holes.len(), 5);
    }
}
