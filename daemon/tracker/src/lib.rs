//! The windowed feature tracker (spec §3, §7): acquisition of the object's holes in the full
//! frame, then per frame one small window per hole around the EKF's prediction, a sub-pixel
//! centroid in each, and the EKF update with the features found.
//!
//! Per frame, [`Tracker::process`] takes a borrowed 8-bit frame and the camera displacement
//! commanded since the previous frame (the EKF's known input) and allocates nothing: every
//! buffer is sized at [`Tracker::new`] for the camera's resolution.
//!
//! States: searching (acquisition every frame until it succeeds) → tracking (≥ 4 features
//! found) → coasting (fewer than 4: prediction only, windows growing each frame) → after
//! `coast_frames` coasting frames, lost, and searching again.

pub mod acquire;
pub mod frame;
pub mod process;
pub mod window;

use acquire::{BlobLimits, Candidate, Detector};
pub use frame::FrameRef;
use nalgebra::{Isometry3, Matrix2, Matrix6, Point2, Point3, Rotation3, Vector2};
use serde::{Deserialize, Serialize};
use vservo_math::MAX_FEATURES;
use vservo_math::camera::Camera;
use vservo_math::circle::{Circle, centroid_bias};
use vservo_math::ekf::{EkfConfig, EkfError, PoseEkf};
use vservo_math::features::ImagePoints;
use vservo_math::ibvs::Screw;
use vservo_math::pnp::{PnpOptions, pose_from_points};
pub use window::{Blob, Rejection, Window, measure_window};

/// Most blobs acquisition considers (the largest hole-like ones).
pub const MAX_CANDIDATES: usize = 10;

/// Window sizing.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindowConfig {
    /// Half size beyond the blob's extent = `sigma_scale` × the predicted standard deviation.
    pub sigma_scale: f64,
    /// Fixed clearance between the expected blob edge and the window border, px.
    pub margin_px: f64,
    /// Bounds of the half size, px.
    pub min_half_px: f64,
    pub max_half_px: f64,
    /// Extra half size per coasted frame, px.
    pub coast_growth_px: f64,
    /// Extra half size per pixel of image motion predicted for the frame (per axis): the arm
    /// makes the commanded motion, but not always within the frame it was commanded for (the
    /// drives' lag, a late bus cycle), so a hole may be up to a frame's motion off its
    /// prediction either way.
    pub motion_margin: f64,
}

impl Default for WindowConfig {
    fn default() -> Self {
        Self {
            sigma_scale: 4.0,
            margin_px: 4.0,
            min_half_px: 6.0,
            max_half_px: 60.0,
            coast_growth_px: 6.0,
            motion_margin: 1.0,
        }
    }
}

/// Which blobs are believed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BlobConfig {
    /// Bright minus dark class mean, grey levels, below which a window is empty.
    pub min_contrast: f64,
    pub min_area_px: f64,
    /// Largest blob acquisition accepts, px.
    pub max_area_px: f64,
    /// Largest relative change of the area from the expected one (scaled by depth²).
    pub max_area_change: f64,
    /// Largest change of the elongation √(λmax/λmin) from the last accepted blob.
    pub max_elongation_change: f64,
    /// Largest elongation acquisition accepts.
    pub max_elongation: f64,
}

impl Default for BlobConfig {
    fn default() -> Self {
        Self {
            min_contrast: 25.0,
            min_area_px: 12.0,
            max_area_px: 20_000.0,
            max_area_change: 0.4,
            max_elongation_change: 0.5,
            max_elongation: 5.0,
        }
    }
}

/// Matching blobs to the model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AcquisitionConfig {
    /// Blobs tried (largest first), at most [`MAX_CANDIDATES`].
    pub max_candidates: usize,
    /// An assignment is accepted only with an RMS reprojection error below this, px.
    pub max_rms_px: f64,
    /// Expected object orientation (φ, α, ψ), rad: a symmetric object (the seed object has a
    /// four-fold symmetry) fits equally well under several labellings; the one closest to
    /// this orientation wins.
    pub prior_rpy: [f64; 3],
    /// Score penalty per radian away from `prior_rpy`, px.
    pub prior_weight_px_per_rad: f64,
}

