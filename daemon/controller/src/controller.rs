//! The controller's logic, without any I/O: one [`Controller::step`] per frame (features and
//! pose of that frame, the newest joint state), [`Controller::tick`] when no frame came, and
//! [`Controller::command`] for the operator. See docs/controller.md for the state machine.

use core::fmt::Write as _;

use nalgebra::{Isometry3, Point2, Vector2};
use vservo_math::MAX_FEATURES;
use vservo_math::features::ImagePoints;
use vservo_math::ibvs::Screw;
use vservo_math::pbvs::pose_error;
use vservo_math::pnp::{PnpOptions, pose_from_points};
use vservo_math::pose::{isometry_from_pose_vector, pose_vector_from_isometry};
use vservo_math::robot::{
    IkOptions, JointVector, base_screw_to_end_effector, camera_screw_to_end_effector, conditioning,
    damped_least_squares, end_effector_screw_to_base, end_effector_screw_to_camera,
    scale_linear_rows,
};
use vservo_math::servo::{Estimate, Goal, LawKind, ServoTask};
use vservo_messages::latency::LatencyWindow;
use vservo_messages::{
    CameraVelocity, ControllerState, ControllerStatus, GoalKind, JointSetpoint, JointState,
    JointStreamState, LawCode, OperatorCommand, OperatorRequest, OperatorResponse, PoseEstimate,
    Stamp, Text, TrackedFeatures, TrackingState,
};

use crate::config::ControllerConfig;
use crate::safety::{decelerate, limit_acceleration, margin_factor, singularity_factor};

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

/// The operator's command in typed form.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Command {
    Start(Option<LawKind>),
    Stop,
    Retarget(GoalRequest),
    Status,
    FaultReset,
}

/// A retarget's goal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GoalRequest {
    /// W* = (X, Y, Z, φ, α, ψ), cm and rad: the object in the desired camera frame.
    Pose([f64; 6]),
    /// Desired pixels (u, v) of the model's features, in model order.
    Features([[f64; 2]; MAX_FEATURES], usize),
    /// The newest tracked features and pose become the goal.
    Teach,
}

impl Command {
    /// Decodes a request; the error is the refusal reason.
    pub fn from_request(request: &OperatorRequest) -> Result<Self, Text> {
        let law = match request.law {
            0 => None,
            code => Some(match LawCode::from_code(code) {
                Some(LawCode::Pbvs) => LawKind::Pbvs,
                Some(LawCode::Ibvs) => LawKind::Ibvs,
                Some(LawCode::Hvs) => LawKind::Hvs,
                None => return Err(text(format_args!("unknown law code {code}"))),
            }),
        };
        Ok(match OperatorCommand::from_code(request.command) {
            Some(OperatorCommand::Start) => Command::Start(law),
            Some(OperatorCommand::Stop) => Command::Stop,
            Some(OperatorCommand::Status) => Command::Status,
            Some(OperatorCommand::FaultReset) => Command::FaultReset,
            Some(OperatorCommand::Retarget) => {
                Command::Retarget(match GoalKind::from_code(request.goal_kind) {
                    Some(GoalKind::Pose) => GoalRequest::Pose(request.goal_pose),
                    Some(GoalKind::Features) => {
                        let count = request.goal_feature_count as usize;
                        let mut points = [[0.0; 2]; MAX_FEATURES];
                        if count > MAX_FEATURES {
                            return Err(text(format_args!(
                                "{count} goal features, at most {MAX_FEATURES}"
                            )));
                        }
                        points[..count].copy_from_slice(&request.goal_features[..count]);
                        GoalRequest::Features(points, count)
                    }
                    Some(GoalKind::Teach) => GoalRequest::Teach,
                    _ => {
                        return Err(text(format_args!(
                            "retarget needs a goal (pose, features or teach), got kind {}",
                            request.goal_kind
                        )));
                    }
                })
            }
            None => return Err(text(format_args!("unknown command {}", request.command))),
        })
    }
}

