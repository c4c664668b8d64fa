//! The simulated cell's camera: the camera-driver process (`vservo_camera_driver`, the same
//! loop as `vservo-camera`) with the rendered `sim` source plugged in, which renders the
//! cell's ground truth (`sim/truth`). `vservo up --sim` and `vservo-sim.target` start it in
//! place of `vservo-camera` (docs/camera.md).
//!
//!   vservo-sim-camera --config config/camera-sim.toml

use std::process::ExitCode;

use vservo_sim::camera::RenderedCamera;

fn main() -> ExitCode {
    vservo_camera_driver::main("vservo-sim-camera", Some(&RenderedCamera))
}
