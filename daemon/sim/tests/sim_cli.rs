//! `vservo sim` as an operator runs it (the `vservo-sim` binary `vservo sim` runs): the files
//! it writes, and its errors.

use std::path::{Path, PathBuf};
use std::process::Command;
use vservo_test_support::ScratchDir;

fn vservo_sim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vservo-sim"))
}

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../config/scenarios")
        .join(name)
}

#[test]
fn sim_writes_summary_trace_and_plots() {
    let scratch = ScratchDir::new("cli", "ok");
    let out = scratch.join("out");
    let status = vservo_sim()
        .args(["--law", "ibvs", "--scenario"])
        .arg(scenario("seed-general.toml"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let mut keys: Vec<_> = summary.as_object().unwrap().keys().cloned().collect();
    keys.sort();
    let mut expected = vec![
        "law",
        "robot",
        "converged",
        "settle_time_s",
        "final_pixel_rms",
        "final_translation_error_cm",
        "final_rotation_error_rad",
        "max_retreat_cm",
        "min_visible_features",
        "steps",
        "mean_step_us",
    ];
    expected.sort();
    assert_eq!(keys, expected);
    assert_eq!(summary["law"], "ibvs");
    assert_eq!(summary["converged"], true);
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    assert!(trace.starts_with("t,err_x,err_y,err_z,err_thx,err_thy,err_thz,pixel_rms,u1,v1,"));
    assert_eq!(trace.lines().count(), 202);
    for png in [
        "pose_errors.png",
        "image_errors.png",
        "image_trajectories.png",
        "camera_path.png",
        "velocity.png",
    ] {
        let bytes = std::fs::read(out.join(png)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG"), "{png}");
    }
}

#[test]
fn bad_input_fails_with_one_clear_line_and_writes_nothing() {
    let scratch = ScratchDir::new("cli", "bad");
    let out = scratch.join("out");
    let missing = vservo_sim()
        .args(["--scenario", "no/such/file.toml", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!missing.status.success());
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(
        stderr.contains("no/such/file.toml") && stderr.lines().count() == 1,
        "{stderr}"
    );
    assert!(!out.exists(), "nothing is written for a failed run");

    let law = vservo_sim()
        .args(["--law", "rrmc", "--scenario"])
        .arg(scenario("seed-general.toml"))
        .output()
        .unwrap();
    assert!(!law.status.success());
    assert!(String::from_utf8_lossy(&law.stderr).contains("rrmc"));
}
