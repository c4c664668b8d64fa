//! The tracker process's inputs besides frames, over iceoryx2 in this process (unique
//! namespaces): the commanded camera screw drives the EKF prediction, `Teach` and `Reacquire`
//! requests are answered, and one wake → receive → track → publish costs no heap but
//! iceoryx2's loan state of the two samples published.
//!
//! The process is driven one wake-up at a time ([`TrackerProcess::step`]) from the test's
//! thread, with frames rendered here and published on the frame service as the camera does.

mod common;

use std::time::Duration;

use nalgebra::{Isometry3, Vector6};
use vservo_math::pose::{exp_twist, pose_vector_from_isometry};
use vservo_messages::{
    CameraVelocity, FrameHeader, Inlet, Outlet, PoseEstimate, Services, Shutdown, SourceKind,
    Stamp, TrackedFeatures, TrackerCommand, TrackerRequest, TrackerResponse, TrackingState,
    open_node,
};
use vservo_test_support::{CountingAllocator, counting_bytes, unique_name};
use vservo_tracker::process::{ProcessConfig, Step, TrackerProcess};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const PERIOD_NS: u64 = 10_000_000;

fn config(namespace: &str) -> ProcessConfig {
    let config = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config");
    let overrides = vservo_runtime::Overrides {
        cell: Some(config.join("cells/sim-a465.toml")),
        set: vec![vservo_runtime::config_file::Override::new(
            "service.namespace",
            namespace,
        )],
    };
    ProcessConfig::load(config.join("tracker.toml"), &overrides).unwrap()
}

/// The tracker process with a camera, a controller and a consumer around it.
struct Bench {
    process: TrackerProcess,
    scene: common::Scene,
    frames: Outlet<[u8], FrameHeader>,
    velocity: Outlet<CameraVelocity, ()>,
    features: Inlet<TrackedFeatures, ()>,
    poses: Inlet<PoseEstimate, ()>,
    shutdown: Shutdown,
    sequence: u64,
    _node:
        vservo_messages::iceoryx2::prelude::Node<vservo_messages::iceoryx2::prelude::ipc::Service>,
}

impl Bench {
    fn new(namespace: &str) -> Self {
        let process = TrackerProcess::new(&config(namespace)).unwrap();
        let (node, _) = open_node("tracker-test-bench").unwrap();
        let services = Services::new(&node, namespace);
        let frames = services
            .frames()
            .unwrap()
            .slice_outlet(common::WIDTH * common::HEIGHT)
            .unwrap();
        let velocity = services.camera_velocity().unwrap().outlet().unwrap();
        let features = services.features().unwrap().inlet().unwrap();
        let poses = services.pose().unwrap().inlet().unwrap();
        Self {
            process,
            scene: common::Scene::new(3),
            frames,
            velocity,
            features,
            poses,
            shutdown: Shutdown::install().unwrap(),
            sequence: 0,
            _node: node,
        }
    }

    /// Renders the object at `pose` and publishes it as the camera would.
    fn publish_frame(&mut self, pose: &Isometry3<f64>) {
        let (_, frame) = self.scene.render(pose, &[]);
        self.sequence += 1;
        let mut sample = self
            .frames
            .publisher
            .loan_slice_uninit(frame.pixels.len())
            .unwrap();
        sample.payload_mut().write_copy_of_slice(frame.pixels);
        *sample.user_header_mut() = FrameHeader {
            stamp: Stamp {
                sequence: self.sequence,
                capture_time_ns: Self::capture_time_ns(self.sequence),
            },
            width: common::WIDTH as u32,
            height: common::HEIGHT as u32,
            stride: common::WIDTH as u32,
            source_kind: SourceKind::Sim.code(),
            ..FrameHeader::default()
        };
        // SAFETY: every payload byte was written above.
        unsafe { sample.assume_init() }.send().unwrap();
        self.frames.notify().unwrap();
    }

    /// Steps the process until it has tracked one frame; returns that frame's messages.
    fn track_one(&mut self) -> (TrackedFeatures, PoseEstimate) {
        for _ in 0..100 {
            if let Step::Handled { frames: 1 } = self.process.step(&self.shutdown).unwrap() {
                let features = *self.features.subscriber.receive().unwrap().unwrap();
                let pose = *self.poses.subscriber.receive().unwrap().unwrap();
                return (features, pose);
            }
        }
        panic!("the tracker did not track the frame");
    }

