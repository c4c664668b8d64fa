//! The joint configuration files load, and a bad value names its joint and key.

use std::path::Path;

use vservo_joints::config::{ConfigError, JointsConfig, Problem};

fn path(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/joints")
        .join(name)
}

fn text(name: &str) -> String {
    std::fs::read_to_string(path(name)).unwrap()
}

#[test]
fn shipped_configurations_load() {
    let a255 = JointsConfig::load(&path("crs-a255.toml")).unwrap();
    assert_eq!(a255.joints.len(), 5);
    let a465 = JointsConfig::load(&path("crs-a465.toml")).unwrap();
    assert_eq!(a465.joints.len(), 6);
    assert_eq!(a465.cycle_ms, 10);
    let nodes: Vec<u8> = a465.joints.iter().map(|j| j.node_id).collect();
    assert_eq!(nodes, [1, 2, 3, 4, 5, 6]);
    let joint = &a465.joints[0];
    assert_eq!(joint.to_counts(joint.to_rad(12345)), 12345);
}

/// Replaces the `nth` occurrence of `key = ...` with `key = value`.
fn with(name: &str, key: &str, nth: usize, value: &str) -> String {
    let mut seen = 0;
    text(name)
        .lines()
        .map(|line| {
            if line.trim_start().starts_with(&format!("{key} =")) {
                seen += 1;
                if seen == nth + 1 {
                    return format!("{key} = {value}");
                }
            }
            line.to_owned()
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn joint_error(text: &str) -> (String, &'static str, Problem) {
    match JointsConfig::parse(text, Path::new("test.toml")) {
        Err(ConfigError::Joint {
            joint,
            key,
            problem,
        }) => (joint, key, problem),
        other => panic!("expected a joint error, got {other:?}"),
    }
}

#[test]
fn bad_joint_values_name_the_joint_and_key() {
    let (joint, key, problem) = joint_error(&with("crs-a255.toml", "max_velocity", 2, "-1.0"));
    assert_eq!((joint.as_str(), key), ("elbow", "max_velocity"));
    assert_eq!(problem, Problem::NotPositive(-1.0));
    let (joint, key, _) = joint_error(&with("crs-a465.toml", "node_id", 4, "2"));
    assert_eq!((joint.as_str(), key), ("wrist_pitch", "node_id"));
    let (joint, key, _) = joint_error(&with("crs-a465.toml", "node_id", 0, "200"));
    assert_eq!((joint.as_str(), key), ("waist", "node_id"));
    let (joint, key, problem) = joint_error(&with("crs-a255.toml", "lower", 3, "5.0"));
    assert_eq!((joint.as_str(), key), ("wrist_pitch", "lower"));
    assert_eq!(problem, Problem::LowerNotBelowUpper);
    let (joint, key, _) = joint_error(&with("crs-a255.toml", "counts_per_rad", 1, "1e12"));
    assert_eq!((joint.as_str(), key), ("shoulder", "lower"));
    let (joint, key, _) = joint_error(&with("crs-a255.toml", "counts_per_rad", 4, "nan"));
    assert_eq!((joint.as_str(), key), ("tool_roll", "counts_per_rad"));
    let error = JointsConfig::parse(
        &with("crs-a255.toml", "max_acceleration", 0, "0.0"),
        Path::new("x.toml"),
    )
    .unwrap_err();
    assert_eq!(
        error.to_string(),
        "joint \"waist\": max_acceleration: 0 must be greater than zero"
    );
}

#[test]
fn bad_cell_values_name_the_key() {
    for (key, value, expected) in [
        ("cycle_ms", "0", "cycle_ms"),
        ("drive_consumer_ms", "40", "heartbeat.drive_consumer_ms"),
        ("stale_cycles", "0", "stream.stale_cycles"),
        ("fallback_grace_us", "10001", "stream.fallback_grace_us"),
        ("min_sync_spacing_us", "0", "stream.min_sync_spacing_us"),
        ("min_sync_spacing_us", "20000", "stream.min_sync_spacing_us"),
        ("master_node_id", "1", "node_id"),
    ] {
        match JointsConfig::parse(&with("crs-a255.toml", key, 0, value), Path::new("x")) {
            Err(ConfigError::Cell { key, .. }) => assert_eq!(key, expected),
            Err(ConfigError::Joint { key, joint, .. }) => {
                assert_eq!((key, joint.as_str()), (expected, "waist"))
            }
            other => panic!("{key}: {other:?}"),
        }
    }
    match JointsConfig::parse(
        &format!("{}\nspeed = 3\n", text("crs-a255.toml")),
        Path::new("x"),
    ) {
        Err(ConfigError::Parse { .. }) => {}
        other => panic!("unknown key accepted: {other:?}"),
    }
}

#[test]
fn frame_synchronous_keys_default_to_fractions_of_the_cycle() {
    let text = text("crs-a255.toml")
        .lines()
        .filter(|line| !line.starts_with("fallback_grace_us") && !line.starts_with("min_sync"))
        .collect::<Vec<_>>()
        .join("\n");
    let config = JointsConfig::parse(&text, Path::new("x")).unwrap();
    assert!(config.stream.frame_synchronous);
    assert_eq!(config.fallback_grace_ns(), config.cycle_ns() / 4);
    assert_eq!(config.min_sync_spacing_ns(), config.cycle_ns() / 2);
    let configured = JointsConfig::parse(
        &with("crs-a255.toml", "min_sync_spacing_us", 0, "3000"),
        Path::new("x"),
    )
    .unwrap();
    assert_eq!(configured.min_sync_spacing_ns(), 3_000_000);
}
