//! The controller's logic, without any I/O: one [`Controller::step`] per frame (features and
//! pose of that frame, the newest joint state), [`Controller::tick`] when no frame came, and
//! [`Controller::command`] for the operator. See docs/controller.md for the state machine.
//!
//! By concern:
//! - [`requests`]: operator requests decoded into [`Command`]s, and answered;
//! - [`state`]: the state machine (commands, transitions, the step, the stop ramp, outputs);
//! - [`inputs`]: a frame's inputs taken in, and whether the inputs let the law run;
//! - [`increment`]: the law's screw turned into a joint increment through the safety chain
//!   ([`crate::safety`]);
//! - [`goal`]: the checks a retarget's goal passes;
//! - [`status`]: the status of every answer and the heap-free [`text`] formatter;
//! - [`reason`]: why a command was refused ([`Refusal`]) and why the state changed
//!   ([`Reason`]).

mod goal;
mod increment;
mod inputs;
mod reason;
mod requests;
mod state;
mod status;

use nalgebra::Isometry3;
use vservo_math::MAX_FEATURES;
use vservo_math::features::ImagePoints;
use vservo_math::robot::JointVector;
use vservo_math::servo::{Goal, LawKind, ServoTask};
use vservo_messages::latency::LatencyWindow;
use vservo_messages::{
    CameraVelocity, ControllerState, GoalKind, JointSetpoint, JointState, Stamp,
};

use crate::config::ControllerConfig;

pub use goal::GoalRefusal;
pub use reason::{InputsProblem, JointsProblem, Reason, Refusal, SessionProblem};
pub use requests::{Command, GoalRequest, RequestError};
pub(crate) use status::state_name;
pub use status::text;

/// Latency samples per stage: 10 s at 100 Hz.
const LATENCY_WINDOW: usize = 1024;

/// What one step publishes: the set point first, then the screw actually commanded.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Output {
    pub setpoint: JointSetpoint,
    pub camera_velocity: CameraVelocity,
}

/// What the safety chain did to the last increment (for tests and logs).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SafetyReport {
    /// Condition number of the dimensionless arm Jacobian at the measured joints.
    pub condition_number: f64,
    /// Singularity slow-down factor (1 = none).
    pub singularity_factor: f64,
    /// Velocity-limit factor (1 = none).
    pub velocity_factor: f64,
    /// Position-margin factor (1 = none).
    pub margin_factor: f64,
    /// The acceleration limit changed the increment.
    pub acceleration_limited: bool,
}

/// The servo controller: state machine, law, kinematics and safety chain.
pub struct Controller {
    config: ControllerConfig,
    task: ServoTask,
    state: ControllerState,
    /// Where a stop ends: Holding after a safety stop, Idle after an operator stop.
    stop_ends_in: ControllerState,
    last_reason: Reason,
    goal_kind: GoalKind,
    goal_pixels: [[f64; 2]; MAX_FEATURES],
    joints: JointState,
    has_joints: bool,
    /// The joint driver's goal as the controller commanded it (measured joints at start plus
    /// every increment since): the position margins are checked on it.
    q_command: JointVector,
    /// The last increment published.
    previous: JointVector,
    /// The newest frame's inputs.
    points: ImagePoints,
    pixels: [[f64; 2]; MAX_FEATURES],
    pose: Isometry3<f64>,
    pose_valid: bool,
    features_tracking: bool,
    last_capture_ns: Option<u64>,
    last_stamp: Stamp,
    last_output_ns: u64,
    frame_interval_s: f64,
    pose_error: [f64; 6],
    feature_error_norm: f64,
    setpoint_sequence: u64,
    /// The servoing session of the set points (new at every `start`; 0 before the first).
    session: u32,
    /// When it began (`now_ns` of the `start`).
    session_start_ns: u64,
    output: Output,
    report: SafetyReport,
    /// Latency from capture to the camera's, the tracker's and this controller's publish.
    latency: [LatencyWindow; 3],
}

