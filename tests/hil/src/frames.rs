//! The subscriber side of the camera-process tests (host and guest): runs a camera
//! process and consumes its frames over iceoryx2 the way a tracker does — asleep in a
//! WaitSet until the frame event or a deadline, draining the subscriber on every wake.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use vservo_messages::{
    FrameHeader, Services, Shutdown, Wake, monotonic_now_ns, open_node, wait, waitset,
};

use crate::is_in_shared_memory;

/// What the consumer saw of one frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReceivedFrame {
    pub header: FrameHeader,
    pub payload_len: usize,
    /// The payload was read in place from a /dev/shm mapping (zero copy).
    pub in_shared_memory: bool,
    /// Result of the caller's pixel check.
    pub pixels_ok: bool,
    /// When this consumer had the frame (CLOCK_MONOTONIC, ns).
    pub received_time_ns: u64,
}

/// Everything a run produced.
#[derive(Debug)]
pub struct CameraRun {
    pub frames: Vec<ReceivedFrame>,
    /// WaitSet wake-ups with frame notifications.
    pub notified_wakes: u64,
    /// Waits that ended at the consumer's deadline without a frame, each as the number of
    /// frames received before it (0: before the first, `frames.len()`: after the last).
    pub deadlines_passed: Vec<usize>,
    pub status: ExitStatus,
    pub stdout: String,
    pub stderr: String,
}

impl CameraRun {
    /// Median and maximum of capture → publish and publish → received (µs), printed by the
    /// tests as a measurement (never asserted: timing on shared machines is not a test).
    pub fn latency_report(&self) -> String {
        let percentiles = |mut values: Vec<i64>| {
            values.sort_unstable();
            match values.len() {
                0 => (0, 0),
                n => (values[n / 2], values[n - 1]),
            }
        };
        let to_us = |ns: i64| ns / 1_000;
        let publish = percentiles(
            self.frames
                .iter()
                .map(|f| {
                    to_us(f.header.publish_time_ns as i64 - f.header.stamp.capture_time_ns as i64)
                })
                .collect(),
        );
        let receive = percentiles(
            self.frames
                .iter()
                .map(|f| to_us(f.received_time_ns as i64 - f.header.publish_time_ns as i64))
                .collect(),
        );
        format!(
            "{} frames: capture->publish median {} us, max {} us; publish->received median {} us, max {} us",
            self.frames.len(),
            publish.0,
            publish.1,
            receive.0,
            receive.1
        )
    }

    /// Deadlines that passed between the first and the last frame: stalls of the stream.
    pub fn stalls_while_streaming(&self) -> usize {
        self.deadlines_passed
            .iter()
            .filter(|&&before| before > 0 && before < self.frames.len())
            .count()
    }
}

/// When to stop the camera with SIGTERM.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// Let it end by itself (end of a recorded sequence).
    AtEnd,
    /// SIGTERM after this many frames.
    AfterFrames(usize),
}

/// The `vservo-camera` binary next to the running test binary (target/<profile>/).
pub fn camera_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test binary in target/<profile>/deps");
    profile_dir.join("vservo-camera")
}

fn wait_with_timeout(mut child: Child, patience: Duration) -> (ExitStatus, String, String) {
    let mut stdout = child.stdout.take().expect("piped stdout");
    let mut stderr = child.stderr.take().expect("piped stderr");
    let pid = child.id();
    let (sender, receiver) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = sender.send(child.wait());
    });
    let status = match receiver.recv_timeout(patience) {
        Ok(status) => status.expect("wait for the camera"),
        Err(_) => {
            // SAFETY: kill(2) on the child we started.
            unsafe { libc::kill(pid as i32, libc::SIGKILL) };
            panic!("the camera process did not exit within {patience:?}");
        }
    };
    let (mut out, mut err) = (String::new(), String::new());
    let _ = stdout.read_to_string(&mut out);
    let _ = stderr.read_to_string(&mut err);
    (status, out, err)
}

