//! `vservo demo --quick` (the `vservo-demo` binary `vservo demo` runs) on the real simulated
//! cell (every process separate, the user-space CAN bus), in its own namespace: exit 0, the
//! summary says the general motion converged under PBVS on ground truth, and the CSV and
//! plots are there. Needs the stack's binaries next to `vservo-demo` (`cargo test
//! --workspace` builds them; the demo names the missing ones and the command that builds
//! them).

use std::path::Path;
use std::process::Command;

#[test]
fn quick_demo_converges_and_writes_summary_csv_and_plots() {
    let namespace = format!("vservo-demo-test-{}", std::process::id());
    let out = std::env::temp_dir().join(&namespace);
    let _ = std::fs::remove_dir_all(&out);
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/vservo.toml");
    let output = Command::new(env!("CARGO_BIN_EXE_vservo-demo"))
        // The test build's binaries: a debug camera cannot render at 100 Hz, and at SCHED_FIFO
        // its rendering would starve the processes below it.
        .args([
            "--quick",
            "--no-build",
            "--normal-scheduling",
            "--namespace",
            &namespace,
        ])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("vservo demo runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(0), "{stdout}\n{stderr}");
    assert!(stdout.contains("general PBVS"), "{stdout}");

    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("summary.json")).expect("summary.json"),
    )
    .expect("summary is JSON");
    assert_eq!(summary["converged"], true, "{summary:#}");
    let moves = summary["moves"].as_array().expect("moves");
    assert_eq!(moves.len(), 1, "{summary:#}");
    let general = &moves[0];
    assert_eq!(general["phase"], "general");
    assert_eq!(general["law"], "PBVS");
    let settle = general["settle_time_s"].as_f64().expect("settled");
    assert!(settle > 0.0 && settle < 25.0, "{general:#}");
    assert!(
        general["final_position_error_cm"]
            .as_f64()
            .expect("position")
            <= 0.1
    );
    assert!(
        general["final_rotation_error_rad"]
            .as_f64()
            .expect("rotation")
            <= 0.005
    );
    // End-to-end latency was measured on the cycles of the move.
    assert!(
        general["end_to_end_us"]["samples"]
            .as_u64()
            .expect("samples")
            > 0
    );

    // The trajectory starts at the start view (W0 = (0, 0, 30, 0, 0, 0)) and ends at the goal.
    let csv = std::fs::read_to_string(out.join("general-pbvs.csv")).expect("csv");
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().expect("number")).collect())
        .collect();
    assert!(rows.len() > 100, "{} rows", rows.len());
    let (first, last) = (&rows[0], &rows[rows.len() - 1]);
    assert!((first[3] - 30.0).abs() < 0.2, "start depth {}", first[3]);
    assert!((last[3] - 35.0).abs() < 0.1, "final depth {}", last[3]);
    assert!(last[7] <= 0.1 && last[8] <= 0.005);

    for plot in ["general-errors.png", "general-camera-path.png"] {
        let bytes = std::fs::read(out.join(plot)).expect(plot);
        assert!(bytes.starts_with(b"\x89PNG"), "{plot}");
    }
    let _ = std::fs::remove_dir_all(&out);
}
