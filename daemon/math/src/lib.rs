//! The servoing mathematics: camera model, poses, the EKF pose estimator, the three
//! visual-servo laws and the arm kinematics.
//!
//! No I/O and no heap allocation in any per-frame function: everything is a fixed-size
//! nalgebra type, feature sets are at most [`MAX_FEATURES`] long.

/// Most features a frame carries (the chapter: 4 to 6; more hardly helps).
pub const MAX_FEATURES: usize = 6;

pub mod camera;
pub mod circle;
pub mod ekf;
pub mod features;
pub mod figures;
pub mod homography;
pub mod hvs;
pub mod ibvs;
pub mod pbvs;
pub mod pnp;
pub mod pose;
pub mod robot;
pub mod servo;

pub use features::ImagePoints;
