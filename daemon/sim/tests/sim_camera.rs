//! The `sim` frame source: a truth publisher in this test and the source render frames whose
//! holes are where the camera model projects them, on the source's own timer, without heap
//! use per frame; no truth, or a truth older than the stall time-out, is a stall. Then the
//! simulated cell's camera process, `vservo-sim-camera` (the camera process with this source
//! plugged in), publishes such frames to another process.

use std::mem::MaybeUninit;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector2, Vector6};
use vservo_camera::{CameraError, FrameSource, PixelFormat};
use vservo_camera_driver::{DriverConfig, SourceConfig};
use vservo_hil_tests::frames::{Stop, camera_counters, run_camera};
use vservo_math::camera::Camera;
use vservo_math::pose::isometry_from_pose_vector;
use vservo_messages::{Outlet, Services, SimTruth, SourceKind, monotonic_now_ns, open_node};
use vservo_sim::camera::{RenderedCamera, SimSource, object_in_camera};
use vservo_sim::scene::Scene;
use vservo_test_support::{CountingAllocator, counting};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const PATIENCE: Duration = Duration::from_secs(60);

fn scene_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cells/sim-a465.toml")
}

fn scene() -> Scene {
    Scene::load(&scene_path()).unwrap()
}

fn namespace(test: &str) -> String {
    format!("vservo-test-{}-sim-{test}", std::process::id())
}

fn pose(w: [f64; 6]) -> Isometry3<f64> {
    isometry_from_pose_vector(&Vector6::from_row_slice(&w))
}

fn truth(sequence: u64, pose: &Isometry3<f64>) -> SimTruth {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    SimTruth {
        sequence,
        time_ns: monotonic_now_ns(),
        object_in_camera: [t.x, t.y, t.z, q.i, q.j, q.k, q.w],
        ..SimTruth::default()
    }
}

fn publish(outlet: &Outlet<SimTruth, ()>, sequence: u64, pose: &Isometry3<f64>) {
    outlet.send_copy(truth(sequence, pose)).unwrap();
}

/// Where the camera model puts each hole's centre (distorted pixels).
fn projected_holes(scene: &Scene, pose: &Isometry3<f64>) -> Vec<Vector2<f64>> {
    scene
        .holes
        .iter()
        .map(|hole| {
            let p = pose * hole.centre;
            pixel(&scene.camera, p.x / p.z, p.y / p.z)
        })
        .collect()
}

fn pixel(camera: &Camera, x: f64, y: f64) -> Vector2<f64> {
    camera.pixel_from_normalised(&Vector2::new(x, y)).coords
}

/// Darkness-weighted centroid of the pixels below `threshold` within `half` px of `around`.
fn dark_centroid(frame: &[u8], width: usize, around: Vector2<f64>, half: f64) -> Vector2<f64> {
    let threshold = 110.0;
    let height = frame.len() / width;
    let (mut sum, mut su, mut sv) = (0.0, 0.0, 0.0);
    let (u0, u1) = (
        (around.x - half).max(0.0) as usize,
        ((around.x + half) as usize).min(width - 1),
    );
    let (v0, v1) = (
        (around.y - half).max(0.0) as usize,
        ((around.y + half) as usize).min(height - 1),
    );
    for v in v0..=v1 {
        for u in u0..=u1 {
            let darkness = threshold - f64::from(frame[v * width + u]);
            if darkness > 0.0 {
                sum += darkness;
                su += darkness * u as f64;
                sv += darkness * v as f64;
            }
        }
    }
    assert!(sum > 0.0, "no dark blob near {around:?}");
    Vector2::new(su / sum, sv / sum)
}

/// How far (px) the worst rendered hole is from where the camera model projects it.
fn largest_hole_error(scene: &Scene, pose: &Isometry3<f64>, frame: &[u8]) -> f64 {
    let width = scene.resolution()[0] as usize;
    projected_holes(scene, pose)
        .into_iter()
        .map(|expected| (dark_centroid(frame, width, expected, 25.0) - expected).norm())
        .fold(0.0, f64::max)
}

fn assert_holes_where_projected(scene: &Scene, pose: &Isometry3<f64>, frame: &[u8]) {
    let error = largest_hole_error(scene, pose, frame);
    assert!(
        error < 0.5,
        "a hole is rendered {error:.3} px from where {pose:?} projects it"
    );
}

