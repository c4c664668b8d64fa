//! A sequence rendered to disk by `vservo_sim::recording` (what `vservo-render` writes) and
//! replayed through the camera's `file` source takes the recorded path: every frame, its size,
//! sequence number and recorded timing come back, and the tracker's features match the ground
//! truth written alongside.

use std::path::Path;
use std::time::Duration;

use vservo_camera::{AtEnd, CameraError, FileSource, FileSourceConfig, FrameSource, ReplayRate};
use vservo_math::ibvs::Screw;
use vservo_sim::recording::{RecordSettings, read_truth, record_sequence, straight_trajectory};
use vservo_sim::scene::Scene;
use vservo_test_support::ScratchDir;
use vservo_tracker::process::ProcessConfig;
use vservo_tracker::{FrameRef, TrackStatus, Tracker};

const FRAMES: usize = 30;
const FIRST_SEQUENCE: u64 = 500;

#[test]
fn a_rendered_sequence_replays_through_the_file_source_and_tracks_to_its_truth() {
    let config_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
    let cell = config_dir.join("cells/sim-a465.toml");
    let scene = Scene::load(&cell).unwrap();
    let overrides = vservo_runtime::Overrides {
        cell: Some(cell),
        set: Vec::new(),
    };
    let tracker_config = ProcessConfig::load(config_dir.join("tracker.toml"), &overrides).unwrap();
    let scratch = ScratchDir::new("tracker", "rendered-sequence");
    let directory = scratch.join("frames");
    // About 3 px of image motion per frame with some rotation.
    let trajectory = straight_trajectory(
        [-2.0, 1.0, 31.0, -0.1, 0.05, 0.0],
        [2.0, -1.5, 28.0, 0.1, -0.05, 0.2],
        FRAMES,
    );
    let settings = RecordSettings {
        frames_per_second: 100,
        first_sequence: FIRST_SEQUENCE,
        start_time: Duration::from_secs(3),
    };
    assert_eq!(
        record_sequence(&scene, &trajectory, &directory, &settings).unwrap(),
        FRAMES
    );
    let truth = read_truth(&directory).unwrap();
    assert_eq!(truth.len(), FRAMES);

    let mut source = FileSource::open(FileSourceConfig {
        directory: directory.clone(),
        rate: ReplayRate::Recorded,
        at_end: AtEnd::Stop,
    })
    .unwrap();
    assert_eq!(source.len(), FRAMES);
    let mut tracker = Tracker::new(
        tracker_config.camera,
        &tracker_config.holes,
        tracker_config.tracker,
    )
    .unwrap();
    let mut timestamps = Vec::new();
    let (mut squared, mut count) = (0.0, 0);
    for (k, row) in truth.iter().enumerate() {
        let frame = source.next_frame(Duration::from_secs(5)).unwrap();
        assert_eq!(
            (frame.width, frame.height, frame.stride),
            (640, 480, 640),
            "frame {k}"
        );
        assert_eq!(frame.luma.len(), 640 * 480);
        assert_eq!(u64::from(frame.sequence), row.sequence);
        assert_eq!(row.sequence, FIRST_SEQUENCE + k as u64);
        assert_eq!(row.capture_time_ns, 3_000_000_000 + k as u64 * 10_000_000);
        timestamps.push(frame.timestamp);
        let view = FrameRef {
            pixels: frame.luma,
            width: frame.width,
            height: frame.height,
            stride: frame.stride,
            sequence: u64::from(frame.sequence),
            capture_time_ns: frame.timestamp.as_nanos() as u64,
        };
        let output = tracker.process(&view, &Screw::zeros()).unwrap();
        let expected = if k == 0 {
            TrackStatus::Acquired
        } else {
            TrackStatus::Tracking
        };
        assert_eq!(output.status, expected, "frame {k}");
        for (j, (feature, hole)) in output.features[..output.len]
            .iter()
            .zip(&row.holes)
            .enumerate()
        {
            assert!(feature.valid && hole.visible, "frame {k} hole {j}");
            let error = ((feature.pixel.x - hole.centroid_px[0]).powi(2)
                + (feature.pixel.y - hole.centroid_px[1]).powi(2))
            .sqrt();
            assert!(error < 0.3, "frame {k} hole {j}: {error:.3} px");
            squared += error * error;
            count += 1;
        }
    }
    assert!(matches!(
        source.next_frame(Duration::from_secs(1)),
        Err(CameraError::EndOfSequence { .. })
    ));
    // Replayed at the recorded 10 ms spacing.
    for pair in timestamps.windows(2) {
        assert_eq!(pair[1] - pair[0], Duration::from_millis(10));
    }
    let rms = (squared / count as f64).sqrt();
    println!("centroid error against truth.csv: RMS {rms:.4} px over {count} features");
    // The accuracy bound for σ = 2 grey levels of sensor noise.
    assert!(rms <= 0.1, "{rms}");
}