impl Default for AcquisitionConfig {
    fn default() -> Self {
        Self {
            max_candidates: 7,
            max_rms_px: 2.0,
            prior_rpy: [0.0; 3],
            prior_weight_px_per_rad: 1.0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Nominal frame period, s: used when capture times are missing or implausible.
    pub period_s: f64,
    /// Frames of coasting (fewer than 4 features) before the track is declared lost.
    pub coast_frames: u32,
    /// Subtract the perspective bias of hole centroids (ellipse centre − image of the centre,
    /// from the predicted pose) before the EKF update.
    pub correct_centroid_bias: bool,
    pub window: WindowConfig,
    pub blob: BlobConfig,
    pub acquisition: AcquisitionConfig,
    pub ekf: EkfConfig,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            period_s: 0.01,
            coast_frames: 3,
            correct_centroid_bias: true,
            window: WindowConfig::default(),
            blob: BlobConfig::default(),
            acquisition: AcquisitionConfig::default(),
            ekf: EkfConfig::default(),
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrackerError {
    #[error("frame is {width}x{height}, the camera's is {}x{}", expected[0], expected[1])]
    WrongSize {
        width: u32,
        height: u32,
        expected: [u32; 2],
    },
    #[error("stride {stride} is smaller than the width {width}")]
    StrideTooSmall { stride: u32, width: u32 },
    #[error("frame buffer holds {len} bytes, the frame needs {needed}")]
    ShortBuffer { len: usize, needed: usize },
    #[error("the model needs 4 to {MAX_FEATURES} holes, got {0}")]
    ModelSize(usize),
    #[error("camera resolution {0}x{1} is empty")]
    EmptyImage(u32, u32),
    #[error("config: {0}")]
    Config(&'static str),
    #[error("estimator: {0}")]
    Ekf(EkfError),
}

/// The tracker's state after a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackStatus {
    /// No lock: acquisition found no acceptable assignment in this frame.
    #[default]
    Searching,
    /// Acquired in this frame (EKF initialised from the acquisition pose).
    Acquired,
    /// At least 4 features measured and used.
    Tracking,
    /// Fewer than 4 features: prediction only, for this many frames so far.
    Coasting { frames: u32 },
    /// Coasted too long: the track is dropped and the next frame searches.
    Lost,
}

/// One feature in one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FeatureObservation {
    pub valid: bool,
    /// Measured centroid, frame pixels (distorted).
    pub pixel: Point2<f64>,
    /// Ideal normalised coordinates of the hole's centre (distortion removed, centroid bias
    /// subtracted when configured): what the EKF and the laws use.
    pub normalised: Vector2<f64>,
    pub area_px: f64,
    /// The window searched (empty during acquisition).
    pub window: Window,
    /// Why the feature is missing, when it is.
    pub rejection: Option<Rejection>,
}

/// Everything one frame produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackOutput {
    pub sequence: u64,
    pub capture_time_ns: u64,
    /// The time from the previous frame the EKF predicted over, s (the nominal period for
    /// the first frame and for an implausible gap).
    pub frame_gap_s: f64,
    pub status: TrackStatus,
    pub features: [FeatureObservation; MAX_FEATURES],
    pub len: usize,
    /// The valid features as the EKF saw them.
    pub points: ImagePoints,
    /// Object in camera after this frame's update, and its covariance (X, Y, Z, φ, α, ψ).
    pub pose: Isometry3<f64>,
    pub pose_covariance: Matrix6<f64>,
    /// Acquisitions so far (a re-acquisition shows as an increment).
    pub acquisitions: u64,
}

/// Per-feature memory of the last accepted blob, for window sizes and plausibility checks.
#[derive(Clone, Copy, Debug, Default)]
struct Reference {
    area: f64,
    elongation: f64,
    half_extent: [f64; 2],
    depth: f64,
}

pub struct Tracker {
    camera: Camera,
    model: [Circle; MAX_FEATURES],
    points: [Point3<f64>; MAX_FEATURES],
    len: usize,
    config: TrackerConfig,
    ekf: PoseEkf,
    locked: bool,
    coasted: u32,
    last_capture_ns: Option<u64>,
    references: [Reference; MAX_FEATURES],
    detector: Detector,
    candidates: [Candidate; MAX_CANDIDATES],
    output: TrackOutput,
}

impl Tracker {
    /// A tracker for the holes `model` (object frame) seen by `camera`.
    pub fn new(
        camera: Camera,
        model: &[Circle],
        config: TrackerConfig,
    ) -> Result<Self, TrackerError> {
        if !(4..=MAX_FEATURES).contains(&model.len()) {
            return Err(TrackerError::ModelSize(model.len()));
        }
        let [w, h] = camera.intrinsics.resolution;
        if w == 0 || h == 0 {
            return Err(TrackerError::EmptyImage(w, h));
        }
        if config.period_s.is_nan() || config.period_s <= 0.0 {
            return Err(TrackerError::Config("period_s must be positive"));
        }
        if !(config.window.min_half_px > 1.0
            && config.window.max_half_px >= config.window.min_half_px)
        {
            return Err(TrackerError::Config(
                "window: need 1 < min_half_px <= max_half_px",
            ));
        }
        if !(4..=MAX_CANDIDATES).contains(&config.acquisition.max_candidates) {
            return Err(TrackerError::Config(
                "acquisition.max_candidates must be 4 to 10",
            ));
        }
        let mut circles = [Circle::facing_z(Point3::origin(), 1.0); MAX_FEATURES];
        circles[..model.len()].copy_from_slice(model);
        let mut points = [Point3::origin(); MAX_FEATURES];
        for (p, c) in points.iter_mut().zip(model) {
            *p = c.centre;
        }
        let ekf = PoseEkf::new(&points[..model.len()], camera.fx(), camera.fy(), config.ekf)
            .map_err(TrackerError::Ekf)?;
        Ok(Self {
            camera,
            model: circles,
            points,
            len: model.len(),
            config,
            ekf,
            locked: false,
            coasted: 0,
            last_capture_ns: None,
            references: [Reference::default(); MAX_FEATURES],
            detector: Detector::new(w as usize, h as usize),
            candidates: [Candidate::default(); MAX_CANDIDATES],
            output: TrackOutput {
                sequence: 0,
                capture_time_ns: 0,
                frame_gap_s: config.period_s,
                status: TrackStatus::Searching,
                features: [FeatureObservation::default(); MAX_FEATURES],
                len: model.len(),
                points: ImagePoints::empty(model.len()),
                pose: Isometry3::identity(),
                pose_covariance: Matrix6::zeros(),
                acquisitions: 0,
            },
        })
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    pub fn output(&self) -> &TrackOutput {
        &self.output
    }

    pub fn ekf(&self) -> &PoseEkf {
        &self.ekf
    }

    /// Drop the track: the next frame runs a full-frame acquisition.
    pub fn request_acquisition(&mut self) {
        self.locked = false;
    }

    /// The current features as a goal for IBVS/HVS: `None` unless every feature was measured
    /// in the last frame.
    pub fn teach(&self) -> Option<ImagePoints> {
        let o = &self.output;
        let locked = matches!(o.status, TrackStatus::Tracking | TrackStatus::Acquired);
        (locked && o.points.valid_count() == self.len).then_some(o.points)
    }

    /// Processes one frame. `camera_motion` is the camera displacement commanded since the
    /// previous frame (camera frame, cm and rad: the sum of every set point's screw × period),
    /// the EKF's known input over the frame gap.
    pub fn process(
        &mut self,
        frame: &FrameRef<'_>,
        camera_motion: &Screw,
    ) -> Result<&TrackOutput, TrackerError> {
        frame.check(self.camera.intrinsics.resolution)?;
        let dt = match self.last_capture_ns {
            Some(last) if frame.capture_time_ns > last => {
                let dt = (frame.capture_time_ns - last) as f64 * 1e-9;
                if dt <= 10.0 * self.config.period_s {
                    dt
                } else {
                    self.config.period_s
                }
            }
            _ => self.config.period_s,
        };
        self.last_capture_ns = Some(frame.capture_time_ns);
        self.output.frame_gap_s = dt;
        self.output.sequence = frame.sequence;
        self.output.capture_time_ns = frame.capture_time_ns;
        self.output.points = ImagePoints::empty(self.len);
        self.output.features = [FeatureObservation::default(); MAX_FEATURES];
        if self.locked {
            self.track(frame, dt, camera_motion)?;
        } else {
            self.acquire(frame);
        }
        self.output.pose = self.ekf.pose();
        self.output.pose_covariance = self.ekf.pose_covariance();
        Ok(&self.output)
    }

    fn track(
        &mut self,
        frame: &FrameRef<'_>,
        dt: f64,
        camera_motion: &Screw,
    ) -> Result<(), TrackerError> {
        let previous_pose = self.ekf.pose();
        self.ekf.predict(dt, &(camera_motion / dt));
        let predictions = self.ekf.predicted_features();
        let predicted_pose = self.ekf.pose();
        let [w, h] = self.camera.intrinsics.resolution;
        let blob = self.config.blob;
        #[allow(clippy::needless_range_loop)] // j indexes five parallel arrays
        for j in 0..self.len {
            let observation = &mut self.output.features[j];
            let Some(prediction) = predictions[j] else {
                observation.rejection = Some(Rejection::OutsideImage);
                continue;
            };
            let centre = self.camera.pixel_from_normalised(&prediction.normalised);
            if !self.camera.in_image(&centre, 0.0) {
                observation.rejection = Some(Rejection::OutsideImage);
                continue;
            }
            // Covariance through the distortion: J = diag(f)·∂dist/∂x·diag(1/f).
            let f = Matrix2::new(self.camera.fx(), 0.0, 0.0, self.camera.fy());
            let f_inv = Matrix2::new(1.0 / self.camera.fx(), 0.0, 0.0, 1.0 / self.camera.fy());
            let j_px = f * self.camera.distortion.jacobian(&prediction.normalised) * f_inv;
            let cov = j_px * prediction.covariance_px2 * j_px.transpose();
            let reference = &self.references[j];
            let scale = reference.depth / prediction.depth;
            let wc = &self.config.window;
            let grow = wc.coast_growth_px * self.coasted as f64;
            let motion = image_motion(
                &self.camera,
                &self.points[j],
                &previous_pose,
                &predicted_pose,
            );
            let half = |extent: f64, var: f64, motion: f64| {
                (extent * scale
                    + wc.sigma_scale * var.max(0.0).sqrt()
                    + wc.margin_px
                    + grow
                    + wc.motion_margin * motion.abs())
                .clamp(wc.min_half_px, wc.max_half_px)
            };
            let (hx, hy) = (
                half(reference.half_extent[0], cov[(0, 0)], motion.x),
                half(reference.half_extent[1], cov[(1, 1)], motion.y),
            );
            let window = Window {
                u_min: (centre.x - hx).floor().max(0.0) as u32,
                v_min: (centre.y - hy).floor().max(0.0) as u32,
                u_max: ((centre.x + hx).ceil() + 1.0).min(w as f64) as u32,
                v_max: ((centre.y + hy).ceil() + 1.0).min(h as f64) as u32,
            };
            observation.window = window;
            let measured = measure_window(frame, &window, blob.min_contrast, blob.min_area_px)
                .and_then(|b| {
                    let expected_area = reference.area * scale * scale;
                    if (b.area / expected_area - 1.0).abs() > blob.max_area_change {
                        return Err(Rejection::AreaChange);
                    }
                    if (b.elongation() - reference.elongation).abs() > blob.max_elongation_change {
                        return Err(Rejection::ShapeChange);
                    }
                    Ok(b)
                });
            match measured {
                Ok(b) => {
                    observation.valid = true;
                    observation.pixel = b.centroid;
                    observation.area_px = b.area;
                    observation.normalised = self.camera.normalised_from_pixel(&b.centroid);
                    if self.config.correct_centroid_bias
                        && let Some(bias) = centroid_bias(&predicted_pose, &self.model[j])
                    {
                        observation.normalised -= bias;
                    }
                    self.output.points.set(j, observation.normalised);
                    self.references[j] = Reference {
                        area: b.area,
                        elongation: b.elongation(),
                        half_extent: b.half_extent(),
                        depth: prediction.depth,
                    };
                }
                Err(r) => observation.rejection = Some(r),
            }
        }
        if self.output.points.valid_count() >= 4 {
            self.ekf
                .update(&self.output.points)
                .map_err(TrackerError::Ekf)?;
            self.coasted = 0;
            self.output.status = TrackStatus::Tracking;
        } else {
            self.output.points = ImagePoints::empty(self.len);
            self.coasted += 1;
            if self.coasted > self.config.coast_frames {
                self.locked = false;
                self.output.status = TrackStatus::Lost;
            } else {
                self.output.status = TrackStatus::Coasting {
                    frames: self.coasted,
                };
            }
        }
        Ok(())
    }

    /// Full-frame detection and matching; initialises the EKF on success.
    fn acquire(&mut self, frame: &FrameRef<'_>) {
        self.output.status = TrackStatus::Searching;
        let b = &self.config.blob;
        let limits = BlobLimits {
            min_area: b.min_area_px,
            max_area: b.max_area_px,
            max_elongation: b.max_elongation,
            min_contrast: b.min_contrast,
        };
        let k_max = self.config.acquisition.max_candidates;
        let found = self
            .detector
            .detect(frame, &limits, &mut self.candidates[..k_max]);
        let n = self.len;
        if found < n {
            return;
        }
        let mut image = [Point2::origin(); MAX_CANDIDATES];
        for (p, c) in image.iter_mut().zip(&self.candidates[..found]) {
            let x = self.camera.normalised_from_pixel(&c.centroid);
            *p = Point2::new(x.x, x.y);
        }
        let Some((assignment, pose)) = self.best_assignment(&image[..found]) else {
            return;
        };
        self.ekf.initialise(&pose);
        for j in 0..n {
            let c = self.candidates[assignment[j]];
            let depth = (pose * self.points[j]).z;
            let blob = Blob {
                centroid: c.centroid,
                area: c.area,
                second_moments: c.second_moments,
                threshold: 0,
                contrast: 0.0,
            };
            self.references[j] = Reference {
                area: c.area,
                elongation: blob.elongation(),
                half_extent: blob.half_extent(),
                depth,
            };
            let mut normalised = Vector2::new(image[assignment[j]].x, image[assignment[j]].y);
            if self.config.correct_centroid_bias
                && let Some(bias) = centroid_bias(&pose, &self.model[j])
            {
                normalised -= bias;
            }
            let o = &mut self.output.features[j];
            o.valid = true;
            o.pixel = c.centroid;
            o.normalised = normalised;
            o.area_px = c.area;
            self.output.points.set(j, normalised);
        }
        self.locked = true;
        self.coasted = 0;
        self.output.acquisitions += 1;
        self.output.status = TrackStatus::Acquired;
    }

    /// Tries every injective assignment of model holes to candidates and keeps the one whose
    /// pose explains the image best (RMS reprojection error plus the orientation prior).
    fn best_assignment(
        &self,
        image: &[Point2<f64>],
    ) -> Option<([usize; MAX_FEATURES], Isometry3<f64>)> {
        let n = self.len;
        let k = image.len();
        let acq = &self.config.acquisition;
        let quick = PnpOptions {
            max_iterations: 200,
            ..PnpOptions::default()
        };
        let prior =
            Rotation3::from_euler_angles(acq.prior_rpy[2], acq.prior_rpy[1], acq.prior_rpy[0]);
        let f = self.camera.fx();
        let mut best: Option<(f64, [usize; MAX_FEATURES], Isometry3<f64>)> = None;
        let mut index = [0usize; MAX_FEATURES];
        let mut chosen = [Point2::origin(); MAX_FEATURES];
        'odometer: loop {
            let distinct = (0..n).all(|a| (0..a).all(|b| index[a] != index[b]));
            if distinct {
                for j in 0..n {
                    chosen[j] = image[index[j]];
                }
                if let Ok(solution) = pose_from_points(&self.points[..n], &chosen[..n], &quick) {
                    {
                        let rms_px = solution.rms_residual * f;
                        if rms_px <= acq.max_rms_px {
                            let angle = (prior.inverse()
                                * solution.pose.rotation.to_rotation_matrix())
                            .angle();
                            let score = rms_px + acq.prior_weight_px_per_rad * angle;
                            if best.is_none_or(|(s, _, _)| score < s) {
                                best = Some((score, index, solution.pose));
                            }
                        }
                    }
                }
            }
            // Next tuple in [0, k)^n.
            for digit in index.iter_mut().take(n) {
                *digit += 1;
                if *digit < k {
                    continue 'odometer;
                }
                *digit = 0;
            }
            break;
        }
        let (_, assignment, _) = best?;
        for j in 0..n {
            chosen[j] = image[assignment[j]];
        }
        let pose = pose_from_points(&self.points[..n], &chosen[..n], &PnpOptions::default())
            .ok()?
            .pose;
        Some((assignment, pose))
    }
}

/// How far the image of the object point `point` moves when the object's pose in the camera
/// goes from `from` to `to` (undistorted pixels; zero when it is behind the camera in either).
fn image_motion(
    camera: &Camera,
    point: &Point3<f64>,
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
) -> Vector2<f64> {
    let (a, b) = (from * point, to * point);
    if a.z <= 0.0 || b.z <= 0.0 {
        return Vector2::zeros();
    }
    Vector2::new(
        camera.fx() * (b.x / b.z - a.x / a.z),
        camera.fy() * (b.y / b.z - a.y / a.z),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_reads_partial_toml_and_rejects_unknown_keys() {
        let config: TrackerConfig = toml::from_str(
            "coast_frames = 5\n[window]\nmax_half_px = 40.0\n[ekf]\nmeasurement_noise_px2 = [0.02, 0.02]\n",
        )
        .unwrap();
        assert_eq!(config.coast_frames, 5);
        assert_eq!(config.window.max_half_px, 40.0);
        assert_eq!(
            config.window.min_half_px,
            WindowConfig::default().min_half_px
        );
        assert_eq!(config.ekf.measurement_noise_px2, [0.02, 0.02]);
        assert!(toml::from_str::<TrackerConfig>("coast_frame = 5\n").is_err());
        assert!(toml::from_str::<TrackerConfig>("[window]\nmargin = 2.0\n").is_err());
    }

    #[test]
    fn bad_models_and_configs_are_errors() {
        let camera = Camera::new(
            vservo_math::camera::Intrinsics {
                focal_length: 0.4,
                pixel_pitch: [0.00074, 0.00074],
                resolution: [640, 480],
                principal_point: [319.5, 239.5],
            },
            Default::default(),
        );
        let hole = Circle::facing_z(Point3::origin(), 0.8);
        assert!(matches!(
            Tracker::new(camera, &[hole; 3], TrackerConfig::default()),
            Err(TrackerError::ModelSize(3))
        ));
        let config = TrackerConfig {
            period_s: 0.0,
            ..TrackerConfig::default()
        };
        assert!(matches!(
            Tracker::new(camera, &[hole; 4], config),
            Err(TrackerError::Config(_))
        ));
    }
}
