//! Rendered sequences in the camera's `file` format (PGM frames + `index.csv`, written by
//! `vservo_camera::FileSequenceWriter`), with the ground truth alongside in `truth.csv`, so a
//! rendered run and a recorded one take the same path: the `file` source replays either.
//!
//! `truth.csv` has one row per frame: `sequence,capture_time_ns,x_cm,y_cm,z_cm,phi_rad,
//! alpha_rad,psi_rad` (the object in the camera, W = (X, Y, Z, φ, α, ψ), P_c = R·P_o + t), then
//! per hole j: `visible_j` (0/1: drawn whole inside the frame), `u_j,v_j` (where the hole's
//! centre projects, distorted pixels: the model point's image) and `centroid_u_j,centroid_v_j`
//! (the coverage-weighted centroid of the hole as drawn, noise-free).
//!
//! Trajectories: a CSV of pose vectors (`x_cm,y_cm,z_cm,phi_rad,alpha_rad,psi_rad` per line;
//! lines starting with `#` or a letter are skipped), a straight line between two poses, or a
//! scenario's start → goal line.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use nalgebra::Vector6;
use vservo_camera::{FileSequenceError, FileSequenceWriter};
use vservo_math::pose::isometry_from_pose_vector;

use crate::render::RenderError;
use crate::scenario::Scenario;
use crate::scene::Scene;

/// The ground-truth file of a rendered sequence.
pub const TRUTH_FILE: &str = "truth.csv";

/// Why a sequence could not be rendered or its truth read.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("rendering failed")]
    Render(#[from] RenderError),
    #[error(transparent)]
    Sequence(#[from] FileSequenceError),
    #[error("cannot read or write {path:?}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path:?} line {line}: {problem}")]
    BadLine {
        path: PathBuf,
        line: usize,
        problem: String,
    },
    #[error("the trajectory has no poses")]
    EmptyTrajectory,
    #[error("frames_per_second must be at least 1")]
    Rate,
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: path.to_owned(),
        source,
    }
}

/// How the frames are numbered and timed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecordSettings {
    pub frames_per_second: u32,
    pub first_sequence: u64,
    /// Capture time of the first frame (frame k: this + k periods).
    pub start_time: Duration,
}

impl Default for RecordSettings {
    fn default() -> Self {
        Self {
            frames_per_second: 100,
            first_sequence: 0,
            start_time: Duration::ZERO,
        }
    }
}

/// `frames` poses evenly spaced from `from` to `to` (both included), component by component.
pub fn straight_trajectory(from: [f64; 6], to: [f64; 6], frames: usize) -> Vec<Vector6<f64>> {
    let (a, b) = (Vector6::from(from), Vector6::from(to));
    (0..frames)
        .map(|k| {
            let s = if frames > 1 {
                k as f64 / (frames - 1) as f64
            } else {
                0.0
            };
            a + (b - a) * s
        })
        .collect()
}

/// The straight path of a scenario from its start pose to its goal pose, one pose per step of
/// its run (`duration_s · rate_hz + 1` poses): what an ideal servo would sweep. Only the poses
/// are taken; the scene file gives the camera and the object.
pub fn scenario_trajectory(scenario: &Scenario) -> Vec<Vector6<f64>> {
    let (start, goal) = (scenario.start_pose(), scenario.goal_pose());
    straight_trajectory(
        std::array::from_fn(|i| start[i]),
        std::array::from_fn(|i| goal[i]),
        scenario.steps() + 1,
    )
}

/// Reads a trajectory CSV (one pose vector per line).
pub fn read_trajectory(path: &Path) -> Result<Vec<Vector6<f64>>, RecordError> {
    let text = std::fs::read_to_string(path).map_err(io_error(path))?;
    let mut poses = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with(char::is_alphabetic) {
            continue;
        }
        let bad = |problem: String| RecordError::BadLine {
            path: path.to_owned(),
            line: index + 1,
            problem,
        };
        let values: Vec<f64> = line
            .split(',')
            .map(|field| field.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|error| bad(format!("not a number ({error})")))?;
        if values.len() != 6 || !values.iter().all(|v| v.is_finite()) {
            return Err(bad(format!(
                "needs 6 finite values (x_cm,y_cm,z_cm,phi_rad,alpha_rad,psi_rad), got {}",
                values.len()
            )));
        }
        if values[2] <= 0.0 {
            return Err(bad("Z must be in front of the camera (> 0)".into()));
        }
        poses.push(Vector6::from_row_slice(&values));
    }
    Ok(poses)
}

