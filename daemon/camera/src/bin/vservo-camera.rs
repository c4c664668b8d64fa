//! The camera-driver process: publishes frames from the configured source (`v4l2` or
//! `file`) on the frame service until the source ends or SIGTERM/SIGINT, then prints its
//! counters. The simulated cell's rendered source is in `vservo-sim-camera` (daemon/sim).
//!
//!   vservo-camera --config config/camera.toml

use std::process::ExitCode;

fn main() -> ExitCode {
    vservo_camera_driver::main("vservo-camera", None)
}
