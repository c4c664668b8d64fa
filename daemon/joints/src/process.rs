//! The joint-driver process: a thin iceoryx2 shell around [`JointDriver`]. The bus cycle runs
//! on its own absolute-deadline timer at the constant `cycle_ms`, whatever the camera does:
//! at each deadline the set points that came meanwhile are taken (several are merged,
//! increments summed) and the cycle runs, so a set point reaches its first RPDO within one
//! bus period; the driver spreads it over the bus cycles of the controller's period. Every
//! cycle publishes a [`JointState`]. Stale streams and implausible set points are the
//! driver's business; on SIGTERM/SIGINT the joints come to a controlled stop first.
//! The configuration is [`ProcessConfig`] (`config/joints.toml`).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use vservo_can::{CanError, CanTransport, ErrorState, open_transport};
use vservo_messages::latency::LatencyWindow;
use vservo_messages::{
    BusStatistics, CommandServer, DrivesMode, FAULT_LATCHED, Inlet, JointSetpoint, JointState,
    JointStreamState, JointsCommand, JointsRequest, JointsResponse, MessageError, Outlet, Services,
    Shutdown, Sleeper, Stamp, Text, open_node,
};

use vservo_runtime::{ConfigFileError, SupervisionError, Supervisor, apply_realtime};

use crate::MAX_JOINTS;
use crate::clock::MonotonicClock;
use crate::config::JointsConfig;
use crate::driver::{JointDriver, JointStates, SetPoint, StreamState, Submitted};
use crate::master::{BringUpError, Fault, Master, MasterMode};
pub use crate::process_config::ProcessConfig;

/// Why the process cannot run.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The process file (`config/joints.toml`) or the cell it names.
    #[error(transparent)]
    ConfigFile(#[from] ConfigFileError),
    #[error("--namespace {namespace:?}: {problem}")]
    Namespace { namespace: String, problem: String },
    // The causes are part of the message, not `source`s: the process prints the error
    // with its chain of sources, which would repeat them.
    #[error("CAN interface {interface:?}: {error}")]
    Open { interface: String, error: CanError },
    #[error("bringing up the drives on {interface:?}: {error}")]
    BringUp {
        interface: String,
        error: BringUpError,
    },
    #[error("bus cycle: {0}")]
    Bus(#[from] CanError),
    #[error(transparent)]
    Messages(#[from] MessageError),
    #[error(transparent)]
    Supervision(#[from] SupervisionError),
}

/// Counters of one run, printed by the binary at exit.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunStats {
    pub cycles: u64,
    /// Set points taken from the subscriber.
    pub received: u64,
    /// Set points merged into a later one before their cycle (a burst: one cycle carries
    /// the sum of their increments).
    pub merged: u64,
    /// Set points refused as implausible (each stops the stream).
    pub refused: u64,
    /// Cycles of the controlled stop at shutdown.
    pub stop_cycles: u64,
    /// Every drive reached Ready to Switch On after the stop (power stage off).
    pub disabled: bool,
    /// The drives' answer times over the run (SYNC to the last TPDO).
    pub answers: crate::master::AnswerTimes,
}

impl std::fmt::Display for RunStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "cycles={} received={} merged={} refused={} stop_cycles={} disabled={}; drives answered {}",
            self.cycles,
            self.received,
            self.merged,
            self.refused,
            self.stop_cycles,
            self.disabled,
            self.answers
        )
    }
}

/// Capture → CAN-write latencies of the last [`LATENCY_WINDOW`] set points (p50/p99/max in
/// every `JointState`, without allocating per cycle).
const LATENCY_WINDOW: usize = 128;

fn stream_code(stream: StreamState) -> u32 {
    let state = match stream {
        StreamState::Waiting => JointStreamState::Waiting,
        StreamState::Fresh => JointStreamState::Fresh,
        StreamState::Holding => JointStreamState::Holding,
        StreamState::Stopped => JointStreamState::Stopped,
        StreamState::Refused => JointStreamState::Refused,
    };
    state as u32
}

fn drives_mode(mode: MasterMode, referenced: bool) -> DrivesMode {
    match mode {
        MasterMode::Standby if !referenced => DrivesMode::NotReferenced,
        MasterMode::Standby => DrivesMode::Standby,
        MasterMode::Homing => DrivesMode::Homing,
        MasterMode::Resetting => DrivesMode::Resetting,
        MasterMode::Enabling => DrivesMode::Enabling,
        MasterMode::Operational => DrivesMode::Operational,
        MasterMode::QuickStop => DrivesMode::QuickStop,
        MasterMode::Fault => DrivesMode::Fault,
        MasterMode::Disabled => DrivesMode::Disabled,
    }
}

