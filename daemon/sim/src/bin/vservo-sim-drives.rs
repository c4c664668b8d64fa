//! The simulated amplifiers of a cell's joint interface on a CAN bus — a SocketCAN interface
//! (vcan0) or the shared-memory user-space bus (`user:<name>`) — one CiA 402 slave per joint,
//! so that the master (`vservo-joints`) and the drives run as separate processes. Each joint
//! powers on at the middle of its position limits. Runs until SIGTERM/SIGINT, then prints
//! each drive's final position in rad.
//!
//!   vservo-sim-drives --cell config/cells/crs-a465.toml --interface vcan0
//!   vservo-sim-drives --cell config/cells/crs-a255.toml --interface user:cell

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use clap::Parser;
use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::iterator::Signals;
use vservo_can::open_transport;
use vservo_config::Cell;
use vservo_joints::clock::MonotonicClock;
use vservo_math::robot::JointLag;
use vservo_sim::amplifier::cell::SimulatedJoints;

#[derive(Parser)]
#[command(version, about = "Simulated CiA 402 amplifiers on a CAN interface")]
struct Args {
    /// The cell description whose drives to simulate (docs/configuration.md).
    #[arg(long, default_value = "config/cells/crs-a465.toml")]
    cell: PathBuf,
    /// SocketCAN interface (`vcan0`) or user-space bus (`user:<name>`), instead of the
    /// cell's.
    #[arg(long)]
    interface: Option<String>,
    /// Time constant of each drive's first-order servo lag (s).
    #[arg(long, default_value_t = 0.02)]
    time_constant_s: f64,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("vservo-sim-drives: {error}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<(), String> {
    // Before the drives power on, so a signal at any time ends them cleanly.
    let mut signals = Signals::new([SIGTERM, SIGINT]).map_err(|error| error.to_string())?;
    let cell = Cell::load(&args.cell, &[]).map_err(|error| error.to_string())?;
    let interface = args.interface.clone().unwrap_or(cell.interface);
    let config = cell.joints;
    let servo = JointLag::new(args.time_constant_s)
        .map_err(|error| format!("--time-constant-s: {error}"))?;
    let initial: Vec<f64> = config
        .joints
        .iter()
        .map(|joint| 0.5 * (joint.lower + joint.upper))
        .collect();
    let drives = SimulatedJoints::spawn(&config, &initial, servo, Arc::new(MonotonicClock), || {
        open_transport(&interface)
    })
    .map_err(|error| format!("CAN interface {interface:?}: {error}"))?;
    println!(
        "vservo-sim-drives: {} drives on {}",
        drives.amplifiers.len(),
        interface
    );
    signals.forever().next();
    let mut failures = Vec::new();
    for (joint, amplifier) in config.joints.iter().zip(drives.amplifiers) {
        let status = amplifier.status();
        println!(
            "vservo-sim-drives: {} at {:.6} rad, {:?}, master lost: {}",
            joint.name,
            joint.to_rad(status.actual),
            status.state,
            status.master_lost
        );
        if let Err(error) = amplifier.shut_down() {
            failures.push(format!("{}: {error}", joint.name));
        }
    }
    if failures.is_empty() {
        Ok(())
    } else {
        Err(failures.join("; "))
    }
}
