//! A rendered cell's scene: the cell description's camera model and object holes, and how
//! the scene looks (`[sim.render]`) — everything a [`Renderer`] needs, read by the camera
//! process's `sim` source and by `vservo-render`, so the rendered camera, the recorded
//! sequences and the tracker share one model.

use std::path::Path;

use vservo_config::{Cell, ConfigFileError};
use vservo_math::camera::Camera;
use vservo_math::circle::Circle;

use crate::render::{RenderConfig, RenderError, Renderer};

/// A checked scene.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub camera: Camera,
    pub holes: Vec<Circle>,
    pub render: RenderConfig,
}

impl Scene {
    /// The scene of the cell description at `path`.
    pub fn load(path: &Path) -> Result<Self, ConfigFileError> {
        Self::of_cell(&Cell::load(path, &[])?)
    }

    /// The scene of `cell`: its camera and holes, its `[sim.render]` (defaults without one).
    /// The renderer's settings are checked here, naming their key.
    pub fn of_cell(cell: &Cell) -> Result<Self, ConfigFileError> {
        let render = cell.sim.as_ref().map(|sim| sim.render).unwrap_or_default();
        Renderer::check(&cell.camera, &cell.holes, &render)
            .map_err(|error| cell.invalid(&render_key(&error), error.to_string()))?;
        Ok(Self {
            camera: cell.camera,
            holes: cell.holes.clone(),
            render,
        })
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

/// The key of the cell a renderer's complaint is about.
fn render_key(error: &RenderError) -> String {
    match error {
        RenderError::BadConfig { field, .. } => format!("sim.render.{field}"),
        RenderError::TooManyHoles(_) => "object.holes".into(),
        RenderError::BadRadius { index, .. } => format!("object.holes[{index}].radius"),
        RenderError::EmptyImage(..) => "camera.resolution".into(),
        _ => "sim.render".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell_path() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/sim-a465.toml")
    }

    #[test]
    fn the_shipped_scene_is_the_cells_camera_and_object_with_its_looks() {
        let cell = Cell::load(&cell_path(), &[]).unwrap();
        let scene = Scene::of_cell(&cell).unwrap();
        assert_eq!(scene.resolution(), [640, 480]);
        assert_eq!(scene.holes, cell.holes);
        assert_eq!(scene.camera, cell.camera);
        assert_eq!(scene.render.noise_sigma, 2.0);
    }

    #[test]
    fn a_bad_look_names_the_cell_and_the_key() {
        let cell = Cell::load(
            &cell_path(),
            &["sim.render.noise_sigma=-1.0".parse().unwrap()],
        )
        .unwrap();
        let error = Scene::of_cell(&cell).unwrap_err().to_string();
        assert!(
            error.contains("sim.render.noise_sigma=-1.0") && error.contains("noise_sigma"),
            "{error}"
        );
    }
}
