//! The servo-controller process: one law step per frame, joint set points and the commanded
//! camera screw out, operator commands served, until SIGTERM/SIGINT.
//!
//!   vservo-controller --config config/controller.toml [--namespace NS]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_controller::ControllerConfig;
use vservo_controller::process::run;
use vservo_messages::Shutdown;
use vservo_runtime::shell::{error_chain, init_logging};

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
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    let result = ControllerConfig::load(&args.config)
        .map_err(|error| error_chain(&error))
        .and_then(|mut config| {
            if let Some(namespace) = args.namespace {
                if namespace.is_empty() || namespace.contains(char::is_whitespace) {
                    return Err(format!(
                        "--namespace {namespace:?}: must be non-empty without spaces"
                    ));
                }
                config.namespace = namespace;
            }
            // Before anything else, so a signal during start-up is a clean shutdown too.
            let shutdown = Shutdown::install().map_err(|error| error_chain(&error))?;
            run(&config, &shutdown).map_err(|error| error_chain(&error))
        });
    match result {
        Ok(stats) => {
            println!("vservo-controller: {stats}");
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("vservo-controller: {error}");
            ExitCode::FAILURE
        }
    }
}
