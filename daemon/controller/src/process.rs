//! The controller process as a library (the `vservo-controller` binary is a thin wrapper; the
//! tests run the same code): subscribe to FEATURES, POSE and JOINT_STATES, serve OPERATOR,
//! sleep in one WaitSet (no polling) with the stale deadline as time-out, run one controller
//! step per frame whose features and pose both arrived, and publish the set point, then the
//! commanded camera screw.

use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use vservo_messages::{
    ControllerState, MessageError, PoseEstimate, Services, Shutdown, TrackedFeatures, Wake,
    monotonic_now_ns, open_node, wait, waitset,
};

use vservo_runtime::{SupervisionError, Supervisor, apply_realtime};

use crate::controller::state_name;
use crate::{Controller, ControllerConfig, Output};

/// Errors that end the controller process.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error(transparent)]
    Supervision(#[from] SupervisionError),
}

/// What the status line shows: stored by the loop (relaxed atomics, no allocation), read by
/// the status thread.
#[derive(Debug, Default)]
struct Shown {
    state: AtomicU32,
    frames: AtomicU64,
    faults: AtomicU64,
}

fn status_line(shown: &Shown, rate_hz: f64) -> String {
    let state = ControllerState::from_code(shown.state.load(Ordering::Relaxed))
        .unwrap_or(ControllerState::Idle);
    format!(
        "{}; loop {rate_hz:.0} Hz; {} frames stepped; {} faults",
        state_name(state),
        shown.frames.load(Ordering::Relaxed),
        shown.faults.load(Ordering::Relaxed)
    )
}

/// What the process did, printed on exit.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct ProcessStats {
    /// Frames stepped (features and pose of the same frame).
    pub frames: u64,
    /// Set points published (frames and stop ramps on the timer).
    pub setpoints: u64,
    /// Operator requests answered.
    pub requests: u64,
    /// Frames skipped because features and pose of that frame did not both arrive.
    pub unpaired: u64,
}

impl std::fmt::Display for ProcessStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "stepped {} frames, published {} set points, answered {} requests, unpaired {}",
            self.frames, self.setpoints, self.requests, self.unpaired
        )
    }
}

fn wait_error(source: impl std::error::Error + Send + Sync + 'static) -> MessageError {
    MessageError::Wait(Box::new(source))
}

