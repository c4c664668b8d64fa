//! The feature-tracker process as a library (the `vservo-tracker` binary is a thin wrapper, the
//! tests run the same code): subscribe to the camera's frames and the controller's commanded
//! camera screw, serve `TRACKER` requests (teach, re-acquire), sleep (allocation-free
//! [`Sleeper`]) until a frame, a screw, a request, a signal or the stall deadline, track every
//! frame read in place from shared memory with the motion commanded since the last frame as
//! the EKF's input, and publish `TrackedFeatures` and `PoseEstimate` stamped with the frame's
//! sequence and capture time.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::Duration;

use serde::Deserialize;
use vservo_math::camera::Camera;
use vservo_math::circle::Circle;
use vservo_math::ibvs::Screw;
use vservo_math::pose::pose_vector_from_isometry;
use vservo_messages::{
    CameraVelocity, CommandServer, Feature, FrameHeader, Inlet, MessageError, Outlet, PixelWindow,
    PoseEstimate, Services, Shutdown, Sleeper, Stamp, Text, TrackedFeatures, TrackerCommand,
    TrackerRequest, TrackerResponse, TrackingState, Wake, monotonic_now_ns, open_node,
};
use vservo_runtime::config_file::{Overrides, ProcessFile};
use vservo_runtime::{RealtimeConfig, SupervisionError, Supervisor, apply_realtime};

use crate::{FrameRef, Rejection, TrackOutput, TrackStatus, Tracker, TrackerConfig, TrackerError};

