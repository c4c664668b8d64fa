//! `vservoctl`, the operator's command line: start, stop, retarget and inspect a running
//! vservo over its operator request-response service (the controller answers), and enable,
//! disable and fault-reset the drives over the joint driver's (the joint driver answers:
//! nothing else ever enables them). All input is checked before anything is sent, so bad
//! input changes nothing. The binary is a thin
//! wrapper around [`run`]; see docs/running.md ("vservoctl").

pub mod input;
pub mod status;

use std::ffi::OsString;
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, Parser, Subcommand, ValueEnum};
use vservo_messages::iceoryx2::prelude::ZeroCopySend;
use vservo_messages::{
    CommandService, DEFAULT_NAMESPACE, GoalKind, JointsCommand, JointsRequest, JointsResponse,
    LawCode, MessageError, OperatorCommand, OperatorRequest, OperatorResponse, Services,
    drives_mode_name, open_node,
};

pub use input::{FeatureGoal, FeaturesError, PoseError, parse_pose, read_features};
pub use status::StatusReport;

/// Exit codes (docs/running.md).
pub mod exit {
    pub const SUCCESS: u8 = 0;
    /// The controller or the joint driver could not be reached properly (time-out,
    /// message-layer error).
    pub const COMMUNICATION: u8 = 1;
    /// Bad input: unknown command or option, malformed pose or features file. Nothing sent.
    pub const USAGE: u8 = 2;
    /// No controller (or, for the drives' commands, no joint driver) answers: vservo is not
    /// running in this namespace.
    pub const NOT_RUNNING: u8 = 3;
    /// The controller or the joint driver refused the command (the line says why).
    pub const REFUSED: u8 = 4;
    /// The caller may not operate this vservo (not a member of group `vservo`).
    pub const NOT_PERMITTED: u8 = 5;
}

#[derive(Debug, Parser)]
#[command(
    name = "vservoctl",
    version,
    about = "Operate a running vservo: home, enable, start, stop, retarget, status, disable, fault-reset",
    after_help = "Exit codes: 0 done, 1 no answer / message error, 2 bad input (nothing sent), \
                  3 vservo not running, 4 refused by the controller or the joint driver, \
                  5 not permitted (group vservo)."
)]
struct Cli {
    /// iceoryx2 namespace of the vservo instance.
    #[arg(long, global = true, default_value = DEFAULT_NAMESPACE)]
    namespace: String,
    /// How long to wait for the controller's answer (ms).
    #[arg(long, global = true, default_value_t = 1000, value_parser = positive_ms)]
    timeout_ms: u64,
    #[command(subcommand)]
    command: Command,
}

fn positive_ms(text: &str) -> Result<u64, String> {
    match text.parse::<u64>() {
        Ok(0) => Err("must be at least 1 ms".into()),
        Ok(ms) => Ok(ms),
        Err(_) => Err("must be a whole number of milliseconds".into()),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Law {
    Pbvs,
    Ibvs,
    Hvs,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Start servoing towards the current goal.
    Start {
        /// The control law (default: the controller's configured one).
        #[arg(long, value_enum)]
        law: Option<Law>,
    },
    /// Controlled stop: the arm comes to rest and holds.
    Stop,
    /// Set a new goal.
    Retarget(RetargetArgs),
    /// Show state, law, goal, errors, loop rate, latency per stage and the drives.
    Status {
        /// Print JSON for scripts.
        #[arg(long)]
        json: bool,
    },
    /// Reset drive and controller faults. The drives return to Switched On: `enable` again.
    FaultReset,
    /// Power the drives: every drive from Switched On to Operation Enabled, holding where
    /// it is. Needed after start-up, a fault reset or a disable; `start` is refused until then.
    Enable,
    /// Controlled stop of the joints, then every drive back to Switched On.
    Disable,
    /// Reference the joints whose drive profile homes: each drive runs its homing method
    /// (from Switched On; the drives return there). Needed before the first `enable` after
    /// the joint driver started.
    Home,
}

#[derive(Debug, Args)]
#[group(required = true, multiple = false)]
struct RetargetArgs {
    /// Desired object pose in the camera, W = X,Y,Z,φ,α,ψ (cm, rad).
    #[arg(long, value_name = "X,Y,Z,φ,α,ψ", allow_hyphen_values = true)]
    pose: Option<String>,
    /// Desired features: a file with one pixel pair `u v` per line (docs/running.md).
    #[arg(long, value_name = "FILE")]
    features: Option<PathBuf>,
    /// The tracker's current features become the goal.
    #[arg(long)]
    teach: bool,
}

/// Why a command failed; one line each, and [`CtlError::exit_code`] for the shell.
#[derive(Debug, thiserror::Error)]
pub enum CtlError {
    /// Unknown command or option, missing argument (clap's first line).
    #[error("{0} (see vservoctl --help)")]
    Usage(String),
    /// Not a source: the message already is the cause, said once.
    #[error("--pose: {0}")]
    Pose(PoseError),
    #[error(transparent)]
    Features(#[from] FeaturesError),
    #[error("vservo is not running (no {who} answers on {service})")]
    NotRunning { who: &'static str, service: String },
    #[error("{command} refused: {reason}")]
    Refused {
        command: &'static str,
        reason: String,
    },
    #[error("no answer from the {who} on {service} within {timeout_ms} ms")]
    NoAnswer {
        who: &'static str,
        service: String,
        timeout_ms: u64,
    },
    #[error("message layer")]
    Messages(#[source] MessageError),
    #[error(
        "permission denied: only members of group `vservo` may operate vservo (no access to {root:?})"
    )]
    NotPermitted { root: PathBuf },
}

impl CtlError {
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::Usage(_) | Self::Pose(_) | Self::Features(_) => exit::USAGE,
            Self::NotRunning { .. } => exit::NOT_RUNNING,
            Self::Refused { .. } => exit::REFUSED,
            Self::NoAnswer { .. } | Self::Messages(_) => exit::COMMUNICATION,
            Self::NotPermitted { .. } => exit::NOT_PERMITTED,
        }
    }
}

impl From<MessageError> for CtlError {
    fn from(error: MessageError) -> Self {
        match error {
            MessageError::NoServer { service } => Self::NotRunning {
                who: CONTROLLER,
                service,
            },
            other => Self::Messages(other),
        }
    }
}

/// What to print on stdout after a success (ends with a newline).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Output {
    pub text: String,
}

