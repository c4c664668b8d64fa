//! The simulator's per-step record and its CSV form (`trace.csv`).
//!
//! One [`TraceRow`] per simulator step holds the ground truth that the chapter plots
//! (Figures 15.9–15.12): pose and image errors, feature positions, the commanded screw,
//! the joints and the camera's path. The CSV is written with Rust's shortest round-trip
//! float formatting, so [`read_trace_csv`] gets back bit-identical values.

use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use vservo_math::MAX_FEATURES;

/// Most joints a plant has (the chapter's CRS arm has five axes).
pub const MAX_JOINTS: usize = 6;

/// One simulator step, as written to trace.csv and plotted.
#[derive(Clone, Debug, PartialEq)]
pub struct TraceRow {
    /// Simulated time, s.
    pub t: f64,
    /// True relative pose minus goal: X, Y, Z in cm, then θu of the rotation error (rad).
    pub pose_error: [f64; 6],
    /// Noise-free pixel RMS error between the true current and goal features.
    pub pixel_rms: f64,
    /// True pixel positions (u, v) of each feature; NaN when outside the image.
    pub features: [[f64; 2]; MAX_FEATURES],
    /// How many entries of `features` are used.
    pub feature_count: usize,
    /// Commanded camera velocity screw (vx, vy, vz cm/s, ωx, ωy, ωz rad/s), camera frame.
    pub screw: [f64; 6],
    /// Joint positions (rad for revolute joints).
    pub joints: [f64; MAX_JOINTS],
    /// How many entries of `joints` are used.
    pub joint_count: usize,
    /// Camera origin in the world frame, cm.
    pub camera_position: [f64; 3],
}

/// Why a trace could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// The file could not be created, written, opened or read.
    #[error("trace file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A row claims more features or joints than its arrays hold.
    #[error("row {row}: {what} count {count} exceeds the maximum {max}")]
    CountTooLarge {
        row: usize,
        what: &'static str,
        count: usize,
        max: usize,
    },
    /// The CSV columns are fixed by the first row, so every row must match it.
    #[error("row {row}: {what} count {count} differs from the first row's {expected}")]
    CountMismatch {
        row: usize,
        what: &'static str,
        count: usize,
        expected: usize,
    },
    /// The header is not of the form [`write_trace_csv`] writes.
    #[error("trace file {path}: unexpected header: {reason}")]
    BadHeader { path: PathBuf, reason: &'static str },
    /// A data line has the wrong number of fields or an unparsable number.
    #[error("trace file {path}, line {line}: {reason}")]
    BadLine {
        path: PathBuf,
        line: usize,
        reason: String,
    },
}

/// The CSV header for `feature_count` features and `joint_count` joints.
pub fn trace_csv_header(feature_count: usize, joint_count: usize) -> String {
    let mut header = String::from("t,err_x,err_y,err_z,err_thx,err_thy,err_thz,pixel_rms");
    for i in 1..=feature_count {
        // Writing to a String cannot fail.
        let _ = write!(header, ",u{i},v{i}");
    }
    header.push_str(",vx,vy,vz,wx,wy,wz");
    for j in 1..=joint_count {
        let _ = write!(header, ",q{j}");
    }
    header.push_str(",cam_x,cam_y,cam_z");
    header
}

/// Writes `rows` to `path` as CSV (see the module doc for the columns).
///
/// The feature and joint columns are those of the first row; every other row must have the
/// same counts. NaN is written as an empty field; other values in full round-trip precision.
pub fn write_trace_csv(path: &Path, rows: &[TraceRow]) -> Result<(), TraceError> {
    let (feature_count, joint_count) = rows
        .first()
        .map_or((0, 0), |r| (r.feature_count, r.joint_count));
    for (index, row) in rows.iter().enumerate() {
        check_counts(index, row, feature_count, joint_count)?;
    }

    let io_error = |source| TraceError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::create(path).map_err(io_error)?;
    let mut out = BufWriter::new(file);
    let mut line = trace_csv_header(feature_count, joint_count);
    line.push('\n');
    out.write_all(line.as_bytes()).map_err(io_error)?;
    for row in rows {
        line.clear();
        format_row(&mut line, row);
        line.push('\n');
        out.write_all(line.as_bytes()).map_err(io_error)?;
    }
    out.flush().map_err(io_error)
}

/// Reads a CSV written by [`write_trace_csv`] back into rows (empty fields become NaN).
pub fn read_trace_csv(path: &Path) -> Result<Vec<TraceRow>, TraceError> {
    let io_error = |source| TraceError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io_error)?;
    let mut lines = BufReader::new(file).lines();
    let header = match lines.next() {
        Some(line) => line.map_err(io_error)?,
        None => {
            return Err(TraceError::BadHeader {
                path: path.to_path_buf(),
                reason: "the file is empty",
            });
        }
    };
    let (feature_count, joint_count) =
        parse_header(&header).map_err(|reason| TraceError::BadHeader {
            path: path.to_path_buf(),
            reason,
        })?;
    let field_count = 8 + 2 * feature_count + 6 + joint_count + 3;

    let mut rows = Vec::new();
    for (index, line) in lines.enumerate() {
        let line = line.map_err(io_error)?;
        let line_number = index + 2;
        let bad_line = |reason: String| TraceError::BadLine {
            path: path.to_path_buf(),
            line: line_number,
            reason,
        };
        let mut values = Vec::with_capacity(field_count);
        for field in line.split(',') {
            values.push(parse_field(field).map_err(&bad_line)?);
        }
        if values.len() != field_count {
            return Err(bad_line(format!(
                "{} fields, the header has {field_count}",
                values.len()
            )));
        }
        rows.push(row_from_values(&values, feature_count, joint_count));
    }
    Ok(rows)
}