/// Errors name the file and the key (shared by every process's configuration).
pub use vservo_runtime::ConfigFileError as ConfigError;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    service: RawService,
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
    /// Reads and checks `path` and the cell description it names, with `overrides`.
    pub fn load(path: impl AsRef<Path>, overrides: &Overrides) -> Result<Self, ConfigError> {
        Self::from_file(ProcessFile::read(path.as_ref(), overrides)?)
    }

    /// Parses `text` as if read from `path`; the tracker itself is built once to check the
    /// combination (model size, window bounds, EKF settings).
    pub fn parse(text: &str, path: &Path, overrides: &Overrides) -> Result<Self, ConfigError> {
        Self::from_file(ProcessFile::parse(text, path, overrides)?)
    }

    fn from_file(file: ProcessFile<RawFile>) -> Result<Self, ConfigError> {
        let ProcessFile {
            document,
            file: raw,
            cell,
        } = file;
        let invalid = |key: &str, problem: String| document.invalid(key, problem);
        document.check_service(&raw.service.namespace, &raw.service.node_name)?;
        if raw.service.stall_timeout_ms == 0 {
            return Err(invalid(
                "service.stall_timeout_ms",
                "must be at least 1".into(),
            ));
        }
        let (camera, holes) = (cell.camera, cell.holes.clone());
        if holes.len() < 4 {
            return Err(cell.invalid(
                "object.holes",
                format!(
                    "the tracker's pose needs at least 4 holes, got {}",
                    holes.len()
                ),
            ));
        }
        if let Err((key, problem)) = raw.realtime.check() {
            return Err(invalid(key, problem));
        }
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
    #[error(transparent)]
    Supervision(#[from] SupervisionError),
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

/// The pose message of one tracked frame (`camera_motion`: the camera displacement
/// commanded over the frame gap, whose mean screw the object-velocity estimate takes).
pub fn pose_message(
    output: &TrackOutput,
    tracker: &Tracker,
    camera_motion: &Screw,
) -> PoseEstimate {
    let pose = pose_vector_from_isometry(&output.pose);
    let velocity = tracker
        .ekf()
        .object_velocity(&(camera_motion / output.frame_gap_s));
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

/// What one [`TrackerProcess::step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// SIGTERM/SIGINT: stop.
    Shutdown,
    /// The stall deadline passed without any notification.
    DeadlinePassed,
    /// Woken by data or a request: this many frames tracked and published (may be 0: a
    /// screw or a request alone).
    Handled { frames: u64 },
}

/// The camera displacement commanded between two frames' exposures: every set point moves
/// the camera by its screw × period from when it is published, and the arm moves only by set
/// points, so the sum over the set points published up to a frame's capture is the EKF's input
/// for that frame, however many frames (and so set points) a stall skipped.
///
/// By publish time, not by arrival: a tracker that falls behind the camera (a slow machine,
/// a long acquisition) has several frames queued, and the set points that arrived meanwhile
/// were published after the older frames' exposures. Given to the oldest frame, their motion
/// is predicted a frame or more before the image shows it (and then missing for the frames
/// after), which throws every window off at once. Set points published after a frame's
/// capture therefore wait for the frame whose exposure they precede. Zero when nothing was
/// commanded: the controller holds, stopped or is not running.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CommandedMotion {
    /// Displacements not yet taken, with their publish times, oldest first (a ring).
    pending: [(u64, Screw); COMMANDS_PENDING],
    first: usize,
    len: usize,
}

/// Set points a frame may wait for: a tracker this many set points behind the controller
/// merges the oldest two (their sum still moves the camera, only the time of the later one is
/// kept).
const COMMANDS_PENDING: usize = 64;

impl Default for CommandedMotion {
    fn default() -> Self {
        Self {
            pending: [(0, Screw::zeros()); COMMANDS_PENDING],
            first: 0,
            len: 0,
        }
    }
}

impl CommandedMotion {
    fn slot(&self, i: usize) -> usize {
        (self.first + i) % COMMANDS_PENDING
    }

    fn add(&mut self, command: &CameraVelocity) {
        let period = if command.period_s.is_finite() && command.period_s > 0.0 {
            command.period_s
        } else {
            0.0
        };
        let displacement = Screw::from_column_slice(&command.screw) * period;
        if !displacement.iter().all(|v| v.is_finite()) {
            return;
        }
        if self.len == COMMANDS_PENDING {
            let (_, oldest) = self.pending[self.first];
            self.first = self.slot(1);
            self.len -= 1;
            self.pending[self.first].1 += oldest;
        }
        // Kept in publish order: a set point stamped before the newest (another publisher's
        // clock is the same CLOCK_MONOTONIC, so only a reordering) joins the newest.
        let time = command.publish_time_ns;
        if let Some(last) = self.len.checked_sub(1).map(|i| self.slot(i))
            && self.pending[last].0 >= time
        {
            self.pending[last].1 += displacement;
            return;
        }
        let at = self.slot(self.len);
        self.pending[at] = (time, displacement);
        self.len += 1;
    }

    /// The motion for a frame captured at `capture_time_ns`: every set point published up to
    /// then; the later ones stay for the next frames.
    fn take_until(&mut self, capture_time_ns: u64) -> Screw {
        let mut motion = Screw::zeros();
        while self.len > 0 && self.pending[self.first].0 <= capture_time_ns {
            motion += self.pending[self.first].1;
            self.first = self.slot(1);
            self.len -= 1;
        }
        motion
    }
}

/// The tracker process's state and ports: the loop of [`run`], one wake-up per
/// [`step`](Self::step), so tests can drive (and count the allocations of) single wake-ups.
pub struct TrackerProcess {
    tracker: Tracker,
    _node:
        vservo_messages::iceoryx2::prelude::Node<vservo_messages::iceoryx2::prelude::ipc::Service>,
    frames_name: String,
    velocity_name: String,
    frames: Inlet<[u8], FrameHeader>,
    velocity: Inlet<CameraVelocity, ()>,
    commands: CommandServer<TrackerRequest, TrackerResponse>,
    features: Outlet<TrackedFeatures, ()>,
    poses: Outlet<PoseEstimate, ()>,
    stall_timeout: Duration,
    motion: CommandedMotion,
    stats: ProcessStats,
    last_sequence: Option<u64>,
    stalled: bool,
    /// The messages of the last tracked frame (what `Teach` answers with).
    last_features: TrackedFeatures,
    last_pose: PoseEstimate,
    /// The state of the last tracked frame: its changes are logged.
    last_state: TrackingState,
}

impl TrackerProcess {
    /// Builds the tracker, opens the node and every service (frames, camera velocity and the
    /// tracker's commands in; features and pose out).
    pub fn new(config: &ProcessConfig) -> Result<Self, ProcessError> {
        let tracker = Tracker::new(config.camera, &config.holes, config.tracker)?;
        let (node, cleaned) = open_node(&config.node_name)?;
        if cleaned > 0 {
            tracing::info!(cleaned, "removed the resources of dead iceoryx2 nodes");
        }
        let services = Services::new(&node, &config.namespace);
        let frames = services.frames()?;
        let velocity = services.camera_velocity()?;
        let commands = services.tracker_commands()?;
        let features = services.features()?.outlet()?;
        let poses = services.pose()?.outlet()?;
        let process = Self {
            frames: frames.inlet()?,
            velocity: velocity.inlet()?,
            commands: commands.server()?,
            frames_name: frames.name().to_owned(),
            velocity_name: velocity.name().to_owned(),
            features,
            poses,
            stall_timeout: config.stall_timeout,
            tracker,
            _node: node,
            motion: CommandedMotion::default(),
            stats: ProcessStats::default(),
            last_sequence: None,
            stalled: false,
            last_features: TrackedFeatures::default(),
            last_pose: PoseEstimate::default(),
            last_state: TrackingState::Acquiring,
        };
        tracing::info!(
            frames = frames.name(),
            camera_velocity = velocity.name(),
            commands = commands.name(),
            features = process.features.service(),
            pose = process.poses.service(),
            holes = config.holes.len(),
            "tracker ready"
        );
        Ok(process)
    }

    pub fn stats(&self) -> ProcessStats {
        self.stats
    }

    /// Sleeps until a frame, a camera screw, a request, a signal or the stall deadline, then
    /// handles everything pending: screws first (their motion is the next frame's EKF input), then
    /// requests (a `Reacquire` applies to the frames below), then the frames. After start-up
    /// the only heap use per frame is iceoryx2's, one 48-byte loan state per published sample
    /// (docs/tracker.md).
    pub fn step(&mut self, shutdown: &Shutdown) -> Result<Step, ProcessError> {
        self.step_beating(shutdown, &|| {})
    }

    /// [`step`](Self::step), calling `beat` for every frame received: one wake-up drains
    /// every queued frame, and while the tracker is slower than the camera (acquisition on a
    /// slow machine: seconds per frame under QEMU/TCG) new frames keep arriving, so the drain
    /// can last longer than the watchdog allows although every frame is progress. [`run`]
    /// passes the supervisor's beat.
    pub fn step_beating(
        &mut self,
        shutdown: &Shutdown,
        beat: &dyn Fn(),
    ) -> Result<Step, ProcessError> {
        let mut sleeper = Sleeper::new(shutdown);
        sleeper.attach(&self.frames.listener)?;
        sleeper.attach(&self.velocity.listener)?;
        sleeper.attach(&self.commands.listener)?;
        match sleeper.wait(self.stall_timeout)? {
            Wake::Shutdown => return Ok(Step::Shutdown),
            Wake::DeadlinePassed => {
                if self.last_sequence.is_some() && !self.stalled {
                    tracing::warn!(timeout = ?self.stall_timeout, "frame stall: no frame within the deadline");
                    self.stalled = true;
                    self.stats.stalls += 1;
                }
                // A request whose wake-up was missed is still answered.
                self.answer_requests()?;
                return Ok(Step::DeadlinePassed);
            }
            Wake::Notified(activity) => {
                if activity.peer_died {
                    tracing::warn!("a publisher of the tracker's inputs died");
                }
            }
        }
        self.receive_screws()?;
        self.answer_requests()?;
        let frames = self.track_frames(beat)?;
        Ok(Step::Handled { frames })
    }

    fn receive_screws(&mut self) -> Result<(), ProcessError> {
        while let Some(sample) = self
            .velocity
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(&self.velocity_name, source))?
        {
            self.motion.add(&sample);
        }
        Ok(())
    }

    fn answer_requests(&mut self) -> Result<(), ProcessError> {
        let tracker = &mut self.tracker;
        let (features, pose) = (&self.last_features, &self.last_pose);
        self.commands.answer_pending(|request| {
            let mut response = TrackerResponse {
                features: *features,
                pose: *pose,
                ..TrackerResponse::default()
            };
            match TrackerCommand::from_code(request.command) {
                Some(TrackerCommand::Teach) => match tracker.teach() {
                    Some(_) => {
                        response.accepted = 1;
                        tracing::info!(
                            sequence = features.stamp.sequence,
                            "taught the current features"
                        );
                    }
                    None => {
                        response.reason =
                            Text::new(match tracking_state(tracker.output().status) {
                                TrackingState::Tracking => {
                                    "not every feature was measured in the last frame"
                                }
                                TrackingState::Coasting => {
                                    "not tracking: coasting on the estimator"
                                }
                                TrackingState::Acquiring => {
                                    "not tracking: searching for the object"
                                }
                                TrackingState::Lost => "not tracking: the object was lost",
                            });
                    }
                },
                Some(TrackerCommand::Reacquire) => {
                    tracker.request_acquisition();
                    response.accepted = 1;
                    tracing::info!(
                        "re-acquisition requested: the next frame searches the full frame"
                    );
                }
                None => {
                    response.reason = Text::new("unknown tracker command");
                }
            }
            response
        })?;
        Ok(())
    }

    fn track_frames(&mut self, beat: &dyn Fn()) -> Result<u64, ProcessError> {
        let mut tracked = 0;
        while let Some(sample) = self
            .frames
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(&self.frames_name, source))?
        {
            // Every frame received is progress, whatever becomes of it.
            beat();
            let header = *sample.user_header();
            let sequence = header.stamp.sequence;
            if let Some(last) = self.last_sequence {
                if sequence <= last {
                    tracing::warn!(sequence, last, "frame out of order: skipped");
                    self.stats.out_of_order += 1;
                    continue;
                }
                self.stats.missed += sequence - last - 1;
            }
            self.last_sequence = Some(sequence);
            if self.stalled {
                tracing::info!(sequence, "frame stall ended");
                self.stalled = false;
            }
            // Set points published up to this frame's exposure, including any that arrived
            // while the frames before it were tracked.
            self.receive_screws()?;
            let camera_motion = self.motion.take_until(header.stamp.capture_time_ns);
            // The pixels are read where the camera wrote them: in the shared-memory sample.
            let frame = FrameRef {
                pixels: sample.payload(),
                width: header.width,
                height: header.height,
                stride: header.stride,
                sequence,
                capture_time_ns: header.stamp.capture_time_ns,
            };
            let output = match self.tracker.process(&frame, &camera_motion) {
                Ok(output) => *output,
                Err(error) => {
                    tracing::warn!(sequence, %error, "frame refused");
                    self.stats.rejected += 1;
                    continue;
                }
            };
            drop(sample);
            self.log_state_change(&output);
            let mut features_message = features_message(&output);
            let mut pose_message = pose_message(&output, &self.tracker, &camera_motion);
            let now = monotonic_now_ns();
            features_message.frame_publish_time_ns = header.publish_time_ns;
            features_message.publish_time_ns = now;
            pose_message.frame_publish_time_ns = header.publish_time_ns;
            pose_message.publish_time_ns = now;
            self.features.send_copy(features_message)?;
            self.poses.send_copy(pose_message)?;
            self.last_features = features_message;
            self.last_pose = pose_message;
            self.stats.processed += 1;
            self.stats.acquisitions = output.acquisitions;
            tracked += 1;
        }
        Ok(tracked)
    }
}