/// Formats into a fixed [`Text`] without touching the heap (cut at 120 bytes).
pub fn text(args: core::fmt::Arguments<'_>) -> Text {
    struct Writer {
        bytes: [u8; 120],
        len: usize,
    }
    impl core::fmt::Write for Writer {
        fn write_str(&mut self, s: &str) -> core::fmt::Result {
            for c in s.chars() {
                let mut buffer = [0; 4];
                let encoded = c.encode_utf8(&mut buffer).as_bytes();
                if self.len + encoded.len() > self.bytes.len() {
                    return Ok(());
                }
                self.bytes[self.len..self.len + encoded.len()].copy_from_slice(encoded);
                self.len += encoded.len();
            }
            Ok(())
        }
    }
    let mut writer = Writer {
        bytes: [0; 120],
        len: 0,
    };
    let _ = writer.write_fmt(args);
    Text(writer.bytes)
}

pub(crate) fn state_name(state: ControllerState) -> &'static str {
    match state {
        ControllerState::Idle => "idle",
        ControllerState::Servoing => "servoing",
        ControllerState::Stopping => "stopping",
        ControllerState::Holding => "holding",
        ControllerState::Fault => "fault",
    }
}

fn law_code(kind: LawKind) -> u32 {
    match kind {
        LawKind::Pbvs => LawCode::Pbvs as u32,
        LawKind::Ibvs => LawCode::Ibvs as u32,
        LawKind::Hvs => LawCode::Hvs as u32,
    }
}

