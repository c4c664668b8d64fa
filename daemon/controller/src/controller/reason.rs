//! Why the controller refused a command ([`Refusal`]) and why it last changed state
//! ([`Reason`]): one variant per reason. Their `Display` is the text the operator sees (the
//! answer's `reason`, the status's `last_reason`); every variant holds plain values, so
//! making one and formatting it into a [`Text`](vservo_messages::Text) touches no heap.

use thiserror::Error;
use vservo_math::robot::{KinematicsError, LimitError};
use vservo_math::servo::{LawKind, ServoError};

use super::goal::GoalRefusal;
use super::requests::RequestError;

/// The newest joint state cannot be used: a refusal of `start` and of a retarget's
/// reachability check, and a reason to stop while servoing.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum JointsProblem {
    #[error("no joint state received")]
    NoJointState,
    #[error("joint state has {state} joints, the arm {arm}")]
    JointCount { state: u32, arm: usize },
    #[error("stale joint states: newest is {age_ms:.1} ms old")]
    Stale { age_ms: f64 },
}

/// The joint driver does not take this session's set points (checked a stale period after
/// `start`): hold until the operator starts a new session.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum SessionProblem {
    /// The joint driver's drives are not operational (a fault latched, a disable): checked
    /// every frame, not only a stale period after `start`.
    #[error("drives {mode}: enable (after a fault-reset) and start again")]
    DrivesNotOperational { mode: &'static str },
    #[error("the joint driver does not follow this session (restarted?): start again")]
    NotFollowed,
    #[error("the joint driver stopped the set-point stream: start again")]
    StreamStopped,
    /// The joint driver refused an implausible set point (`joint` counts from 1).
    #[error(
        "the joint driver refused set point {sequence}: joint {joint} increment {increment:.4} above the {limit:.4} its velocity limit allows: start again"
    )]
    SetPointRefused {
        sequence: u64,
        joint: u32,
        increment: f64,
        limit: f64,
    },
}

/// The newest frame's inputs do not let the law run.
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum InputsProblem {
    #[error("features (frame {features}) and pose (frame {pose}) of different frames")]
    DifferentFrames { features: u64, pose: u64 },
    /// The tracker neither tracks nor coasts (its `TrackingState` code).
    #[error("features lost: tracker state {0}")]
    NotTracking(u32),
    #[error("features lost: {valid} valid, {needed} needed")]
    TooFewFeatures { valid: usize, needed: usize },
    #[error("pose covariance too large: sigma {0:.3} cm")]
    PositionUncertain(f64),
    #[error("pose covariance too large: sigma {0:.4} rad")]
    RotationUncertain(f64),
}

/// Why the controller is in its state: the command or the safety reason of the last
/// transition (`ControllerStatus::last_reason` is its `Display`).
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum Reason {
    #[error("started")]
    Started,
    #[error("process stopping")]
    ProcessStopping,
    #[error("operator start ({})", .0.name())]
    OperatorStart(LawKind),
    #[error("operator stop")]
    OperatorStop,
    #[error("fault reset")]
    FaultReset,
    #[error(transparent)]
    Joints(#[from] JointsProblem),
    #[error(transparent)]
    Session(#[from] SessionProblem),
    #[error(transparent)]
    Inputs(#[from] InputsProblem),
    /// No frame for longer than the stale time-out while servoing.
    #[error("stale inputs: no frame for {no_frame_for_ms:.1} ms")]
    StaleInputs { no_frame_for_ms: f64 },
    #[error("the law cannot run: {0}")]
    Law(ServoError),
    /// The dimensionless arm Jacobian's condition number reached `singularity_halt`.
    #[error("singularity: condition number {condition_number:.0} above {halt:.0}")]
    Singularity { condition_number: f64, halt: f64 },
    /// Fault: the measured joints lie outside their ranges.
    #[error("measured joints: {0}")]
    MeasuredJoints(LimitError),
    /// Fault: a drive reports fault bits (`drive` counts from 1).
    #[error("drive {drive} reports fault bits {bits:#x}")]
    DriveFault { drive: usize, bits: u32 },
    /// Fault: the increment could not be solved.
    #[error("kinematics: {0}")]
    Kinematics(KinematicsError),
    /// Fault: the increment could not be scaled to the velocity limits.
    #[error("limits: {0}")]
    Limits(LimitError),
}

/// Why a command was refused (the operator answer's `reason` is its `Display`).
#[derive(Clone, Copy, Debug, PartialEq, Error)]
pub enum Refusal {
    /// The request does not decode into a command.
    #[error(transparent)]
    Request(#[from] RequestError),
    /// `start` in Fault (with the fault's reason).
    #[error("in fault ({0}): fault-reset first")]
    InFault(Reason),
    /// `start` during a controlled stop.
    #[error("still stopping; start again when at rest")]
    StillStopping,
    /// `fault-reset` before the ramp-down ended.
    #[error("still decelerating; fault-reset when at rest")]
    StillDecelerating,
    #[error(transparent)]
    Joints(#[from] JointsProblem),
    /// `start` while the joint driver's drives are not operational: the operator enables
    /// them (`vservoctl enable`, after a `fault-reset` when a fault is latched) first —
    /// never the controller.
    #[error("drives {mode}: {action}")]
    DrivesNotEnabled {
        mode: &'static str,
        action: &'static str,
    },
    #[error("no recent frame from the tracker")]
    NoRecentFrame,
    /// `start` without a valid pose or with fewer than `safety.min_features` features.
    #[error("features lost: {valid} valid, {needed} needed")]
    FeaturesLost { valid: usize, needed: usize },
    /// A retarget's goal is refused.
    #[error(transparent)]
    Goal(#[from] GoalRefusal),
}