const CONTROLLER: &str = "controller";
const JOINT_DRIVER: &str = "joint driver";

/// A checked command, ready to send.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Prepared {
    name: &'static str,
    request: OperatorRequest,
    json: bool,
    /// The drives' command, to the joint driver, and whether the controller gets
    /// `request` as well (fault-reset: both).
    drives: Option<(JointsCommand, bool)>,
}

fn prepare(command: &Command) -> Result<Prepared, CtlError> {
    let mut request = OperatorRequest::default();
    let mut drives = None;
    let mut json = false;
    let name = match command {
        Command::Start { law } => {
            request.command = OperatorCommand::Start as u32;
            request.law = law.map_or(0, |law| match law {
                Law::Pbvs => LawCode::Pbvs as u32,
                Law::Ibvs => LawCode::Ibvs as u32,
                Law::Hvs => LawCode::Hvs as u32,
            });
            "start"
        }
        Command::Stop => {
            request.command = OperatorCommand::Stop as u32;
            "stop"
        }
        Command::Retarget(goal) => {
            request.command = OperatorCommand::Retarget as u32;
            if let Some(pose) = &goal.pose {
                request.goal_kind = GoalKind::Pose as u32;
                request.goal_pose = parse_pose(pose).map_err(CtlError::Pose)?;
            } else if let Some(path) = &goal.features {
                let features = read_features(path)?;
                request.goal_kind = GoalKind::Features as u32;
                request.goal_feature_count = features.count as u32;
                request.goal_features = features.features;
            } else {
                request.goal_kind = GoalKind::Teach as u32;
            }
            "retarget"
        }
        Command::Status { json: as_json } => {
            request.command = OperatorCommand::Status as u32;
            json = *as_json;
            "status"
        }
        Command::FaultReset => {
            request.command = OperatorCommand::FaultReset as u32;
            drives = Some((JointsCommand::FaultReset, true));
            "fault-reset"
        }
        Command::Enable => {
            drives = Some((JointsCommand::Enable, false));
            "enable"
        }
        Command::Disable => {
            drives = Some((JointsCommand::Disable, false));
            "disable"
        }
        Command::Home => {
            drives = Some((JointsCommand::Home, false));
            "home"
        }
    };
    Ok(Prepared {
        name,
        request,
        json,
        drives,
    })
}

/// Sends `request` on the command service `open` gives (answered by `who`) in `namespace`
/// and waits up to `timeout` for the answer. Nothing is sent without a server.
fn call_service<Req, Resp>(
    namespace: &str,
    who: &'static str,
    open: impl FnOnce(&Services) -> Result<CommandService<Req, Resp>, MessageError>,
    request: Req,
    timeout: Duration,
) -> Result<Resp, CtlError>
where
    Req: std::fmt::Debug + ZeroCopySend + Copy + Default + 'static,
    Resp: std::fmt::Debug + ZeroCopySend + Copy + Default + 'static,
{
    let (node, _) = open_node("vservoctl")?;
    let services = Services::new(&node, namespace);
    let service = open(&services)?;
    if !service.has_server() {
        return Err(CtlError::NotRunning {
            who,
            service: service.name().to_owned(),
        });
    }
    let client = service.client()?;
    client.call(request, timeout).map_err(|error| match error {
        MessageError::NoAnswer { service, .. } => CtlError::NoAnswer {
            who,
            service,
            timeout_ms: timeout.as_millis() as u64,
        },
        MessageError::NoServer { service } => CtlError::NotRunning { who, service },
        other => other.into(),
    })
}

