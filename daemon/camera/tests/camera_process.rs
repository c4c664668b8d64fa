//! The camera process with the `file` source → a subscriber in this (separate) test process
//! over iceoryx2: every frame arrives once, in order, zero-copy, and the consumer sleeps in a
//! WaitSet; a camera that stops gives a reported stall; SIGTERM ends it cleanly.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use vservo_camera::FileSequenceWriter;
use vservo_hil_tests::frames::{Stop, camera_counters, run_camera};
use vservo_messages::{Fourcc, FrameHeader, SourceKind};

const WIDTH: u32 = 160;
const HEIGHT: u32 = 120;
/// Only reached when the exchange is broken; never an assertion on timing.
const PATIENCE: Duration = Duration::from_secs(60);

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let path = std::env::temp_dir().join(format!(
            "vservo-camera-process-{}-{name}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).unwrap();
        Self(path)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn pixel(sequence: u64, index: usize) -> u8 {
    (index as u64).wrapping_mul(13).wrapping_add(sequence * 29) as u8
}

fn frame(sequence: u64) -> Vec<u8> {
    (0..(WIDTH * HEIGHT) as usize)
        .map(|index| pixel(sequence, index))
        .collect()
}

/// Writes frames `(sequence, capture ms)` into `directory`.
fn record(directory: &Path, frames: &[(u64, u64)]) {
    let mut writer = FileSequenceWriter::create(directory).unwrap();
    for &(sequence, ms) in frames {
        writer
            .write(
                sequence,
                Duration::from_millis(ms),
                WIDTH,
                HEIGHT,
                WIDTH,
                &frame(sequence),
            )
            .unwrap();
    }
    writer.finish().unwrap();
}

fn config(scratch: &Scratch, namespace: &str, file_table: &str, stall_ms: u64) -> PathBuf {
    let path = scratch.0.join("camera.toml");
    let cell = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/crs-a465.toml");
    std::fs::write(
        &path,
        format!(
            r#"
cell = {cell:?}

[service]
namespace = "{namespace}"
source_id = 7
wait_for_subscribers = 1

[source]
kind = "file"
stall_timeout_ms = {stall_ms}

[file]
directory = "frames"
{file_table}
"#
        ),
    )
    .unwrap();
    path
}

fn camera(config: &Path) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_vservo-camera"));
    command.arg("--config").arg(config);
    command
}

fn namespace(test: &str) -> String {
    format!("vservo-test-{}-{test}", std::process::id())
}

fn pixels_match(header: &FrameHeader, payload: &[u8]) -> bool {
    payload.len() == (WIDTH * HEIGHT) as usize
        && payload
            .iter()
            .enumerate()
            .all(|(index, &value)| value == pixel(header.stamp.sequence, index))
}

#[test]
fn every_recorded_frame_reaches_the_subscriber_process_once_in_order() {
    let scratch = Scratch::new("every-frame");
    // 40 frames at 20 fps with one frame (sequence 10) missing in the recording.
    let recorded: Vec<(u64, u64)> = (0..41)
        .filter(|&sequence| sequence != 10)
        .map(|sequence| (sequence, 5_000 + sequence * 50))
        .collect();
    record(&scratch.0.join("frames"), &recorded);
    let namespace = namespace("every-frame");
    let config = config(&scratch, &namespace, "", 500);

    let run = run_camera(
        &namespace,
        camera(&config),
        Duration::from_secs(2),
        Stop::AtEnd,
        PATIENCE,
        pixels_match,
    );
    assert!(run.status.success(), "camera failed: {}", run.stderr);
    eprintln!("measured: {}", run.latency_report());
    let sequences: Vec<u64> = run.frames.iter().map(|f| f.header.stamp.sequence).collect();
    let expected: Vec<u64> = recorded.iter().map(|&(sequence, _)| sequence).collect();
    // All frames, each once, in order: nothing lost, nothing processed twice.
    assert_eq!(sequences, expected);
    for received in &run.frames {
        let header = received.header;
        assert!(
            received.pixels_ok,
            "frame {} pixels differ",
            header.stamp.sequence
        );
        assert!(
            received.in_shared_memory,
            "frame {} not read in place",
            header.stamp.sequence
        );
        assert_eq!(received.payload_len, (WIDTH * HEIGHT) as usize);
        assert_eq!(
            (header.width, header.height, header.stride),
            (WIDTH, HEIGHT, WIDTH)
        );
        assert_eq!(header.pixel_format, Fourcc::GREY);
        assert_eq!(
            SourceKind::from_code(header.source_kind),
            Some(SourceKind::File)
        );
        assert_eq!(header.source_id, 7);
        assert_eq!(
            header.dropped_before,
            u32::from(header.stamp.sequence == 11)
        );
        assert!(header.publish_time_ns >= header.stamp.capture_time_ns);
    }
    // Capture times keep the recorded 50 ms spacing.
    let times: Vec<u64> = run
        .frames
        .iter()
        .map(|f| f.header.stamp.capture_time_ns)
        .collect();
    assert_eq!(times[1] - times[0], 50_000_000);
    assert_eq!(times[10] - times[9], 100_000_000);
    // The consumer woke on frame events (not on its deadline) and slept in between.
    assert!(run.notified_wakes >= 1);
    assert_eq!(
        run.stalls_while_streaming(),
        0,
        "{:?}",
        run.deadlines_passed
    );
    assert_eq!(
        camera_counters(&run.stdout),
        Some((40, 1, 0)),
        "{}",
        run.stdout
    );
}

#[test]
fn a_camera_that_stops_gives_a_reported_stall_not_a_hang() {
    let scratch = Scratch::new("stall");
    // Five frames, then the camera stops for 1.2 s, then five more.
    let recorded: Vec<(u64, u64)> = (0..10)
        .map(|sequence| {
            let gap = if sequence >= 5 { 1_200 } else { 0 };
            (sequence, sequence * 50 + gap)
        })
        .collect();
    record(&scratch.0.join("frames"), &recorded);
    let namespace = namespace("stall");
    let config = config(&scratch, &namespace, "", 200);

    let run = run_camera(
        &namespace,
        camera(&config),
        Duration::from_millis(400),
        Stop::AtEnd,
        PATIENCE,
        pixels_match,
    );
    assert!(run.status.success(), "camera failed: {}", run.stderr);
    let sequences: Vec<u64> = run.frames.iter().map(|f| f.header.stamp.sequence).collect();
    assert_eq!(sequences, (0..10).collect::<Vec<_>>());
    // The consumer's deadline passed during the gap: it would report the stall.
    assert!(
        run.deadlines_passed.contains(&5),
        "{:?}",
        run.deadlines_passed
    );
    // The camera counted its own deadlines (1.2 s / 200 ms) and logged the stall.
    let (published, dropped, stalls) = camera_counters(&run.stdout).unwrap();
    assert_eq!((published, dropped), (10, 0));
    assert!((4..=7).contains(&stalls), "{stalls} stalls");
    assert!(run.stderr.contains("camera stall"), "{}", run.stderr);
    assert!(run.stderr.contains("frames resumed"), "{}", run.stderr);
}

#[test]
fn sigterm_ends_the_camera_cleanly() {
    let scratch = Scratch::new("sigterm");
    let recorded: Vec<(u64, u64)> = (0..4).map(|sequence| (sequence, sequence * 40)).collect();
    record(&scratch.0.join("frames"), &recorded);
    let namespace = namespace("sigterm");
    // Replayed forever at 25 fps until the signal.
    let config = config(
        &scratch,
        &namespace,
        "frames_per_second = 25\nrepeat = true",
        500,
    );
    let run = run_camera(
        &namespace,
        camera(&config),
        Duration::from_secs(2),
        Stop::AfterFrames(6),
        PATIENCE,
        |header, payload| {
            pixels_match(
                &FrameHeader {
                    stamp: vservo_messages::Stamp {
                        sequence: header.stamp.sequence % 4,
                        ..header.stamp
                    },
                    ..*header
                },
                payload,
            )
        },
    );
    assert!(
        run.status.success(),
        "exit {:?}: {}",
        run.status,
        run.stderr
    );
    assert!(run.frames.len() >= 6);
    assert!(run.frames.iter().all(|f| f.pixels_ok));
    // Looping continues the sequence numbers: 0, 1, 2, 3, 4, ...
    let sequences: Vec<u64> = run.frames.iter().map(|f| f.header.stamp.sequence).collect();
    assert_eq!(sequences, (0..sequences.len() as u64).collect::<Vec<_>>());
    let (published, _, _) = camera_counters(&run.stdout).unwrap();
    assert_eq!(published as usize, run.frames.len());
}

#[test]
fn a_bad_config_names_the_file_and_key() {
    let scratch = Scratch::new("bad-config");
    let path = config(&scratch, "x", "frames_per_second = 0", 100);
    let output = camera(&path).output().unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("camera.toml"), "{stderr}");
    assert!(stderr.contains("file.frames_per_second"), "{stderr}");
}

#[test]
fn a_damaged_sequence_ends_the_camera_with_the_file_named() {
    let scratch = Scratch::new("damaged");
    let recorded: Vec<(u64, u64)> = (0..6).map(|sequence| (sequence, sequence * 10)).collect();
    record(&scratch.0.join("frames"), &recorded);
    let victim = scratch.0.join("frames/frame-00000003.pgm");
    let bytes = std::fs::read(&victim).unwrap();
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let namespace = namespace("damaged");
    let config = config(&scratch, &namespace, "frames_per_second = 50", 500);
    let run = run_camera(
        &namespace,
        camera(&config),
        Duration::from_secs(2),
        Stop::AtEnd,
        PATIENCE,
        pixels_match,
    );
    assert!(!run.status.success());
    assert!(run.stderr.contains("frame-00000003.pgm"), "{}", run.stderr);
    assert!(run.stderr.contains("truncated"), "{}", run.stderr);
    assert!(!run.stderr.contains("panicked"), "{}", run.stderr);
    let sequences: Vec<u64> = run.frames.iter().map(|f| f.header.stamp.sequence).collect();
    assert_eq!(sequences, [0, 1, 2]);
}