    /// Steps the process until it has tracked `n` frames (queued before the first step);
    /// returns their messages, oldest first.
    fn track_queued(&mut self, n: usize) -> Vec<(TrackedFeatures, PoseEstimate)> {
        let mut tracked = Vec::new();
        for _ in 0..100 {
            if tracked.len() == n {
                return tracked;
            }
            if let Step::Handled { frames } = self.process.step(&self.shutdown).unwrap() {
                for _ in 0..frames {
                    let features = *self.features.subscriber.receive().unwrap().unwrap();
                    let pose = *self.poses.subscriber.receive().unwrap().unwrap();
                    tracked.push((features, pose));
                }
            }
        }
        panic!("the tracker tracked {} of {n} frames", tracked.len());
    }

    /// The capture time of the frame `sequence` (see [`publish_frame`](Self::publish_frame)).
    fn capture_time_ns(sequence: u64) -> u64 {
        1_000_000_000 + sequence * PERIOD_NS
    }

    fn send_screw(&self, screw: &Vector6<f64>) {
        self.send_screw_at(screw, 0);
    }

    /// A set point's screw as the controller publishes it, at `publish_time_ns`.
    fn send_screw_at(&self, screw: &Vector6<f64>, publish_time_ns: u64) {
        self.velocity
            .send_copy(CameraVelocity {
                stamp: Stamp {
                    sequence: self.sequence,
                    capture_time_ns: 0,
                },
                publish_time_ns,
                screw: std::array::from_fn(|i| screw[i]),
                period_s: PERIOD_NS as f64 * 1e-9,
            })
            .unwrap();
    }
}

fn start_pose() -> Isometry3<f64> {
    common::pose([0.0, 0.0, 30.0, 0.05, 0.1, -0.05])
}

/// Moves the camera at `screw` for `frames` frames (the object appears to move the other
/// way), publishing the screw before each frame when `commanded`; with `skip_every` n the
/// camera drops the tick before every n-th frame (no frame, so no set point and no motion
/// then: that frame comes two periods after the last with one period's motion). Returns
/// the largest object-velocity estimate and pose error (cm) over the last half of the frames.
fn run_camera_motion(
    test: &str,
    screw: Vector6<f64>,
    commanded: bool,
    frames: usize,
    skip_every: Option<usize>,
) -> (f64, f64) {
    let mut bench = Bench::new(&unique_name("tracker", test));
    let mut pose = start_pose();
    // Lock on while still.
    for _ in 0..5 {
        bench.publish_frame(&pose);
        let (features, _) = bench.track_one();
        assert_eq!(
            TrackingState::from_code(features.tracking_state),
            Some(TrackingState::Tracking)
        );
    }
    let mut worst: (f64, f64) = (0.0, 0.0);
    for k in 0..frames {
        pose = exp_twist(&screw, PERIOD_NS as f64 * 1e-9).inverse() * pose;
        if commanded {
            bench.send_screw(&screw);
        }
        if skip_every.is_some_and(|n| k % n == n - 1) {
            bench.sequence += 1;
        }
        bench.publish_frame(&pose);
        let (features, estimate) = bench.track_one();
        assert_eq!(
            TrackingState::from_code(features.tracking_state),
            Some(TrackingState::Tracking),
            "{test}: lost the object"
        );
        let velocity = Vector6::from_row_slice(&estimate.object_velocity);
        let truth = pose_vector_from_isometry(&pose);
        let error = (Vector6::from_row_slice(&estimate.pose) - truth)
            .fixed_rows::<3>(0)
            .norm();
        if k >= frames / 2 {
            worst.0 = worst.0.max(velocity.fixed_rows::<3>(0).norm());
            worst.1 = worst.1.max(error);
        }
    }
    worst
}

#[test]
fn the_commanded_screw_is_the_prediction_input() {
    // 20 cm/s sideways and 0.3 rad/s about the optical axis: ~4 px per frame at 30 cm.
    let screw = Vector6::new(20.0, 0.0, 0.0, 0.0, 0.0, 0.3);
    let (with_velocity, with_error) = run_camera_motion("screw-on", screw, true, 40, None);
    let (without_velocity, without_error) = run_camera_motion("screw-off", screw, false, 40, None);
    println!(
        "object velocity |v_o| with the screw {with_velocity:.2} cm/s, without {without_velocity:.2} cm/s; \
         pose error with {with_error:.3} cm, without {without_error:.3} cm"
    );
    // With the screw the motion is explained: the object is seen as still.
    assert!(with_velocity < 2.0, "{with_velocity}");
    // Without it the rates must absorb the camera's motion: the object appears to move.
    assert!(without_velocity > 5.0, "{without_velocity}");
}