impl TrackerProcess {
    /// Logs a change of the tracking state, with what each feature's window found when
    /// features went missing (once per change, so a fault path only).
    fn log_state_change(&mut self, output: &TrackOutput) {
        let state = tracking_state(output.status);
        if state == self.last_state {
            return;
        }
        let from = std::mem::replace(&mut self.last_state, state);
        let features = &output.features[..output.len];
        let valid = features.iter().filter(|f| f.valid).count();
        let gap_ms = output.frame_gap_s * 1e3;
        match state {
            TrackingState::Tracking => {
                tracing::info!(sequence = output.sequence, ?from, valid, "tracking")
            }
            TrackingState::Acquiring => {
                tracing::info!(
                    sequence = output.sequence,
                    ?from,
                    "searching the full frame"
                )
            }
            TrackingState::Coasting | TrackingState::Lost => {
                let rejections: [Option<Rejection>; vservo_math::MAX_FEATURES] =
                    std::array::from_fn(|j| output.features[j].rejection);
                let window_px: [u32; vservo_math::MAX_FEATURES] =
                    std::array::from_fn(|j| output.features[j].window.width());
                tracing::warn!(
                    sequence = output.sequence,
                    ?from,
                    to = ?state,
                    valid,
                    gap_ms,
                    rejections = ?&rejections[..output.len],
                    window_px = ?&window_px[..output.len],
                    "features missing"
                )
            }
        }
    }
}

