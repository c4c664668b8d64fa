//! The simulated cell process: the arm's simulated CiA 402 amplifiers on a CAN interface
//! (driven by `vservo-joints` like a real cell) and the ground truth (`sim/truth`) for the
//! `sim` camera source, until SIGTERM/SIGINT (then exit 0). See docs/sim-cell.md.
//!
//!   vservo-sim-cell --config config/cell/sim-a465.toml

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_messages::Shutdown;
use vservo_runtime::shell::{error_chain, init_logging};
use vservo_sim::cell::{CellConfig, run};

#[derive(Parser)]
#[command(
    version,
    about = "Simulated cell: CiA 402 amplifiers on a CAN bus and the ground truth of the scene"
)]
struct Args {
    /// The cell configuration (see docs/sim-cell.md).
    #[arg(long, default_value = "config/cell/sim-a465.toml")]
    config: PathBuf,
    /// iceoryx2 service namespace (overrides `service.namespace`).
    #[arg(long)]
    namespace: Option<String>,
    /// CAN interface of the amplifiers (overrides `cell.interface`).
    #[arg(long)]
    interface: Option<String>,
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    // Before anything else, so a signal during start-up is a clean shutdown too.
    let result = Shutdown::install()
        .map_err(|error| error_chain(&error))
        .and_then(|shutdown| {
            let mut config = CellConfig::load(&args.config).map_err(|error| error_chain(&error))?;
            if let Some(namespace) = args.namespace {
                config.namespace = namespace;
            }
            if let Some(interface) = args.interface {
                config.interface = interface;
            }
            run(&config, &shutdown).map_err(|error| error_chain(&error))
        });
    match result {
        Ok(stats) => {
            println!("vservo-sim-cell: {stats}");
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("vservo-sim-cell: {error}");
            ExitCode::FAILURE
        }
    }
}
