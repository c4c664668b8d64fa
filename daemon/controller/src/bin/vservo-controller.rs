//! The servo-controller process: one law step per frame, joint set points and the commanded
//! camera screw out, operator commands served, until SIGTERM/SIGINT.
//!
//!   vservo-controller --config config/controller.toml [--namespace NS] [--cell FILE] [--set KEY=VALUE]...

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_controller::ControllerConfig;
use vservo_controller::process::run;
use vservo_messages::Shutdown;
use vservo_runtime::shell::{
    ConfigOptions, error_chain, exit_report, init_logging, namespace_override,
};

#[derive(Parser)]
#[command(
    version,
    about = "Visual-servo controller: features and pose in, joint set points out (vservo)"
)]
struct Args {
    /// The configuration file (see docs/controller.md).
    #[arg(long, default_value = "config/controller.toml")]
    config: PathBuf,
    /// Service namespace; overrides `service.namespace` of the file.
    #[arg(long)]
    namespace: Option<String>,
    #[command(flatten)]
    options: ConfigOptions,
}

/// Loads the configuration (with the namespace override), then runs until SIGTERM/SIGINT.
fn start(args: &Args) -> Result<impl std::fmt::Display, String> {
    let mut config = ControllerConfig::load(&args.config, &args.options.overrides())
        .map_err(|error| error_chain(&error))?;
    if let Some(namespace) = &args.namespace {
        config.namespace = namespace_override(namespace)?;
    }
    // Before anything else, so a signal during start-up is a clean shutdown too.
    let shutdown = Shutdown::install().map_err(|error| error_chain(&error))?;
    run(&config, &shutdown).map_err(|error| error_chain(&error))
}

fn main() -> ExitCode {
    init_logging();
    exit_report("vservo-controller", start(&Args::parse()))
}