/// The whole process: real-time options, node, services, then track every frame until
/// SIGTERM/SIGINT.
pub fn run(config: &ProcessConfig, shutdown: &Shutdown) -> Result<ProcessStats, ProcessError> {
    let mut supervisor = Supervisor::start()?;
    supervisor.check_wait(
        "tracker.toml [service] stall_timeout_ms",
        config.stall_timeout,
    )?;
    apply_realtime(&config.realtime);
    let mut process = TrackerProcess::new(config)?;
    let shown = Arc::new(Shown::default());
    {
        let shown = shown.clone();
        supervisor.ready(
            &format!("waiting for frames; {} holes", config.holes.len()),
            Box::new(move |rate| shown.line(rate)),
        );
    }
    loop {
        supervisor.beat();
        if process.step_beating(shutdown, &|| supervisor.beat())? == Step::Shutdown {
            break;
        }
        shown.record(&process.stats, process.last_features.tracking_state);
    }
    supervisor.stopping();
    Ok(process.stats())
}

/// What the status line shows: stored by the loop (relaxed atomics, no allocation), read by
/// the status thread.
#[derive(Debug, Default)]
struct Shown {
    tracking_state: AtomicU32,
    processed: AtomicU64,
    stalls: AtomicU64,
    rejected: AtomicU64,
}

