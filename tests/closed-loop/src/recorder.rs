//! A thread with its own iceoryx2 node (nodes are not `Send`) that subscribes the cell's
//! ground truth, the camera's frame headers, the joint states and the set points of one
//! namespace and appends every sample, with the time it was received, to a shared
//! [`Record`].

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use vservo_messages::{JointStreamState, MAX_JOINTS, MessageError, Services, names, open_node};

use crate::HarnessError;

/// One `SimTruth`: the drives' actual joints and the true object pose in the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    pub received: Instant,
    pub sequence: u64,
    /// The cell cycle's deadline (CLOCK_MONOTONIC, ns).
    pub time_ns: u64,
    pub object_in_camera: Isometry3<f64>,
    pub joints: [f64; MAX_JOINTS],
}

/// The header of one camera frame (the pixels are not read).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameSample {
    pub received: Instant,
    /// The camera's sequence number: a tick the source skipped leaves a gap.
    pub sequence: u64,
    pub capture_time_ns: u64,
    /// Frames the source dropped since the previous published one.
    pub dropped_before: u32,
}

/// One `JointState` of the joint driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    pub received: Instant,
    pub sample_time_ns: u64,
    /// The driver's bus cycle, and the cycle that wrote the last set point (0: none yet).
    pub cycle: u64,
    pub applied_cycle: u64,
    pub stream: Option<JointStreamState>,
    pub positions: [f64; MAX_JOINTS],
    /// The driver's count of cycles whose exchange with the drives did not finish in time.
    pub missed_cycles: u64,
    /// Fault bits of the drives (CiA 402 error register and vservo limits), ORed.
    pub fault_bits: u32,
}

/// One `JointSetpoint` of the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointSample {
    pub received: Instant,
    pub sequence: u64,
    /// The camera frame it was computed from.
    pub frame_sequence: u64,
    /// When the controller published it (CLOCK_MONOTONIC, ns).
    pub publish_time_ns: u64,
    pub increments: [f64; MAX_JOINTS],
}

/// Everything received so far, in order of arrival.
#[derive(Debug, Default, Clone)]
pub struct Record {
    pub truths: Vec<TruthSample>,
    pub frames: Vec<FrameSample>,
    pub states: Vec<StateSample>,
    pub setpoints: Vec<SetpointSample>,
}

impl Record {
    pub fn last_truth(&self) -> Option<&TruthSample> {
        self.truths.last()
    }

    /// Truths received at or after `since`.
    pub fn truths_since(&self, since: Instant) -> &[TruthSample] {
        let first = self.truths.partition_point(|t| t.received < since);
        &self.truths[first..]
    }

    /// Truths received at or after `since` and before `until`.
    pub fn truths_between(&self, since: Instant, until: Instant) -> &[TruthSample] {
        let truths = self.truths_since(since);
        &truths[..truths.partition_point(|t| t.received < until)]
    }

    pub fn frames_since(&self, since: Instant) -> &[FrameSample] {
        let first = self.frames.partition_point(|f| f.received < since);
        &self.frames[first..]
    }

    pub fn states_since(&self, since: Instant) -> &[StateSample] {
        let first = self.states.partition_point(|s| s.received < since);
        &self.states[first..]
    }

    /// States received at or after `since` and before `until`.
    pub fn states_between(&self, since: Instant, until: Instant) -> &[StateSample] {
        let states = self.states_since(since);
        &states[..states.partition_point(|s| s.received < until)]
    }

    pub fn setpoints_since(&self, since: Instant) -> &[SetpointSample] {
        let first = self.setpoints.partition_point(|s| s.received < since);
        &self.setpoints[first..]
    }
}

/// The recording thread.
pub struct Recorder {
    record: Arc<Mutex<Record>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<(), MessageError>>>,
}

