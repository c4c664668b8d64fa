//! The feature-tracker process as a library (the `vservo-tracker` binary is a thin wrapper, the
//! tests run the same code): subscribe to the camera's frames, sleep in a WaitSet until a
//! frame event or the stall deadline, track every frame read in place from shared memory, and
//! publish `TrackedFeatures` and `PoseEstimate` stamped with the frame's sequence and capture
//! time.

use std::path::Path;
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use serde::Deserialize;
use vservo_math::camera::{Camera, Distortion, Intrinsics};
use vservo_math::circle::Circle;
use vservo_math::ibvs::Screw;
use vservo_math::pose::pose_vector_from_isometry;
use vservo_messages::{
    Feature, MessageError, PixelWindow, PoseEstimate, Services, Shutdown, Stamp, TrackedFeatures,
    TrackingState, Wake, monotonic_now_ns, open_node, wait, waitset,
};
use vservo_runtime::{RealtimeConfig, apply_realtime};

use crate::{FrameRef, TrackOutput, TrackStatus, Tracker, TrackerConfig, TrackerError};

/// Errors name the file and the key (shared by every process's configuration).
pub use vservo_runtime::ConfigFileError as ConfigError;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    service: RawService,
    camera: RawCamera,
    holes: Vec<RawHole>,
    #[serde(default)]
    tracker: TrackerConfig,
    #[serde(default)]
    realtime: RealtimeConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct RawService {
    namespace: String,
    node_name: String,
    stall_timeout_ms: u64,
}

