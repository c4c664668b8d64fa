//! `vservo`: the operator-facing entry point: `vservo up` (start and supervise the processes
//! of a cell, daemon/launcher), and `vservo sim` (one-process simulation) and `vservo demo`
//! (the simulated cell through the chapter's sequence, measured), which are the simulator's
//! tools: `vservo` runs the executable `vservo-sim` or `vservo-demo` for them (next to it or
//! on PATH; under cargo, built first), so that this binary — installed on the cell PC —
//! links nothing of the simulator.

use clap::{Parser, Subcommand};
use std::ffi::OsString;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::ExitCode;
use vservo_launcher::sibling;
use vservo_launcher::{LaunchError, LauncherConfig, Plan, StopFlag, UpOptions, start};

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
    /// Run a scenario through the whole loop in one process and write summary, trace and
    /// plots (`vservo sim --help`: the options of `vservo-sim`, which runs it).
    #[command(disable_help_flag = true)]
    Sim {
        /// `--scenario FILE [--law pbvs|ibvs|hvs] [--out DIR]`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<OsString>,
    },
    /// Start the processes listed in vservo.toml in order, supervise them until SIGTERM or
    /// Ctrl-C, then stop them in reverse order (see docs/running.md).
    Up {
        /// The launcher configuration.
        #[arg(long, default_value = "config/vservo.toml")]
        config: PathBuf,
        /// Also start the simulated cell (the `sim_only` processes) and use `sim_binary`,
        /// `sim_config` and `sim_cell`.
        #[arg(long)]
        sim: bool,
        /// iceoryx2 namespace for every process (overrides the file's `namespace`).
        #[arg(long)]
        namespace: Option<String>,
        /// PROCESS.KEY=VALUE: a key of that process's configuration file; cell.KEY=VALUE: a
        /// key of the cell description, for every process. Repeatable.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<vservo_runtime::config_file::Override>,
        /// Every process at its `realtime_priority` of vservo.toml (SCHED_FIFO), as on the
        /// cell PC.
        #[arg(long)]
        realtime: bool,
    },
    /// Bring up the simulated cell and run the chapter's sequence (general motion and the
    /// retreat case under PBVS, IBVS and HVS, a moving target), measured on ground truth;
    /// prints a summary table and writes summary.json, CSVs and plots (docs/running.md;
    /// `vservo demo --help`: the options of `vservo-demo`, which runs it).
    #[command(disable_help_flag = true)]
    Demo {
        /// `[--config FILE] [--out DIR] [--quick] [--namespace NS] [--no-build]`.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<OsString>,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Sim { args } => tool("sim", "vservo-sim", &args),
        Command::Demo { args } => tool("demo", "vservo-demo", &args),
        Command::Up {
            config,
            sim,
            namespace,
            set,
            realtime,
        } => {
            vservo_runtime::shell::init_logging();
            match up(
                &config,
                UpOptions {
                    sim,
                    namespace,
                    bin_dir: None,
                    set,
                    realtime,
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

/// Runs `vservo <subcommand> args` as `binary args` in this process's place (exec: its exit
/// status, its signals): the executable next to `vservo`, else on PATH. Run by cargo from
/// this workspace's target folder, it is built first, through the same cargo and profile.
fn tool(subcommand: &str, binary: &str, args: &[OsString]) -> ExitCode {
    let dir = sibling::own_dir();
    let name = [binary.to_owned()];
    if dir.as_deref().and_then(sibling::profile_of).is_some()
        && let Err(error) = sibling::cargo_build(&name, dir.as_deref(), |command| {
            eprintln!("vservo {subcommand}: building {binary}: {command}");
        })
    {
        eprintln!(
            "vservo {subcommand}: {}",
            vservo_runtime::shell::error_chain(&error)
        );
        return ExitCode::FAILURE;
    }
    let Some(executable) = sibling::find(binary, dir.as_deref()) else {
        let searched = dir.map_or_else(
            || "PATH".to_owned(),
            |dir| format!("{} and on PATH", dir.display()),
        );
        eprintln!(
            "vservo {subcommand}: `{binary}` (the simulator's tool that runs it) not found in {searched}; build it with `{}`",
            sibling::build_command(&name, None).join(" ")
        );
        return ExitCode::FAILURE;
    };
    let error = std::process::Command::new(&executable)
        .arg0(format!("vservo {subcommand}"))
        .args(args)
        .exec();
    eprintln!(
        "vservo {subcommand}: cannot run {}: {error}",
        executable.display()
    );
    ExitCode::FAILURE
}

/// Runs the stack until SIGTERM/SIGINT (exit 0) or until it fails (the error names the
/// process). A signal during start-up is a clean stop too.
fn up(config: &std::path::Path, options: UpOptions) -> Result<(), LaunchError> {
    // First, so that a signal at any later point stops whatever was started.
    let stop = StopFlag::on_signals()?;
    let config = LauncherConfig::load(config)?;
    let plan = Plan::new(&config, &options)?;
    let report = match start(plan, stop) {
        Ok(stack) => {
            // Nothing powers the drives but the operator.
            tracing::info!(
                namespace = stack.namespace(),
                "drives switched on, not enabled: `vservoctl enable`, then `vservoctl start`"
            );
            stack.wait()?
        }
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