#[test]
fn the_shipped_sim_camera_config_loads_with_the_rendered_source() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/camera-sim.toml");
    let shipped = vservo_runtime::Overrides::default();
    let config = DriverConfig::load(&path, &shipped, Some(&RenderedCamera)).unwrap();
    assert_eq!(
        config.source,
        SourceConfig::Sim {
            frames_per_second: 100,
        }
    );
    assert_eq!(Scene::of_cell(&config.cell).unwrap(), scene());
    // A bad look of the cell is refused by the rendered source, naming it.
    let bad_look = vservo_runtime::Overrides {
        cell: None,
        set: vec!["cell.sim.render.hole_albedo=3.0".parse().unwrap()],
    };
    let error = DriverConfig::load(&path, &bad_look, Some(&RenderedCamera))
        .unwrap_err()
        .to_string();
    assert!(error.contains("sim.render.hole_albedo"), "{error}");
}

#[test]
fn truth_quaternions_are_read_as_i_j_k_w() {
    let pose = pose([1.0, -2.0, 30.0, 0.3, -0.2, 0.1]);
    let back = object_in_camera(&truth(1, &pose));
    assert!((back.translation.vector - pose.translation.vector).norm() < 1e-12);
    assert!(back.rotation.angle_to(&pose.rotation) < 1e-12);
}

#[test]
fn rendered_holes_are_where_the_camera_model_projects_the_truth() {
    let scene = scene();
    let (node, _) = open_node("sim-source-test").unwrap();
    let services = Services::new(&node, &namespace("projection"));
    let mut source = SimSource::open(&services, &scene, 100, Duration::from_millis(200)).unwrap();
    let outlet = services.sim_truth().unwrap().outlet().unwrap();
    let format = source.format();
    assert_eq!(
        (format.width, format.height, format.stride),
        (640, 480, 640)
    );
    assert_eq!(format.pixel_format, PixelFormat::Grey);
    assert_eq!(format.frame_interval, (1, 100));
    let mut buffer = vec![MaybeUninit::<u8>::uninit(); 640 * 480];

    let poses = [
        pose([0.0, 0.0, 30.0, 0.0, 0.0, 0.0]),
        pose([2.0, -1.5, 28.0, 0.2, 0.15, -0.1]),
        pose([-3.0, 2.0, 35.0, -0.3, -0.1, 0.25]),
    ];
    let mut stamps = Vec::new();
    let mut sequences = Vec::new();
    for (k, pose) in poses.iter().cycle().take(30).enumerate() {
        publish(&outlet, k as u64, pose);
        // After start-up (the first frame connects to the truth publisher) nothing is
        // allocated per frame: not the tick, not the truth, not the rendering.
        let called = monotonic_now_ns();
        let (result, allocations) = counting(|| {
            source
                .next_frame_into(Duration::from_secs(1), &mut buffer)
                .map(|(info, frame)| (info, frame.as_ptr()))
        });
        let (info, start) = result.unwrap();
        let returned = monotonic_now_ns();
        let stamp = info.timestamp.as_nanos() as u64;
        assert!(
            (called..=returned).contains(&stamp),
            "frame {k} stamped outside its call"
        );
        assert_eq!(start, buffer.as_ptr().cast(), "rendered elsewhere");
        if k > 0 {
            assert_eq!(allocations, 0, "frame {k} allocated");
        }
        // SAFETY: next_frame_into initialised all 640×480 bytes.
        let frame: Vec<u8> = buffer.iter().map(|b| unsafe { b.assume_init() }).collect();
        assert_holes_where_projected(&scene, pose, &frame);
        stamps.push(info.timestamp.as_nanos() as u64);
        sequences.push(info.sequence);
    }
    // Sequence numbers count the source's ticks (a tick this slow consumer missed is a gap);
    // capture times are CLOCK_MONOTONIC at render, inside the call: on the tick, or later by
    // up to a period when the call came late (missed ticks are skipped), so the stamps follow
    // the tick count to within that lateness (2 periods: slack for preemption on a loaded
    // machine) and the one-time phase shift that puts the ticks in step with the truths' clock
    // (less than a period).
    assert!(
        sequences.windows(2).all(|pair| pair[1] > pair[0]),
        "{sequences:?}"
    );
    for k in 1..stamps.len() {
        let ticks = f64::from(sequences[k] - sequences[0]) * 10e6;
        let elapsed = (stamps[k] - stamps[0]) as f64;
        assert!(
            (elapsed - ticks).abs() < 30e6,
            "frame {k}: {elapsed} ns after the first, {ticks} ns of ticks"
        );
    }
    assert!(*stamps.last().unwrap() <= monotonic_now_ns());
}

