//! The camera-driver process as a library: configuration, real-time options and the
//! capture-and-publish loop, so that the thin binaries, the launcher and tests share one
//! implementation. Kept apart from `vservo-camera` (the frame sources, drivers/camera) so
//! that the sources stay free of iceoryx2 and signal handling: the simulator and the tracker
//! use them directly.
//!
//! Two binaries run this process. `vservo-camera` (here, the production camera) has the
//! hardware sources: `v4l2` and `file`. The rendered `sim` source belongs to the simulator
//! (it renders the simulated cell's truth with `vservo_sim::render`), so it is plugged in as
//! a [`RenderedSource`] by the simulated cell's camera binary, `vservo-sim-camera`
//! (daemon/sim) — the production binary links nothing of the simulator and refuses a
//! `kind = "sim"` configuration with one line naming the binary that has it.

pub mod config;
pub mod driver;

pub use config::{ConfigError, DriverConfig, SourceConfig};
pub use driver::{
    DriverError, DriverStats, PublishSettings, Shown, open_source, publish_frames, run,
};

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use vservo_camera::FrameSource;
use vservo_messages::{Services, Shutdown};
use vservo_runtime::shell::{
    ConfigOptions, error_chain, exit_report, init_logging, namespace_override,
};

/// Why a plugged-in source could not start (its own error, with its causes).
pub type SourceError = Box<dyn std::error::Error + Send + Sync>;

/// The `sim` frame source (`[source] kind = "sim"`, the `[sim]` table: docs/camera.md),
/// supplied by the binary that has one (`vservo-sim-camera`).
pub trait RenderedSource {
    /// Checks the cell's scene (camera, holes, `[sim.render]`) when the configuration is
    /// loaded (the problem is reported against the cell's `sim`).
    fn check_scene(&self, cell: &vservo_config::Cell) -> Result<(), ConfigError>;

    /// Opens the source on `services`' namespace: `frames_per_second` on its own timer, a
    /// truth older than `stall_timeout` not rendered.
    fn open(
        &self,
        cell: &vservo_config::Cell,
        frames_per_second: u32,
        services: &Services<'_>,
        stall_timeout: Duration,
    ) -> Result<Box<dyn FrameSource>, SourceError>;
}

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
    #[command(flatten)]
    options: ConfigOptions,
}

/// Loads the configuration (with the namespace override), then runs until SIGTERM/SIGINT.
fn start(
    args: &Args,
    rendered: Option<&dyn RenderedSource>,
) -> Result<impl std::fmt::Display, String> {
    let mut config = DriverConfig::load(&args.config, &args.options.overrides(), rendered)
        .map_err(|error| error_chain(&error))?;
    if let Some(namespace) = &args.namespace {
        config.namespace = namespace_override(namespace)?;
    }
    // Before anything else, so a signal during start-up is a clean shutdown too.
    let shutdown = Shutdown::install().map_err(|error| error_chain(&error))?;
    run(&config, &shutdown, rendered).map_err(|error| error_chain(&error))
}

/// The whole binary: `NAME --config FILE [--namespace NS] [--cell FILE] [--set KEY=VALUE]...`, publishing frames until the
/// source ends or SIGTERM/SIGINT, then its counters on stdout (or one line on stderr and a
/// non-zero exit). `name` prefixes that line; `rendered` is the `sim` source, if the binary
/// has one.
pub fn main(name: &str, rendered: Option<&dyn RenderedSource>) -> ExitCode {
    init_logging();
    exit_report(name, start(&Args::parse(), rendered))
}