fn check_counts(
    index: usize,
    row: &TraceRow,
    feature_count: usize,
    joint_count: usize,
) -> Result<(), TraceError> {
    for (what, count, max, expected) in [
        ("feature", row.feature_count, MAX_FEATURES, feature_count),
        ("joint", row.joint_count, MAX_JOINTS, joint_count),
    ] {
        if count > max {
            return Err(TraceError::CountTooLarge {
                row: index,
                what,
                count,
                max,
            });
        }
        if count != expected {
            return Err(TraceError::CountMismatch {
                row: index,
                what,
                count,
                expected,
            });
        }
    }
    Ok(())
}

fn format_row(line: &mut String, row: &TraceRow) {
    let mut first = true;
    let mut push = |value: f64| {
        if !first {
            line.push(',');
        }
        first = false;
        if !value.is_nan() {
            // Both `{}` and `{:e}` print the shortest string that parses back to the same
            // f64; the exponent form keeps tiny and huge values short.
            let magnitude = value.abs();
            if magnitude == 0.0 || (1e-5..1e16).contains(&magnitude) {
                let _ = write!(line, "{value}");
            } else {
                let _ = write!(line, "{value:e}");
            }
        }
    };
    push(row.t);
    row.pose_error.iter().for_each(|&v| push(v));
    push(row.pixel_rms);
    for feature in &row.features[..row.feature_count] {
        push(feature[0]);
        push(feature[1]);
    }
    row.screw.iter().for_each(|&v| push(v));
    row.joints[..row.joint_count].iter().for_each(|&v| push(v));
    row.camera_position.iter().for_each(|&v| push(v));
}

/// Counts the `u`/`q` columns and checks every column name is where it should be.
fn parse_header(header: &str) -> Result<(usize, usize), &'static str> {
    let names: Vec<&str> = header.split(',').collect();
    let feature_count = names
        .iter()
        .filter(|n| n.starts_with('u') && n[1..].parse::<usize>().is_ok())
        .count();
    let joint_count = names
        .iter()
        .filter(|n| n.starts_with('q') && n[1..].parse::<usize>().is_ok())
        .count();
    if feature_count > MAX_FEATURES {
        return Err("more feature columns than MAX_FEATURES");
    }
    if joint_count > MAX_JOINTS {
        return Err("more joint columns than MAX_JOINTS");
    }
    if trace_csv_header(feature_count, joint_count) != header.trim_end() {
        return Err("columns are not those write_trace_csv writes");
    }
    Ok((feature_count, joint_count))
}

fn parse_field(field: &str) -> Result<f64, String> {
    if field.is_empty() {
        Ok(f64::NAN)
    } else {
        field
            .parse()
            .map_err(|_| format!("{field:?} is not a number"))
    }
}

