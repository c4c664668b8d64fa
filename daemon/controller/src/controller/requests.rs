//! Operator requests: decoded into typed [`Command`]s, carried out, answered.

use thiserror::Error;
use vservo_math::MAX_FEATURES;
use vservo_math::servo::LawKind;
use vservo_messages::{
    ControllerStatus, GoalKind, LawCode, OperatorCommand, OperatorRequest, OperatorResponse,
};

use super::Controller;
use super::reason::Refusal;
use super::status::text;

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

/// A request that is no command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum RequestError {
    #[error("unknown law code {0}")]
    UnknownLaw(u32),
    #[error("{0} goal features, at most {max}", max = MAX_FEATURES)]
    TooManyGoalFeatures(usize),
    /// A retarget whose goal kind is none of pose, features and teach.
    #[error("retarget needs a goal (pose, features or teach), got kind {0}")]
    NoGoal(u32),
    #[error("unknown command {0}")]
    UnknownCommand(u32),
}

impl Command {
    /// Decodes a request.
    pub fn from_request(request: &OperatorRequest) -> Result<Self, RequestError> {
        let law = match request.law {
            0 => None,
            code => Some(match LawCode::from_code(code) {
                Some(LawCode::Pbvs) => LawKind::Pbvs,
                Some(LawCode::Ibvs) => LawKind::Ibvs,
                Some(LawCode::Hvs) => LawKind::Hvs,
                None => return Err(RequestError::UnknownLaw(code)),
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
                            return Err(RequestError::TooManyGoalFeatures(count));
                        }
                        points[..count].copy_from_slice(&request.goal_features[..count]);
                        GoalRequest::Features(points, count)
                    }
                    Some(GoalKind::Teach) => GoalRequest::Teach,
                    _ => return Err(RequestError::NoGoal(request.goal_kind)),
                })
            }
            None => return Err(RequestError::UnknownCommand(request.command)),
        })
    }
}

impl Controller {
    /// Carries out an operator request and answers it: accepted, or refused with the
    /// [`Refusal`]'s text; the status after it either way.
    pub fn handle_request(&mut self, request: &OperatorRequest, now_ns: u64) -> OperatorResponse {
        let result = Command::from_request(request)
            .map_err(Refusal::from)
            .and_then(|c| self.command(c, now_ns));
        let mut response = OperatorResponse {
            accepted: u32::from(result.is_ok()),
            reserved: 0,
            reason: result
                .err()
                .map(|refusal| text(format_args!("{refusal}")))
                .unwrap_or_default(),
            status: ControllerStatus::default(),
        };
        response.status = self.status();
        response
    }
}
