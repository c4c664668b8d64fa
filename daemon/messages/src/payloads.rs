//! The payload types that cross process boundaries. All are `#[repr(C)]`, plain data (no
//! pointers, no enums whose invalid bit patterns would be undefined behaviour when read
//! from shared memory: states and kinds are `u32` codes with typed accessors), and carry the
//! [`Stamp`] of the frame they were computed from, so each stage can measure its latency
//! from the frame's capture.

use iceoryx2::prelude::ZeroCopySend;

/// Time of validity of a message: the frame it derives from.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoStamp")]
pub struct Stamp {
    /// The frame's sequence number as the camera driver published it.
    pub sequence: u64,
    /// When the frame was captured (end of exposure as the driver stamps it), ns on
    /// CLOCK_MONOTONIC.
    pub capture_time_ns: u64,
}

/// Now on CLOCK_MONOTONIC in ns: the clock of every `*_time_ns` field.
pub fn monotonic_now_ns() -> u64 {
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
    now.tv_sec as u64 * 1_000_000_000 + now.tv_nsec as u64
}

/// The device pixel format a frame was captured in, as a V4L2 fourcc. The payload itself is
/// always 8-bit luma; this records where it came from (GREY as is, YUYV converted).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoFourcc")]
pub struct Fourcc(pub [u8; 4]);

impl Fourcc {
    pub const GREY: Self = Self(*b"GREY");
    pub const YUYV: Self = Self(*b"YUYV");
}

/// Which kind of source produced a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SourceKind {
    V4l2 = 1,
    File = 2,
    Sim = 3,
}

impl SourceKind {
    pub fn code(self) -> u32 {
        self as u32
    }

    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::V4l2),
            2 => Some(Self::File),
            3 => Some(Self::Sim),
            _ => None,
        }
    }
}

/// The user header in front of each frame's `[u8]` luma payload: everything a consumer needs
/// to read the pixels in place.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoFrameHeader")]
pub struct FrameHeader {
    /// Sequence number and capture time (the driver's timestamp, CLOCK_MONOTONIC).
    pub stamp: Stamp,
    /// When the camera process sent the frame (CLOCK_MONOTONIC, ns): capture → publish
    /// latency is `publish_time_ns - stamp.capture_time_ns`.
    pub publish_time_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes from one row to the next in the payload (≥ width).
    pub stride: u32,
    /// The device format before conversion to luma.
    pub pixel_format: Fourcc,
    /// [`SourceKind`] code.
    pub source_kind: u32,
    /// The configured id of the camera (several cameras may publish on separate services).
    pub source_id: u32,
    /// Frames the source dropped since the previous published frame (sequence gap).
    pub dropped_before: u32,
    pub reserved: u32,
}

/// Most features a message can carry (matches `vservo_math::ekf::MAX_FEATURES` or more).
pub const MAX_FEATURES: usize = 8;

/// A rectangle of pixels: the window the tracker searched.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoPixelWindow")]
pub struct PixelWindow {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

/// One tracked feature.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoFeature")]
pub struct Feature {
    /// Measured centroid, pixels (u, v) in the distorted image as captured.
    pub pixel: [f64; 2],
    /// Ideal normalised coordinates (x = X/Z, y = Y/Z) after undistortion.
    pub normalised: [f64; 2],
    /// The window the centroid was measured in.
    pub window: PixelWindow,
    /// Blob area in pixels (0 if not found).
    pub area_px: f64,
    /// 1 if measured in this frame, 0 if missing or rejected.
    pub valid: u32,
    pub reserved: u32,
}

/// The tracker's state, as [`TrackedFeatures::tracking_state`] codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum TrackingState {
    /// Searching the whole frame for the object.
    Acquiring = 0,
    /// Windows follow the EKF prediction.
    Tracking = 1,
    /// Fewer than 4 features: predicting on the EKF alone with growing windows.
    Coasting = 2,
    /// Lost after coasting too long; re-acquisition follows.
    Lost = 3,
}

