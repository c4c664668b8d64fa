//! The joint interface of the shipped cells, and a bad drive value named by its file, joint
//! and key (the limits by the robot file's).

use std::path::{Path, PathBuf};

use vservo_config::Cell;
use vservo_config::drives::{JointsConfig, Problem};

fn cell(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/cells")
        .join(name)
}

fn joints(name: &str, set: &[&str]) -> Result<JointsConfig, String> {
    let overrides: Vec<_> = set.iter().map(|text| text.parse().unwrap()).collect();
    Cell::load(&cell(name), &overrides)
        .map(|cell| cell.joints)
        .map_err(|error| error.to_string())
}

#[test]
fn shipped_joint_interfaces_load() {
    let a255 = joints("crs-a255.toml", &[]).unwrap();
    assert_eq!(a255.joints.len(), 5);
    let a465 = joints("crs-a465.toml", &[]).unwrap();
    assert_eq!(a465.joints.len(), 6);
    assert_eq!(a465.cycle_ms, 5);
    let nodes: Vec<u8> = a465.joints.iter().map(|j| j.node_id).collect();
    assert_eq!(nodes, [1, 2, 3, 4, 5, 6]);
    let joint = &a465.joints[0];
    assert_eq!(joint.to_counts(joint.to_rad(12345)), 12345);
}

#[test]
fn bad_drive_values_name_the_joint_and_key() {
    for (set, key, expected) in [
        (
            "drives.joints[4].node_id=2",
            "drives.joints[4].node_id",
            "also used by joint \"shoulder\"",
        ),
        (
            "drives.joints[0].node_id=200",
            "drives.joints[0].node_id",
            "outside 1..=127",
        ),
        (
            "drives.joints[1].counts_per_rad=1e12",
            "drives.joints[1].counts_per_rad",
            "32-bit",
        ),
        (
            "drives.joints[4].counts_per_rad=nan",
            "drives.joints[4].counts_per_rad",
            "finite",
        ),
        (
            "drives.joints[0].max_acceleration=0.0",
            "drives.joints[0].max_acceleration",
            "greater than zero",
        ),
    ] {
        let error = joints("crs-a255.toml", &[set]).unwrap_err();
        assert!(
            error.contains(key) && error.contains(expected) && error.contains(set),
            "{set}: {error}"
        );
    }
}

#[test]
fn a_bad_limit_names_the_robot_file() {
    let dir = std::env::temp_dir().join(format!("vservo-config-drives-{}", std::process::id()));
    std::fs::create_dir_all(dir.join("cells")).unwrap();
    std::fs::create_dir_all(dir.join("robots")).unwrap();
    let robot = std::fs::read_to_string(cell("../robots/crs-a255.toml")).unwrap();
    let broken = robot.replacen("max_velocity = 3.67", "max_velocity = -1.0", 3);
    std::fs::write(dir.join("robots/crs-a255.toml"), broken).unwrap();
    for name in ["crs-a255.toml", "crs-a465.toml"] {
        std::fs::copy(cell(name), dir.join("cells").join(name)).unwrap();
    }
    std::fs::copy(
        cell("../robots/crs-a465.toml"),
        dir.join("robots/crs-a465.toml"),
    )
    .unwrap();
    let error = Cell::load(&dir.join("cells/crs-a255.toml"), &[])
        .unwrap_err()
        .to_string();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(
        error.contains("robots/crs-a255.toml") && error.contains("max_velocity"),
        "{error}"
    );
}

#[test]
fn bad_bus_values_name_the_key() {
    for (set, expected) in [
        ("drives.cycle_ms=0", "drives.cycle_ms"),
        (
            "drives.heartbeat.drive_consumer_ms=40",
            "drives.heartbeat.drive_consumer_ms",
        ),
        ("drives.stream.stale_cycles=0", "drives.stream.stale_cycles"),
        ("drives.cycle_ms=256", "outside 1..=255"),
        (
            "drives.heartbeat.master_node_id=1",
            "drives.joints[0].node_id",
        ),
        ("drives.stream.speed=3", "drives.stream.speed"),
    ] {
        let error = joints("crs-a255.toml", &[set]).unwrap_err();
        assert!(error.contains(expected), "{set}: {error}");
    }
    assert_eq!(
        Problem::NotPositive(0.0).to_string(),
        "0 must be greater than zero"
    );
}

