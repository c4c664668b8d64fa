//! The camera process (`vservo-camera`, `file` source) → the tracker process
//! (`vservo-tracker`) → a subscriber in this test process, over iceoryx2: a sequence rendered
//! here with ground truth is replayed, and every frame comes back once, in order, as features
//! and a pose estimate with the frame's stamp; the tracker locks on and its pose matches the
//! rendered truth.
//!
//! The camera binary is the one `cargo test` builds for vservo-camera-driver's own tests
//! (target/<profile>/vservo-camera): run with `--workspace` or `-p vservo-camera-driver`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector6};
use vservo_camera::FileSequenceWriter;
use vservo_hil_tests::frames::{camera_binary, camera_counters};
use vservo_math::pose::{isometry_from_pose_vector, pose_vector_from_isometry};
use vservo_messages::{
    PoseEstimate, Services, Shutdown, TrackedFeatures, TrackingState, Wake, open_node, wait,
    waitset,
};
use vservo_sim::render::{RenderConfig, Renderer};
use vservo_test_support::{KillOnDrop, ScratchDir, unique_name, wait_for_exit};
use vservo_tracker::process::ProcessConfig;

const FRAMES: u64 = 40;
const FIRST_SEQUENCE: u64 = 100;
const PERIOD_MS: u64 = 50;
/// Only reached when the exchange is broken; never an assertion on timing.
const PATIENCE: Duration = Duration::from_secs(60);
/// Pose tolerance after settling, as in the tracker's accuracy tests: what the laws need.
const MAX_TRANSLATION_ERROR_CM: f64 = 0.3;
const MAX_ROTATION_ERROR_RAD: f64 = 0.01;

fn shipped_config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/tracker.toml")
}

/// The object's pose in the camera for frame `k`: a slow drift with tilt around 30 cm.
fn truth_pose(k: u64) -> Isometry3<f64> {
    let t = k as f64 * 0.05;
    isometry_from_pose_vector(&Vector6::new(
        1.5 * (0.7 * t).sin(),
        -(0.5 * t).sin(),
        30.0 + 2.0 * (0.3 * t).sin(),
        0.2 * (0.4 * t).sin(),
        0.15 * (0.6 * t).sin(),
        -0.1 * (0.8 * t).sin(),
    ))
}

/// Renders the sequence with the shipped camera and object into `directory`.
fn record(directory: &Path, config: &ProcessConfig) -> Vec<Isometry3<f64>> {
    let [width, height] = config.camera.intrinsics.resolution;
    let mut renderer = Renderer::new(
        config.camera,
        &config.holes,
        RenderConfig {
            noise_sigma: 2.0,
            seed: 5,
            ..RenderConfig::default()
        },
    )
    .unwrap();
    let mut pixels = vec![0u8; width as usize * height as usize];
    let mut writer = FileSequenceWriter::create(directory).unwrap();
    let mut truths = Vec::new();
    for k in 0..FRAMES {
        let pose = truth_pose(k);
        renderer
            .render(&pose, &[], &mut pixels, width as usize)
            .unwrap();
        writer
            .write(
                FIRST_SEQUENCE + k,
                Duration::from_millis(1_000 + k * PERIOD_MS),
                width,
                height,
                width,
                &pixels,
            )
            .unwrap();
        truths.push(pose);
    }
    writer.finish().unwrap();
    truths
}