impl TrackingState {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Acquiring),
            1 => Some(Self::Tracking),
            2 => Some(Self::Coasting),
            3 => Some(Self::Lost),
            _ => None,
        }
    }
}

/// The features measured in one frame.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoTrackedFeatures")]
pub struct TrackedFeatures {
    pub stamp: Stamp,
    /// When the camera published the frame (camera-stage latency = this − capture time).
    pub frame_publish_time_ns: u64,
    /// When the tracker published this (CLOCK_MONOTONIC, ns).
    pub publish_time_ns: u64,
    /// [`TrackingState`] code.
    pub tracking_state: u32,
    /// Entries of `features` in use (the object model's point count), in model order.
    pub count: u32,
    pub features: [Feature; MAX_FEATURES],
}

/// The pose estimate from one frame: W = (X, Y, Z, φ, α, ψ) of the object in the camera
/// (cm, rad; P_c = R·P_o + t with R = Rz(φ)·Ry(α)·Rx(ψ)), as `vservo_math::ekf::PoseEkf`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoPoseEstimate")]
pub struct PoseEstimate {
    pub stamp: Stamp,
    /// When the camera published the frame.
    pub frame_publish_time_ns: u64,
    pub publish_time_ns: u64,
    /// [`TrackingState`] code; the pose is meaningful in Tracking and Coasting only.
    pub tracking_state: u32,
    /// Features used in the update of this frame.
    pub features_used: u32,
    pub pose: [f64; 6],
    /// Covariance of `pose`, row-major (cm², cm·rad, rad²).
    pub covariance: [[f64; 6]; 6],
    /// Estimated rates of W: the object's motion relative to the camera not explained by the
    /// commanded camera screw (cm/s, rad/s).
    pub object_velocity: [f64; 6],
}

/// Most joints a set point or joint state carries.
pub const MAX_JOINTS: usize = 6;

/// Joint increments for the next cycle, from the servo controller.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoJointSetpoint")]
pub struct JointSetpoint {
    /// The frame the increments were computed from.
    pub stamp: Stamp,
    /// The controller's own counter: a gap means the joint driver missed a set point.
    pub setpoint_sequence: u64,
    pub publish_time_ns: u64,
    /// Joints in use.
    pub count: u32,
    /// The servoing session: a new non-zero value at every operator `start`, 0 before the
    /// first. A joint driver that stopped on a stale stream accepts set points again only
    /// from a new non-zero session, so motion resumes only after `start`; a new session
    /// also restarts `setpoint_sequence` (a restarted controller counts from 1 again).
    pub session: u32,
    /// CLOCK_MONOTONIC when the session began (the operator `start`; 0 with session 0): a
    /// joint driver refuses a session that began before it took over, so a restarted driver
    /// never moves by itself.
    pub session_start_ns: u64,
    /// The time the increments span (ns): the controller's period. The joint driver spreads
    /// them over the bus cycles of that span and refuses increments faster than a joint's
    /// velocity limit over it; 0: one bus cycle.
    pub period_ns: u64,
    /// Increments for this period (rad for revolute, cm for prismatic joints).
    pub increments: [f64; MAX_JOINTS],
}

/// CAN bus counters of the joint driver.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoBusStatistics")]
pub struct BusStatistics {
    pub frames_sent: u64,
    pub frames_received: u64,
    pub errors: u64,
    /// Cycles whose exchange with the drives did not finish in time: `overruns` plus the
    /// cycles in which a drive's answer (TPDO) came too late.
    pub missed_cycles: u64,
    /// Cycle deadlines skipped because a cycle ran late.
    pub overruns: u64,
    /// 1 when the controller is bus-off.
    pub bus_off: u32,
    /// Times a drive raised its statusword warning bit (counted, not a fault).
    pub warnings: u32,
    /// Cyclic frames dropped because they could not be sent (a full transmit queue).
    pub dropped_frames: u64,
    /// Error frames the CAN controller reported.
    pub error_frames: u64,
    /// The CAN controller's error state: 0 error-active, 1 error-warning, 2 error-passive,
    /// 3 bus-off.
    pub error_state: u32,
    pub reserved: u32,
}