/// Sends `command` to the joint driver of `namespace` and waits for its answer.
fn call_joints(
    namespace: &str,
    command: JointsCommand,
    timeout: Duration,
) -> Result<JointsResponse, CtlError> {
    let request = JointsRequest {
        command: command as u32,
        ..JointsRequest::default()
    };
    call_service(
        namespace,
        JOINT_DRIVER,
        |services: &Services<'_>| services.joints_commands(),
        request,
        timeout,
    )
}

/// Sends `request` to the controller of `namespace` and waits for its answer.
fn call(
    namespace: &str,
    request: OperatorRequest,
    timeout: Duration,
) -> Result<OperatorResponse, CtlError> {
    call_service(
        namespace,
        CONTROLLER,
        |services: &Services<'_>| services.operator(),
        request,
        timeout,
    )
}

/// Clap's message (several lines: the problem, the missing arguments, tips, usage) as one
/// line, without the usage block.
fn one_line(rendered: &str) -> String {
    let parts: Vec<&str> = rendered
        .lines()
        .map(str::trim)
        .take_while(|line| !line.starts_with("Usage:") && !line.starts_with("For more information"))
        .filter(|line| !line.is_empty())
        .collect();
    let text = parts.join(" ").replace(" tip: ", "; tip: ");
    let text = text.strip_prefix("error: ").unwrap_or(&text);
    if text.is_empty() {
        "invalid arguments".to_owned()
    } else {
        text.to_owned()
    }
}

/// Runs `vservoctl` with `args` (the first is the program name, as in `std::env::args_os`).
/// `--help` and `--version` are successes whose text is the output.
pub fn run<I, T>(args: I) -> Result<Output, CtlError>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(error) => {
            use clap::error::ErrorKind;
            return match error.kind() {
                ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => Ok(Output {
                    text: error.to_string(),
                }),
                ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand
                | ErrorKind::MissingSubcommand => Err(CtlError::Usage(
                    "a command is required: home, enable, start, stop, retarget, status, disable or fault-reset".into(),
                )),
                _ => Err(CtlError::Usage(one_line(&error.to_string()))),
            };
        }
    };
    let prepared = prepare(&cli.command)?;
    vservo_messages::paths::check_caller_access().map_err(|root| CtlError::NotPermitted {
        root: root.to_owned(),
    })?;
    let timeout = Duration::from_millis(cli.timeout_ms);
    let mut drives_line = None;
    if let Some((command, to_controller_too)) = prepared.drives {
        let refused = |reason: &str| CtlError::Refused {
            command: prepared.name,
            reason: if reason.is_empty() {
                "no reason given".to_owned()
            } else {
                reason.to_owned()
            },
        };
        match call_joints(&cli.namespace, command, timeout) {
            Ok(answer) if answer.accepted == 0 && !to_controller_too => {
                return Err(refused(answer.reason.as_str()));
            }
            Ok(answer) => {
                let mode = drives_mode_name(answer.drives_mode);
                drives_line = Some(if answer.accepted == 1 {
                    format!("drives: {mode}")
                } else {
                    format!("drives: {} ({mode})", answer.reason.as_str())
                });
            }
            // A fault reset still reaches the controller without a joint driver.
            Err(CtlError::NotRunning { .. }) if to_controller_too => {
                drives_line = Some("drives: no joint driver running".to_owned());
            }
            Err(error) => return Err(error),
        }
        if !to_controller_too {
            return Ok(Output {
                text: format!(
                    "{}: accepted; {}\n",
                    prepared.name,
                    drives_line.unwrap_or_default()
                ),
            });
        }
    }
    let response = call(&cli.namespace, prepared.request, timeout)?;
    if response.accepted == 0 {
        let reason = response.reason.as_str();
        return Err(CtlError::Refused {
            command: prepared.name,
            reason: if reason.is_empty() {
                "no reason given".to_owned()
            } else {
                reason.to_owned()
            },
        });
    }
    let report = StatusReport::new(&response.status);
    let text = match (prepared.request.command, prepared.json) {
        (command, true) if command == OperatorCommand::Status as u32 => report.to_json(),
        (command, false) if command == OperatorCommand::Status as u32 => report.to_table(),
        _ => format!(
            "{}: accepted; state {}, law {}{}\n",
            prepared.name,
            report.state,
            report.law.as_deref().unwrap_or("-"),
            drives_line.map_or_else(String::new, |line| format!("; {line}"))
        ),
    };
    Ok(Output { text })
}