/// The operator's command to the drives, carried out in the cycle's thread between two
/// cycles (the transitions run in the cycles that follow).
fn handle_command<T: CanTransport>(
    driver: &mut JointDriver<T>,
    request: &JointsRequest,
    stopping: bool,
) -> JointsResponse {
    let refused = |reason: &str| (false, Text::new(reason));
    let (accepted, reason) = match JointsCommand::from_code(request.command) {
        _ if stopping => refused("the joint driver is shutting down"),
        None => refused("unknown command"),
        Some(JointsCommand::Enable) => match driver.enable() {
            Ok(()) => (true, Text::default()),
            Err(error) => refused(&error.to_string()),
        },
        Some(JointsCommand::Disable) => {
            driver.disable();
            (true, Text::default())
        }
        Some(JointsCommand::Home) => match driver.home() {
            Ok(()) => (true, Text::default()),
            Err(error) => refused(&error.to_string()),
        },
        Some(JointsCommand::FaultReset) => match driver.fault_reset() {
            Ok(true) => (true, Text::default()),
            Ok(false) => refused("no fault latched"),
            Err(error) => refused(&error.to_string()),
        },
    };
    tracing::info!(
        command = request.command,
        accepted,
        reason = reason.as_str(),
        "operator command to the drives"
    );
    JointsResponse {
        accepted: u32::from(accepted),
        drives_mode: drives_mode(driver.master().mode(), driver.master().referenced()) as u32,
        reason,
    }
}

/// The latched fault in words, formatted once when it changes (a fault is rare; the cycle
/// does not allocate otherwise).
#[derive(Default)]
struct FaultText {
    fault: Option<Fault>,
    text: Text,
}

impl FaultText {
    fn update(&mut self, fault: Option<Fault>) -> Text {
        if fault != self.fault {
            self.fault = fault;
            self.text = fault.map_or_else(Text::default, |fault| Text::new(&fault.to_string()));
        }
        self.text
    }
}

fn joint_state(
    states: &JointStates,
    applied: Stamp,
    latency: &mut LatencyWindow,
    fault_text: &mut FaultText,
) -> JointState {
    let mut message = JointState {
        applied,
        sample_time_ns: states.deadline_ns,
        write_time_ns: if states.latency.count > 0 {
            applied.capture_time_ns + states.latency.last_ns
        } else {
            0
        },
        cycle: states.cycle,
        applied_cycle: states.applied_cycle.unwrap_or(0),
        count: states.joints as u32,
        stream_state: stream_code(states.stream),
        drives_mode: drives_mode(states.mode, states.referenced) as u32,
        bus: BusStatistics {
            frames_sent: states.bus.frames_sent,
            frames_received: states.bus.frames_received,
            errors: states.bus.send_errors + states.bus.emergencies,
            missed_cycles: states.bus.overruns + states.bus.incomplete_cycles,
            overruns: states.bus.overruns,
            bus_off: u32::from(states.bus.error_state == ErrorState::BusOff),
            warnings: states.bus.warnings.min(u64::from(u32::MAX)) as u32,
            dropped_frames: states.bus.dropped_frames,
            error_frames: states.bus.error_frames,
            error_state: match states.bus.error_state {
                ErrorState::Active => 0,
                ErrorState::Warning => 1,
                ErrorState::Passive => 2,
                ErrorState::BusOff => 3,
            },
            reserved: 0,
        },
        end_to_end: latency.statistics(),
        fault: fault_text.update(states.fault),
        ..JointState::default()
    };
    if let Some(refusal) = states.refusal {
        message.refused_sequence = refusal.sequence;
        message.refused_joint = refusal.joint as u32;
        message.refused_increment = refusal.increment;
        message.refused_limit = refusal.limit;
    }
    for joint in 0..states.joints.min(MAX_JOINTS) {
        message.positions[joint] = states.position[joint];
        message.statuswords[joint] = states.statusword[joint];
    }
    if let Some(fault) = states.fault {
        // A bus fault is every joint's.
        let bus = fault.reason.is_bus();
        for joint in 0..states.joints.min(MAX_JOINTS) {
            if bus || joint == fault.joint {
                message.fault_bits[joint] |= FAULT_LATCHED;
            }
        }
    }
    message
}

/// Cycles enough for every joint to ramp from its velocity limit to zero, plus margin.
fn stop_cycle_bound(config: &JointsConfig) -> u64 {
    let ramp_s = config
        .joints
        .iter()
        .map(|joint| joint.max_velocity / joint.max_acceleration)
        .fold(0.0, f64::max);
    (ramp_s / config.cycle_s()).ceil() as u64 + 10
}

