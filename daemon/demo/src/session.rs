//! The demo's side of a running stack: the operator clients (as `vservoctl` talks to the
//! controller and, to enable the drives, to the joint driver), the cell's ground truth and
//! the tracker's features.

use std::time::{Duration, Instant};

use vservo_launcher::StopFlag;
use vservo_messages::iceoryx2::node::Node;
use vservo_messages::iceoryx2::prelude::{ZeroCopySend, ipc};
use vservo_messages::{
    CommandClient, ControllerState, ControllerStatus, DrivesMode, GoalKind, Inlet, JointsCommand,
    JointsRequest, JointsResponse, LawCode, MessageError, OperatorCommand, OperatorRequest,
    OperatorResponse, Services, SimTruth, TrackedFeatures, TrackingState, open_node,
};

use super::DemoError;

/// How long one operator call may take.
const CALL_TIMEOUT: Duration = Duration::from_secs(2);
/// How long the operator server may take to appear after the controller is ready.
const SERVER_WAIT: Duration = Duration::from_secs(5);
/// How long a refused `start` is retried.
const START_RETRY: Duration = Duration::from_secs(3);
/// How long the drives may take from the enable to operational (a few bus cycles).
const ENABLE_WAIT: Duration = Duration::from_secs(5);
/// Poll period for truth and features (the cell publishes at 100 Hz).
pub const POLL: Duration = Duration::from_millis(5);

/// One request on `client`, waiting up to [`SERVER_WAIT`] for its server to appear (the
/// process may have become ready a moment before it opened the service).
fn call_when_served<Req, Resp>(
    client: &CommandClient<Req, Resp>,
    request: Req,
) -> Result<Resp, MessageError>
where
    Req: std::fmt::Debug + ZeroCopySend + Copy + Default + 'static,
    Resp: std::fmt::Debug + ZeroCopySend + Copy + Default + 'static,
{
    let began = Instant::now();
    loop {
        match client.call(request, CALL_TIMEOUT) {
            Err(MessageError::NoServer { .. }) if began.elapsed() < SERVER_WAIT => {
                std::thread::sleep(Duration::from_millis(50));
            }
            other => return other,
        }
    }
}

pub struct Session {
    truth_service: String,
    features_service: String,
    operator: CommandClient<OperatorRequest, OperatorResponse>,
    drives: CommandClient<JointsRequest, JointsResponse>,
    truth: Inlet<SimTruth, ()>,
    features: Inlet<TrackedFeatures, ()>,
    /// Last: the ports above are dropped before their node.
    _node: Node<ipc::Service>,
}

impl Session {
    pub fn open(namespace: &str) -> Result<Self, DemoError> {
        let (node, _) = open_node("vservo-demo")?;
        let services = Services::new(&node, namespace);
        let operator = services.operator()?.client()?;
        let drives = services.joints_commands()?.client()?;
        let truth_stream = services.sim_truth()?;
        let features_stream = services.features()?;
        let truth = truth_stream.inlet()?;
        let features = features_stream.inlet()?;
        Ok(Self {
            truth_service: truth_stream.name().to_owned(),
            features_service: features_stream.name().to_owned(),
            operator,
            drives,
            truth,
            features,
            _node: node,
        })
    }

    /// Sends one operator request; a refusal is an error carrying the controller's reason.
    fn call(
        &self,
        name: &'static str,
        request: OperatorRequest,
    ) -> Result<ControllerStatus, DemoError> {
        let response = call_when_served(&self.operator, request)?;
        if response.accepted == 0 {
            return Err(DemoError::Refused {
                command: name,
                reason: response.reason.as_str().to_owned(),
            });
        }
        Ok(response.status)
    }