/// The cell's pose in period `sequence`: steps of 0.3 cm (≈ 5 px) so that neighbouring periods
/// look different.
fn cell_pose(sequence: u64) -> Isometry3<f64> {
    pose([0.3 * (sequence % 4) as f64, 0.0, 30.0, 0.0, 0.0, 0.0])
}

#[test]
fn frames_are_in_step_with_the_cell_and_rendered_ahead_of_their_tick() {
    let scene = scene();
    // The cell period: 10 ms as shipped, or longer where rendering is slow (a debug build
    // in the TCG guest), so that a frame can be rendered ahead at all: 20 renders long.
    let mut renderer = scene.renderer().unwrap();
    let mut scratch = vec![0; 640 * 480];
    let started = Instant::now();
    for _ in 0..3 {
        renderer
            .render(&cell_pose(0), &[], &mut scratch, 640)
            .unwrap();
    }
    let render_ns = started.elapsed().as_nanos() as u64 / 3;
    let frames_per_second = (1_000_000_000 / (20 * render_ns).max(1)).clamp(1, 100) as u32;
    let period_ns = 1_000_000_000 / u64::from(frames_per_second);
    let (node, _) = open_node("sim-source-test").unwrap();
    let services = Services::new(&node, &namespace("ahead"));
    let stall = Duration::from_nanos(20 * period_ns);
    let mut source = SimSource::open(&services, &scene, frames_per_second, stall).unwrap();

    // The cell: a truth per period on absolute deadlines, stamped with the period's start as
    // the cell does, a different pose each period.
    let running = Arc::new(AtomicBool::new(true));
    let start_ns = monotonic_now_ns();
    // (sequence, when its send returned) of every truth the cell sent.
    let sent = Arc::new(Mutex::new(Vec::new()));
    let cell = {
        let running = Arc::clone(&running);
        let sent = Arc::clone(&sent);
        let namespace = namespace("ahead");
        std::thread::spawn(move || {
            let (node, _) = open_node("sim-source-test-cell").unwrap();
            let services = Services::new(&node, &namespace);
            let outlet = services.sim_truth().unwrap().outlet().unwrap();
            let mut sequence = 0;
            while running.load(Ordering::SeqCst) {
                let deadline = start_ns + sequence * period_ns;
                let now = monotonic_now_ns();
                if deadline > now {
                    std::thread::sleep(Duration::from_nanos(deadline - now));
                }
                let mut truth = truth(sequence, &cell_pose(sequence));
                truth.time_ns = deadline;
                outlet.send_copy(truth).unwrap();
                sent.lock().unwrap().push((sequence, monotonic_now_ns()));
                sequence += 1;
            }
        })
    };

    let mut buffer = vec![MaybeUninit::<u8>::uninit(); 640 * 480];
    let (mut in_step, mut shown_ahead) = (0, 0);
    let frames = 40;
    for k in 0..frames {
        let before = source.render_counts();
        let (info, _) = source.next_frame_into(stall, &mut buffer).unwrap();
        let ahead = source.render_counts().ahead > before.ahead;
        let stamp = info.timestamp.as_nanos() as u64;
        // Where in the cell's period the frame's exposure falls.
        let phase = (stamp - start_ns) % period_ns;
        // SAFETY: next_frame_into initialised all 640×480 bytes.
        let frame: Vec<u8> = buffer.iter().map(|b| unsafe { b.assume_init() }).collect();
        if k < 5 {
            continue; // before the phase is locked (two truths are needed)
        }
        // Half a period after the cell's tick, but for a wake-up delayed on a loaded machine.
        if (period_ns * 45 / 100..period_ns * 80 / 100).contains(&phase) {
            in_step += 1;
        }
        // The frame shows the scene at its exposure: the newest truth sent by then — or the
        // one before (sent, not yet taken) or after (taken while its send was returning).
        if ahead {
            shown_ahead += 1;
        }
        let newest_sent = sent
            .lock()
            .unwrap()
            .iter()
            .rev()
            .find(|(_, sent_ns)| *sent_ns <= stamp)
            .map_or(0, |(sequence, _)| *sequence);
        let candidates = [newest_sent.saturating_sub(1), newest_sent, newest_sent + 1];
        assert!(
            candidates
                .iter()
                .any(|c| largest_hole_error(&scene, &cell_pose(*c), &frame) < 0.5),
            "frame {k} (rendered ahead: {ahead}) shows none of the truths {candidates:?}"
        );
    }
    running.store(false, Ordering::SeqCst);
    cell.join().unwrap();
    let counts = source.render_counts();
    assert_eq!(counts.ahead + counts.at_tick, frames);
    // The cell's truth comes half a period before the tick: the render is done by then, but
    // for a preempted test thread or cell.
    let checked = frames - 5;
    assert!(
        in_step >= checked * 4 / 5,
        "only {in_step} of {checked} frames exposed half a cell period into it"
    );
    assert!(
        shown_ahead >= checked / 2,
        "only {shown_ahead} of {checked} frames rendered ahead ({counts:?})"
    );
}

