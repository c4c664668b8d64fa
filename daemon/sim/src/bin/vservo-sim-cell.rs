//! The simulated cell process: the arm's simulated CiA 402 amplifiers on a CAN interface
//! (driven by `vservo-joints` like a real cell) and the ground truth (`sim/truth`) for the
//! `sim` camera source, until SIGTERM/SIGINT (then exit 0). See docs/sim-cell.md.
//!
//!   vservo-sim-cell --config config/sim-cell.toml [--namespace NS] [--cell FILE] [--set KEY=VALUE]...

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_messages::Shutdown;
use vservo_runtime::shell::{
    ConfigOptions, error_chain, exit_report, init_logging, namespace_override,
};
use vservo_sim::cell::{CellConfig, run};

#[derive(Parser)]
#[command(
    version,
    about = "Simulated cell: CiA 402 amplifiers on a CAN bus and the ground truth of the scene"
)]
struct Args {
    /// The process configuration (see docs/sim-cell.md).
    #[arg(long, default_value = "config/sim-cell.toml")]
    config: PathBuf,
    /// iceoryx2 service namespace (overrides `service.namespace`).
    #[arg(long)]
    namespace: Option<String>,
    #[command(flatten)]
    options: ConfigOptions,
}

/// Loads the configuration (with the overrides), then runs until SIGTERM/SIGINT.
fn start(args: Args) -> Result<impl std::fmt::Display, String> {
    // Before anything else, so a signal during start-up is a clean shutdown too.
    let shutdown = Shutdown::install().map_err(|error| error_chain(&error))?;
    let mut config = CellConfig::load(&args.config, &args.options.overrides())
        .map_err(|error| error_chain(&error))?;
    if let Some(namespace) = &args.namespace {
        config.namespace = namespace_override(namespace)?;
    }
    run(&config, &shutdown).map_err(|error| error_chain(&error))
}

fn main() -> ExitCode {
    init_logging();
    exit_report("vservo-sim-cell", start(Args::parse()))
}