impl Default for RawService {
    fn default() -> Self {
        Self {
            namespace: vservo_messages::DEFAULT_NAMESPACE.to_owned(),
            node_name: "tracker".to_owned(),
            stall_timeout_ms: 200,
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCamera {
    /// Focal length, cm.
    focal_length: f64,
    /// Pixel size (x, y), cm.
    pixel_pitch: [f64; 2],
    resolution: [u32; 2],
    /// Principal point (u0, v0), px.
    principal_point: [f64; 2],
    /// Brown–Conrady (k1, k2, p1, p2).
    #[serde(default)]
    distortion: [f64; 4],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHole {
    centre: [f64; 3],
    #[serde(default = "facing_z")]
    normal: [f64; 3],
    radius: f64,
}

fn facing_z() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

/// The checked configuration of the tracker process.
#[derive(Debug, Clone)]
pub struct ProcessConfig {
    pub namespace: String,
    pub node_name: String,
    /// No frame within this is a stall (logged and counted; the process keeps waiting).
    pub stall_timeout: Duration,
    pub camera: Camera,
    /// The object's holes in the object frame (cm).
    pub holes: Vec<Circle>,
    pub tracker: TrackerConfig,
    pub realtime: RealtimeConfig,
}

impl ProcessConfig {
    /// Reads and checks `path`.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses `text` as if read from `path`; the tracker itself is built once to check the
    /// combination (model size, window bounds, EKF settings).
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let raw: RawFile = vservo_runtime::config_file::parse_toml(text, path)?;
        let invalid = |key: &str, problem: String| ConfigError::invalid(path, key, problem);
        if raw.service.namespace.is_empty() || raw.service.namespace.contains(char::is_whitespace) {
            return Err(invalid(
                "service.namespace",
                "must be non-empty without spaces".into(),
            ));
        }
        if raw.service.node_name.is_empty() {
            return Err(invalid("service.node_name", "must not be empty".into()));
        }
        if raw.service.stall_timeout_ms == 0 {
            return Err(invalid(
                "service.stall_timeout_ms",
                "must be at least 1".into(),
            ));
        }
        let intrinsics = Intrinsics {
            focal_length: raw.camera.focal_length,
            pixel_pitch: raw.camera.pixel_pitch,
            resolution: raw.camera.resolution,
            principal_point: raw.camera.principal_point,
        };
        if intrinsics.focal_length.is_nan() || intrinsics.focal_length <= 0.0 {
            return Err(invalid("camera.focal_length", "must be positive".into()));
        }
        if !intrinsics.pixel_pitch.iter().all(|&p| p > 0.0) {
            return Err(invalid("camera.pixel_pitch", "must be positive".into()));
        }
        if intrinsics.resolution.contains(&0) {
            return Err(invalid("camera.resolution", "must be positive".into()));
        }
        if !raw.camera.distortion.iter().all(|c| c.is_finite()) {
            return Err(invalid("camera.distortion", "must be finite".into()));
        }
        let mut holes = Vec::with_capacity(raw.holes.len());
        for hole in &raw.holes {
            let normal = Vector3::from(hole.normal);
            if hole.radius.is_nan() || hole.radius <= 0.0 {
                return Err(invalid("holes.radius", "must be positive".into()));
            }
            if normal.norm().is_nan()
                || normal.norm() == 0.0
                || !hole.centre.iter().all(|c| c.is_finite())
            {
                return Err(invalid(
                    "holes.normal",
                    "must be a finite non-zero vector".into(),
                ));
            }
            holes.push(Circle {
                centre: Point3::from(hole.centre),
                normal: normal.normalize(),
                radius: hole.radius,
            });
        }
        if !(4..=vservo_math::MAX_FEATURES).contains(&holes.len()) {
            return Err(invalid(
                "holes",
                format!(
                    "the model needs 4 to {} holes, got {}",
                    vservo_math::MAX_FEATURES,
                    holes.len()
                ),
            ));
        }
        if let Err((key, problem)) = raw.realtime.check() {
            return Err(invalid(key, problem));
        }
        let camera = Camera::new(intrinsics, Distortion::from_array(raw.camera.distortion));
        Tracker::new(camera, &holes, raw.tracker)
            .map_err(|error| invalid("tracker", error.to_string()))?;
        Ok(Self {
            namespace: raw.service.namespace,
            node_name: raw.service.node_name,
            stall_timeout: Duration::from_millis(raw.service.stall_timeout_ms),
            camera,
            holes,
            tracker: raw.tracker,
            realtime: raw.realtime,
        })
    }
}

/// Errors that end the tracker process.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error("cannot build the tracker")]
    Tracker(#[from] TrackerError),
}

/// What the process did, printed on exit.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ProcessStats {
    /// Frames tracked (each published once as features and pose).
    pub processed: u64,
    /// Frames refused (wrong size, short buffer): logged, nothing published.
    pub rejected: u64,
    /// Frames whose sequence number was not above the last one: skipped.
    pub out_of_order: u64,
    /// Frames missing between consecutive sequence numbers (dropped before the tracker).
    pub missed: u64,
    /// Deadlines passed without a frame while the camera was streaming.
    pub stalls: u64,
    /// Full-frame acquisitions.
    pub acquisitions: u64,
}

impl std::fmt::Display for ProcessStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "processed {} frames, rejected {}, out of order {}, missed {}, stalls {}, acquisitions {}",
            self.processed,
            self.rejected,
            self.out_of_order,
            self.missed,
            self.stalls,
            self.acquisitions
        )
    }
}

/// The message code of a tracker status.
pub fn tracking_state(status: TrackStatus) -> TrackingState {
    match status {
        TrackStatus::Searching => TrackingState::Acquiring,
        TrackStatus::Acquired | TrackStatus::Tracking => TrackingState::Tracking,
        TrackStatus::Coasting { .. } => TrackingState::Coasting,
        TrackStatus::Lost => TrackingState::Lost,
    }
}