#[test]
fn camera_to_tracker_to_subscriber_tracks_every_frame_once() {
    let camera_exe = camera_binary();
    assert!(
        camera_exe.exists(),
        "{camera_exe:?} is missing: run with `cargo test -p vservo-camera-driver -p vservo-tracker` or `--workspace`"
    );
    let scratch = ScratchDir::new("tracker-process", "pipeline");
    let namespace = unique_name("tracker-process", "pipeline");
    let cell = shipped_config_path().with_file_name("cells/sim-a465.toml");
    let overrides = vservo_runtime::Overrides {
        cell: Some(cell.clone()),
        set: vec![vservo_runtime::config_file::Override::new(
            "service.namespace",
            namespace.as_str(),
        )],
    };
    let tracker_config = ProcessConfig::load(shipped_config_path(), &overrides).unwrap();
    let truths = record(&scratch.join("frames"), &tracker_config);
    let camera_config_path = scratch.join("camera.toml");
    std::fs::write(
        &camera_config_path,
        format!(
            r#"
cell = {cell:?}

[service]
namespace = "{namespace}"
wait_for_subscribers = 1

[source]
kind = "file"
stall_timeout_ms = 500

[file]
directory = "frames"
"#
        ),
    )
    .unwrap();

    // This test's subscribers exist before the tracker's publishers.
    let (node, _) = open_node("tracker-test-consumer").unwrap();
    let services = Services::new(&node, &namespace);
    let features_inlet = services.features().unwrap().inlet().unwrap();
    let pose_inlet = services.pose().unwrap().inlet().unwrap();
    let shutdown = Shutdown::install().unwrap();
    let waitset = waitset().unwrap();
    let _features_guard = waitset
        .attach_notification(&features_inlet.listener)
        .unwrap();
    let _pose_guard = waitset.attach_notification(&pose_inlet.listener).unwrap();
    let _signal_guard = waitset.attach_notification(&shutdown).unwrap();

    let mut tracker = KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_vservo-tracker"))
            .arg("--config")
            .arg(shipped_config_path())
            .arg("--namespace")
            .arg(&namespace)
            .arg("--cell")
            .arg(&cell)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    // The camera starts once the tracker has subscribed to its frames.
    let mut camera = KillOnDrop(
        Command::new(&camera_exe)
            .arg("--config")
            .arg(&camera_config_path)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap(),
    );

    let mut features: Vec<TrackedFeatures> = Vec::new();
    let mut poses: Vec<PoseEstimate> = Vec::new();
    let start = Instant::now();
    let mut camera_done = false;
    while (features.len() as u64) < FRAMES || (poses.len() as u64) < FRAMES {
        assert!(
            start.elapsed() < PATIENCE,
            "{} features, {} poses after {PATIENCE:?}",
            features.len(),
            poses.len()
        );
        let wake = wait(
            &waitset,
            &[&features_inlet.listener, &pose_inlet.listener],
            &shutdown,
            Duration::from_secs(2),
        )
        .unwrap();
        while let Some(sample) = features_inlet.subscriber.receive().unwrap() {
            features.push(*sample.payload());
        }
        while let Some(sample) = pose_inlet.subscriber.receive().unwrap() {
            poses.push(*sample.payload());
        }
        match wake {
            Wake::Shutdown => panic!("the test itself was interrupted"),
            // The camera has ended and nothing more came within the deadline: stop waiting.
            Wake::DeadlinePassed if camera_done => break,
            _ => {}
        }
        camera_done = camera_done || camera.try_wait().unwrap().is_some();
    }
    let tracker = tracker.terminate(Duration::from_secs(10));
    let camera = wait_for_exit(&mut camera, Duration::from_secs(10));
    let (camera_out, tracker_out) = (camera.stdout, tracker.stdout);
    assert!(camera.status.success(), "camera: {}", camera.stderr);
    assert!(tracker.status.success(), "tracker: {}", tracker.stderr);
    assert_eq!(
        camera_counters(&camera_out),
        Some((FRAMES, 0, 0)),
        "{camera_out}"
    );
    assert!(
        tracker_out.contains(&format!(
            "processed {FRAMES} frames, rejected 0, out of order 0, missed 0"
        )),
        "{tracker_out}"
    );
    assert!(tracker_out.contains("acquisitions 1"), "{tracker_out}");

    // Every frame once, in order, for both streams.
    let expected: Vec<u64> = (FIRST_SEQUENCE..FIRST_SEQUENCE + FRAMES).collect();
    let feature_sequences: Vec<u64> = features.iter().map(|f| f.stamp.sequence).collect();
    let pose_sequences: Vec<u64> = poses.iter().map(|p| p.stamp.sequence).collect();
    assert_eq!(feature_sequences, expected);
    assert_eq!(pose_sequences, expected);
    // Capture times are the frames' (recorded spacing) and the same in both streams.
    for (f, p) in features.iter().zip(&poses) {
        assert_eq!(f.stamp, p.stamp);
        assert!(f.publish_time_ns >= f.stamp.capture_time_ns);
    }
    for pair in features.windows(2) {
        assert_eq!(
            pair[1].stamp.capture_time_ns - pair[0].stamp.capture_time_ns,
            PERIOD_MS * 1_000_000
        );
    }

    // Locked from the first frame, all five holes measured in every frame.
    let mut worst = [0.0f64; 2];
    for (k, (f, p)) in features.iter().zip(&poses).enumerate() {
        assert_eq!(
            TrackingState::from_code(f.tracking_state),
            Some(TrackingState::Tracking),
            "frame {k}"
        );
        assert_eq!(f.count, 5);
        assert!(
            f.features[..5].iter().all(|feature| feature.valid == 1),
            "frame {k}"
        );
        assert_eq!(p.features_used, 5, "frame {k}");
        if k >= 10 {
            let estimate = isometry_from_pose_vector(&Vector6::from_row_slice(&p.pose));
            let error = estimate.inverse() * truths[k];
            worst[0] = worst[0].max(error.translation.vector.norm());
            worst[1] = worst[1].max(error.rotation.angle());
        }
    }
    println!(
        "pose error after settling: ≤ {:.4} cm, ≤ {:.5} rad; last estimate {:?}, truth {:?}",
        worst[0],
        worst[1],
        poses.last().unwrap().pose,
        pose_vector_from_isometry(truths.last().unwrap()).as_slice()
    );
    assert!(worst[0] < MAX_TRANSLATION_ERROR_CM, "{worst:?}");
    assert!(worst[1] < MAX_ROTATION_ERROR_RAD, "{worst:?}");
}

#[test]
fn a_bad_config_names_the_file_and_key() {
    let scratch = ScratchDir::new("tracker-process", "bad-config");
    let shipped = std::fs::read_to_string(shipped_config_path()).unwrap();
    let path = scratch.join("tracker.toml");
    std::fs::write(
        &path,
        shipped.replace("stall_timeout_ms = 200", "stall_timeout_ms = 0"),
    )
    .unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_vservo-tracker"))
        .arg("--config")
        .arg(&path)
        .arg("--cell")
        .arg(shipped_config_path().with_file_name("cells/sim-a465.toml"))
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("tracker.toml"), "{stderr}");
    assert!(stderr.contains("service.stall_timeout_ms"), "{stderr}");
}