/// The name of a [`BusStatistics::error_state`] code.
pub fn bus_error_state_name(code: u32) -> &'static str {
    match code {
        0 => "error active",
        1 => "error warning",
        2 => "error passive",
        3 => "bus off",
        _ => "unknown",
    }
}

/// Latency distribution of one stage over a sliding window (ns).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoLatencyStatistics")]
pub struct LatencyStatistics {
    pub samples: u64,
    pub p50_ns: u64,
    pub p99_ns: u64,
    pub max_ns: u64,
}

/// What the joint driver reports once per cycle.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoJointState")]
pub struct JointState {
    /// The stamp of the last set point written to the bus (zero before the first).
    pub applied: Stamp,
    /// When the positions were sampled (CLOCK_MONOTONIC, ns).
    pub sample_time_ns: u64,
    /// When the last set point was written to the bus (CLOCK_MONOTONIC, ns): capture → CAN
    /// write is `write_time_ns - applied.capture_time_ns`.
    pub write_time_ns: u64,
    /// The bus cycle these states belong to (counted from 1 when the driver starts).
    pub cycle: u64,
    /// The bus cycle that wrote the last set point (0 before the first): the stream's stale
    /// and stop cycles count from it.
    pub applied_cycle: u64,
    pub count: u32,
    /// [`JointStreamState`] code: how the joint driver treats the set-point stream.
    pub stream_state: u32,
    /// Joint positions (rad / cm).
    pub positions: [f64; MAX_JOINTS],
    /// CiA 402 statusword of each drive.
    pub statuswords: [u16; MAX_JOINTS],
    pub reserved_align: [u16; 2],
    /// Fault bits per drive (CiA 402 error register in the low byte, vservo limits above).
    pub fault_bits: [u32; MAX_JOINTS],
    pub bus: BusStatistics,
    /// Capture → CAN write latency.
    pub end_to_end: LatencyStatistics,
    /// With [`JointStreamState::Refused`]: the set point refused, its joint, the increment
    /// asked for and the largest the joint's velocity limit allowed (rad / cm).
    pub refused_sequence: u64,
    pub refused_joint: u32,
    /// [`DrivesMode`] code: what the joint driver's master does with the drives.
    pub drives_mode: u32,
    pub refused_increment: f64,
    pub refused_limit: f64,
    /// The latched fault in words (empty without one): which joint or the bus, why — an
    /// EMCY with its code's meaning and the error register.
    pub fault: Text,
}

/// The joint driver's supervision of the set-point stream (`JointState::stream_state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum JointStreamState {
    /// No set point yet (or after a fault reset): holding.
    Waiting = 0,
    /// Tracking fresh set points.
    Fresh = 1,
    /// Stale: ramped to zero velocity, holding; a new set point resumes.
    Holding = 2,
    /// Stale beyond the stop time-out: controlled stop, set points ignored.
    Stopped = 3,
    /// An implausible set point (non-finite, or faster than a joint's velocity limit) was
    /// refused: controlled stop, set points ignored until the operator's next `start`.
    Refused = 4,
}

impl JointStreamState {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Waiting),
            1 => Some(Self::Fresh),
            2 => Some(Self::Holding),
            3 => Some(Self::Stopped),
            4 => Some(Self::Refused),
            _ => None,
        }
    }
}

/// What the joint driver does with the drives (`JointState::drives_mode`,
/// `JointsResponse::drives_mode`). The drives move only in `Operational`, which only the
/// operator's enable reaches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum DrivesMode {
    /// Switched On (power stage ready, drive function off): waiting for the operator's
    /// enable. Where bring-up, a fault reset and a disable end.
    Standby = 1,
    /// The operator's fault reset: walking the drives from Fault back to Switched On.
    Resetting = 2,
    /// The operator's enable: walking the drives to Operation Enabled.
    Enabling = 3,
    /// Every drive follows the commanded targets.
    Operational = 4,
    /// Quick stop commanded.
    QuickStop = 5,
    /// A fault latched: drives quick-stopped until the operator's fault reset.
    Fault = 6,
    /// Shutting down: power stages off.
    Disabled = 7,
    /// The operator's homing: the drives whose profile homes run their homing method.
    Homing = 8,
    /// Switched On, but a joint whose profile homes has not been homed: `Home` first.
    NotReferenced = 9,
}