/// The features message of one tracked frame.
pub fn features_message(output: &TrackOutput) -> TrackedFeatures {
    let mut message = TrackedFeatures {
        stamp: Stamp {
            sequence: output.sequence,
            capture_time_ns: output.capture_time_ns,
        },
        frame_publish_time_ns: 0,
        publish_time_ns: 0,
        tracking_state: tracking_state(output.status) as u32,
        count: output.len as u32,
        ..TrackedFeatures::default()
    };
    for (out, feature) in message
        .features
        .iter_mut()
        .zip(&output.features[..output.len])
    {
        *out = Feature {
            pixel: [feature.pixel.x, feature.pixel.y],
            normalised: [feature.normalised.x, feature.normalised.y],
            window: PixelWindow {
                x: feature.window.u_min,
                y: feature.window.v_min,
                width: feature.window.width(),
                height: feature.window.height(),
            },
            area_px: feature.area_px,
            valid: u32::from(feature.valid),
            reserved: 0,
        };
    }
    message
}

/// The pose message of one tracked frame (`camera_screw`: the screw commanded over the
/// frame's period, for the object-velocity estimate).
pub fn pose_message(output: &TrackOutput, tracker: &Tracker, camera_screw: &Screw) -> PoseEstimate {
    let pose = pose_vector_from_isometry(&output.pose);
    let velocity = tracker.ekf().object_velocity(camera_screw);
    PoseEstimate {
        stamp: Stamp {
            sequence: output.sequence,
            capture_time_ns: output.capture_time_ns,
        },
        frame_publish_time_ns: 0,
        publish_time_ns: 0,
        tracking_state: tracking_state(output.status) as u32,
        features_used: output.points.valid_count() as u32,
        pose: std::array::from_fn(|i| pose[i]),
        covariance: std::array::from_fn(|r| {
            std::array::from_fn(|c| output.pose_covariance[(r, c)])
        }),
        object_velocity: std::array::from_fn(|i| velocity[i]),
    }
}