/// Subscribes to the frames of `namespace`, starts `camera` (which must wait for one
/// subscriber), and consumes until the camera exits, `stop` asks for SIGTERM, or
/// `patience` passes (a broken run, never a timing assertion). `check` judges each payload.
pub fn run_camera(
    namespace: &str,
    mut camera: Command,
    deadline: Duration,
    stop: Stop,
    patience: Duration,
    mut check: impl FnMut(&FrameHeader, &[u8]) -> bool,
) -> CameraRun {
    let (node, _) = open_node("camera-test-consumer").expect("consumer node");
    let services = Services::new(&node, namespace);
    let frames = services.frames().expect("frame service");
    let inlet = frames.inlet().expect("frame subscriber");
    let shutdown = Shutdown::install().expect("signal handlers");
    let waitset = waitset().expect("waitset");
    let _frames_guard = waitset.attach_notification(&inlet.listener).unwrap();
    let _signal_guard = waitset.attach_notification(&shutdown).unwrap();

    let mut child = camera
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start vservo-camera");
    let pid = child.id();
    let start = Instant::now();
    let mut run = CameraRun {
        frames: Vec::new(),
        notified_wakes: 0,
        deadlines_passed: Vec::new(),
        status: ExitStatus::default(),
        stdout: String::new(),
        stderr: String::new(),
    };
    let mut terminated = false;
    loop {
        assert!(
            start.elapsed() < patience,
            "no end after {patience:?}: {} frames",
            run.frames.len()
        );
        match wait(&waitset, &[&inlet.listener], &shutdown, deadline).expect("wait") {
            Wake::Notified(_) => {
                run.notified_wakes += 1;
                while let Some(sample) = inlet.subscriber.receive().expect("receive") {
                    let header = *sample.user_header();
                    let payload = sample.payload();
                    run.frames.push(ReceivedFrame {
                        header,
                        payload_len: payload.len(),
                        in_shared_memory: is_in_shared_memory(payload.as_ptr() as usize),
                        pixels_ok: check(&header, payload),
                        received_time_ns: monotonic_now_ns(),
                    });
                }
            }
            Wake::DeadlinePassed => run.deadlines_passed.push(run.frames.len()),
            Wake::Shutdown => panic!("the test itself was interrupted"),
        }
        if let Stop::AfterFrames(count) = stop
            && !terminated
            && run.frames.len() >= count
        {
            // SAFETY: kill(2) on the child we started.
            unsafe { libc::kill(pid as i32, libc::SIGTERM) };
            terminated = true;
        }
        if child.try_wait().expect("child status").is_some() {
            break;
        }
    }
    // Frames sent just before the exit.
    while let Some(sample) = inlet.subscriber.receive().expect("receive") {
        let header = *sample.user_header();
        let payload = sample.payload();
        run.frames.push(ReceivedFrame {
            header,
            payload_len: payload.len(),
            in_shared_memory: is_in_shared_memory(payload.as_ptr() as usize),
            pixels_ok: check(&header, payload),
            received_time_ns: monotonic_now_ns(),
        });
    }
    let (status, stdout, stderr) = wait_with_timeout(child, Duration::from_secs(10));
    run.status = status;
    run.stdout = stdout;
    run.stderr = stderr;
    run
}

/// The counters the camera printed: (published, dropped, stalls). Either camera binary:
/// `vservo-camera` or the simulated cell's `vservo-sim-camera`.
pub fn camera_counters(stdout: &str) -> Option<(u64, u64, u64)> {
    let line = stdout.lines().find(|line| {
        line.starts_with("vservo-camera: published")
            || line.starts_with("vservo-sim-camera: published")
    })?;
    let numbers: Vec<u64> = line
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|word| word.parse().ok())
        .collect();
    match numbers[..] {
        [published, dropped, stalls] => Some((published, dropped, stalls)),
        _ => None,
    }
}