impl Shown {
    fn record(&self, stats: &ProcessStats, tracking_state: u32) {
        self.tracking_state.store(tracking_state, Ordering::Relaxed);
        self.processed.store(stats.processed, Ordering::Relaxed);
        self.stalls.store(stats.stalls, Ordering::Relaxed);
        self.rejected.store(stats.rejected, Ordering::Relaxed);
    }

    fn line(&self, loop_hz: f64) -> String {
        let state = TrackingState::from_code(self.tracking_state.load(Ordering::Relaxed))
            .map_or_else(
                || "unknown".to_owned(),
                |state| format!("{state:?}").to_lowercase(),
            );
        format!(
            "{state}; {loop_hz:.0} wake-ups/s; {} frames tracked, {} stalls, {} rejected",
            self.processed.load(Ordering::Relaxed),
            self.stalls.load(Ordering::Relaxed),
            self.rejected.load(Ordering::Relaxed)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CONFIG: &str = r#"
[service]
namespace = "test"

[tracker]
coast_frames = 4
"#;

    fn config_dir() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config")
    }

    /// The shipped simulated cell, with `set` on top.
    fn overrides(set: &[&str]) -> Overrides {
        Overrides {
            cell: Some(config_dir().join("cells/sim-a465.toml")),
            set: set.iter().map(|text| text.parse().unwrap()).collect(),
        }
    }

    fn error_of(text: &str, set: &[&str]) -> String {
        ProcessConfig::parse(text, Path::new("trk.toml"), &overrides(set))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn a_config_parses_with_defaults_and_the_cells_camera_and_object() {
        let config = ProcessConfig::parse(CONFIG, Path::new("trk.toml"), &overrides(&[])).unwrap();
        assert_eq!(config.namespace, "test");
        assert_eq!(config.node_name, "tracker");
        assert_eq!(config.holes.len(), 5);
        assert_eq!(config.tracker.coast_frames, 4);
        assert_eq!(config.tracker.window, crate::WindowConfig::default());
        assert_eq!(config.camera.distortion.k1, -0.08);
        assert_eq!(config.holes[0].normal, nalgebra::Vector3::z());
    }

    #[test]
    fn errors_name_the_file_and_the_key() {
        let error = error_of(CONFIG, &["cell.camera.focal_length=0.0"]);
        assert!(error.contains("camera.focal_length"), "{error}");
        let error = error_of(
            CONFIG,
            &["cell.object.holes=[{centre=[0.0,0.0,0.0],radius=1.0}]"],
        );
        assert!(
            error.contains("object.holes") && error.contains("got 1"),
            "{error}"
        );
        let error = error_of(&CONFIG.replace("coast_frames = 4", "coast_frame = 4"), &[]);
        assert!(
            error.contains("trk.toml") && error.contains("line 6") && error.contains("coast_frame"),
            "{error}"
        );
        let error = error_of(
            &CONFIG.replace("coast_frames = 4", "[tracker.window]\nmin_half_px = 0.5"),
            &[],
        );
        assert!(
            error.contains("`tracker`") && error.contains("min_half_px"),
            "{error}"
        );
        let error = error_of(CONFIG, &["realtime.priority=120"]);
        assert!(error.contains("realtime.priority"), "{error}");
        let error = ProcessConfig::parse(CONFIG, Path::new("trk.toml"), &Overrides::default())
            .unwrap_err()
            .to_string();
        assert!(error.contains("`cell`"), "{error}");
    }

    fn command(screw: [f64; 6], period_s: f64, publish_time_ns: u64) -> CameraVelocity {
        CameraVelocity {
            screw,
            period_s,
            publish_time_ns,
            ..CameraVelocity::default()
        }
    }

    #[test]
    fn the_commanded_motion_is_the_sum_of_the_set_points_published_before_the_exposure() {
        let mut motion = CommandedMotion::default();
        assert_eq!(
            motion.take_until(100),
            Screw::zeros(),
            "nothing commanded, no motion"
        );
        motion.add(&command([1.0, 2.0, 3.0, 0.1, 0.2, 0.3], 0.01, 150));
        assert_eq!(
            motion.take_until(200),
            Screw::new(0.01, 0.02, 0.03, 0.001, 0.002, 0.003)
        );
        assert_eq!(
            motion.take_until(300),
            Screw::zeros(),
            "a frame takes the motion once"
        );
        // Two set points before one frame (frames dropped) move the camera twice.
        motion.add(&command([1.0, 0.0, 0.0, 0.0, 0.0, 0.5], 0.1, 310));
        motion.add(&command([3.0, 0.0, 0.0, 0.0, 0.0, 0.5], 0.1, 320));
        let moved = motion.take_until(400);
        assert!((moved - Screw::new(0.4, 0.0, 0.0, 0.0, 0.0, 0.1)).norm() < 1e-12);
        // A command without a valid period moves nothing.
        motion.add(&command([1.0; 6], f64::NAN, 410));
        motion.add(&command([1.0; 6], -0.01, 420));
        motion.add(&command([f64::INFINITY; 6], 0.01, 430));
        assert_eq!(motion.take_until(500), Screw::zeros());
    }

    /// The tracker behind the camera: frames captured at 100 and 200 are both queued when the
    /// set points published at 150 and 250 have arrived. Each frame gets what was published
    /// before its exposure; the later set point waits for the frame after.
    #[test]
    fn queued_frames_get_only_the_set_points_published_before_their_exposure() {
        let mut motion = CommandedMotion::default();
        motion.add(&command([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 150));
        motion.add(&command([0.0, 2.0, 0.0, 0.0, 0.0, 0.0], 1.0, 250));
        assert_eq!(motion.take_until(100), Screw::zeros());
        assert_eq!(
            motion.take_until(200),
            Screw::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        );
        assert_eq!(
            motion.take_until(300),
            Screw::new(0.0, 2.0, 0.0, 0.0, 0.0, 0.0)
        );
    }

    /// More set points pending than the ring holds: none of their motion is lost.
    #[test]
    fn a_full_ring_merges_the_oldest_set_points_and_keeps_the_whole_motion() {
        let mut motion = CommandedMotion::default();
        let n = 3 * COMMANDS_PENDING as u64;
        for i in 0..n {
            motion.add(&command([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0.5, 1000 + i));
        }
        let early = motion.take_until(1000 + n - 10);
        let late = motion.take_until(u64::MAX);
        assert!((early.x + late.x - 0.5 * n as f64).abs() < 1e-9);
        assert!(early.x > 0.0 && late.x > 0.0);
        // Out-of-order stamps join the newest and are taken with it.
        motion.add(&command([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 50));
        motion.add(&command([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 40));
        assert_eq!(motion.take_until(45), Screw::zeros());
        assert_eq!(motion.take_until(50).x, 2.0);
    }

    #[test]
    fn the_shipped_config_is_valid() {
        let config =
            ProcessConfig::load(config_dir().join("tracker.toml"), &Overrides::default()).unwrap();
        assert_eq!(config.namespace, vservo_messages::DEFAULT_NAMESPACE);
        assert_eq!(config.holes.len(), 5);
    }
}