/// A frame after a skipped tick is predicted with the motion commanded since the last frame
/// (one set point), not the newest screw over the whole gap: the object is still seen as
/// still, and the estimate stays on it.
#[test]
fn a_skipped_tick_adds_no_commanded_motion() {
    let screw = Vector6::new(20.0, 0.0, 0.0, 0.0, 0.0, 0.3);
    let (steady_velocity, steady_error) = run_camera_motion("gaps-off", screw, true, 40, None);
    let (velocity, error) = run_camera_motion("gaps-on", screw, true, 40, Some(2));
    println!(
        "every other frame after a skipped tick: object velocity |v_o| {velocity:.2} cm/s, pose \
         error {error:.3} cm; without skips {steady_velocity:.2} cm/s, {steady_error:.3} cm"
    );
    assert!(velocity < 2.0, "{velocity}");
    assert!(
        error < 2.0 * steady_error.max(0.01),
        "{error} vs {steady_error}"
    );
}

/// The tracker behind the camera (a slow machine): frames come in batches of three between
/// its wake-ups, and the set points published between their exposures (each half a period
/// after the frame before) have all arrived by then. Each frame is predicted with the set
/// points published before its own exposure — not the oldest frame with all three and the
/// others with none, which throws every window off at once: the object stays tracked, seen as
/// still, and the estimate stays on it.
#[test]
fn frames_queued_behind_the_set_points_are_predicted_by_publish_time() {
    // 40 cm/s sideways and 0.6 rad/s about the optical axis: ~8 px per frame at 30 cm.
    let screw = Vector6::new(40.0, 0.0, 0.0, 0.0, 0.0, 0.6);
    let mut bench = Bench::new(&unique_name("tracker", "queued"));
    let mut pose = start_pose();
    for _ in 0..5 {
        bench.publish_frame(&pose);
        bench.track_one();
    }
    let (mut worst_velocity, mut worst_error) = (0.0f64, 0.0f64);
    for batch in 0..10 {
        let mut truths = Vec::new();
        for _ in 0..3 {
            let published = Bench::capture_time_ns(bench.sequence) + PERIOD_NS / 2;
            bench.send_screw_at(&screw, published);
            pose = exp_twist(&screw, PERIOD_NS as f64 * 1e-9).inverse() * pose;
            bench.publish_frame(&pose);
            truths.push(pose);
        }
        for ((features, estimate), truth) in bench.track_queued(3).into_iter().zip(truths) {
            assert_eq!(
                TrackingState::from_code(features.tracking_state),
                Some(TrackingState::Tracking),
                "batch {batch}: lost the object ({} valid)",
                features.features.iter().filter(|f| f.valid == 1).count()
            );
            let error = (Vector6::from_row_slice(&estimate.pose)
                - pose_vector_from_isometry(&truth))
            .fixed_rows::<3>(0)
            .norm();
            let velocity = Vector6::from_row_slice(&estimate.object_velocity);
            if batch >= 5 {
                worst_velocity = worst_velocity.max(velocity.fixed_rows::<3>(0).norm());
                worst_error = worst_error.max(error);
            }
        }
    }
    println!(
        "three frames per wake-up: object velocity |v_o| up to {worst_velocity:.2} cm/s, pose \
         error up to {worst_error:.3} cm"
    );
    assert!(worst_velocity < 2.0, "{worst_velocity}");
    assert!(worst_error < 0.2, "{worst_error}");
}

/// Sends `command` from a client in another thread (its own node) while this thread steps the
/// tracker; returns the answer.
fn call(bench: &mut Bench, namespace: &str, command: TrackerCommand) -> TrackerResponse {
    let namespace = namespace.to_owned();
    let client = std::thread::spawn(move || {
        let (node, _) = open_node("tracker-test-client").unwrap();
        let services = Services::new(&node, &namespace);
        let client = services.tracker_commands().unwrap().client().unwrap();
        client
            .call(
                TrackerRequest {
                    command: command as u32,
                    reserved: 0,
                },
                Duration::from_secs(30),
            )
            .unwrap()
    });
    while !client.is_finished() {
        bench.process.step(&bench.shutdown).unwrap();
    }
    client.join().unwrap()
}

