//! The joint-driver process: brings the drives of a joints configuration up on a SocketCAN
//! interface and runs the bus cycle, taking set points from and publishing joint states on
//! iceoryx2, until SIGTERM/SIGINT (then a controlled stop, exit 0).
//!
//!   vservo-joints --joints config/joints/crs-a465.toml --interface can0

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_joints::process::{ProcessSettings, run};
use vservo_messages::{DEFAULT_NAMESPACE, Shutdown};
use vservo_runtime::shell::{error_chain, init_logging};

#[derive(Parser)]
#[command(version, about = "Drive the joints over CANopen (vservo joint driver)")]
struct Args {
    /// The joints configuration (see docs/joints.md).
    #[arg(long, default_value = "config/joints/crs-a465.toml")]
    joints: PathBuf,
    /// SocketCAN interface of the drives.
    #[arg(long, default_value = "can0")]
    interface: String,
    /// iceoryx2 service namespace (see docs/messages.md).
    #[arg(long, default_value = DEFAULT_NAMESPACE)]
    namespace: String,
}

fn main() -> ExitCode {
    init_logging();
    let args = Args::parse();
    let settings = ProcessSettings {
        joints: args.joints,
        interface: args.interface,
        namespace: args.namespace,
    };
    // Before anything else, so a signal during bring-up is a clean shutdown too.
    let result = Shutdown::install()
        .map_err(|error| error_chain(&error))
        .and_then(|shutdown| run(&settings, &shutdown).map_err(|error| error_chain(&error)));
    match result {
        Ok(stats) => {
            println!("vservo-joints: {stats}");
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("vservo-joints: {error}");
            ExitCode::FAILURE
        }
    }
}
