//! `vservo-demo` (also run as `vservo demo`): brings up the simulated cell and runs the
//! chapter's sequence, measured on ground truth (docs/running.md, "Demo").

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use vservo_demo::{DemoError, DemoOptions, run};

/// Bring up the simulated cell and run the chapter's sequence (general motion and the
/// retreat case under PBVS, IBVS and HVS, a moving target), measured on ground truth;
/// prints a summary table and writes summary.json, CSVs and plots (docs/running.md).
#[derive(Parser)]
#[command(name = "vservo demo", version)]
struct Args {
    /// The launcher configuration.
    #[arg(long, default_value = "config/vservo.toml")]
    config: PathBuf,
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Only the general motion under PBVS (a smoke test).
    #[arg(long)]
    quick: bool,
    /// iceoryx2 namespace for every process (overrides the file's `namespace`); also
    /// names the simulated cell's user-space CAN bus.
    #[arg(long)]
    namespace: Option<String>,
    /// Do not build the stack's binaries through cargo, even when run by cargo.
    #[arg(long)]
    no_build: bool,
    /// Keep every process at normal scheduling, even where SCHED_FIFO is permitted (it is
    /// used there by default, as on the cell PC: `vservo up --realtime`).
    #[arg(long)]
    normal_scheduling: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if std::env::var_os("RUST_LOG").is_none() {
        // SAFETY: no other thread runs yet. Warnings only, from the demo and from the
        // processes it starts (they inherit it), so the progress lines stay readable;
        // RUST_LOG=info shows everything.
        unsafe { std::env::set_var("RUST_LOG", "warn") };
    }
    vservo_runtime::shell::init_logging();
    let options = DemoOptions {
        config: args.config,
        out: args.out,
        quick: args.quick,
        namespace: args.namespace,
        build: !args.no_build,
        realtime: !args.normal_scheduling,
    };
    match run(&options) {
        Ok(outcome) if outcome.failed.is_empty() => ExitCode::SUCCESS,
        Ok(outcome) => {
            eprintln!(
                "vservo demo: did not converge: {}",
                outcome.failed.join(", ")
            );
            ExitCode::FAILURE
        }
        Err(DemoError::Interrupted) => {
            eprintln!("vservo demo: interrupted; the stack was stopped");
            ExitCode::from(130)
        }
        Err(e) => {
            eprintln!("vservo demo: {}", vservo_runtime::shell::error_chain(&e));
            ExitCode::FAILURE
        }
    }
}
