//! `vservo-render`: writes a replayable sequence and its truth; bad input is one clear line
//! and exit code 1.

use std::path::{Path, PathBuf};
use std::process::Command;

use vservo_camera::INDEX_FILE;
use vservo_sim::recording::{TRUTH_FILE, read_truth};
use vservo_test_support::ScratchDir;

fn scene() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/sim-a465.toml")
}

#[test]
fn the_tool_writes_frames_index_and_truth() {
    let scratch = ScratchDir::new("sim-render", "tool");
    let out = scratch.join("out");
    let output = Command::new(env!("CARGO_BIN_EXE_vservo-render"))
        .arg("--cell")
        .arg(scene())
        .arg("--out")
        .arg(&out)
        .args(["--from", "-1,0,30,0,0,0", "--to", "1,0.5,29,0.05,-0.05,0.1"])
        .args([
            "--frames",
            "6",
            "--fps",
            "50",
            "--first-sequence",
            "10",
            "--start-ms",
            "2000",
        ])
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(String::from_utf8_lossy(&output.stdout).contains("wrote 6 frames"));
    let index = std::fs::read_to_string(out.join(INDEX_FILE)).unwrap();
    assert_eq!(index.lines().count(), 7, "{index}");
    assert!(
        index.contains("10,2000000000,frame-00000010.pgm"),
        "{index}"
    );
    assert!(
        index.contains("15,2100000000,frame-00000015.pgm"),
        "{index}"
    );
    let pgm = std::fs::read(out.join("frame-00000012.pgm")).unwrap();
    assert!(pgm.starts_with(b"P5\n640 480\n255\n"));
    assert_eq!(pgm.len(), b"P5\n640 480\n255\n".len() + 640 * 480);
    let truth = read_truth(&out).unwrap();
    assert_eq!(truth.len(), 6);
    assert_eq!(truth[0].pose[0], -1.0);
    assert_eq!(truth[5].pose[2], 29.0);
    assert_eq!(truth[5].sequence, 15);
    assert!(
        truth
            .iter()
            .all(|row| row.holes.len() == 5 && row.holes.iter().all(|h| h.visible))
    );
    assert!(out.join(TRUTH_FILE).exists());
}

#[test]
fn bad_input_is_one_line_and_exit_code_1() {
    let output = Command::new(env!("CARGO_BIN_EXE_vservo-render"))
        .args(["--cell", "/nonexistent/scene.toml", "--out", "/tmp/unused"])
        .args(["--from", "0,0,30,0,0,0", "--to", "0,0,30,0,0,0"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.starts_with("vservo-render: ") && stderr.contains("/nonexistent/scene.toml"),
        "{stderr}"
    );
    assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
    let output = Command::new(env!("CARGO_BIN_EXE_vservo-render"))
        .arg("--cell")
        .arg(scene())
        .args(["--out", "/tmp/unused"])
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&output.stderr)
            .contains("--poses FILE, --scenario FILE, or --from and --to")
    );
}

#[test]
fn a_scenario_renders_its_start_to_goal_path_at_its_rate() {
    let scratch = ScratchDir::new("sim-render", "scenario");
    let out = scratch.join("out");
    let scenario =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/seed-general.toml");
    let output = Command::new(env!("CARGO_BIN_EXE_vservo-render"))
        .arg("--cell")
        .arg(scene())
        .arg("--out")
        .arg(&out)
        .arg("--scenario")
        .arg(&scenario)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    // seed-general: 2 s at 100 Hz, start (0, 0, 30, 0, 0, 0) → goal (0.5, −0.5, 35, −0.3, 0.3, 0).
    let truth = read_truth(&out).unwrap();
    assert_eq!(truth.len(), 201);
    assert_eq!(truth[1].capture_time_ns, 10_000_000);
    assert_eq!(truth[0].pose[2], 30.0);
    assert!((truth[200].pose[2] - 35.0).abs() < 1e-9);
}