impl DrivesMode {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Standby),
            2 => Some(Self::Resetting),
            3 => Some(Self::Enabling),
            4 => Some(Self::Operational),
            5 => Some(Self::QuickStop),
            6 => Some(Self::Fault),
            7 => Some(Self::Disabled),
            8 => Some(Self::Homing),
            9 => Some(Self::NotReferenced),
            _ => None,
        }
    }

    /// For the operator (`vservoctl status`, refusals).
    pub fn name(self) -> &'static str {
        match self {
            Self::Standby => "switched on, not enabled",
            Self::Resetting => "resetting faults",
            Self::Enabling => "enabling",
            Self::Operational => "operational",
            Self::QuickStop => "quick stop",
            Self::Fault => "fault latched",
            Self::Disabled => "disabled",
            Self::Homing => "homing",
            Self::NotReferenced => "switched on, not referenced",
        }
    }
}

/// The name of a [`JointState::drives_mode`] code ("unknown" for none).
pub fn drives_mode_name(code: u32) -> &'static str {
    DrivesMode::from_code(code).map_or("unknown", DrivesMode::name)
}

/// Commands to the joint driver (`JointsRequest::command`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum JointsCommand {
    /// Standby → Operational: every drive to Operation Enabled, holding where it is.
    Enable = 1,
    /// A controlled stop, then every drive back to Switched On (standby).
    Disable = 2,
    /// Clears a latched fault: the drives get the fault-reset edge and return to standby
    /// (an `Enable` is still needed).
    FaultReset = 3,
    /// Standby → homing → standby: the drives whose profile homes run their homing method.
    Home = 4,
}

impl JointsCommand {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Enable),
            2 => Some(Self::Disable),
            3 => Some(Self::FaultReset),
            4 => Some(Self::Home),
            _ => None,
        }
    }
}

/// A request to the joint driver.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoJointsRequest")]
pub struct JointsRequest {
    /// [`JointsCommand`] code.
    pub command: u32,
    pub reserved: u32,
}

/// The joint driver's answer.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoJointsResponse")]
pub struct JointsResponse {
    /// 1 if the command was taken, 0 if refused (then `reason` says why).
    pub accepted: u32,
    /// [`DrivesMode`] code after the command was taken.
    pub drives_mode: u32,
    pub reason: Text,
}

/// Bit of [`JointState::fault_bits`] (above the CiA 402 error register in the low byte) for
/// the joint whose fault the joint driver's master latched.
pub const FAULT_LATCHED: u32 = 1 << 8;

/// The CiA 402 drive state (§6.2) a [`JointState::statuswords`] entry shows, by name — for
/// readers of the message (`vservoctl status`) that do not speak CANopen. Decoded with the
/// spec's masks, as the joint driver's master does (`vservo_canopen::state::DriveState::
/// from_statusword`; daemon/joints/tests/messages.rs checks that both agree on every word).
pub fn drive_state_name(statusword: u16) -> &'static str {
    match statusword & 0x4f {
        0x00 => return "not ready to switch on",
        0x40 => return "switch on disabled",
        0x0f => return "fault reaction active",
        0x08 => return "fault",
        _ => {}
    }
    match statusword & 0x6f {
        0x21 => "ready to switch on",
        0x23 => "switched on",
        0x27 => "operation enabled",
        0x07 => "quick stop active",
        _ => "unknown",
    }
}

/// Operator commands (`OperatorRequest::command`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum OperatorCommand {
    Start = 1,
    Stop = 2,
    Retarget = 3,
    Status = 4,
    FaultReset = 5,
}

impl OperatorCommand {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Start),
            2 => Some(Self::Stop),
            3 => Some(Self::Retarget),
            4 => Some(Self::Status),
            5 => Some(Self::FaultReset),
            _ => None,
        }
    }
}

