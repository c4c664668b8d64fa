//! The joint-driver process: brings the drives of a joints configuration up on a CAN bus
//! (SocketCAN or the user-space bus) and runs the bus cycle, taking set points from and
//! publishing joint states on iceoryx2, until SIGTERM/SIGINT (then a controlled stop,
//! exit 0).
//!
//!   vservo-joints --config config/joints.toml [--namespace NS] [--cell FILE] [--set KEY=VALUE]...

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_joints::process::{ProcessConfig, RunStats, run};
use vservo_messages::Shutdown;
use vservo_runtime::shell::{ConfigOptions, error_chain, exit_report, init_logging};

#[derive(Parser)]
#[command(version, about = "Drive the joints over CANopen (vservo joint driver)")]
struct Args {
    /// The process configuration (see docs/joints.md).
    #[arg(long, default_value = "config/joints.toml")]
    config: PathBuf,
    /// iceoryx2 service namespace, overriding `[service] namespace`.
    #[arg(long)]
    namespace: Option<String>,
    #[command(flatten)]
    options: ConfigOptions,
}

fn start(args: &Args) -> Result<RunStats, String> {
    let mut config = ProcessConfig::load(&args.config, &args.options.overrides())
        .map_err(|error| error_chain(&error))?;
    if let Some(namespace) = &args.namespace {
        config
            .override_namespace(namespace)
            .map_err(|error| error_chain(&error))?;
    }
    // Before anything else, so a signal during bring-up is a clean shutdown too.
    let shutdown = Shutdown::install().map_err(|error| error_chain(&error))?;
    run(&config, &shutdown).map_err(|error| error_chain(&error))
}

fn main() -> ExitCode {
    init_logging();
    exit_report("vservo-joints", start(&Args::parse()))
}
