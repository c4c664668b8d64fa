//! Renders a sequence of the rendered camera into the camera's `file` format (PGM frames +
//! index.csv) with the ground truth in truth.csv, for the `file` source to replay:
//!
//!   vservo-render --cell config/cells/sim-a465.toml --out recordings/drift \
//!       --from 0,0,30,0,0,0 --to 2,-1,28,0.1,0.1,0 --frames 200
//!   vservo-render --cell config/cells/sim-a465.toml --out recordings/path --poses poses.csv
//!   vservo-render --out recordings/seed --scenario config/scenarios/seed-general.toml

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;
use vservo_runtime::shell::error_chain;
use vservo_sim::recording::{
    RecordError, RecordSettings, read_trajectory, record_sequence, scenario_trajectory,
    straight_trajectory,
};
use vservo_sim::scenario::Scenario;
use vservo_sim::scene::Scene;

#[derive(Parser)]
#[command(
    version,
    about = "Render a frame sequence with ground truth in the camera's file format"
)]
struct Args {
    /// The cell description whose scene to render (its camera, the object's holes,
    /// `[sim.render]`; docs/camera.md).
    #[arg(long, default_value = "config/cells/sim-a465.toml")]
    cell: PathBuf,
    /// The sequence directory to write (created; an existing index is replaced).
    #[arg(long)]
    out: PathBuf,
    /// A trajectory CSV: x_cm,y_cm,z_cm,phi_rad,alpha_rad,psi_rad per line (object in camera).
    #[arg(long, conflicts_with_all = ["from", "to", "scenario"])]
    poses: Option<PathBuf>,
    /// A scenario file: its start → goal poses, one frame per step, at its rate (its camera is
    /// not used: the scene gives the camera).
    #[arg(long, conflicts_with_all = ["from", "to"])]
    scenario: Option<PathBuf>,
    /// First pose of a straight trajectory, X,Y,Z,φ,α,ψ (cm, rad).
    #[arg(long, value_parser = parse_pose, allow_hyphen_values = true, requires = "to")]
    from: Option<[f64; 6]>,
    /// Last pose of a straight trajectory.
    #[arg(long, value_parser = parse_pose, allow_hyphen_values = true, requires = "from")]
    to: Option<[f64; 6]>,
    /// Frames of a straight trajectory.
    #[arg(long, default_value_t = 100)]
    frames: usize,
    /// Recorded frame rate (capture times are k / fps after the start); default: the
    /// scenario's rate, else 100.
    #[arg(long)]
    fps: Option<u32>,
    #[arg(long, default_value_t = 0)]
    first_sequence: u64,
    /// Capture time of the first frame, ms.
    #[arg(long, default_value_t = 0)]
    start_ms: u64,
}

#[derive(Debug, thiserror::Error)]
enum RenderToolError {
    #[error(transparent)]
    Scene(#[from] vservo_config::ConfigFileError),
    #[error(transparent)]
    Scenario(#[from] vservo_sim::ScenarioError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error("give a trajectory: --poses FILE, --scenario FILE, or --from and --to")]
    NoTrajectory,
}

/// `X,Y,Z,φ,α,ψ` as six numbers.
fn parse_pose(text: &str) -> Result<[f64; 6], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|field| field.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|error| format!("{text:?}: {error}"))?;
    <[f64; 6]>::try_from(values.as_slice())
        .map_err(|_| format!("{text:?}: needs 6 comma-separated numbers X,Y,Z,phi,alpha,psi"))
}

fn run(args: &Args) -> Result<usize, RenderToolError> {
    let scene = Scene::load(&args.cell)?;
    let mut rate = 100;
    let trajectory = match (&args.poses, &args.scenario, &args.from, &args.to) {
        (Some(path), _, _, _) => read_trajectory(path)?,
        (None, Some(path), _, _) => {
            let scenario = Scenario::load(path)?;
            rate = scenario.file.rate_hz.round().max(1.0) as u32;
            scenario_trajectory(&scenario)
        }
        (None, None, Some(from), Some(to)) => straight_trajectory(*from, *to, args.frames),
        _ => return Err(RenderToolError::NoTrajectory),
    };
    let settings = RecordSettings {
        frames_per_second: args.fps.unwrap_or(rate),
        first_sequence: args.first_sequence,
        start_time: Duration::from_millis(args.start_ms),
    };
    Ok(record_sequence(&scene, &trajectory, &args.out, &settings)?)
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(frames) => {
            println!(
                "vservo-render: wrote {frames} frames and truth.csv to {}",
                args.out.display()
            );
            ExitCode::SUCCESS
        }
        Err(error) => {
            eprintln!("vservo-render: {}", error_chain(&error));
            ExitCode::FAILURE
        }
    }
}