/// The servo controller: state machine, law, kinematics and safety chain.
pub struct Controller {
    config: ControllerConfig,
    task: ServoTask,
    state: ControllerState,
    /// Where a stop ends: Holding after a safety stop, Idle after an operator stop.
    stop_ends_in: ControllerState,
    last_reason: Text,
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

/// Latency samples per stage: 10 s at 100 Hz.
const LATENCY_WINDOW: usize = 1024;

impl Controller {
    /// A controller in Idle with the configured law and goal.
    pub fn new(config: ControllerConfig) -> Self {
        let goal = Goal::from_pose(config.goal_pose, config.model());
        let task = ServoTask::new(config.law, &config.laws, goal, config.model());
        let mut controller = Self {
            task,
            state: ControllerState::Idle,
            stop_ends_in: ControllerState::Idle,
            last_reason: Text::new("started"),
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
            self.transition(
                ControllerState::Idle,
                text(format_args!("process stopping")),
            );
        }
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    pub fn state(&self) -> ControllerState {
        self.state
    }

    pub fn last_reason(&self) -> &str {
        self.last_reason.as_str()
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

    fn transition(&mut self, to: ControllerState, reason: Text) {
        tracing::info!(
            from = state_name(self.state),
            to = state_name(to),
            reason = reason.as_str(),
            "controller state"
        );
        self.state = to;
        self.last_reason = reason;
    }

    /// Starts a controlled stop that ends in `ends_in`.
    fn begin_stop(&mut self, reason: Text, ends_in: ControllerState) {
        self.stop_ends_in = ends_in;
        self.transition(ControllerState::Stopping, reason);
    }

    /// The joint state is usable: the arm's joint count, fresh at `now_ns`.
    fn joints_problem(&self, now_ns: u64) -> Option<Text> {
        if !self.has_joints {
            return Some(text(format_args!("no joint state received")));
        }
        if self.joints.count as usize != self.dof() {
            return Some(text(format_args!(
                "joint state has {} joints, the arm {}",
                self.joints.count,
                self.dof()
            )));
        }
        let age = now_ns.saturating_sub(self.joints.sample_time_ns);
        if age > self.stale_ns() {
            return Some(text(format_args!(
                "stale joint states: newest is {:.1} ms old",
                age as f64 * 1e-6
            )));
        }
        None
    }

    /// While servoing: whether the joint driver follows this session. A driver that still
    /// waits for a session, or has stopped the stream, a stale period after the `start` —
    /// restarted meanwhile (it refuses sessions older than itself), or stopped — moves
    /// nothing: hold, so that the operator's next `start` opens a new session.
    fn session_problem(&self) -> Option<Text> {
        let after_start = self
            .joints
            .sample_time_ns
            .saturating_sub(self.session_start_ns);
        if after_start <= self.stale_ns() {
            return None;
        }
        match JointStreamState::from_code(self.joints.stream_state) {
            Some(JointStreamState::Waiting) => Some(text(format_args!(
                "the joint driver does not follow this session (restarted?): start again"
            ))),
            Some(JointStreamState::Stopped) => Some(text(format_args!(
                "the joint driver stopped the set-point stream: start again"
            ))),
            _ => None,
        }
    }

    /// Whether the newest frame's inputs let the law run.
    fn inputs_problem(&self, features: &TrackedFeatures, pose: &PoseEstimate) -> Option<Text> {
        if features.stamp.sequence != pose.stamp.sequence {
            return Some(text(format_args!(
                "features (frame {}) and pose (frame {}) of different frames",
                features.stamp.sequence, pose.stamp.sequence
            )));
        }
        let tracking = |code| {
            matches!(
                TrackingState::from_code(code),
                Some(TrackingState::Tracking | TrackingState::Coasting)
            )
        };
        if !tracking(features.tracking_state) || !tracking(pose.tracking_state) {
            return Some(text(format_args!(
                "features lost: tracker state {}",
                features.tracking_state
            )));
        }
        let valid = self.points.valid_count();
        if valid < self.config.safety.min_features {
            return Some(text(format_args!(
                "features lost: {valid} valid, {} needed",
                self.config.safety.min_features
            )));
        }
        let c = &pose.covariance;
        let position_sigma = c[0][0].max(c[1][1]).max(c[2][2]).sqrt();
        let rotation_sigma = c[3][3].max(c[4][4]).max(c[5][5]).sqrt();
        if position_sigma.is_nan() || position_sigma > self.config.safety.max_position_sigma_cm {
            return Some(text(format_args!(
                "pose covariance too large: sigma {position_sigma:.3} cm"
            )));
        }
        if rotation_sigma.is_nan() || rotation_sigma > self.config.safety.max_rotation_sigma_rad {
            return Some(text(format_args!(
                "pose covariance too large: sigma {rotation_sigma:.4} rad"
            )));
        }
        None
    }

    /// Reads one frame's features and pose into the controller's fixed storage.
    fn take_frame(&mut self, features: &TrackedFeatures, pose: &PoseEstimate) {
        let capture = features.stamp.capture_time_ns;
        if let Some(last) = self.last_capture_ns
            && capture > last
        {
            let interval = (capture - last) as f64 * 1e-9;
            self.frame_interval_s = if self.frame_interval_s == 0.0 {
                interval
            } else {
                0.9 * self.frame_interval_s + 0.1 * interval
            };
        }
        self.last_capture_ns = Some(capture);
        self.last_stamp = features.stamp;
        for (window, end) in self.latency[..2]
            .iter_mut()
            .zip([features.frame_publish_time_ns, features.publish_time_ns])
        {
            if capture > 0 && end >= capture {
                window.record(end - capture);
            }
        }
        let n = self.config.model_len;
        self.points = ImagePoints::empty(n);
        let count = (features.count as usize).min(n);
        for j in 0..n {
            self.pixels[j] = [f64::NAN; 2];
        }
        for (j, f) in features.features[..count].iter().enumerate() {
            if f.valid != 0 {
                self.points
                    .set(j, Vector2::new(f.normalised[0], f.normalised[1]));
                self.pixels[j] = f.pixel;
            }
        }
        self.features_tracking = matches!(
            TrackingState::from_code(features.tracking_state),
            Some(TrackingState::Tracking)
        );
        self.pose_valid = matches!(
            TrackingState::from_code(pose.tracking_state),
            Some(TrackingState::Tracking | TrackingState::Coasting)
        ) && pose.pose.iter().all(|v| v.is_finite());
        if self.pose_valid {
            self.pose = isometry_from_pose_vector(&pose.pose.into());
            let e = pose_error(&self.pose, &self.task.goal().pose);
            self.pose_error = e.into();
        }
        let mut squared = 0.0;
        for j in 0..n {
            if self.points.valid[j] {
                let du = self.pixels[j][0] - self.goal_pixels[j][0];
                let dv = self.pixels[j][1] - self.goal_pixels[j][1];
                squared += du * du + dv * dv;
            }
        }
        self.feature_error_norm = squared.sqrt();
    }

    /// One frame: the law (when servoing), the safety chain, and the output to publish.
    /// `features` and `pose` must be of the same frame; the joint state is the newest one
    /// given to [`Self::observe_joints`].
    pub fn step(
        &mut self,
        features: &TrackedFeatures,
        pose: &PoseEstimate,
        now_ns: u64,
    ) -> &Output {
        self.take_frame(features, pose);
        let mut dq = JointVector::zeros();
        if self.state == ControllerState::Servoing {
            if let Some(reason) = self
                .joints_problem(now_ns)
                .or_else(|| self.session_problem())
                .or_else(|| self.inputs_problem(features, pose))
            {
                self.begin_stop(reason, ControllerState::Holding);
            } else {
                let estimate = Estimate {
                    pose: self.pose,
                    object_velocity: pose.object_velocity.into(),
                    object_velocity_sigma: self.config.object_velocity_sigma,
                };
                match self.task.compute(&estimate, &self.points) {
                    Ok(screw) => match self.servo_increment(&screw) {
                        Ok(increment) => dq = increment,
                        Err(reason) => self.begin_stop(reason, ControllerState::Holding),
                    },
                    Err(error) => self.begin_stop(
                        text(format_args!("the law cannot run: {error}")),
                        ControllerState::Holding,
                    ),
                }
            }
        }
        if matches!(
            self.state,
            ControllerState::Stopping | ControllerState::Fault
        ) {
            dq = self.stopping_increment();
        }
        self.emit(dq, self.last_stamp, now_ns);
        &self.output
    }

    /// Called when the wait timed out (no frame): detects stale inputs while servoing and
    /// keeps a controlled stop going at the loop period. Returns an output to publish, if any.
    pub fn tick(&mut self, now_ns: u64) -> Option<&Output> {
        if self.state == ControllerState::Servoing {
            let frame_age = self
                .last_capture_ns
                .map_or(u64::MAX, |c| now_ns.saturating_sub(c));
            if frame_age > self.stale_ns() {
                self.begin_stop(
                    text(format_args!(
                        "stale inputs: no frame for {:.1} ms",
                        frame_age.min(u64::MAX / 2) as f64 * 1e-6
                    )),
                    ControllerState::Holding,
                );
            } else if let Some(reason) = self
                .joints_problem(now_ns)
                .or_else(|| self.session_problem())
            {
                self.begin_stop(reason, ControllerState::Holding);
            }
        }
        let moving = self.previous.iter().any(|v| *v != 0.0);
        let due = now_ns.saturating_sub(self.last_output_ns) >= self.period_ns() * 9 / 10;
        if matches!(
            self.state,
            ControllerState::Stopping | ControllerState::Fault
        ) && due
            && (moving || self.state == ControllerState::Stopping)
        {
            let dq = self.stopping_increment();
            self.emit(dq, self.last_stamp, now_ns);
            return Some(&self.output);
        }
        None
    }

    /// How long the process may sleep without data: one period during a stop ramp; while
    /// servoing, until the newest frame turns stale (so the stop starts on time); otherwise
    /// the stale time-out.
    pub fn wait_timeout(&self, now_ns: u64) -> core::time::Duration {
        let ns = match self.state {
            ControllerState::Stopping | ControllerState::Fault => self.period_ns(),
            ControllerState::Servoing => self.last_capture_ns.map_or(self.period_ns(), |c| {
                (c + self.stale_ns() + 1)
                    .saturating_sub(now_ns)
                    .clamp(1, self.stale_ns())
            }),
            ControllerState::Idle | ControllerState::Holding => self.stale_ns(),
        };
        core::time::Duration::from_nanos(ns)
    }

    /// The safety chain for one law screw; an error is a reason to stop.
    fn servo_increment(&mut self, screw_c: &Screw) -> Result<JointVector, Text> {
        let arm = &self.config.arm;
        let safety = &self.config.safety;
        let period = self.config.period_s;
        let q = self.measured_joints();
        if let Err(e) = arm.limits().check_position(&q) {
            self.fault(text(format_args!("measured joints: {e}")));
            return Ok(JointVector::zeros());
        }
        if let Some(drive) = self.joints.fault_bits[..arm.dof()]
            .iter()
            .position(|b| *b != 0)
        {
            self.fault(text(format_args!(
                "drive {} reports fault bits {:#x}",
                drive + 1,
                self.joints.fault_bits[drive]
            )));
            return Ok(JointVector::zeros());
        }
        let (t_be, jacobian) = arm.forward_kinematics_and_jacobian(&q);
        let scaled = scale_linear_rows(&jacobian, safety.characteristic_length_cm);
        let condition_number = conditioning(&scaled, arm.dof()).condition_number;
        let slow = singularity_factor(
            condition_number,
            safety.singularity_slowdown,
            safety.singularity_halt,
        );
        self.report = SafetyReport {
            condition_number,
            singularity_factor: slow,
            velocity_factor: 1.0,
            margin_factor: 1.0,
            acceleration_limited: false,
        };
        if slow == 0.0 {
            return Err(text(format_args!(
                "singularity: condition number {condition_number:.0} above {:.0}",
                safety.singularity_halt
            )));
        }
        let screw_e = camera_screw_to_end_effector(&self.config.hand_eye, screw_c);
        let screw_b = end_effector_screw_to_base(&t_be.rotation, &screw_e);
        let solution =
            match damped_least_squares(&jacobian, arm.dof(), &(screw_b * period), arm.damping()) {
                Ok(solution) => solution,
                Err(e) => {
                    self.fault(text(format_args!("kinematics: {e}")));
                    return Ok(JointVector::zeros());
                }
            };
        let dq = solution.dq * slow;
        let velocity = match arm
            .limits()
            .scale_to_velocity_limits(&dq, period * safety.velocity_scale)
        {
            Ok(velocity) => velocity,
            Err(e) => {
                self.fault(text(format_args!("limits: {e}")));
                return Ok(JointVector::zeros());
            }
        };
        self.report.velocity_factor = velocity.factor;
        let margin = margin_factor(
            &self.q_command,
            &velocity.dq,
            arm.limits(),
            safety.position_margin_rad,
            &self.config.max_acceleration,
            period,
        );
        self.report.margin_factor = margin;
        let (limited, changed) = limit_acceleration(
            &self.previous,
            &(velocity.dq * margin),
            &self.config.max_acceleration,
            period,
            arm.dof(),
        );
        self.report.acceleration_limited = changed;
        // The acceleration fallback may turn the direction: the margin has the last word.
        let last = margin_factor(
            &self.q_command,
            &limited,
            arm.limits(),
            safety.position_margin_rad,
            &self.config.max_acceleration,
            period,
        );
        Ok(limited * last)
    }

    /// One period of the controlled stop; finishing it ends the stop.
    fn stopping_increment(&mut self) -> JointVector {
        let dq = decelerate(
            &self.previous,
            &self.config.max_acceleration,
            self.config.period_s,
            self.dof(),
        );
        if self.state == ControllerState::Stopping && dq.iter().all(|v| *v == 0.0) {
            let to = self.stop_ends_in;
            let reason = self.last_reason;
            self.transition(to, reason);
            self.task.reset();
        }
        dq
    }

    /// Publishes `dq`: the set point, the commanded goal, and the camera screw it makes.
    fn emit(&mut self, dq: JointVector, stamp: Stamp, now_ns: u64) {
        let dof = self.dof();
        let period = self.config.period_s;
        self.previous = dq;
        self.q_command += dq;
        self.setpoint_sequence += 1;
        let mut increments = [0.0; vservo_messages::MAX_JOINTS];
        increments[..dof].copy_from_slice(&dq.as_slice()[..dof]);
        self.output.setpoint = JointSetpoint {
            stamp,
            setpoint_sequence: self.setpoint_sequence,
            publish_time_ns: 0,
            count: dof as u32,
            session: self.session,
            session_start_ns: self.session_start_ns,
            increments,
        };
        let mut screw = [0.0; 6];
        if self.has_joints && dq.iter().any(|v| *v != 0.0) {
            let (t_be, jacobian) = self
                .config
                .arm
                .forward_kinematics_and_jacobian(&self.measured_joints());
            let screw_b = jacobian * dq / period;
            let screw_e = base_screw_to_end_effector(&t_be.rotation, &screw_b);
            let screw_c = end_effector_screw_to_camera(&self.config.hand_eye, &screw_e);
            screw = screw_c.into();
        }
        self.output.camera_velocity = CameraVelocity {
            stamp,
            publish_time_ns: 0,
            screw,
            period_s: period,
        };
        self.last_output_ns = now_ns;
    }

    /// Carries out an operator request and answers it.
    pub fn handle_request(&mut self, request: &OperatorRequest, now_ns: u64) -> OperatorResponse {
        let result = Command::from_request(request).and_then(|c| self.command(c, now_ns));
        let mut response = OperatorResponse {
            accepted: u32::from(result.is_ok()),
            reserved: 0,
            reason: result.err().unwrap_or_default(),
            status: ControllerStatus::default(),
        };
        response.status = self.status();
        response
    }

    /// Carries out one command; the error is the refusal's one-line reason.
    pub fn command(&mut self, command: Command, now_ns: u64) -> Result<(), Text> {
        match command {
            Command::Status => Ok(()),
            Command::Start(law) => self.start_servoing(law, now_ns),
            Command::Stop => {
                match self.state {
                    ControllerState::Servoing => {
                        self.begin_stop(text(format_args!("operator stop")), ControllerState::Idle)
                    }
                    ControllerState::Stopping => self.stop_ends_in = ControllerState::Idle,
                    ControllerState::Holding => {
                        self.transition(ControllerState::Idle, text(format_args!("operator stop")))
                    }
                    ControllerState::Idle | ControllerState::Fault => {}
                }
                Ok(())
            }
            Command::FaultReset => match self.state {
                ControllerState::Fault if self.previous.iter().any(|v| *v != 0.0) => Err(text(
                    format_args!("still decelerating; fault-reset when at rest"),
                )),
                ControllerState::Fault => {
                    self.transition(ControllerState::Idle, text(format_args!("fault reset")));
                    Ok(())
                }
                _ => Ok(()),
            },
            Command::Retarget(goal) => {
                let (goal, kind) = self.validate_goal(&goal, now_ns)?;
                self.task.set_goal(goal);
                self.goal_kind = kind;
                self.update_goal_pixels();
                tracing::info!(
                    kind = ?kind,
                    state = state_name(self.state),
                    "goal accepted"
                );
                Ok(())
            }
        }
    }

    fn start_servoing(&mut self, law: Option<LawKind>, now_ns: u64) -> Result<(), Text> {
        match self.state {
            ControllerState::Fault => {
                return Err(text(format_args!(
                    "in fault ({}): fault-reset first",
                    self.last_reason.as_str()
                )));
            }
            ControllerState::Stopping => {
                return Err(text(format_args!(
                    "still stopping; start again when at rest"
                )));
            }
            _ => {}
        }
        if let Some(kind) = law
            && kind != self.task.kind()
        {
            let goal = *self.task.goal();
            self.task = ServoTask::new(kind, &self.config.laws, goal, self.config.model());
        }
        if self.state == ControllerState::Servoing {
            return Ok(());
        }
        if let Some(reason) = self.joints_problem(now_ns) {
            return Err(reason);
        }
        let frame_age = self
            .last_capture_ns
            .map_or(u64::MAX, |c| now_ns.saturating_sub(c));
        if frame_age > self.stale_ns() {
            return Err(text(format_args!("no recent frame from the tracker")));
        }
        if !self.pose_valid || self.points.valid_count() < self.config.safety.min_features {
            return Err(text(format_args!(
                "features lost: {} valid, {} needed",
                self.points.valid_count(),
                self.config.safety.min_features
            )));
        }
        self.q_command = self.measured_joints();
        self.previous = JointVector::zeros();
        self.task.reset();
        self.session = new_session(self.session, now_ns);
        self.session_start_ns = now_ns;
        self.transition(
            ControllerState::Servoing,
            text(format_args!("operator start ({})", self.task.kind().name())),
        );
        Ok(())
    }

    /// Checks a retarget: in view at the goal, and reachable from the measured joints.
    fn validate_goal(&self, request: &GoalRequest, now_ns: u64) -> Result<(Goal, GoalKind), Text> {
        let model = self.config.model();
        let n = model.len();
        match request {
            GoalRequest::Teach => {
                if !(self.features_tracking && self.pose_valid) || self.points.valid_count() < n {
                    return Err(text(format_args!(
                        "teach needs all {n} features tracked, {} are",
                        self.points.valid_count()
                    )));
                }
                let mut goal = Goal::from_pose(self.pose, model);
                goal.features = self.points;
                Ok((goal, GoalKind::Teach))
            }
            GoalRequest::Pose(w) => {
                if !w.iter().all(|v| v.is_finite()) {
                    return Err(text(format_args!("goal pose is not finite")));
                }
                let pose = isometry_from_pose_vector(&(*w).into());
                self.check_in_view(&pose)?;
                self.check_reachable(&pose, now_ns)?;
                Ok((Goal::from_pose(pose, model), GoalKind::Pose))
            }
            GoalRequest::Features(pixels, count) => {
                if *count != n {
                    return Err(text(format_args!(
                        "{count} goal features given, the object has {n}"
                    )));
                }
                let margin = self.config.retarget.view_margin_px;
                let mut image = [Point2::origin(); MAX_FEATURES];
                for j in 0..n {
                    let uv = Point2::new(pixels[j][0], pixels[j][1]);
                    if !(uv.x.is_finite()
                        && uv.y.is_finite()
                        && self.config.camera.in_image(&uv, margin))
                    {
                        return Err(text(format_args!(
                            "out of view: goal feature {j} at ({:.1}, {:.1}) px is not {margin} px inside the image",
                            uv.x, uv.y
                        )));
                    }
                    image[j] = Point2::from(self.config.camera.normalised_from_pixel(&uv));
                }
                let solution = pose_from_points(model, &image[..n], &PnpOptions::default())
                    .map_err(|e| text(format_args!("goal features fit no object pose: {e:?}")))?;
                self.check_in_view(&solution.pose)?;
                self.check_reachable(&solution.pose, now_ns)?;
                let mut goal = Goal::from_pose(solution.pose, model);
                for (j, x) in image[..n].iter().enumerate() {
                    goal.features.set(j, x.coords);
                }
                Ok((goal, GoalKind::Features))
            }
        }
    }

    fn check_in_view(&self, pose: &Isometry3<f64>) -> Result<(), Text> {
        let margin = self.config.retarget.view_margin_px;
        for (j, p) in self.config.model().iter().enumerate() {
            let pc = pose * p;
            match self.config.camera.project(&pc) {
                None => {
                    return Err(text(format_args!(
                        "out of view: feature {j} is behind the camera at the goal"
                    )));
                }
                Some(uv) if !self.config.camera.in_image(&uv, margin) => {
                    return Err(text(format_args!(
                        "out of view: feature {j} images at ({:.0}, {:.0}) px, not {margin} px inside",
                        uv.x, uv.y
                    )));
                }
                Some(_) => {}
            }
        }
        Ok(())
    }

    /// IK by iterated DLS from the measured joints to the camera pose that sees the object
    /// (where the newest estimate puts it) at `goal`; the result must lie within the joint
    /// ranges minus the margin.
    fn check_reachable(&self, goal: &Isometry3<f64>, now_ns: u64) -> Result<(), Text> {
        if let Some(reason) = self.joints_problem(now_ns) {
            return Err(text(format_args!(
                "cannot check reachability: {}",
                reason.as_str()
            )));
        }
        if !self.pose_valid {
            return Err(text(format_args!(
                "cannot check reachability: no pose estimate of the object"
            )));
        }
        let arm = &self.config.arm;
        let q = self.measured_joints();
        let hand_eye = self.config.hand_eye;
        let object_in_base = arm.forward_kinematics(&q) * hand_eye * self.pose;
        let flange_goal = object_in_base * goal.inverse() * hand_eye.inverse();
        let retarget = &self.config.retarget;
        let options = IkOptions {
            max_iterations: retarget.max_iterations,
            position_tolerance_cm: retarget.position_tolerance_cm,
            rotation_tolerance_rad: retarget.rotation_tolerance_rad,
            max_step_rad: 0.1,
            damping: *arm.damping(),
        };
        let solution = arm
            .inverse_kinematics(&flange_goal, &q, &options)
            .map_err(|e| text(format_args!("unreachable goal: {e}")))?;
        let margin = self.config.safety.position_margin_rad;
        for i in 0..arm.dof() {
            let limit = arm.limits().get(i).expect("joint within dof");
            if solution[i] < limit.lower + margin || solution[i] > limit.upper - margin {
                return Err(text(format_args!(
                    "unreachable goal: joint {} would be at {:.3} rad, outside [{:.3}, {:.3}] with margin",
                    i + 1,
                    solution[i],
                    limit.lower + margin,
                    limit.upper - margin
                )));
            }
        }
        Ok(())
    }

    fn update_goal_pixels(&mut self) {
        let goal = *self.task.goal();
        for j in 0..MAX_FEATURES {
            self.goal_pixels[j] = if j < goal.features.len && goal.features.valid[j] {
                let uv = self
                    .config
                    .camera
                    .pixel_from_normalised(&goal.features.points[j]);
                [uv.x, uv.y]
            } else {
                [f64::NAN; 2]
            };
        }
    }

    /// The status every response carries.
    pub fn status(&mut self) -> ControllerStatus {
        let goal = *self.task.goal();
        let pose = pose_vector_from_isometry(&goal.pose);
        let mut goal_features = [[0.0; 2]; vservo_messages::MAX_FEATURES];
        let n = self.config.model_len;
        goal_features[..n].copy_from_slice(&self.goal_pixels[..n]);
        let mut latency = [vservo_messages::LatencyStatistics::default(); 4];
        for (out, window) in latency.iter_mut().zip(&mut self.latency) {
            *out = window.statistics();
        }
        latency[3] = self.joints.end_to_end;
        ControllerStatus {
            state: self.state as u32,
            law: law_code(self.task.kind()),
            goal_kind: self.goal_kind as u32,
            goal_feature_count: self.config.model_len as u32,
            goal_pose: pose.into(),
            goal_features,
            pose_error: self.pose_error,
            feature_error_norm: self.feature_error_norm,
            loop_rate_hz: if self.frame_interval_s > 0.0 {
                1.0 / self.frame_interval_s
            } else {
                0.0
            },
            latency,
            joints: self.joints,
            last_reason: self.last_reason,
        }
    }

    /// Enters Fault (e.g. the process saw a peer die in a way it cannot recover from);
    /// the increments still ramp down within the acceleration limit.
    pub fn fault(&mut self, reason: Text) {
        if self.state != ControllerState::Fault {
            self.transition(ControllerState::Fault, reason);
        }
    }
}

/// A session id for a `start` at `now_ns`: non-zero and different from `previous` (a
/// restarted controller, which starts from 0, gets a different one from its predecessor's
/// with overwhelming probability, since it derives from the clock).
fn new_session(previous: u32, now_ns: u64) -> u32 {
    let candidate = ((now_ns / 1_000) as u32).max(1);
    if candidate == previous {
        candidate.wrapping_add(1).max(1)
    } else {
        candidate
    }
}
