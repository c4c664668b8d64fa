//! `vservo`: the operator-facing entry point: `vservo sim` (one-process simulation),
//! `vservo up` (start and supervise the processes of a cell, daemon/launcher) and
//! `vservo demo` (the simulated cell through the chapter's sequence, measured).

mod demo;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use vservo_launcher::{LaunchError, LauncherConfig, Plan, StopFlag, UpOptions, start};
use vservo_math::servo::LawKind;
use vservo_sim::output::write_outputs;
use vservo_sim::runner::{Summary, run};
use vservo_sim::scenario::Scenario;

#[derive(Parser)]
#[command(
    name = "vservo",
    version,
    about = "Real-time visual servoing: simulator and daemon control"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario through the whole loop in one process and write summary, trace and plots.
    Sim {
        /// Scenario file (TOML), e.g. config/scenarios/seed-general.toml.
        #[arg(long)]
        scenario: PathBuf,
        /// Law to run (overrides the scenario's `law`).
        #[arg(long, value_parser = parse_law)]
        law: Option<LawKind>,
        /// Output folder (default: out/<scenario name>-<law>).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Start the processes listed in vservo.toml in order, supervise them until SIGTERM or
    /// Ctrl-C, then stop them in reverse order (see docs/running.md).
    Up {
        /// The launcher configuration.
        #[arg(long, default_value = "config/vservo.toml")]
        config: PathBuf,
        /// Also start the simulated cell (the `sim_only` processes) and use `sim_config` files.
        #[arg(long)]
        sim: bool,
        /// iceoryx2 namespace for every process (overrides the file's `namespace`).
        #[arg(long)]
        namespace: Option<String>,
    },
    /// Bring up the simulated cell and run the chapter's sequence (general motion and the
    /// retreat case under PBVS, IBVS and HVS, a moving target), measured on ground truth;
    /// prints a summary table and writes summary.json, CSVs and plots (docs/running.md).
    Demo {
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
    },
}

fn parse_law(s: &str) -> Result<LawKind, String> {
    s.parse()
        .map_err(|e: vservo_math::servo::UnknownLaw| format!("`{s}`: {e}"))
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Demo {
            config,
            out,
            quick,
            namespace,
            no_build,
        } => {
            if std::env::var_os("RUST_LOG").is_none() {
                // SAFETY: no other thread runs yet. Warnings only, from the demo and from
                // the processes it starts (they inherit it), so the progress lines stay
                // readable; RUST_LOG=info shows everything.
                unsafe { std::env::set_var("RUST_LOG", "warn") };
            }
            vservo_runtime::shell::init_logging();
            let options = demo::DemoOptions {
                config,
                out,
                quick,
                namespace,
                build: !no_build,
            };
            match demo::run(&options) {
                Ok(outcome) if outcome.failed.is_empty() => ExitCode::SUCCESS,
                Ok(outcome) => {
                    eprintln!(
                        "vservo demo: did not converge: {}",
                        outcome.failed.join(", ")
                    );
                    ExitCode::FAILURE
                }
                Err(demo::DemoError::Interrupted) => {
                    eprintln!("vservo demo: interrupted; the stack was stopped");
                    ExitCode::from(130)
                }
                Err(e) => {
                    eprintln!("vservo demo: {}", vservo_runtime::shell::error_chain(&e));
                    ExitCode::FAILURE
                }
            }
        }
        Command::Sim { scenario, law, out } => match sim(&scenario, law, out) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("vservo sim: {e}");
                ExitCode::FAILURE
            }
        },
        Command::Up {
            config,
            sim,
            namespace,
        } => {
            vservo_runtime::shell::init_logging();
            match up(
                &config,
                UpOptions {
                    sim,
                    namespace,
                    bin_dir: None,
                },
            ) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("vservo up: {}", vservo_runtime::shell::error_chain(&e));
                    ExitCode::FAILURE
                }
            }
        }
    }
}

/// Runs the stack until SIGTERM/SIGINT (exit 0) or until it fails (the error names the
/// process). A signal during start-up is a clean stop too.
fn up(config: &std::path::Path, options: UpOptions) -> Result<(), LaunchError> {
    // First, so that a signal at any later point stops whatever was started.
    let stop = StopFlag::on_signals()?;
    let config = LauncherConfig::load(config)?;
    let plan = Plan::new(&config, &options)?;
    let report = match start(plan, stop) {
        Ok(stack) => stack.wait()?,
        Err(LaunchError::StopRequested) => {
            tracing::info!("stopped during start-up");
            return Ok(());
        }
        Err(error) => return Err(error),
    };
    for child in &report.stopped {
        tracing::info!(
            process = %child.name,
            how = ?child.how,
            status = child.status.as_deref().unwrap_or("-"),
            restarts = child.restarts,
            "stopped"
        );
    }
    Ok(())
}

fn sim(
    path: &std::path::Path,
    law: Option<LawKind>,
    out: Option<PathBuf>,
) -> Result<(), vservo_sim::SimError> {
    let scenario = Scenario::load(path)?;
    let law = law.unwrap_or(scenario.file.law);
    let out = out.unwrap_or_else(|| {
        PathBuf::from("out").join(format!("{}-{}", scenario.file.name, law.name()))
    });
    let result = run(&scenario, law)?;
    let files = write_outputs(&out, &scenario, &result)?;
    print_summary(&scenario.file.name, &result.summary);
    println!("wrote {} files to {}", files.len(), out.display());
    Ok(())
}

fn print_summary(name: &str, s: &Summary) {
    let settle = s
        .settle_time_s
        .map_or("never".to_owned(), |t| format!("{t:.2} s"));
    println!("scenario {name}  law {}  robot {}", s.law, s.robot);
    println!("  converged            {}", s.converged);
    println!("  settle time          {settle}");
    println!("  final pixel RMS      {:.3} px", s.final_pixel_rms);
    println!(
        "  final translation    {:.4} cm",
        s.final_translation_error_cm
    );
    println!(
        "  final rotation       {:.5} rad",
        s.final_rotation_error_rad
    );
    println!("  max retreat          {:.3} cm", s.max_retreat_cm);
    println!("  min visible features {}", s.min_visible_features);
    println!(
        "  steps                {} ({:.1} µs estimator + law each)",
        s.steps, s.mean_step_us
    );
}