/// Control laws (`OperatorRequest::law`, `ControllerStatus::law`); 0 = keep the current one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum LawCode {
    Pbvs = 1,
    Ibvs = 2,
    Hvs = 3,
}

impl LawCode {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Pbvs),
            2 => Some(Self::Ibvs),
            3 => Some(Self::Hvs),
            _ => None,
        }
    }
}

/// How a retarget gives its goal (`OperatorRequest::goal_kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum GoalKind {
    /// No goal in this request.
    None = 0,
    /// `goal_pose` is the desired W.
    Pose = 1,
    /// `goal_features[..goal_feature_count]` are the desired pixel coordinates (u, v).
    Features = 2,
    /// The tracker's current features become the goal.
    Teach = 3,
}

impl GoalKind {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::None),
            1 => Some(Self::Pose),
            2 => Some(Self::Features),
            3 => Some(Self::Teach),
            _ => None,
        }
    }
}

/// A request from `vservoctl`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoOperatorRequest")]
pub struct OperatorRequest {
    /// [`OperatorCommand`] code.
    pub command: u32,
    /// [`LawCode`] for `Start` (0 = configured law).
    pub law: u32,
    /// [`GoalKind`] code for `Retarget`.
    pub goal_kind: u32,
    pub goal_feature_count: u32,
    /// Desired W (cm, rad) when `goal_kind` is Pose.
    pub goal_pose: [f64; 6],
    /// Desired pixel coordinates (u, v) of every model feature, in model order, when
    /// `goal_kind` is Features (the controller undistorts them with its camera model).
    pub goal_features: [[f64; 2]; MAX_FEATURES],
}

/// Controller states (`ControllerStatus::state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControllerState {
    Idle = 0,
    Servoing = 1,
    Stopping = 2,
    Holding = 3,
    Fault = 4,
}

impl ControllerState {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Idle),
            1 => Some(Self::Servoing),
            2 => Some(Self::Stopping),
            3 => Some(Self::Holding),
            4 => Some(Self::Fault),
            _ => None,
        }
    }
}

/// Pipeline stages whose latency from capture is reported (`ControllerStatus::latency`).
pub const STAGES: [&str; 4] = ["camera", "tracker", "controller", "can-write"];

/// Fixed-size UTF-8 text (NUL-padded) for reasons and messages.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoText")]
pub struct Text(pub [u8; 120]);

impl Default for Text {
    fn default() -> Self {
        Self([0; 120])
    }
}

impl Text {
    /// `text`, cut at a character boundary to fit.
    pub fn new(text: &str) -> Self {
        let mut bytes = [0; 120];
        let mut end = text.len().min(bytes.len());
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        bytes[..end].copy_from_slice(&text.as_bytes()[..end]);
        Self(bytes)
    }

    pub fn as_str(&self) -> &str {
        let end = self.0.iter().position(|&b| b == 0).unwrap_or(self.0.len());
        // Written by `new` from a &str cut at a char boundary; anything else reads as empty.
        std::str::from_utf8(&self.0[..end]).unwrap_or("")
    }
}

/// The controller's status, in every response.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoControllerStatus")]
pub struct ControllerStatus {
    /// [`ControllerState`] code.
    pub state: u32,
    /// [`LawCode`] code (0 = none).
    pub law: u32,
    /// [`GoalKind`] of the current goal.
    pub goal_kind: u32,
    pub goal_feature_count: u32,
    pub goal_pose: [f64; 6],
    /// The goal's pixels (u, v) per model feature (`goal_feature_count` of them).
    pub goal_features: [[f64; 2]; MAX_FEATURES],
    /// Current pose error (cm, rad) and feature error norm.
    pub pose_error: [f64; 6],
    pub feature_error_norm: f64,
    pub loop_rate_hz: f64,
    /// Latency from capture to the end of each of [`STAGES`].
    pub latency: [LatencyStatistics; 4],
    pub joints: JointState,
    /// Why the last transition happened (safety reason or command).
    pub last_reason: Text,
}

