//! The demo's results: the summary table, summary.json, one ground-truth CSV per move and
//! the plots (daemon/sim/src/plots.rs: errors per phase, one line per law; camera paths).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;
use vservo_ctl::StatusReport;
use vservo_ctl::status::StageLatency;
use vservo_messages::LawCode;
use vservo_sim::plots::{Panel, Series, write_paths, write_time_series};

use super::measure::{
    POSITION_TOLERANCE_CM, ROTATION_TOLERANCE_RAD, SteadyError, largest_retreat, settle_time,
    steady_error, time_settled,
};
use super::{DemoError, HOLD_S, MOVING_STEADY_FROM_S, MOVING_TOLERANCE_CM, MoveRun, Phase};

pub fn law_label(law: LawCode) -> &'static str {
    match law {
        LawCode::Pbvs => "PBVS",
        LawCode::Ibvs => "IBVS",
        LawCode::Hvs => "HVS",
    }
}

/// A move to a fixed goal converged when it held the tolerance for the hold time; the
/// moving target when its steady mean error is within [`MOVING_TOLERANCE_CM`] and the
/// rotation tolerance.
pub fn converged(run: &MoveRun) -> bool {
    match run.phase {
        Phase::General | Phase::Retreat => time_settled(&run.samples) >= HOLD_S,
        Phase::Moving => steady(run).is_some_and(|s| {
            s.mean_position_cm <= MOVING_TOLERANCE_CM
                && s.mean_rotation_rad <= ROTATION_TOLERANCE_RAD
        }),
    }
}

fn steady(run: &MoveRun) -> Option<SteadyError> {
    (run.phase == Phase::Moving)
        .then(|| steady_error(&run.samples, MOVING_STEADY_FROM_S))
        .flatten()
}

/// One row of summary.json.
#[derive(Debug, Clone, Serialize)]
pub struct MoveSummary {
    pub phase: &'static str,
    pub law: &'static str,
    /// W* (cm, rad).
    pub goal: [f64; 6],
    pub converged: bool,
    /// To within the tolerance, on ground truth (null: never settled).
    pub settle_time_s: Option<f64>,
    pub final_position_error_cm: f64,
    pub final_rotation_error_rad: f64,
    /// Depth beyond the start and goal depths (cm).
    pub largest_retreat_cm: f64,
    /// The moving target's error from `from_s` on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub steady_tracking_error: Option<SteadyError>,
    /// Bus cycles the joint driver missed during the move.
    pub missed_cycles: u64,
    /// Deadlines the simulated cell skipped during the move.
    pub cell_skipped_cycles: u64,
    /// Capture → CAN write, as `status` reports it at the end of the move (µs).
    pub end_to_end_us: StageLatency,
    /// Capture → end of each stage, as `status` reports it (µs).
    pub stage_latency_us: std::collections::BTreeMap<&'static str, StageLatency>,
    pub duration_s: f64,
    pub samples: usize,
    /// The ground-truth trajectory, relative to the output folder.
    pub trajectory_csv: String,
}

fn csv_name(run: &MoveRun) -> String {
    format!(
        "{}-{}.csv",
        run.phase.name(),
        law_label(run.law).to_lowercase()
    )
}

pub fn summarise(run: &MoveRun) -> MoveSummary {
    let after = StatusReport::new(&run.status_after);
    let last = run.samples.last();
    MoveSummary {
        phase: run.phase.name(),
        law: law_label(run.law),
        goal: run.goal,
        converged: converged(run),
        settle_time_s: settle_time(&run.samples),
        final_position_error_cm: last.map_or(f64::NAN, |s| s.position_error_cm),
        final_rotation_error_rad: last.map_or(f64::NAN, |s| s.rotation_error_rad),
        largest_retreat_cm: largest_retreat(&run.samples, run.goal[2]),
        steady_tracking_error: steady(run),
        missed_cycles: run
            .status_after
            .joints
            .bus
            .missed_cycles
            .saturating_sub(run.status_before.joints.bus.missed_cycles),
        cell_skipped_cycles: run.cell_skipped_cycles,
        end_to_end_us: after.drives.end_to_end_us,
        stage_latency_us: after.latency_us,
        duration_s: run.duration_s,
        samples: run.samples.len(),
        trajectory_csv: csv_name(run),
    }
}

