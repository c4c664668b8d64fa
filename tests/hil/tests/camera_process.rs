//! The camera process with the `v4l2` source on vivid's /dev/video0 → a subscriber in this
//! process over iceoryx2: the capture path end to end, inside the guest.

use std::process::Command;
use std::time::Duration;

use vservo_hil_tests::frames::{Stop, camera_binary, camera_counters, run_camera};
use vservo_hil_tests::{exclusive_devices, require_video};
use vservo_messages::{Fourcc, SourceKind, monotonic_now_ns};

const CAPTURE: &str = "/dev/video0";
/// Only reached when capture is broken; never an assertion on timing.
const PATIENCE: Duration = Duration::from_secs(60);
const FRAMES: usize = 20;

#[test]
fn v4l2_frames_reach_a_subscriber_process() {
    if !require_video(CAPTURE) {
        return;
    }
    let _devices = exclusive_devices();
    let binary = camera_binary();
    assert!(
        binary.exists(),
        "{binary:?} is missing: build vservo-camera-driver (run-suite lists it in HIL_CRATES)"
    );
    let directory = std::env::temp_dir().join(format!("vservo-hil-camera-{}", std::process::id()));
    std::fs::create_dir_all(&directory).unwrap();
    let namespace = format!("vservo-hil-{}", std::process::id());
    let config = directory.join("camera.toml");
    // The cell's camera is 640×480: the device is captured at that size.
    let cell =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a465.toml");
    std::fs::write(
        &config,
        format!(
            r#"
cell = {cell:?}

[service]
namespace = "{namespace}"
wait_for_subscribers = 1

[source]
kind = "v4l2"
stall_timeout_ms = 2000

[v4l2]
device = "{CAPTURE}"
frames_per_second = 25
formats = ["YUYV"]

[realtime]
priority = 10
lock_memory = true
"#
        ),
    )
    .unwrap();
    let before = monotonic_now_ns();
    let mut camera = Command::new(&binary);
    camera.arg("--config").arg(&config);
    let run = run_camera(
        &namespace,
        camera,
        Duration::from_secs(5),
        Stop::AfterFrames(FRAMES),
        PATIENCE,
        // vivid draws a test pattern: a real image has more than one grey level.
        |header, payload| {
            let row =
                &payload[(header.stride * header.height / 2) as usize..][..header.width as usize];
            row.iter().max() > row.iter().min()
        },
    );
    let _ = std::fs::remove_dir_all(&directory);
    assert!(run.status.success(), "camera failed: {}", run.stderr);
    eprintln!("measured: {}", run.latency_report());
    assert!(run.frames.len() >= FRAMES);
    let mut previous: Option<(u64, u64)> = None;
    for received in &run.frames {
        let header = received.header;
        assert!(
            received.pixels_ok,
            "flat image in frame {}",
            header.stamp.sequence
        );
        assert!(received.in_shared_memory);
        assert_eq!(
            (header.width, header.height, header.stride),
            (640, 480, 640)
        );
        assert_eq!(received.payload_len, 640 * 480);
        assert_eq!(header.pixel_format, Fourcc::YUYV);
        assert_eq!(
            SourceKind::from_code(header.source_kind),
            Some(SourceKind::V4l2)
        );
        // Driver timestamps on CLOCK_MONOTONIC, after the start of the test.
        assert!(header.stamp.capture_time_ns >= before);
        if let Some((sequence, time)) = previous {
            // Each frame once, in order; a gap is counted by the camera as dropped.
            assert_eq!(
                header.stamp.sequence - sequence - 1,
                u64::from(header.dropped_before),
                "gap not reported"
            );
            assert!(header.stamp.capture_time_ns > time);
        }
        previous = Some((header.stamp.sequence, header.stamp.capture_time_ns));
    }
    let (published, _, _) = camera_counters(&run.stdout).unwrap();
    assert_eq!(published as usize, run.frames.len());
    // As root in the guest the real-time options are permitted.
    assert!(
        run.stderr.contains("real-time options applied"),
        "{}",
        run.stderr
    );
}