#[test]
fn a_set_point_spans_whole_bus_cycles() {
    let config = joints("crs-a255.toml", &["drives.cycle_ms=2"]).unwrap();
    assert_eq!(config.cycle_us(), 2_000);
    assert_eq!(config.cycles_for_span_ns(0), 1, "no span: one cycle");
    assert_eq!(
        config.cycles_for_span_ns(10_000_000),
        5,
        "100 Hz on a 500 Hz bus"
    );
    assert_eq!(config.cycles_for_span_ns(33_333_333), 17, "30 Hz, rounded");
    assert_eq!(
        config.cycles_for_span_ns(1_000_000),
        1,
        "faster than the bus"
    );
}

#[test]
fn drive_profiles_are_read_and_checked() {
    let profile = [
        "drives.profiles.amp.vendor_id=0x9a",
        "drives.profiles.amp.init=[{ index = 0x6085, bits = 32, value = 2500000, name = \"quick stop deceleration\" }]",
        "drives.joints[1].profile=\"amp\"",
    ];
    let config = joints("crs-a255.toml", &profile).unwrap();
    let joint = &config.joints[1];
    assert_eq!(joint.profile_name.as_deref(), Some("amp"));
    assert_eq!(joint.profile.vendor_id, Some(0x9a));
    assert_eq!(joint.profile.product_code, None);
    assert_eq!(joint.profile.init[0].index, 0x6085);
    assert_eq!(joint.profile.init[0].bytes(), 2_500_000u32.to_le_bytes());
    assert_eq!(config.joints[0].profile_name, None, "generic");

    let error = joints("crs-a255.toml", &["drives.joints[0].profile=\"nope\""]).unwrap_err();
    assert!(
        error.contains("drives.joints[0].profile") && error.contains("no drive profile \"nope\""),
        "{error}"
    );
    for (entry, expected) in [
        ("{ index = 0x6085, bits = 12, value = 1 }", "8, 16 or 32"),
        (
            "{ index = 0x6085, bits = 8, value = 300 }",
            "does not fit 8 bits",
        ),
        (
            "{ index = 0x6085, bits = 8, value = 1, speed = 2 }",
            "speed",
        ),
    ] {
        let set = format!("drives.profiles.unused.init=[{entry}]");
        let error = joints("crs-a255.toml", &[set.as_str()]).unwrap_err();
        assert!(error.contains(expected), "{entry}: {error}");
    }
    let error = joints(
        "crs-a255.toml",
        &["drives.profiles.unused.init=[{ index = 0x6085, bits = 12, value = 1 }]"],
    )
    .unwrap_err();
    assert!(error.contains("drives.profiles.unused.init[0]"), "{error}");
}

#[test]
fn a_homing_profile_is_read_and_its_time_out_checked() {
    let homing = [
        "drives.profiles.homed.homing={ method = 37, offset = -1200, timeout_ms = 5000 }",
        "drives.joints[2].profile=\"homed\"",
    ];
    let config = joints("crs-a255.toml", &homing).unwrap();
    let homing = config.joints[2].profile.homing.as_ref().expect("homes");
    assert_eq!(
        (homing.method, homing.offset, homing.timeout_ms),
        (37, -1200, 5000)
    );
    assert_eq!(
        (homing.speed_switch, homing.acceleration),
        (0, 0),
        "defaults"
    );
    assert_eq!(config.joints[1].profile.homing, None);

    let error = joints(
        "crs-a255.toml",
        &["drives.profiles.homed.homing={ method = 37, timeout_ms = 0 }"],
    )
    .unwrap_err();
    assert!(
        error.contains("drives.profiles.homed.homing.timeout_ms")
            && error.contains("greater than zero"),
        "{error}"
    );
    let error = joints(
        "crs-a255.toml",
        &["drives.profiles.homed.homing={ method = 37, timeout_ms = 10, speed = 3 }"],
    )
    .unwrap_err();
    assert!(error.contains("speed"), "{error}");
}