#[test]
fn teach_and_reacquire_are_answered() {
    let namespace = unique_name("tracker", "commands");
    let mut bench = Bench::new(&namespace);

    // Nothing seen yet: refused, with the reason.
    let refused = call(&mut bench, &namespace, TrackerCommand::Teach);
    assert_eq!(refused.accepted, 0);
    assert!(
        refused.reason.as_str().contains("not tracking"),
        "{:?}",
        refused.reason.as_str()
    );

    let pose = start_pose();
    let mut last = None;
    for _ in 0..5 {
        bench.publish_frame(&pose);
        last = Some(bench.track_one());
    }
    let (features, estimate) = last.unwrap();
    let taught = call(&mut bench, &namespace, TrackerCommand::Teach);
    assert_eq!(taught.accepted, 1, "{:?}", taught.reason.as_str());
    assert_eq!(taught.features, features);
    assert_eq!(taught.pose, estimate);
    assert_eq!(taught.features.count, 5);
    assert!(taught.features.features[..5].iter().all(|f| f.valid == 1));
    assert_eq!(bench.process.stats().acquisitions, 1);

    // Re-acquire: the next frame searches the full frame (a second acquisition), and locks.
    let answer = call(&mut bench, &namespace, TrackerCommand::Reacquire);
    assert_eq!(answer.accepted, 1);
    bench.publish_frame(&pose);
    let (features, _) = bench.track_one();
    assert_eq!(bench.process.stats().acquisitions, 2);
    assert_eq!(
        TrackingState::from_code(features.tracking_state),
        Some(TrackingState::Tracking)
    );
    // Windows are empty in the acquisition frame (no prediction was used).
    assert!(features.features[..5].iter().all(|f| f.window.width == 0));

    // An unknown command code is refused, not fatal.
    let namespace_copy = namespace.clone();
    let client = std::thread::spawn(move || {
        let (node, _) = open_node("tracker-test-client").unwrap();
        let services = Services::new(&node, &namespace_copy);
        let client = services.tracker_commands().unwrap().client().unwrap();
        client
            .call(
                TrackerRequest {
                    command: 99,
                    reserved: 0,
                },
                Duration::from_secs(30),
            )
            .unwrap()
    });
    while !client.is_finished() {
        bench.process.step(&bench.shutdown).unwrap();
    }
    let unknown = client.join().unwrap();
    assert_eq!(unknown.accepted, 0);
    assert_eq!(unknown.reason.as_str(), "unknown tracker command");
}

#[test]
fn a_tracked_frame_costs_only_the_loans_of_its_two_messages() {
    let mut bench = Bench::new(&unique_name("tracker", "no-heap"));
    let screw = Vector6::new(5.0, -3.0, 2.0, 0.02, -0.01, 0.05);
    let mut pose = start_pose();
    // Start-up: the first sends connect the ports; the first frame acquires.
    for _ in 0..5 {
        bench.send_screw(&screw);
        bench.publish_frame(&pose);
        bench.track_one();
    }
    for k in 0..50 {
        pose = exp_twist(&screw, PERIOD_NS as f64 * 1e-9).inverse() * pose;
        bench.send_screw(&screw);
        bench.publish_frame(&pose);
        // The whole wake-up: sleep, drain, receive screw and frame, track, publish features
        // and pose.
        let (step, count, bytes) = counting_bytes(|| bench.process.step(&bench.shutdown).unwrap());
        assert_eq!(step, Step::Handled { frames: 1 }, "frame {k}");
        // Exactly iceoryx2's loan state (48 bytes) of each of the two published samples
        // (iceoryx2-0.10.0 src/port/details/chunk_mut_shared_state.rs:102); nothing else.
        assert_eq!((count, bytes), (2, 96), "frame {k}");
        let features = *bench.features.subscriber.receive().unwrap().unwrap();
        assert_eq!(features.stamp.sequence, bench.sequence);
        assert_eq!(
            TrackingState::from_code(features.tracking_state),
            Some(TrackingState::Tracking)
        );
        drop(bench.poses.subscriber.receive().unwrap().unwrap());
    }
}

#[test]
fn a_wake_up_that_drains_queued_frames_beats_once_per_frame() {
    // Three frames queued before the tracker wakes (it was busy): the wake-up drains them, and
    // the loop's heartbeat advances with each frame, so that a long drain (a tracker slower
    // than its camera) is not taken for a stalled loop by the watchdog.
    let mut bench = Bench::new(&unique_name("tracker", "drain-beats"));
    let pose = start_pose();
    for _ in 0..3 {
        bench.publish_frame(&pose);
    }
    let beats = std::cell::Cell::new(0u32);
    let mut tracked = 0;
    for _ in 0..100 {
        match bench
            .process
            .step_beating(&bench.shutdown, &|| beats.set(beats.get() + 1))
            .unwrap()
        {
            Step::Handled { frames } => {
                tracked += frames;
                if tracked >= 3 {
                    break;
                }
            }
            Step::DeadlinePassed => {}
            Step::Shutdown => panic!("shut down"),
        }
    }
    assert_eq!(tracked, 3, "frames tracked");
    assert_eq!(beats.get(), 3, "one beat per frame received");
    assert_eq!(bench.process.stats().processed, 3);
}