impl Controller {
    /// A controller in Idle with the configured law and goal.
    pub fn new(config: ControllerConfig) -> Self {
        let goal = Goal::from_pose(config.goal_pose, config.model());
        let task = ServoTask::new(config.law, &config.laws, goal, config.model());
        let mut controller = Self {
            task,
            state: ControllerState::Idle,
            stop_ends_in: ControllerState::Idle,
            last_reason: Reason::Started,
            goal_kind: GoalKind::Pose,
            goal_pixels: [[f64::NAN; 2]; MAX_FEATURES],
            joints: JointState::default(),
            has_joints: false,
            q_command: JointVector::zeros(),
            previous: JointVector::zeros(),
            points: ImagePoints::empty(config.model_len),
            pixels: [[f64::NAN; 2]; MAX_FEATURES],
            pose: Isometry3::identity(),
            pose_valid: false,
            features_tracking: false,
            last_capture_ns: None,
            last_stamp: Stamp::default(),
            last_output_ns: 0,
            frame_interval_s: 0.0,
            pose_error: [0.0; 6],
            feature_error_norm: 0.0,
            setpoint_sequence: 0,
            session: 0,
            session_start_ns: 0,
            output: Output::default(),
            report: SafetyReport::default(),
            latency: core::array::from_fn(|_| LatencyWindow::new(LATENCY_WINDOW)),
            config,
        };
        controller.update_goal_pixels();
        controller
    }

    /// Lifecycle start (copper-rs style): Idle, counters and inputs cleared.
    pub fn start(&mut self) {
        let config = self.config.clone();
        *self = Self::new(config);
        tracing::info!(
            robot = %self.config.robot_name,
            law = self.task.kind().name(),
            "controller started (idle)"
        );
    }

    /// Lifecycle stop: the process ends; whatever was moving is dropped to Idle (the joint
    /// driver's own stale-set-point supervision brings the arm to rest).
    pub fn stop(&mut self) {
        if self.state != ControllerState::Idle {
            self.transition(ControllerState::Idle, Reason::ProcessStopping);
        }
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    pub fn state(&self) -> ControllerState {
        self.state
    }

    /// Why the controller is in its state (the status's `last_reason` is its text).
    pub fn last_reason(&self) -> Reason {
        self.last_reason
    }

    pub fn law(&self) -> LawKind {
        self.task.kind()
    }

    pub fn goal(&self) -> &Goal {
        self.task.goal()
    }

    /// The last output (valid after the first step or tick).
    pub fn output(&self) -> &Output {
        &self.output
    }

    pub fn safety_report(&self) -> &SafetyReport {
        &self.report
    }

    /// The last increment published (rad).
    pub fn previous_increment(&self) -> &JointVector {
        &self.previous
    }

    /// The commanded joint goal (rad).
    pub fn commanded_joints(&self) -> &JointVector {
        &self.q_command
    }

    /// Takes the newest joint state.
    pub fn observe_joints(&mut self, joints: &JointState) {
        self.joints = *joints;
        self.has_joints = true;
    }

    /// Records when the set point of the last output was published (controller-stage
    /// latency from capture).
    pub fn note_published(&mut self, publish_time_ns: u64) {
        let capture = self.output.setpoint.stamp.capture_time_ns;
        if capture > 0 && publish_time_ns >= capture {
            self.latency[2].record(publish_time_ns - capture);
        }
    }

    fn period_ns(&self) -> u64 {
        (self.config.period_s * 1e9) as u64
    }

    fn stale_ns(&self) -> u64 {
        self.period_ns() * u64::from(self.config.stale_periods)
    }

    fn dof(&self) -> usize {
        self.config.arm.dof()
    }

    fn measured_joints(&self) -> JointVector {
        let mut q = JointVector::zeros();
        for i in 0..self.dof() {
            q[i] = self.joints.positions[i];
        }
        q
    }
}