    /// The operator's `vservoctl enable`: the joint driver brought the drives up to
    /// Switched On and waits for it. Returns once the controller sees them operational.
    pub fn enable_drives(&self) -> Result<(), DemoError> {
        let request = JointsRequest {
            command: JointsCommand::Enable as u32,
            ..JointsRequest::default()
        };
        let response = call_when_served(&self.drives, request)?;
        if response.accepted == 0 {
            return Err(DemoError::Refused {
                command: "enable",
                reason: response.reason.as_str().to_owned(),
            });
        }
        let began = Instant::now();
        loop {
            let drives = self.status()?.joints.drives_mode;
            if drives == DrivesMode::Operational as u32 {
                return Ok(());
            }
            if began.elapsed() > ENABLE_WAIT {
                return Err(DemoError::Refused {
                    command: "enable",
                    reason: format!(
                        "drives still {} after {} s",
                        vservo_messages::drives_mode_name(drives),
                        ENABLE_WAIT.as_secs()
                    ),
                });
            }
            std::thread::sleep(POLL);
        }
    }

    pub fn status(&self) -> Result<ControllerStatus, DemoError> {
        self.call(
            "status",
            OperatorRequest {
                command: OperatorCommand::Status as u32,
                ..OperatorRequest::default()
            },
        )
    }

    /// Starts servoing with `law` (while servoing: switches the law, the goal stays).
    pub fn start(&self, law: LawCode) -> Result<ControllerStatus, DemoError> {
        self.call(
            "start",
            OperatorRequest {
                command: OperatorCommand::Start as u32,
                law: law as u32,
                ..OperatorRequest::default()
            },
        )
    }

    /// A new goal W* (cm, rad), checked by the controller (reachable, in view).
    pub fn retarget(&self, goal: [f64; 6]) -> Result<ControllerStatus, DemoError> {
        self.call(
            "retarget",
            OperatorRequest {
                command: OperatorCommand::Retarget as u32,
                goal_kind: GoalKind::Pose as u32,
                goal_pose: goal,
                ..OperatorRequest::default()
            },
        )
    }

    /// Servos towards `goal` with `law`: the goal first when idle (so the arm never heads
    /// for the previous one), the law first when already servoing (so the new goal is
    /// never approached under the old law).
    pub fn servo_to(&self, goal: [f64; 6], law: LawCode) -> Result<(), DemoError> {
        let state = ControllerState::from_code(self.status()?.state);
        if state == Some(ControllerState::Servoing) {
            self.start(law)?;
            self.retarget(goal)?;
        } else {
            self.retarget(goal)?;
            self.start_when_ready(law)?;
        }
        Ok(())
    }

    /// `start`, retried for up to [`START_RETRY`] while the controller refuses it for a
    /// passing reason (no recent frame, features not all seen yet), as an operator would.
    fn start_when_ready(&self, law: LawCode) -> Result<ControllerStatus, DemoError> {
        let began = Instant::now();
        loop {
            match self.start(law) {
                Err(DemoError::Refused { reason, .. })
                    if began.elapsed() < START_RETRY
                        && (reason.starts_with("no recent frame")
                            || reason.starts_with("features lost")) =>
                {
                    std::thread::sleep(Duration::from_millis(50));
                }
                other => return other,
            }
        }
    }

    /// Every truth published since the last call, oldest first.
    pub fn new_truths(&mut self) -> Result<Vec<SimTruth>, DemoError> {
        let mut truths = Vec::new();
        while let Some(sample) = self
            .truth
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(&self.truth_service, source))?
        {
            truths.push(*sample.payload());
        }
        Ok(truths)
    }

    /// Waits until the tracker reports `Tracking` and a truth has arrived.
    pub fn wait_until_tracking(
        &mut self,
        timeout: Duration,
        stop: &StopFlag,
    ) -> Result<(), DemoError> {
        let began = Instant::now();
        let mut tracking = false;
        let mut truth = false;
        while !(tracking && truth) {
            if stop.is_requested() {
                return Err(DemoError::Interrupted);
            }
            if began.elapsed() > timeout {
                return Err(DemoError::NotTracking { after: timeout });
            }
            while let Some(sample) = self
                .features
                .subscriber
                .receive()
                .map_err(|source| MessageError::receive(&self.features_service, source))?
            {
                tracking = TrackingState::from_code(sample.payload().tracking_state)
                    == Some(TrackingState::Tracking);
            }
            truth |= !self.new_truths()?.is_empty();
            std::thread::sleep(POLL);
        }
        Ok(())
    }
}