/// The answer to one [`OperatorRequest`].
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoOperatorResponse")]
pub struct OperatorResponse {
    /// 1 if the command was carried out, 0 if refused (then `reason` says why).
    pub accepted: u32,
    pub reserved: u32,
    pub reason: Text,
    pub status: ControllerStatus,
}

/// The camera velocity screw the controller commanded for a frame, in the camera frame
/// (cm/s, rad/s: `[vx, vy, vz, ωx, ωy, ωz]`), and the control period it holds for: the set
/// point of that frame moves the camera by `screw × period_s`. The tracker's EKF takes the
/// sum of those moves since its last frame as the known input of its prediction
/// (`ekf.motion_model = "camera_input"`), so the windows follow the arm's motion, also when
/// frames were skipped (no set point, no motion).
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoCameraVelocity")]
pub struct CameraVelocity {
    /// The frame the command was computed from.
    pub stamp: Stamp,
    pub publish_time_ns: u64,
    pub screw: [f64; 6],
    /// The controller's period, s.
    pub period_s: f64,
}

/// Ground truth of the simulated cell, published by the cell on every bus cycle: what the
/// `sim` camera source renders, and what tests compare the estimates with.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoSimTruth")]
pub struct SimTruth {
    /// Periods of the cell since it started (a skipped deadline leaves a gap).
    pub sequence: u64,
    /// CLOCK_MONOTONIC time the state holds for.
    pub time_ns: u64,
    /// The object in the camera frame: translation (cm) then unit quaternion `[i, j, k, w]`.
    pub object_in_camera: [f64; 7],
    /// The joint positions the drives report (rad).
    pub joint_positions: [f64; MAX_JOINTS],
    pub joint_count: u32,
    pub reserved: u32,
}

/// What a client may ask the tracker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum TrackerCommand {
    /// Answer with the current features (they become the servo goal).
    Teach = 1,
    /// Drop the track and acquire again from the full frame.
    Reacquire = 2,
}

impl TrackerCommand {
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(Self::Teach),
            2 => Some(Self::Reacquire),
            _ => None,
        }
    }
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("VservoTrackerRequest")]
pub struct TrackerRequest {
    pub command: u32,
    pub reserved: u32,
}

#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("VservoTrackerResponse")]
pub struct TrackerResponse {
    pub accepted: u32,
    pub reserved: u32,
    pub reason: Text,
    /// The latest features and pose (for `Teach`: the goal to store).
    pub features: TrackedFeatures,
    pub pose: PoseEstimate,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_round_trips_and_cuts_at_a_character_boundary() {
        assert_eq!(Text::new("goal out of view").as_str(), "goal out of view");
        let long = "é".repeat(100); // 200 bytes
        let cut = Text::new(&long);
        assert_eq!(cut.as_str(), "é".repeat(60));
    }

    #[test]
    fn codes_round_trip() {
        for kind in [SourceKind::V4l2, SourceKind::File, SourceKind::Sim] {
            assert_eq!(SourceKind::from_code(kind.code()), Some(kind));
        }
        assert_eq!(SourceKind::from_code(0), None);
        assert_eq!(
            OperatorCommand::from_code(5),
            Some(OperatorCommand::FaultReset)
        );
        assert_eq!(ControllerState::from_code(9), None);
        assert_eq!(TrackingState::from_code(2), Some(TrackingState::Coasting));
        assert_eq!(GoalKind::from_code(3), Some(GoalKind::Teach));
        assert_eq!(LawCode::from_code(2), Some(LawCode::Ibvs));
        assert_eq!(TrackerCommand::from_code(1), Some(TrackerCommand::Teach));
        assert_eq!(TrackerCommand::from_code(7), None);
        for state in [
            JointStreamState::Waiting,
            JointStreamState::Fresh,
            JointStreamState::Holding,
            JointStreamState::Stopped,
            JointStreamState::Refused,
        ] {
            assert_eq!(JointStreamState::from_code(state as u32), Some(state));
        }
        assert_eq!(JointStreamState::from_code(5), None);
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_now_ns();
        let b = monotonic_now_ns();
        assert!(b >= a && a > 0);
    }
}
