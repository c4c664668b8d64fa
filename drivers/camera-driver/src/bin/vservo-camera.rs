//! The camera-driver process: publishes frames from the configured source on the frame
//! service until the source ends or SIGTERM/SIGINT, then prints its counters.
//!
//!   vservo-camera --config config/camera.toml

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_camera_driver::{DriverConfig, run};
use vservo_messages::Shutdown;
use vservo_runtime::shell::{error_chain, exit_report, init_logging, namespace_override};

#[derive(Parser)]
#[command(
    version,
    about = "Publish camera frames over iceoryx2 (vservo camera driver)"
)]
struct Args {
    /// The configuration file (see docs/camera.md).
    #[arg(long, default_value = "config/camera.toml")]
    config: PathBuf,
    /// Overrides the file's `service.namespace` (tests run instances side by side).
    #[arg(long)]
    namespace: Option<String>,
}

/// Loads the configuration (with the namespace override), then runs until SIGTERM/SIGINT.
fn start(args: &Args) -> Result<impl std::fmt::Display, String> {
    let mut config = DriverConfig::load(&args.config).map_err(|error| error_chain(&error))?;
    if let Some(namespace) = &args.namespace {
        config.namespace = namespace_override(namespace)?;
    }
    // Before anything else, so a signal during start-up is a clean shutdown too.
    let shutdown = Shutdown::install().map_err(|error| error_chain(&error))?;
    run(&config, &shutdown).map_err(|error| error_chain(&error))
}

fn main() -> ExitCode {
    init_logging();
    exit_report("vservo-camera", start(&Args::parse()))
}
