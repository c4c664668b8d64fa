//! The camera-driver process: publishes frames from the configured source on the frame
//! service until the source ends or SIGTERM/SIGINT, then prints its counters.
//!
//!   vservo-camera --config config/camera.toml

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_camera_driver::{DriverConfig, run};
use vservo_messages::Shutdown;
use vservo_runtime::shell::{error_chain, init_logging};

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

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    let result = DriverConfig::load(&args.config)
        .map_err(|error| error_chain(&error))
        .and_then(|mut config| {
            if let Some(namespace) = &args.namespace {
                if namespace.is_empty() || namespace.contains(char::is_whitespace) {
                    return Err(format!(
                        "--namespace {namespace:?}: must be non-empty without spaces"
                    ));
                }
                config.namespace.clone_from(namespace);
            }
            // Before anything else, so a signal during start-up is a clean shutdown too.
            let shutdown = Shutdown::install().map_err(|error| error_chain(&error))?;
            run(&config, &shutdown).map_err(|error| error_chain(&error))
        });
    match result {
        Ok(stats) => {
            println!("vservo-camera: {stats}");
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("vservo-camera: {error}");
            ExitCode::FAILURE
        }
    }
}