/// The summary table printed at the end.
pub fn table(runs: &[MoveRun]) -> String {
    let mut text = String::new();
    let _ = writeln!(
        text,
        "{:<8} {:<5} {:>10} {:>10} {:>10} {:>12} {:>7} {:>17}  result",
        "phase",
        "law",
        "settle s",
        "final cm",
        "final rad",
        "retreat cm",
        "missed",
        "e2e p50/p99 µs"
    );
    for run in runs {
        let s = summarise(run);
        let settle = match (run.phase, s.settle_time_s) {
            (_, Some(t)) => format!("{t:.2}"),
            (_, None) => "never".to_owned(),
        };
        let (position, rotation) = match &s.steady_tracking_error {
            // The moving target: its steady mean error.
            Some(steady) => (steady.mean_position_cm, steady.mean_rotation_rad),
            None => (s.final_position_error_cm, s.final_rotation_error_rad),
        };
        let _ = writeln!(
            text,
            "{:<8} {:<5} {:>10} {:>10.4} {:>10.5} {:>12.3} {:>7} {:>17}  {}",
            s.phase,
            s.law,
            settle,
            position,
            rotation,
            s.largest_retreat_cm,
            s.missed_cycles,
            format!("{:.0}/{:.0}", s.end_to_end_us.p50, s.end_to_end_us.p99),
            if s.converged { "ok" } else { "FAILED" }
        );
    }
    if runs.iter().any(|r| r.phase == Phase::Moving) {
        let _ = writeln!(
            text,
            "(moving: final errors are the steady mean from t = {MOVING_STEADY_FROM_S} s; \
             it passes below {MOVING_TOLERANCE_CM} cm)"
        );
    }
    let _ = writeln!(
        text,
        "tolerance {POSITION_TOLERANCE_CM} cm / {ROTATION_TOLERANCE_RAD} rad on ground truth, held {HOLD_S} s"
    );
    text
}

fn write_text(path: &Path, text: &str) -> Result<PathBuf, DemoError> {
    std::fs::write(path, text).map_err(|source| DemoError::Io {
        path: path.to_owned(),
        source,
    })?;
    Ok(path.to_owned())
}

fn trajectory_csv(run: &MoveRun) -> String {
    let mut text = String::from(
        "t_s,x_cm,y_cm,z_cm,phi_rad,alpha_rad,psi_rad,position_error_cm,rotation_error_rad,\
         camera_x_cm,camera_y_cm,camera_z_cm,q1_rad,q2_rad,q3_rad,q4_rad,q5_rad,q6_rad\n",
    );
    for s in &run.samples {
        let _ = write!(text, "{:.4}", s.t);
        for v in s.object_in_camera {
            let _ = write!(text, ",{v:.6}");
        }
        let _ = write!(
            text,
            ",{:.6},{:.7}",
            s.position_error_cm, s.rotation_error_rad
        );
        for v in s.camera_in_object.iter().chain(&s.joints) {
            let _ = write!(text, ",{v:.6}");
        }
        text.push('\n');
    }
    text
}

/// summary.json, the CSVs and the plots into `out`; returns the files written.
pub fn write_outputs(out: &Path, runs: &[MoveRun]) -> Result<Vec<PathBuf>, DemoError> {
    std::fs::create_dir_all(out).map_err(|source| DemoError::Io {
        path: out.to_owned(),
        source,
    })?;
    let mut files = Vec::new();
    let summaries: Vec<MoveSummary> = runs.iter().map(summarise).collect();
    let summary_path = out.join("summary.json");
    let json = serde_json::json!({
        "tolerance": {
            "position_cm": POSITION_TOLERANCE_CM,
            "rotation_rad": ROTATION_TOLERANCE_RAD,
            "hold_s": HOLD_S,
            "moving_steady_position_cm": MOVING_TOLERANCE_CM,
        },
        "converged": summaries.iter().all(|s| s.converged),
        "moves": summaries,
    });
    let text = serde_json::to_string_pretty(&json).map_err(|source| DemoError::Json {
        path: summary_path.clone(),
        source,
    })?;
    files.push(write_text(&summary_path, &text)?);
    for run in runs {
        files.push(write_text(&out.join(csv_name(run)), &trajectory_csv(run))?);
    }
    for phase in [Phase::General, Phase::Retreat, Phase::Moving] {
        let of_phase: Vec<&MoveRun> = runs.iter().filter(|r| r.phase == phase).collect();
        if of_phase.iter().all(|r| r.samples.is_empty()) {
            continue;
        }
        let series = |value: fn(&super::measure::Sample) -> f64| -> Vec<Series> {
            of_phase
                .iter()
                .map(|r| Series {
                    label: law_label(r.law).to_owned(),
                    points: r.samples.iter().map(|s| (s.t, value(s))).collect(),
                })
                .collect()
        };
        let title = format!("vservo demo — {}", phase.name());
        files.push(write_time_series(
            &out.join(format!("{}-errors.png", phase.name())),
            &format!("{title}: error to the goal (ground truth)"),
            &[
                Panel {
                    caption: "position error |t − t*|".into(),
                    y_desc: "error (cm)".into(),
                    series: series(|s| s.position_error_cm),
                },
                Panel {
                    caption: "rotation error (angle of R*ᵀR)".into(),
                    y_desc: "error (rad)".into(),
                    series: series(|s| s.rotation_error_rad),
                },
            ],
        )?);
        let paths: Vec<(String, Vec<[f64; 3]>)> = of_phase
            .iter()
            .map(|r| {
                (
                    law_label(r.law).to_owned(),
                    r.samples.iter().map(|s| s.camera_in_object).collect(),
                )
            })
            .collect();
        files.push(write_paths(
            &out.join(format!("{}-camera-path.png", phase.name())),
            &format!("{title}: camera origin in the object frame"),
            &paths,
        )?);
    }
    Ok(files)
}