/// Submits every set point waiting in the subscriber to the driver, which merges those
/// before one cycle (counted as `merged`). Returns the sequence and stamp of the newest one
/// it followed, if any.
fn take_set_points<T: CanTransport>(
    set_points: &Inlet<JointSetpoint, ()>,
    service: &str,
    driver: &mut JointDriver<T>,
    stats: &mut RunStats,
) -> Result<Option<(u64, Stamp)>, ProcessError> {
    let joints = driver.master().joints();
    let mut newest = None;
    while let Some(sample) = set_points
        .subscriber
        .receive()
        .map_err(|source| MessageError::receive(service, source))?
    {
        stats.received += 1;
        let set_point = sample.payload();
        let mut increments = [0.0; MAX_JOINTS];
        let used = (set_point.count as usize).min(joints);
        increments[..used].copy_from_slice(&set_point.increments[..used]);
        let submitted = driver.submit(SetPoint {
            sequence: set_point.setpoint_sequence,
            session: set_point.session,
            session_start_ns: set_point.session_start_ns,
            capture_time_ns: set_point.stamp.capture_time_ns,
            span_ns: set_point.period_ns,
            increments,
        });
        match submitted {
            Submitted::Ignored => continue,
            Submitted::Refused => {
                stats.refused += 1;
                continue;
            }
            Submitted::Merged => stats.merged += 1,
            Submitted::Pending => {}
        }
        newest = Some((set_point.setpoint_sequence, set_point.stamp));
    }
    Ok(newest)
}

/// Runs the cycle until `shutdown`, then stops the joints under control and returns. Each
/// cycle sleeps to its deadline, takes the set points that came meanwhile, and runs (see
/// docs/joints.md, "The bus cycle").
///
/// Restart safety: the drives wait in standby until the operator's enable on `commands`
/// (never enabled by this function), and set points of a session that began before the
/// enable are never followed. `supervisor` gets a beat per cycle and `STOPPING=1` at the
/// controlled stop; `shown` the counters of the status line.
pub fn run_driver<T: CanTransport>(
    driver: &mut JointDriver<T>,
    set_points: &Inlet<JointSetpoint, ()>,
    states_out: &Outlet<JointState, ()>,
    commands: &CommandServer<JointsRequest, JointsResponse>,
    shutdown: &Shutdown,
    supervisor: &Supervisor,
    shown: &Shown,
) -> Result<RunStats, ProcessError> {
    driver.refuse_sessions_started_before(vservo_messages::monotonic_now_ns());
    let mut stats = RunStats::default();
    let mut latency = LatencyWindow::new(LATENCY_WINDOW);
    let mut fault_text = FaultText::default();
    let mut applied = Stamp::default();
    let mut submitted: Option<(u64, Stamp)> = None;
    let stop_bound = stop_cycle_bound(driver.master().config());
    let joints = driver.master().joints();
    let set_point_service = vservo_messages::names::JOINT_SETPOINTS;
    // The listener's notifications are only drained: the timer, not the set points, runs
    // the cycle.
    let mut sleeper = Sleeper::new(shutdown);
    sleeper.attach(&set_points.listener)?;
    sleeper.attach(&commands.listener)?;
    loop {
        supervisor.beat();
        let deadline_ns = driver.await_deadline();
        let stopping = shutdown.requested();
        if stopping {
            if stats.stop_cycles == 0 {
                tracing::info!("shutdown requested: controlled stop");
                supervisor.stopping();
            }
            driver.stop();
            commands.answer_pending(|request| handle_command(driver, request, true))?;
        } else {
            sleeper.drain()?;
            commands.answer_pending(|request| handle_command(driver, request, false))?;
            if let Some(newest) =
                take_set_points(set_points, set_point_service, driver, &mut stats)?
            {
                submitted = Some(newest);
            }
        }
        let before = driver.states().latency.count;
        let states = *driver.run_cycle(deadline_ns)?;
        stats.cycles += 1;
        shown.record(&states);
        if states.latency.count > before {
            latency.record(states.latency.last_ns);
            if let Some((sequence, stamp)) = submitted
                && states.last_sequence == Some(sequence)
            {
                applied = stamp;
            }
        }
        states_out.send_copy(joint_state(&states, applied, &mut latency, &mut fault_text))?;
        if stopping {
            stats.stop_cycles += 1;
            let still = states.velocity[..joints].iter().all(|v| *v == 0.0);
            if still || stats.stop_cycles >= stop_bound {
                if !still {
                    tracing::warn!("joints still moving after {stop_bound} stop cycles");
                }
                // At rest: power stages off, so the arm is not left enabled until the
                // drives' heartbeat consumers notice the master is gone.
                stats.disabled = driver.disable_drives()?;
                if !stats.disabled {
                    tracing::warn!(
                        "not every drive followed Shutdown: left to its heartbeat consumer"
                    );
                }
                states_out.send_copy(joint_state(
                    driver.states(),
                    applied,
                    &mut latency,
                    &mut fault_text,
                ))?;
                stats.answers = driver.master().stats().answers;
                return Ok(stats);
            }
        }
    }
}

