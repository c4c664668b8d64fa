//! `vservo-sim` (also run as `vservo sim`): one scenario through the whole loop in one
//! process — plant, image formation, estimator, law — then the summary on stdout and
//! summary.json, trace.csv and the figures in the output folder (README, docs/reproduction.md).
//!
//!   vservo-sim --scenario config/scenarios/seed-general.toml [--law hvs] [--out DIR]

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Parser;
use vservo_math::servo::LawKind;
use vservo_sim::output::write_outputs;
use vservo_sim::runner::{Summary, run};
use vservo_sim::scenario::Scenario;

/// Run a scenario through the whole loop in one process and write summary, trace and plots.
#[derive(Parser)]
#[command(name = "vservo sim", version)]
struct Args {
    /// Scenario file (TOML), e.g. config/scenarios/seed-general.toml.
    #[arg(long)]
    scenario: PathBuf,
    /// Law to run (overrides the scenario's `law`).
    #[arg(long, value_parser = parse_law)]
    law: Option<LawKind>,
    /// Output folder (default: out/<scenario name>-<law>).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn parse_law(s: &str) -> Result<LawKind, String> {
    s.parse()
        .map_err(|e: vservo_math::servo::UnknownLaw| format!("`{s}`: {e}"))
}

fn main() -> ExitCode {
    let args = Args::parse();
    match sim(&args.scenario, args.law, args.out) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("vservo sim: {e}");
            ExitCode::FAILURE
        }
    }
}

fn sim(
    path: &Path,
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