/// The whole process: real-time options, node, services, then one step per frame until
/// SIGTERM/SIGINT.
pub fn run(config: &ControllerConfig, shutdown: &Shutdown) -> Result<ProcessStats, ProcessError> {
    let mut supervisor = Supervisor::start()?;
    apply_realtime(&config.realtime);
    let mut controller = Controller::new(config.clone());
    controller.start();
    let (node, cleaned) = open_node(&config.node_name)?;
    if cleaned > 0 {
        tracing::info!(cleaned, "removed the resources of dead iceoryx2 nodes");
    }
    let services = Services::new(&node, &config.namespace);
    let features_stream = services.features()?;
    let pose_stream = services.pose()?;
    let joints_stream = services.joint_states()?;
    let features = features_stream.inlet()?;
    let poses = pose_stream.inlet()?;
    let joints = joints_stream.inlet()?;
    let setpoints = services.joint_setpoints()?.outlet()?;
    let camera_velocity = services.camera_velocity()?.outlet()?;
    let operator = services.operator()?.server()?;

    let waitset = waitset()?;
    let _guards = [
        waitset
            .attach_notification(&features.listener)
            .map_err(wait_error)?,
        waitset
            .attach_notification(&poses.listener)
            .map_err(wait_error)?,
        waitset
            .attach_notification(&joints.listener)
            .map_err(wait_error)?,
        waitset
            .attach_notification(&operator.listener)
            .map_err(wait_error)?,
        waitset.attach_notification(shutdown).map_err(wait_error)?,
    ];
    let listeners = [
        &features.listener,
        &poses.listener,
        &joints.listener,
        &operator.listener,
    ];
    tracing::info!(
        namespace = %config.namespace,
        robot = %config.robot_name,
        law = controller.law().name(),
        setpoints = setpoints.service(),
        "controller ready"
    );
    let shown = Arc::new(Shown::default());
    shown
        .state
        .store(controller.state() as u32, Ordering::Relaxed);
    {
        let shown = shown.clone();
        supervisor.ready(
            &format!(
                "{}; law {}; namespace {}",
                state_name(controller.state()),
                controller.law().name(),
                config.namespace
            ),
            Box::new(move |rate| status_line(&shown, rate)),
        );
    }

    let publish = |output: &Output, controller: &mut Controller| -> Result<(), MessageError> {
        let mut setpoint = output.setpoint;
        let mut screw = output.camera_velocity;
        setpoint.publish_time_ns = monotonic_now_ns();
        setpoints.send_copy(setpoint)?;
        controller.note_published(setpoint.publish_time_ns);
        screw.publish_time_ns = monotonic_now_ns();
        camera_velocity.send_copy(screw)?;
        Ok(())
    };

    let mut stats = ProcessStats::default();
    let mut newest_features: Option<TrackedFeatures> = None;
    let mut newest_pose: Option<PoseEstimate> = None;
    let mut last_stepped: Option<u64> = None;
    let mut last_state = controller.state();
    loop {
        supervisor.beat();
        let state = controller.state();
        if state != last_state {
            shown.state.store(state as u32, Ordering::Relaxed);
            if state == ControllerState::Fault {
                shown.faults.fetch_add(1, Ordering::Relaxed);
            }
            last_state = state;
        }
        shown.frames.store(stats.frames, Ordering::Relaxed);
        // The stale deadline (or the stop ramp's period) is the only reason to wake
        // without data.
        let timeout = controller.wait_timeout(monotonic_now_ns());
        match wait(&waitset, &listeners, shutdown, timeout)? {
            Wake::Shutdown => {
                supervisor.stopping();
                break;
            }
            Wake::DeadlinePassed => {
                if let Some(output) = controller.tick(monotonic_now_ns()) {
                    let output = *output;
                    publish(&output, &mut controller)?;
                    stats.setpoints += 1;
                }
                // A request whose wake-up was missed is still answered.
                stats.requests += operator.answer_pending(|request| {
                    controller.handle_request(request, monotonic_now_ns())
                })? as u64;
                continue;
            }
            Wake::Notified(activity) => {
                if activity.peer_died {
                    tracing::warn!("a publisher of the controller's inputs died");
                }
            }
        }
        while let Some(sample) = joints
            .subscriber
            .receive()
            .map_err(|e| MessageError::receive(joints_stream.name(), e))?
        {
            controller.observe_joints(sample.payload());
        }
        while let Some(sample) = features
            .subscriber
            .receive()
            .map_err(|e| MessageError::receive(features_stream.name(), e))?
        {
            newest_features = Some(*sample.payload());
        }
        while let Some(sample) = poses
            .subscriber
            .receive()
            .map_err(|e| MessageError::receive(pose_stream.name(), e))?
        {
            newest_pose = Some(*sample.payload());
        }
        if let (Some(f), Some(p)) = (&newest_features, &newest_pose) {
            let sequence = f.stamp.sequence;
            let fresh = last_stepped.is_none_or(|last| sequence > last);
            if fresh && p.stamp.sequence == sequence {
                let output = *controller.step(f, p, monotonic_now_ns());
                publish(&output, &mut controller)?;
                if let Some(last) = last_stepped {
                    stats.unpaired += sequence.saturating_sub(last + 1);
                }
                last_stepped = Some(sequence);
                stats.frames += 1;
                stats.setpoints += 1;
            }
        }
        stats.requests += operator
            .answer_pending(|request| controller.handle_request(request, monotonic_now_ns()))?
            as u64;
        // Timer-driven work (stale detection) also when data keeps waking the wait.
        if let Some(output) = controller.tick(monotonic_now_ns()) {
            let output = *output;
            publish(&output, &mut controller)?;
            stats.setpoints += 1;
        }
    }
    controller.stop();
    Ok(stats)
}