/// What the status line shows: stored by the cycle (relaxed atomics, no allocation), read
/// by the status thread.
#[derive(Debug, Default)]
pub struct Shown {
    stream: AtomicU64,
    /// [`DrivesMode`] code.
    mode: AtomicU64,
    faulted: AtomicU64,
    overruns: AtomicU64,
}

impl Shown {
    fn record(&self, states: &JointStates) {
        self.stream
            .store(u64::from(stream_code(states.stream)), Ordering::Relaxed);
        self.mode.store(
            drives_mode(states.mode, states.referenced) as u64,
            Ordering::Relaxed,
        );
        self.faulted
            .store(u64::from(states.fault.is_some()), Ordering::Relaxed);
        self.overruns.store(states.bus.overruns, Ordering::Relaxed);
    }

    /// The `STATUS=` line at `rate_hz` cycles per second.
    pub fn line(&self, rate_hz: f64) -> String {
        let code = self.stream.load(Ordering::Relaxed) as u32;
        let stream = match JointStreamState::from_code(code) {
            Some(JointStreamState::Waiting) | None => "waiting for set points (start)",
            Some(JointStreamState::Fresh) => "following set points",
            Some(JointStreamState::Holding) => "holding (stale set points)",
            Some(JointStreamState::Stopped) => "stopped (operator start resumes)",
            Some(JointStreamState::Refused) => {
                "IMPLAUSIBLE SET POINT REFUSED, stopped (operator start resumes)"
            }
        };
        format!(
            "drives {}; {stream}; cycle {rate_hz:.0} Hz; {} overruns{}",
            vservo_messages::drives_mode_name(self.mode.load(Ordering::Relaxed) as u32),
            self.overruns.load(Ordering::Relaxed),
            if self.faulted.load(Ordering::Relaxed) == 1 {
                "; DRIVE FAULT"
            } else {
                ""
            }
        )
    }
}

/// The whole process: services, bring-up on `config.interface` (SocketCAN or `user:<name>`),
/// real-time options, the cycle loop.
pub fn run(config: &ProcessConfig, shutdown: &Shutdown) -> Result<RunStats, ProcessError> {
    let mut supervisor = Supervisor::start()?;
    let (node, cleaned) = open_node(&config.node_name)?;
    if cleaned > 0 {
        tracing::info!("removed the resources of {cleaned} dead nodes");
    }
    let services = Services::new(&node, &config.namespace);
    let set_points = services.joint_setpoints()?.inlet()?;
    let states_out = services.joint_states()?.outlet()?;
    let commands = services.joints_commands()?.server()?;
    let mut bus = open_transport(&config.interface).map_err(|error| ProcessError::Open {
        interface: config.interface.clone(),
        error,
    })?;
    // A full transmit queue costs at most one period per cycle: the frame is dropped.
    bus.set_send_timeout(crate::master::send_timeout(config.joints.cycle_ns()));
    // On the thread that runs the cycle, before bring-up so it is real-time as well.
    apply_realtime(&config.realtime);
    let master = Master::bring_up(config.joints.clone(), bus, Box::new(MonotonicClock)).map_err(
        |error| ProcessError::BringUp {
            interface: config.interface.clone(),
            error,
        },
    )?;
    tracing::info!(
        joints = master.joints(),
        interface = config.interface,
        namespace = config.namespace,
        mode = ?master.mode(),
        "drives brought up: waiting for the operator's enable"
    );
    let mut driver = JointDriver::new(master);
    // Ready: services open, bus open, every drive answered and is Switched On (or its
    // fault latched, for the operator to see).
    let shown = Arc::new(Shown::default());
    shown.record(driver.states());
    {
        let shown = shown.clone();
        supervisor.ready(
            &format!(
                "{} drives on {}: {}",
                driver.master().joints(),
                config.interface,
                drives_mode(driver.master().mode(), driver.master().referenced()).name()
            ),
            Box::new(move |rate| shown.line(rate)),
        );
    }
    run_driver(
        &mut driver,
        &set_points,
        &states_out,
        &commands,
        shutdown,
        &supervisor,
        &shown,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_process_file_is_named_in_the_error() {
        let path = std::path::Path::new("/nonexistent/joints.toml");
        let error = ProcessConfig::load(path, &Default::default()).unwrap_err();
        assert!(error.to_string().contains("/nonexistent/joints.toml"));
    }
}