/// The whole process: real-time options, node, services, then track every frame until
/// SIGTERM/SIGINT.
pub fn run(config: &ProcessConfig, shutdown: &Shutdown) -> Result<ProcessStats, ProcessError> {
    apply_realtime(&config.realtime);
    let mut tracker = Tracker::new(config.camera, &config.holes, config.tracker)?;
    let (node, cleaned) = open_node(&config.node_name)?;
    if cleaned > 0 {
        tracing::info!(cleaned, "removed the resources of dead iceoryx2 nodes");
    }
    let services = Services::new(&node, &config.namespace);
    let frames = services.frames()?;
    let features = services.features()?.outlet()?;
    let poses = services.pose()?.outlet()?;
    let inlet = frames.inlet()?;
    let waitset = waitset()?;
    let _frame_guard = waitset
        .attach_notification(&inlet.listener)
        .map_err(|source| MessageError::Wait(Box::new(source)))?;
    let _signal_guard = waitset
        .attach_notification(shutdown)
        .map_err(|source| MessageError::Wait(Box::new(source)))?;
    tracing::info!(
        frames = frames.name(),
        features = features.service(),
        pose = poses.service(),
        holes = config.holes.len(),
        "tracker ready"
    );

    // The controller's camera screw is not wired in yet: the EKF predicts with zero input
    // and the unknown motion is absorbed by its rate states.
    let camera_screw = Screw::zeros();
    let mut stats = ProcessStats::default();
    let mut last_sequence: Option<u64> = None;
    let mut stalled = false;
    loop {
        match wait(&waitset, &[&inlet.listener], shutdown, config.stall_timeout)? {
            Wake::Shutdown => break,
            Wake::DeadlinePassed => {
                if last_sequence.is_some() && !stalled {
                    tracing::warn!(timeout = ?config.stall_timeout, "frame stall: no frame within the deadline");
                    stalled = true;
                    stats.stalls += 1;
                }
                continue;
            }
            Wake::Notified(activity) => {
                if activity.peer_died {
                    tracing::warn!("a publisher on the frame service died");
                }
            }
        }
        while let Some(sample) = inlet
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(frames.name(), source))?
        {
            let header = *sample.user_header();
            let sequence = header.stamp.sequence;
            if let Some(last) = last_sequence {
                if sequence <= last {
                    tracing::warn!(sequence, last, "frame out of order: skipped");
                    stats.out_of_order += 1;
                    continue;
                }
                stats.missed += sequence - last - 1;
            }
            last_sequence = Some(sequence);
            if stalled {
                tracing::info!(sequence, "frame stall ended");
                stalled = false;
            }
            // The pixels are read where the camera wrote them: in the shared-memory sample.
            let frame = FrameRef {
                pixels: sample.payload(),
                width: header.width,
                height: header.height,
                stride: header.stride,
                sequence,
                capture_time_ns: header.stamp.capture_time_ns,
            };
            let output = match tracker.process(&frame, &camera_screw) {
                Ok(output) => *output,
                Err(error) => {
                    tracing::warn!(sequence, %error, "frame refused");
                    stats.rejected += 1;
                    continue;
                }
            };
            drop(sample);
            let mut features_message = features_message(&output);
            let mut pose_message = pose_message(&output, &tracker, &camera_screw);
            let now = monotonic_now_ns();
            features_message.frame_publish_time_ns = header.publish_time_ns;
            features_message.publish_time_ns = now;
            pose_message.frame_publish_time_ns = header.publish_time_ns;
            pose_message.publish_time_ns = now;
            features.send_copy(features_message)?;
            poses.send_copy(pose_message)?;
            stats.processed += 1;
            stats.acquisitions = output.acquisitions;
        }
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: &str = r#"
[service]
namespace = "test"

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
centre = [5.0, -5.0, 0.0]
radius = 0.8
[[holes]]
centre = [-5.0, 5.0, 0.0]
radius = 0.8
[[holes]]
centre = [-5.0, -5.0, 0.0]
radius = 0.8

[tracker]
coast_frames = 4
"#;

    fn error_of(text: &str) -> String {
        ProcessConfig::parse(text, Path::new("trk.toml"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_config_parses_with_defaults() {
        let config = ProcessConfig::parse(CONFIG, Path::new("trk.toml")).unwrap();
        assert_eq!(config.namespace, "test");
        assert_eq!(config.node_name, "tracker");
        assert_eq!(config.holes.len(), 4);
        assert_eq!(config.tracker.coast_frames, 4);
        assert_eq!(config.tracker.window, crate::WindowConfig::default());
        assert_eq!(config.camera.distortion.k1, -0.08);
        assert_eq!(config.holes[0].normal, Vector3::z());
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let error = error_of(&CONFIG.replace("focal_length = 0.4", "focal_length = 0.0"));
        assert!(
            error.contains("trk.toml") && error.contains("camera.focal_length"),
            "{error}"
        );
        let error = error_of(&CONFIG.replacen("radius = 0.8", "radius = -1.0", 1));
        assert!(error.contains("holes.radius"), "{error}");
        let error = error_of(
            CONFIG
                .split("[[holes]]")
                .take(4)
                .collect::<Vec<_>>()
                .join("[[holes]]")
                .as_str(),
        );
        assert!(
            error.contains("`holes`") && error.contains("got 3"),
            "{error}"
        );
        let error = error_of(&CONFIG.replace("coast_frames = 4", "coast_frame = 4"));
        assert!(
            error.contains("trk.toml") && error.contains("coast_frame"),
            "{error}"
        );
        let error =
            error_of(&CONFIG.replace("coast_frames = 4", "[tracker.window]\nmin_half_px = 0.5"));
        assert!(
            error.contains("`tracker`") && error.contains("min_half_px"),
            "{error}"
        );
        let error = error_of(&CONFIG.replace("[tracker]", "[realtime]\npriority = 120\n[tracker]"));
        assert!(error.contains("realtime.priority"), "{error}");
    }

    #[test]
    fn the_shipped_config_is_valid() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/tracker.toml");
        let config = ProcessConfig::load(&path).unwrap();
        assert_eq!(config.namespace, vservo_messages::DEFAULT_NAMESPACE);
        assert_eq!(config.holes.len(), 5);
    }
}
