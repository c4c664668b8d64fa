//! Operator input checked before anything is sent: a goal pose given on the command line and
//! a goal-features file. Every error says which component, file and line is wrong.

use std::path::{Path, PathBuf};

use vservo_messages::MAX_FEATURES;

/// The components of a pose W as the operator writes them.
pub const POSE_COMPONENTS: [&str; 6] = ["X", "Y", "Z", "φ", "α", "ψ"];

/// Fewest features a goal needs (the pose and the image Jacobian need four points).
pub const MIN_FEATURES: usize = 4;

/// What is wrong with a `--pose` value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("needs 6 comma-separated values X,Y,Z,φ,α,ψ (cm, rad), got {0}")]
    Count(usize),
    #[error("component {index} ({name}) is not a number: {text:?}")]
    NotANumber {
        index: usize,
        name: &'static str,
        text: String,
    },
    #[error("component {index} ({name}) is not finite: {text:?}")]
    NotFinite {
        index: usize,
        name: &'static str,
        text: String,
    },
    #[error("component 3 (Z) must be > 0 (the object in front of the camera), got {0}")]
    NotInFront(f64),
}

/// Parses `X,Y,Z,φ,α,ψ`: the desired object pose in the camera (cm, rad).
pub fn parse_pose(text: &str) -> Result<[f64; 6], PoseError> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    if parts.len() != 6 {
        return Err(PoseError::Count(parts.len()));
    }
    let mut pose = [0.0; 6];
    for (i, part) in parts.iter().enumerate() {
        let (index, name) = (i + 1, POSE_COMPONENTS[i]);
        let value: f64 = part.parse().map_err(|_| PoseError::NotANumber {
            index,
            name,
            text: (*part).to_owned(),
        })?;
        if !value.is_finite() {
            return Err(PoseError::NotFinite {
                index,
                name,
                text: (*part).to_owned(),
            });
        }
        pose[i] = value;
    }
    if pose[2] <= 0.0 {
        return Err(PoseError::NotInFront(pose[2]));
    }
    Ok(pose)
}

/// What is wrong with a features file.
#[derive(Debug, thiserror::Error)]
pub enum FeaturesError {
    #[error("cannot read features file {path:?}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("features file {path:?} line {line}: {problem}")]
    Line {
        path: PathBuf,
        line: usize,
        problem: LineProblem,
    },
    #[error(
        "features file {path:?}: {count} features, a goal needs {MIN_FEATURES} to {MAX_FEATURES}"
    )]
    Count { path: PathBuf, count: usize },
}

/// What is wrong with one line of a features file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LineProblem {
    #[error("expected two numbers `u v`, got {0} values")]
    Values(usize),
    #[error("{0:?} is not a number")]
    NotANumber(String),
    #[error("{0:?} is not finite")]
    NotFinite(String),
    #[error("more than {MAX_FEATURES} features")]
    TooMany,
}

/// A goal as desired feature pixels (u, v), in the object model's order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureGoal {
    pub features: [[f64; 2]; MAX_FEATURES],
    pub count: usize,
}

/// Reads a features file: one feature per line as `u v` (pixel coordinates in the camera
/// image, separated by spaces, tabs or one comma), in the object model's point
/// order; `#` starts a comment, blank lines are skipped.
pub fn read_features(path: &Path) -> Result<FeatureGoal, FeaturesError> {
    let text = std::fs::read_to_string(path).map_err(|source| FeaturesError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_features(&text, path)
}

/// [`read_features`] on text already read; `path` names it in errors.
pub fn parse_features(text: &str, path: &Path) -> Result<FeatureGoal, FeaturesError> {
    let mut goal = FeatureGoal {
        features: [[0.0; 2]; MAX_FEATURES],
        count: 0,
    };
    for (number, line) in text.lines().enumerate() {
        let line_error = |problem| FeaturesError::Line {
            path: path.to_owned(),
            line: number + 1,
            problem,
        };
        let content = line.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let values: Vec<&str> = content
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|v| !v.is_empty())
            .collect();
        if values.len() != 2 {
            return Err(line_error(LineProblem::Values(values.len())));
        }
        if goal.count == MAX_FEATURES {
            return Err(line_error(LineProblem::TooMany));
        }
        for (axis, value) in values.iter().enumerate() {
            let parsed: f64 = value
                .parse()
                .map_err(|_| line_error(LineProblem::NotANumber((*value).to_owned())))?;
            if !parsed.is_finite() {
                return Err(line_error(LineProblem::NotFinite((*value).to_owned())));
            }
            goal.features[goal.count][axis] = parsed;
        }
        goal.count += 1;
    }
    if goal.count < MIN_FEATURES {
        return Err(FeaturesError::Count {
            path: path.to_owned(),
            count: goal.count,
        });
    }
    Ok(goal)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_is_six_numbers_with_z_in_front() {
        assert_eq!(
            parse_pose("0.5, -0.5,35,-0.3,0.3,0"),
            Ok([0.5, -0.5, 35.0, -0.3, 0.3, 0.0])
        );
        assert_eq!(parse_pose("1,2,3"), Err(PoseError::Count(3)));
        assert_eq!(
            parse_pose("0,0,30,x,0,0"),
            Err(PoseError::NotANumber {
                index: 4,
                name: "φ",
                text: "x".into()
            })
        );
        assert!(matches!(
            parse_pose("0,0,30,0,inf,0"),
            Err(PoseError::NotFinite { index: 5, .. })
        ));
        assert_eq!(parse_pose("0,0,-1,0,0,0"), Err(PoseError::NotInFront(-1.0)));
        let message = parse_pose("0,0,30,0,0,zz").unwrap_err().to_string();
        assert_eq!(message, "component 6 (ψ) is not a number: \"zz\"");
    }

    #[test]
    fn features_files_allow_comments_and_name_the_bad_line() {
        let path = Path::new("goal.txt");
        let goal = parse_features(
            "# seed goal\n0.1 0.1\n0.1,-0.1\n\n-0.1\t0.1  # third\n-0.1 -0.1\n",
            path,
        )
        .unwrap();
        assert_eq!(goal.count, 4);
        assert_eq!(goal.features[1], [0.1, -0.1]);
        assert_eq!(goal.features[2], [-0.1, 0.1]);

        let error = parse_features("0.1 0.1\n0.2\n", path).unwrap_err();
        assert_eq!(
            error.to_string(),
            "features file \"goal.txt\" line 2: expected two numbers `u v`, got 1 values"
        );
        let error = parse_features("0.1 0.1\n0.1 0.1\n0.1 nan\n", path).unwrap_err();
        assert!(error.to_string().contains("line 3"), "{error}");
        let error = parse_features("0.1 a\n", path).unwrap_err();
        assert!(
            error.to_string().contains("\"a\" is not a number"),
            "{error}"
        );
        let error = parse_features("0 0\n0 0\n0 0\n", path).unwrap_err();
        assert!(error.to_string().contains("3 features"), "{error}");
        let many = "0 0\n".repeat(MAX_FEATURES + 1);
        let error = parse_features(&many, path).unwrap_err();
        assert!(
            error
                .to_string()
                .contains(&format!("line {}", MAX_FEATURES + 1)),
            "{error}"
        );
    }
}
