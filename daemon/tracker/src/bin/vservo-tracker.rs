//! The feature-tracker process: tracks every frame of the camera service and publishes
//! features and pose estimates until SIGTERM/SIGINT, then prints its counters.
//!
//!   vservo-tracker --config config/tracker.toml [--namespace NS] [--cell FILE] [--set KEY=VALUE]...

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_messages::Shutdown;
use vservo_runtime::shell::{
    ConfigOptions, error_chain, exit_report, init_logging, namespace_override,
};
use vservo_tracker::process::{ProcessConfig, run};

#[derive(Parser)]
#[command(
    version,
    about = "Track the object's holes in camera frames over iceoryx2 (vservo feature tracker)"
)]
struct Args {
    /// The configuration file (see docs/tracker.md).
    #[arg(long, default_value = "config/tracker.toml")]
    config: PathBuf,
    /// Overrides the file's `service.namespace` (tests run instances side by side).
    #[arg(long)]
    namespace: Option<String>,
    #[command(flatten)]
    options: ConfigOptions,
}

/// Loads the configuration (with the namespace override), then runs until SIGTERM/SIGINT.
fn start(args: &Args) -> Result<impl std::fmt::Display, String> {
    let mut config = ProcessConfig::load(&args.config, &args.options.overrides())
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
    exit_report("vservo-tracker", start(&Args::parse()))
}
