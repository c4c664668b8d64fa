//! The servo controller of vservo (docs/controller.md).
//!
//! - [`Controller`]: the logic, testable in-process without iceoryx2. Lifecycle in the spirit
//!   of copper-rs tasks: [`Controller::new`], [`Controller::start`], one allocation-free
//!   [`Controller::step`] per frame (plus [`Controller::tick`] when no frame came),
//!   [`Controller::stop`]; operator requests through [`Controller::handle_request`], a
//!   refusal a typed [`Refusal`], the reason of the last transition a [`Reason`] (the
//!   operator's texts are their `Display`).
//! - [`safety`]: the limits each increment passes (margins, velocity, acceleration,
//!   singularity), each scaling the whole increment so its direction is kept.
//! - [`config`][]: `config/controller.toml`.
//! - [`process`]: the `vservo-controller` process (iceoryx2, one WaitSet).

pub mod config;
mod controller;
pub mod process;
pub mod safety;

pub use config::{ConfigError, ControllerConfig, RetargetConfig, SafetyConfig};
pub use controller::{
    Command, Controller, GoalRefusal, GoalRequest, InputsProblem, JointsProblem, Output, Reason,
    Refusal, RequestError, SafetyReport, SessionProblem, text,
};