impl Recorder {
    /// Subscribes in `namespace` (the services must exist: start it once the stack is up)
    /// and returns once subscribed.
    pub fn start(namespace: &str) -> Result<Self, HarnessError> {
        let record = Arc::new(Mutex::new(Record::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let thread = {
            let record = Arc::clone(&record);
            let stop = Arc::clone(&stop);
            let namespace = namespace.to_owned();
            std::thread::Builder::new()
                .name("closed-loop-recorder".into())
                .spawn(move || record_until(&namespace, &record, &stop, &ready_tx))
                .map_err(|error| HarnessError::Recorder(error.to_string()))?
        };
        let mut recorder = Self {
            record,
            stop,
            thread: Some(thread),
        };
        if ready_rx.recv().is_err() {
            // The thread ended before it subscribed: its result says why.
            return Err(match recorder.stop() {
                Err(error) => error,
                Ok(()) => HarnessError::Recorder("ended before subscribing".into()),
            });
        }
        Ok(recorder)
    }

    pub fn record(&self) -> Result<MutexGuard<'_, Record>, HarnessError> {
        self.record
            .lock()
            .map_err(|_| HarnessError::Recorder("poisoned".into()))
    }

    /// Ends the thread; its error if it failed.
    pub fn stop(&mut self) -> Result<(), HarnessError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(error))) => Err(error.into()),
            Some(Err(_)) => Err(HarnessError::Recorder("panicked".into())),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        let _ = self.stop();
    }
}

fn record_until(
    namespace: &str,
    record: &Mutex<Record>,
    stop: &AtomicBool,
    ready: &std::sync::mpsc::Sender<()>,
) -> Result<(), MessageError> {
    let (node, _) = open_node(&format!("recorder-{}", std::process::id()))?;
    let services = Services::new(&node, namespace);
    let truth = services.sim_truth()?.inlet()?;
    let frames = services.frames()?.inlet()?;
    let states = services.joint_states()?.inlet()?;
    let setpoints = services.joint_setpoints()?.inlet()?;
    let _ = ready.send(());
    let truth_name = services.full_name(names::SIM_TRUTH);
    let frames_name = services.full_name(names::FRAMES);
    let states_name = services.full_name(names::JOINT_STATES);
    let setpoints_name = services.full_name(names::JOINT_SETPOINTS);
    while !stop.load(Ordering::Relaxed) {
        // Received outside the lock, so a test reading the record never delays the queues.
        let mut new = Record::default();
        while let Some(sample) = truth
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(&truth_name, source))?
        {
            let t = sample.payload();
            let mut joints = [0.0; MAX_JOINTS];
            let n = (t.joint_count as usize).min(MAX_JOINTS);
            joints[..n].copy_from_slice(&t.joint_positions[..n]);
            new.truths.push(TruthSample {
                received: Instant::now(),
                sequence: t.sequence,
                time_ns: t.time_ns,
                object_in_camera: vservo_sim::cell::pose_from_array(&t.object_in_camera),
                joints,
            });
        }
        while let Some(sample) = frames
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(&frames_name, source))?
        {
            let header = sample.user_header();
            new.frames.push(FrameSample {
                received: Instant::now(),
                sequence: header.stamp.sequence,
                capture_time_ns: header.stamp.capture_time_ns,
                dropped_before: header.dropped_before,
            });
        }
        while let Some(sample) = states
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(&states_name, source))?
        {
            let s = sample.payload();
            new.states.push(StateSample {
                received: Instant::now(),
                sample_time_ns: s.sample_time_ns,
                cycle: s.cycle,
                applied_cycle: s.applied_cycle,
                stream: JointStreamState::from_code(s.stream_state),
                positions: s.positions,
                missed_cycles: s.bus.missed_cycles,
                fault_bits: s.fault_bits.iter().fold(0, |bits, b| bits | b),
            });
        }
        while let Some(sample) = setpoints
            .subscriber
            .receive()
            .map_err(|source| MessageError::receive(&setpoints_name, source))?
        {
            let s = sample.payload();
            new.setpoints.push(SetpointSample {
                received: Instant::now(),
                sequence: s.setpoint_sequence,
                frame_sequence: s.stamp.sequence,
                publish_time_ns: s.publish_time_ns,
                increments: s.increments,
            });
        }
        if let Ok(mut record) = record.lock() {
            record.truths.append(&mut new.truths);
            record.frames.append(&mut new.frames);
            record.states.append(&mut new.states);
            record.setpoints.append(&mut new.setpoints);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    Ok(())
}
