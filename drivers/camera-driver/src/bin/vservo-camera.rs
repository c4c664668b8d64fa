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
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    let result = DriverConfig::load(&args.config)
        .map_err(|error| error_chain(&error))
        .and_then(|config| {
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