/// Renders `scene` at each pose of `trajectory` into `directory`: the frames and index the
/// `file` source replays, and [`TRUTH_FILE`]. Returns the number of frames written.
pub fn record_sequence(
    scene: &Scene,
    trajectory: &[Vector6<f64>],
    directory: &Path,
    settings: &RecordSettings,
) -> Result<usize, RecordError> {
    if trajectory.is_empty() {
        return Err(RecordError::EmptyTrajectory);
    }
    if settings.frames_per_second == 0 {
        return Err(RecordError::Rate);
    }
    let mut renderer = scene.renderer()?;
    let [width, height] = scene.resolution();
    let mut pixels = vec![0u8; width as usize * height as usize];
    let mut writer = FileSequenceWriter::create(directory)?;
    let truth_path = directory.join(TRUTH_FILE);
    let mut truth_file =
        std::io::BufWriter::new(std::fs::File::create(&truth_path).map_err(io_error(&truth_path))?);
    let mut line =
        String::from("sequence,capture_time_ns,x_cm,y_cm,z_cm,phi_rad,alpha_rad,psi_rad");
    for j in 0..scene.holes.len() {
        let _ = write!(
            line,
            ",visible_{j},u_{j},v_{j},centroid_u_{j},centroid_v_{j}"
        );
    }
    writeln!(truth_file, "{line}").map_err(io_error(&truth_path))?;
    let period_ns = 1_000_000_000 / u64::from(settings.frames_per_second);
    for (k, w) in trajectory.iter().enumerate() {
        let sequence = settings.first_sequence + k as u64;
        let capture_time = settings.start_time + Duration::from_nanos(period_ns * k as u64);
        let truth = renderer.render(
            &isometry_from_pose_vector(w),
            &[],
            &mut pixels,
            width as usize,
        )?;
        writer.write(sequence, capture_time, width, height, width, &pixels)?;
        line.clear();
        let _ = write!(line, "{sequence},{}", capture_time.as_nanos());
        for value in w.iter() {
            let _ = write!(line, ",{value}");
        }
        for hole in &truth.holes[..truth.len] {
            let _ = write!(
                line,
                ",{},{},{},{},{}",
                u8::from(hole.visible),
                hole.centre_px.x,
                hole.centre_px.y,
                hole.rendered_centroid_px.x,
                hole.rendered_centroid_px.y
            );
        }
        writeln!(truth_file, "{line}").map_err(io_error(&truth_path))?;
    }
    truth_file.flush().map_err(io_error(&truth_path))?;
    Ok(writer.finish()?)
}

/// One hole in one row of [`TRUTH_FILE`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoleTruthRow {
    pub visible: bool,
    pub centre_px: [f64; 2],
    pub centroid_px: [f64; 2],
}

/// One row of [`TRUTH_FILE`].
#[derive(Debug, Clone, PartialEq)]
pub struct TruthRow {
    pub sequence: u64,
    pub capture_time_ns: u64,
    pub pose: Vector6<f64>,
    pub holes: Vec<HoleTruthRow>,
}

/// Reads the [`TRUTH_FILE`] of a rendered sequence.
pub fn read_truth(directory: &Path) -> Result<Vec<TruthRow>, RecordError> {
    let path = directory.join(TRUTH_FILE);
    let text = std::fs::read_to_string(&path).map_err(io_error(&path))?;
    let mut rows = Vec::new();
    for (index, line) in text.lines().enumerate().skip(1) {
        let bad = |problem: String| RecordError::BadLine {
            path: path.clone(),
            line: index + 1,
            problem,
        };
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() < 8 || !(fields.len() - 8).is_multiple_of(5) {
            return Err(bad(format!(
                "{} fields: expected 8 + 5 per hole",
                fields.len()
            )));
        }
        let number = |i: usize| {
            fields[i]
                .parse::<f64>()
                .map_err(|error| bad(format!("field {}: {error}", i + 1)))
        };
        let integer = |i: usize| {
            fields[i]
                .parse::<u64>()
                .map_err(|error| bad(format!("field {}: {error}", i + 1)))
        };
        let mut pose = Vector6::zeros();
        for i in 0..6 {
            pose[i] = number(2 + i)?;
        }
        let mut holes = Vec::new();
        for j in 0..(fields.len() - 8) / 5 {
            let at = 8 + 5 * j;
            holes.push(HoleTruthRow {
                visible: integer(at)? == 1,
                centre_px: [number(at + 1)?, number(at + 2)?],
                centroid_px: [number(at + 3)?, number(at + 4)?],
            });
        }
        rows.push(TruthRow {
            sequence: integer(0)?,
            capture_time_ns: integer(1)?,
            pose,
            holes,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_test_support::ScratchDir;

    #[test]
    fn a_straight_trajectory_includes_both_ends() {
        let poses = straight_trajectory([0.0; 6], [1.0, 2.0, 30.0, 0.0, 0.1, 0.0], 3);
        assert_eq!(poses.len(), 3);
        assert_eq!(poses[0], Vector6::zeros());
        assert_eq!(poses[1], Vector6::new(0.5, 1.0, 15.0, 0.0, 0.05, 0.0));
        assert_eq!(poses[2], Vector6::new(1.0, 2.0, 30.0, 0.0, 0.1, 0.0));
        assert_eq!(
            straight_trajectory([1.0; 6], [2.0; 6], 1),
            vec![Vector6::repeat(1.0)]
        );
    }

    #[test]
    fn a_scenario_gives_its_start_to_goal_line() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/scenarios/seed-general.toml");
        let scenario = Scenario::load(&path).unwrap();
        let poses = scenario_trajectory(&scenario);
        assert_eq!(poses.len(), scenario.steps() + 1);
        assert_eq!(poses[0], scenario.start_pose());
        assert!((poses.last().unwrap() - scenario.goal_pose()).norm() < 1e-12);
    }

    #[test]
    fn trajectory_files_are_checked_line_by_line() {
        let directory = ScratchDir::new("sim-recording", "trajectory");
        let path = directory.join("poses.csv");
        std::fs::write(
            &path,
            "x_cm,y_cm,z_cm,phi,alpha,psi\n# still\n0,0,30,0,0,0\n1, 2, 31, 0.1, 0, 0\n",
        )
        .unwrap();
        let poses = read_trajectory(&path).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[1], Vector6::new(1.0, 2.0, 31.0, 0.1, 0.0, 0.0));
        std::fs::write(&path, "0,0,30,0,0\n").unwrap();
        let error = read_trajectory(&path).unwrap_err().to_string();
        assert!(
            error.contains("line 1") && error.contains("6 finite values"),
            "{error}"
        );
        std::fs::write(&path, "0,0,30,0,0,0\n0,0,-1,0,0,0\n").unwrap();
        let error = read_trajectory(&path).unwrap_err().to_string();
        assert!(
            error.contains("line 2") && error.contains("in front"),
            "{error}"
        );
    }
}
