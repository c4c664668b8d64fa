//! The simulated cell: scenario files, the plant (free camera or arm with joint lag), image
//! formation, the single-process closed loop behind `vservo sim`, the simulated cell
//! process (`vservo-sim-cell`: amplifiers on a CAN bus plus the ground truth, [`cell`]) and
//! its rendered camera (`vservo-sim-camera`: the camera process with the `sim` source,
//! [`camera`]).

pub mod amplifier;
pub mod arm;
pub mod camera;
pub mod cell;
pub mod output;
pub mod plant;
pub mod plots;
pub mod recording;
pub mod render;
pub mod runner;
pub mod scenario;
pub mod scene;
pub mod trace;

use std::path::PathBuf;

/// Why a scenario could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {field}: {reason}")]
    Invalid {
        path: PathBuf,
        field: String,
        reason: String,
    },
}

/// Why a simulation could not run or write its results.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error("arm kinematics: {0}")]
    Kinematics(vservo_math::robot::KinematicsError),
    #[error("joint limits: {0}")]
    Limits(vservo_math::robot::LimitError),
    #[error("noise.pixel_sigma {0} is not a valid standard deviation")]
    Noise(f64),
    #[error("estimator: {0}")]
    Ekf(vservo_math::ekf::EkfError),
    #[error("initial pose estimate: {0}")]
    Pnp(vservo_math::pnp::PnpError),
    #[error("{path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Trace(#[from] trace::TraceError),
    #[error(transparent)]
    Plot(#[from] plots::PlotError),
}