fn row_from_values(values: &[f64], feature_count: usize, joint_count: usize) -> TraceRow {
    let mut rest = values.iter().copied();
    let mut next = || rest.next().unwrap_or(f64::NAN);
    let t = next();
    let pose_error = std::array::from_fn(|_| next());
    let pixel_rms = next();
    let mut features = [[f64::NAN; 2]; MAX_FEATURES];
    for feature in &mut features[..feature_count] {
        *feature = [next(), next()];
    }
    let screw = std::array::from_fn(|_| next());
    let mut joints = [f64::NAN; MAX_JOINTS];
    for joint in &mut joints[..joint_count] {
        *joint = next();
    }
    let camera_position = std::array::from_fn(|_| next());
    TraceRow {
        t,
        pose_error,
        pixel_rms,
        features,
        feature_count,
        screw,
        joints,
        joint_count,
        camera_position,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vservo_test_support::ScratchDir;

    fn sample_row(k: usize) -> TraceRow {
        let t = k as f64 * 0.01;
        let mut features = [[f64::NAN; 2]; MAX_FEATURES];
        for (i, f) in features.iter_mut().take(5).enumerate() {
            *f = [
                64.0 + 0.1 * i as f64 + t / 3.0,
                64.0 - (i as f64).sqrt() * t,
            ];
        }
        // Feature 3 leaves the image for a while.
        if (3..6).contains(&k) {
            features[2] = [f64::NAN; 2];
        }
        let mut joints = [f64::NAN; MAX_JOINTS];
        for (j, q) in joints.iter_mut().take(5).enumerate() {
            *q = (j as f64 + t).sin() * std::f64::consts::PI;
        }
        TraceRow {
            t,
            pose_error: [0.1 / 3.0, -1e-300, 5.0 * (-t).exp(), 1.0 / 7.0, 0.3, -0.0],
            pixel_rms: 47.123456789012345 * (-t).exp(),
            features,
            feature_count: 5,
            screw: [
                f64::MIN_POSITIVE,
                f64::MAX,
                -2.5,
                1e-17,
                0.0,
                -std::f64::consts::E,
            ],
            joints,
            joint_count: 5,
            camera_position: [33.02, -2.64, 30.38 + t],
        }
    }

    /// Equality that treats NaN as equal to NaN and compares bit patterns otherwise.
    fn same(a: f64, b: f64) -> bool {
        (a.is_nan() && b.is_nan()) || a.to_bits() == b.to_bits()
    }

    #[test]
    fn header_lists_used_features_and_joints() {
        assert_eq!(
            trace_csv_header(2, 3),
            "t,err_x,err_y,err_z,err_thx,err_thy,err_thz,pixel_rms,u1,v1,u2,v2,\
             vx,vy,vz,wx,wy,wz,q1,q2,q3,cam_x,cam_y,cam_z"
        );
    }

    #[test]
    fn write_then_read_round_trips_every_bit() {
        let dir = ScratchDir::new("sim-trace", "roundtrip");
        let path = dir.join("trace.csv");
        let rows: Vec<TraceRow> = (0..10).map(sample_row).collect();
        write_trace_csv(&path, &rows).unwrap();

        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next().unwrap(), trace_csv_header(5, 5));
        // Row 3 has feature 3 (columns u3, v3 = fields 12, 13) outside the image.
        let row3: Vec<&str> = lines.nth(3).unwrap().split(',').collect();
        assert_eq!(row3.len(), 8 + 10 + 6 + 5 + 3);
        assert_eq!((row3[12], row3[13]), ("", ""));

        let back = read_trace_csv(&path).unwrap();
        assert_eq!(back.len(), rows.len());
        for (a, b) in rows.iter().zip(&back) {
            assert_eq!(a.feature_count, b.feature_count);
            assert_eq!(a.joint_count, b.joint_count);
            let flat = |r: &TraceRow| {
                let mut v = vec![r.t, r.pixel_rms];
                v.extend(r.pose_error);
                v.extend(r.features[..r.feature_count].iter().flatten());
                v.extend(r.screw);
                v.extend(&r.joints[..r.joint_count]);
                v.extend(r.camera_position);
                v
            };
            let (fa, fb) = (flat(a), flat(b));
            assert_eq!(fa.len(), fb.len());
            for (x, y) in fa.iter().zip(&fb) {
                assert!(same(*x, *y), "{x:e} came back as {y:e}");
            }
        }
    }

    #[test]
    fn empty_trace_writes_header_only() {
        let dir = ScratchDir::new("sim-trace", "empty");
        let path = dir.join("trace.csv");
        write_trace_csv(&path, &[]).unwrap();
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            format!("{}\n", trace_csv_header(0, 0))
        );
        assert!(read_trace_csv(&path).unwrap().is_empty());
    }

    #[test]
    fn rows_must_match_the_first_rows_counts() {
        let dir = ScratchDir::new("sim-trace", "mismatch");
        let path = dir.join("trace.csv");
        let mut rows: Vec<TraceRow> = (0..3).map(sample_row).collect();
        rows[2].joint_count = 4;
        let err = write_trace_csv(&path, &rows).unwrap_err();
        assert!(matches!(
            err,
            TraceError::CountMismatch {
                row: 2,
                what: "joint",
                count: 4,
                expected: 5
            }
        ));
        rows[2].joint_count = 5;
        rows[0].feature_count = MAX_FEATURES + 1;
        let err = write_trace_csv(&path, &rows).unwrap_err();
        assert!(matches!(err, TraceError::CountTooLarge { row: 0, .. }));
    }

    #[test]
    fn io_error_names_the_path() {
        let path = Path::new("/nonexistent-vservo-dir/trace.csv");
        let err = write_trace_csv(path, &[sample_row(0)]).unwrap_err();
        assert!(matches!(err, TraceError::Io { .. }));
        assert!(
            err.to_string()
                .contains("/nonexistent-vservo-dir/trace.csv")
        );
    }

    #[test]
    fn malformed_lines_are_reported_with_their_number() {
        let dir = ScratchDir::new("sim-trace", "malformed");
        let path = dir.join("trace.csv");
        let header = trace_csv_header(0, 0);
        let good = "0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16";
        std::fs::write(&path, format!("{header}\n{good}\n0,1,x\n")).unwrap();
        let err = read_trace_csv(&path).unwrap_err();
        assert!(matches!(err, TraceError::BadLine { line: 3, .. }), "{err}");
        std::fs::write(&path, format!("{header}\n{good},18\n")).unwrap();
        let err = read_trace_csv(&path).unwrap_err();
        assert!(matches!(err, TraceError::BadLine { line: 2, .. }), "{err}");
        std::fs::write(&path, "t,x\n").unwrap();
        let err = read_trace_csv(&path).unwrap_err();
        assert!(matches!(err, TraceError::BadHeader { .. }), "{err}");
    }
}