#[test]
fn no_truth_or_stale_truth_is_a_stall_not_a_frame() {
    let scene = scene();
    let (node, _) = open_node("sim-source-test").unwrap();
    let services = Services::new(&node, &namespace("stall"));
    let stall_timeout = Duration::from_millis(300);
    let mut source = SimSource::open(&services, &scene, 100, stall_timeout).unwrap();
    let outlet = services.sim_truth().unwrap().outlet().unwrap();

    // No truth yet: a stall after the caller's time-out.
    let start = Instant::now();
    let result = source.next_frame(Duration::from_millis(50));
    assert!(matches!(result, Err(CameraError::Timeout(_))), "{result:?}");
    assert!(start.elapsed() >= Duration::from_millis(50));

    // One truth: rendered again on every tick while it is younger than the stall time-out
    // (the scene is still there), then no more frames.
    let still = pose([0.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
    let published_ns = monotonic_now_ns();
    let published = Instant::now();
    publish(&outlet, 1, &still);
    let mut frames = 0;
    loop {
        match source.next_frame(Duration::from_millis(30)) {
            Ok(frame) => {
                // Rendered (stamped) no later than the stall time-out after the truth arrived
                // at the source, which takes it on its first tick after the publish.
                let age = frame.timestamp - Duration::from_nanos(published_ns);
                assert!(
                    age <= stall_timeout + Duration::from_millis(20),
                    "rendered a {age:?} old truth"
                );
                assert_holes_where_projected(&scene, &still, frame.luma);
                frames += 1;
            }
            Err(CameraError::Timeout(_)) => break,
            Err(other) => panic!("{other}"),
        }
        assert!(published.elapsed() < PATIENCE);
    }
    assert!(frames >= 2, "{frames} frames from one fresh truth");
    assert!(published.elapsed() >= stall_timeout);
    // Stale stays stale: still no frame.
    assert!(matches!(
        source.next_frame(Duration::from_millis(30)),
        Err(CameraError::Timeout(_))
    ));
    // A new truth resumes the frames at once.
    publish(&outlet, 2, &still);
    assert!(source.next_frame(Duration::from_millis(100)).is_ok());
}

#[test]
fn the_camera_process_publishes_rendered_frames() {
    let namespace = namespace("process");
    let scratch = std::env::temp_dir().join(format!("vservo-sim-camera-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).unwrap();
    let config = scratch.join("camera.toml");
    std::fs::write(
        &config,
        format!(
            r#"
cell = {:?}

[service]
namespace = "not-this-one"
wait_for_subscribers = 1

[source]
kind = "sim"
stall_timeout_ms = 200

[sim]
frames_per_second = 100
"#,
            scene_path()
        ),
    )
    .unwrap();

    // The cell: truth at 100 Hz from another thread, until the test ends.
    let running = Arc::new(AtomicBool::new(true));
    let cell = {
        let running = Arc::clone(&running);
        let namespace = namespace.clone();
        std::thread::spawn(move || {
            let (node, _) = open_node("sim-source-test-cell").unwrap();
            let services = Services::new(&node, &namespace);
            let outlet = services.sim_truth().unwrap().outlet().unwrap();
            let still = pose([1.0, -0.5, 30.0, 0.1, -0.05, 0.2]);
            let mut sequence = 0;
            while running.load(Ordering::SeqCst) {
                publish(&outlet, sequence, &still);
                sequence += 1;
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };

    let scene = scene();
    let still = pose([1.0, -0.5, 30.0, 0.1, -0.05, 0.2]);
    let mut camera = Command::new(env!("CARGO_BIN_EXE_vservo-sim-camera"));
    camera
        .arg("--config")
        .arg(&config)
        .args(["--namespace", &namespace]);
    let run = run_camera(
        &namespace,
        camera,
        Duration::from_secs(2),
        Stop::AfterFrames(20),
        PATIENCE,
        |header, payload| {
            assert_eq!(
                (header.width, header.height, header.stride),
                (640, 480, 640)
            );
            assert_holes_where_projected(&scene, &still, payload);
            true
        },
    );
    running.store(false, Ordering::SeqCst);
    cell.join().unwrap();
    let _ = std::fs::remove_dir_all(&scratch);
    assert!(run.status.success(), "camera failed: {}", run.stderr);
    eprintln!("measured: {}", run.latency_report());
    assert!(run.frames.len() >= 20);
    for (k, frame) in run.frames.iter().enumerate() {
        assert_eq!(
            SourceKind::from_code(frame.header.source_kind),
            Some(SourceKind::Sim)
        );
        assert!(frame.in_shared_memory && frame.pixels_ok, "frame {k}");
        assert!(frame.header.publish_time_ns >= frame.header.stamp.capture_time_ns);
    }
    let (published, _, _) =
        camera_counters(&run.stdout).unwrap_or_else(|| panic!("{}", run.stdout));
    assert_eq!(published, run.frames.len() as u64);
}

#[test]
fn the_camera_process_reports_a_stall_when_the_cell_stops() {
    let namespace = namespace("process-stall");
    let scratch =
        std::env::temp_dir().join(format!("vservo-sim-camera-stall-{}", std::process::id()));
    std::fs::create_dir_all(&scratch).unwrap();
    let config = scratch.join("camera.toml");
    std::fs::write(
        &config,
        format!(
            "cell = {:?}\n[service]\n[source]\nkind = \"sim\"\nstall_timeout_ms = 100\n[sim]\n",
            scene_path()
        ),
    )
    .unwrap();
    let mut camera = Command::new(env!("CARGO_BIN_EXE_vservo-sim-camera"))
        .arg("--config")
        .arg(&config)
        .args(["--namespace", &namespace])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The cell publishes for a while, then stops (as if it died).
    let (node, _) = open_node("sim-source-test-cell").unwrap();
    let services = Services::new(&node, &namespace);
    let truth = services.sim_truth().unwrap();
    let outlet = truth.outlet().unwrap();
    // History 0: truths sent before the camera subscribed are never seen (a loaded machine
    // may take a while to start it).
    let start = Instant::now();
    while truth.subscribers() == 0 {
        assert!(start.elapsed() < PATIENCE, "the camera never subscribed");
        std::thread::sleep(Duration::from_millis(10));
    }
    let still = pose([0.0, 0.0, 30.0, 0.0, 0.0, 0.0]);
    for sequence in 0..30 {
        publish(&outlet, sequence, &still);
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(800));
    // SAFETY: kill(2) on the child we started.
    unsafe { libc::kill(camera.id() as i32, libc::SIGTERM) };
    let start = Instant::now();
    let status = loop {
        if let Some(status) = camera.try_wait().unwrap() {
            break status;
        }
        assert!(start.elapsed() < PATIENCE, "the camera did not stop");
        std::thread::sleep(Duration::from_millis(20));
    };
    let output = camera.wait_with_output().unwrap();
    let _ = std::fs::remove_dir_all(&scratch);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(status.success(), "{stderr}");
    let (published, _, stalls) = camera_counters(&stdout).unwrap_or_else(|| panic!("{stdout}"));
    // Frames while the truth came (and up to the stall time-out after), then stalls: 800 ms
    // without truth at a 100 ms time-out.
    assert!(published > 0, "{stdout}");
    assert!(stalls >= 3, "{stdout}");
    assert!(stderr.contains("camera stall"), "{stderr}");
}
