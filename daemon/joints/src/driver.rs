//! The joint driver: takes joint set points (increments with the capture time of the camera
//! frame they came from), refuses implausible ones, spreads each over the bus cycles of the
//! visual loop's period, supervises the stream, runs the master's constant-period cycle and
//! keeps the joint states and the capture → CAN-write latency as plain data for a process
//! shell to publish.

use vservo_can::{CanError, CanTransport};

use crate::MAX_JOINTS;
use crate::master::{
    BringUpError, BusStats, CycleReport, EnableError, Fault, Master, MasterMode, MotionRequest,
};
use vservo_canopen::state::DriveState;

/// One set point from the visual loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SetPoint {
    /// Strictly increasing within a session; an old or repeated sequence is ignored.
    pub sequence: u64,
    /// The controller's servoing session (0: none yet). A new non-zero session resumes a
    /// stream that stopped stale; any new session restarts the sequence.
    pub session: u32,
    /// When the session began (the controller's CLOCK_MONOTONIC at the operator `start`):
    /// a driver that took over later refuses it (see
    /// [`JointDriver::refuse_sessions_started_before`]).
    pub session_start_ns: u64,
    /// CLOCK_MONOTONIC capture time of the originating camera frame.
    pub capture_time_ns: u64,
    /// How long the increments span (ns): the visual loop's period. They are spread evenly
    /// over that many bus cycles (rounded, at least one; 0: one cycle).
    pub span_ns: u64,
    /// Joint motion (rad) the visual loop wants over the span, added to the goal. A
    /// non-finite increment, or one faster than the joint's velocity limit over the span, is
    /// refused (see [`StreamState::Refused`]).
    pub increments: [f64; MAX_JOINTS],
}

/// A set point the driver refused to execute: which joint, and by how much it was off.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Refusal {
    pub sequence: u64,
    pub joint: usize,
    /// The increment asked for (rad; may be non-finite).
    pub increment: f64,
    /// The largest increment the joint's velocity limit allows over the set point's span.
    pub limit: f64,
}

/// What [`JointDriver::submit`] did with a set point.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Submitted {
    /// Waits for the next cycle.
    Pending,
    /// Merged with the one already waiting (increments summed).
    Merged,
    /// Not followed: an old or repeated sequence, a session from before this driver, or a
    /// stopped stream.
    Ignored,
    /// Implausible: the stream is refused and the joints stop (see [`Refusal`]).
    Refused,
}

/// The supervision state of the set-point stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum StreamState {
    /// No set point yet (or resumed after a stop): holding.
    #[default]
    Waiting,
    /// A set point arrived within the stale limit: tracking it.
    Fresh,
    /// No new set point for `stale_cycles`: ramped to zero velocity, holding; a fresh set
    /// point resumes tracking.
    Holding,
    /// Stale beyond `stop_after_ms`: controlled stop; set points are ignored until
    /// [`JointDriver::resume`].
    Stopped,
    /// An implausible set point came ([`Refusal`]): controlled stop, nothing of it executed;
    /// set points are ignored until a new operator session (or [`JointDriver::resume`]).
    Refused,
}

/// Capture → CAN-write latency of the set points written (ns).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LatencyStats {
    pub count: u64,
    pub last_ns: u64,
    pub min_ns: u64,
    pub max_ns: u64,
    pub sum_ns: u128,
}

impl LatencyStats {
    fn record(&mut self, latency_ns: u64) {
        self.min_ns = if self.count == 0 {
            latency_ns
        } else {
            self.min_ns.min(latency_ns)
        };
        self.max_ns = self.max_ns.max(latency_ns);
        self.last_ns = latency_ns;
        self.sum_ns += u128::from(latency_ns);
        self.count += 1;
    }

    pub fn mean_ns(&self) -> f64 {
        if self.count == 0 {
            0.0
        } else {
            self.sum_ns as f64 / self.count as f64
        }
    }
}

/// Everything a consumer needs to know about the joints after a cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointStates {
    pub cycle: u64,
    pub deadline_ns: u64,
    pub joints: usize,
    /// Actual positions reported by the drives (rad).
    pub position: [f64; MAX_JOINTS],
    /// Commanded positions (rad) and velocities (rad/s).
    pub commanded: [f64; MAX_JOINTS],
    /// The integrated set point (rad) the limiter moves the command towards; equal to the
    /// command whenever the stream is not fresh.
    pub goal: [f64; MAX_JOINTS],
    /// What the set points being spread over their span still add to the goal (rad).
    pub remaining: [f64; MAX_JOINTS],
    pub velocity: [f64; MAX_JOINTS],
    pub drive_state: [DriveState; MAX_JOINTS],
    pub statusword: [u16; MAX_JOINTS],
    pub mode: MasterMode,
    /// Every joint's position is referenced (see [`Master::home`]).
    pub referenced: bool,
    pub stream: StreamState,
    pub fault: Option<Fault>,
    pub last_sequence: Option<u64>,
    /// Why the stream is [`StreamState::Refused`].
    pub refusal: Option<Refusal>,
    /// The cycle that applied the last set point.
    pub applied_cycle: Option<u64>,
    pub bus: BusStats,
    pub latency: LatencyStats,
}

/// The master plus the set-point stream supervision.
#[derive(Debug)]
pub struct JointDriver<T: CanTransport> {
    master: Master<T>,
    pending: Option<SetPoint>,
    last_sequence: Option<u64>,
    session: u32,
    /// Non-zero sessions that began before this instant are never followed.
    sessions_not_before_ns: Option<u64>,
    /// The last session refused (logged once).
    refused_session: u32,
    goal: [f64; MAX_JOINTS],
    /// What the last set points still have to add to the goal, and over how many cycles.
    remaining: [f64; MAX_JOINTS],
    remaining_cycles: u32,
    stream: StreamState,
    refusal: Option<Refusal>,
    cycles_since_set_point: u64,
    applied_cycle: Option<u64>,
    /// The operator's disable: the joints come to rest, then the drives go to standby.
    disable_requested: bool,
    latency: LatencyStats,
    states: JointStates,
}

impl<T: CanTransport> JointDriver<T> {
    /// Wraps a brought-up master; the joints hold until the first set point.
    pub fn new(master: Master<T>) -> Self {
        let states = JointStates {
            cycle: 0,
            deadline_ns: 0,
            joints: master.joints(),
            position: [0.0; MAX_JOINTS],
            commanded: [0.0; MAX_JOINTS],
            goal: [0.0; MAX_JOINTS],
            remaining: [0.0; MAX_JOINTS],
            velocity: [0.0; MAX_JOINTS],
            drive_state: [DriveState::default(); MAX_JOINTS],
            statusword: [0; MAX_JOINTS],
            mode: master.mode(),
            referenced: master.referenced(),
            stream: StreamState::Waiting,
            fault: master.fault(),
            last_sequence: None,
            refusal: None,
            applied_cycle: None,
            bus: master.stats(),
            latency: LatencyStats::default(),
        };
        let mut driver = Self {
            master,
            pending: None,
            last_sequence: None,
            session: 0,
            sessions_not_before_ns: None,
            refused_session: 0,
            goal: [0.0; MAX_JOINTS],
            remaining: [0.0; MAX_JOINTS],
            remaining_cycles: 0,
            stream: StreamState::Waiting,
            refusal: None,
            cycles_since_set_point: 0,
            applied_cycle: None,
            disable_requested: false,
            latency: LatencyStats::default(),
            states,
        };
        driver.goal_to_command();
        driver.refresh_states(None);
        driver
    }

    /// Drops what remains of the goal and of the set points being spread: the joints aim
    /// where they are commanded now.
    fn goal_to_command(&mut self) {
        for joint in 0..self.master.joints() {
            self.goal[joint] = self.master.commanded(joint).position;
        }
        self.remaining = [0.0; MAX_JOINTS];
        self.remaining_cycles = 0;
    }

    /// The first joint whose increment is non-finite or faster than its velocity limit over
    /// the set point's span (at least one bus cycle).
    fn implausible(&self, set_point: &SetPoint) -> Option<Refusal> {
        let config = self.master.config();
        let span_s = (set_point.span_ns as f64 * 1e-9).max(config.cycle_s());
        config
            .joints
            .iter()
            .enumerate()
            .find_map(|(joint, limits)| {
                let increment = set_point.increments[joint];
                let limit = limits.max_velocity * span_s;
                // The relative margin covers the rounding of a controller that clamps to the limit.
                let plausible = increment.is_finite() && increment.abs() <= limit * (1.0 + 1e-9);
                (!plausible).then_some(Refusal {
                    sequence: set_point.sequence,
                    joint,
                    increment,
                    limit,
                })
            })
    }

    /// Restart safety: from now on, set points of a non-zero session that began before
    /// `ns` (a session the operator started before this driver took over, e.g. before the
    /// process was restarted) are ignored, so the joints hold until a new operator `start`.
    pub fn refuse_sessions_started_before(&mut self, ns: u64) {
        self.sessions_not_before_ns = Some(ns);
    }

    /// Offers a set point for the next cycle. Several before one cycle (a burst after a
    /// hiccup) are merged: the newest's sequence and capture time with the sum of their
    /// increments, since each is motion the controller commanded (and the tracker's EKF
    /// predicts with) — dropping one would lose it. Returns what became of it.
    pub fn submit(&mut self, set_point: SetPoint) -> Submitted {
        if set_point.session != 0
            && self
                .sessions_not_before_ns
                .is_some_and(|not_before| set_point.session_start_ns < not_before)
        {
            if self.refused_session != set_point.session {
                tracing::warn!(
                    session = set_point.session,
                    "set points of a session started before this driver: ignored until the operator starts a new one"
                );
                self.refused_session = set_point.session;
            }
            return Submitted::Ignored;
        }
        if set_point.session != self.session {
            // A new session: its sequence starts afresh; after a stale stop only an operator
            // `start` (a non-zero session) re-arms the stream.
            tracing::info!(
                from = self.session,
                to = set_point.session,
                "new set-point session"
            );
            self.session = set_point.session;
            self.last_sequence = None;
            self.pending = None;
            if set_point.session != 0 {
                self.resume();
            }
        }
        if matches!(self.stream, StreamState::Stopped | StreamState::Refused) {
            return Submitted::Ignored;
        }
        let newer = |last: Option<u64>| last.is_none_or(|l| set_point.sequence > l);
        if !newer(self.last_sequence) || !newer(self.pending.map(|p| p.sequence)) {
            return Submitted::Ignored;
        }
        if let Some(refusal) = self.implausible(&set_point) {
            let joint = &self.master.config().joints[refusal.joint];
            tracing::error!(
                joint = joint.name,
                sequence = refusal.sequence,
                increment_rad = refusal.increment,
                limit_rad = refusal.limit,
                "implausible set point refused: controlled stop until the operator starts again"
            );
            self.refusal = Some(refusal);
            self.stream = StreamState::Refused;
            self.pending = None;
            return Submitted::Refused;
        }
        let mut set_point = set_point;
        let submitted = match self.pending.take() {
            None => Submitted::Pending,
            Some(earlier) => {
                for (sum, earlier) in set_point.increments.iter_mut().zip(earlier.increments) {
                    *sum += earlier;
                }
                let one_cycle = self.master.config().cycle_ns();
                set_point.span_ns =
                    set_point.span_ns.max(one_cycle) + earlier.span_ns.max(one_cycle);
                Submitted::Merged
            }
        };
        self.pending = Some(set_point);
        submitted
    }

    /// Why the stream is refused, from the moment [`submit`](Self::submit) refused it.
    pub fn refusal(&self) -> Option<Refusal> {
        self.refusal
    }

    /// Whether a set point waits for the next cycle.
    pub fn has_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// After a controlled stop or a refusal: accept set points again (holding until one
    /// arrives).
    pub fn resume(&mut self) {
        if matches!(self.stream, StreamState::Stopped | StreamState::Refused) {
            self.stream = StreamState::Waiting;
            self.refusal = None;
            self.cycles_since_set_point = 0;
        }
    }

    /// Controlled stop now, as after a stale stream (e.g. on SIGTERM): the joints ramp to
    /// zero velocity and hold; set points are ignored until [`resume`](Self::resume).
    pub fn stop(&mut self) {
        self.stream = StreamState::Stopped;
        self.pending = None;
    }

    /// The operator's enable ([`Master::enable`]). The joints then hold until set points of
    /// a session started after this call: a session that ran before the drives were
    /// disabled or faulted never moves them again.
    pub fn enable(&mut self) -> Result<(), EnableError> {
        let already = self.master.mode() == MasterMode::Operational;
        self.master.enable()?;
        if !already {
            self.disable_requested = false;
            self.require_new_session();
        }
        Ok(())
    }

    /// The operator's homing ([`Master::home`]): the joints hold until a new session.
    pub fn home(&mut self) -> Result<(), EnableError> {
        self.master.home()?;
        self.require_new_session();
        Ok(())
    }

    /// The operator's fault reset ([`Master::fault_reset`]): the drives return to standby,
    /// and an [`enable`](Self::enable) is still needed. Returns whether a fault was latched.
    pub fn fault_reset(&mut self) -> Result<bool, BringUpError> {
        let reset = self.master.fault_reset()?;
        if reset {
            self.require_new_session();
        }
        Ok(reset)
    }

    /// The operator's disable: a controlled stop (as after a stale stream), then every
    /// drive back to Switched On once the joints are at rest (see [`Master::standby`]).
    pub fn disable(&mut self) {
        self.stop();
        self.disable_requested = true;
    }

    fn require_new_session(&mut self) {
        self.refuse_sessions_started_before(self.master.now_ns());
        self.stream = StreamState::Waiting;
        self.refusal = None;
        self.pending = None;
        self.goal_to_command();
    }

    /// After the controlled stop at shutdown: every drive to Ready to Switch On (see
    /// [`Master::disable`]); whether all followed.
    pub fn disable_drives(&mut self) -> Result<bool, CanError> {
        self.pending = None;
        self.stream = StreamState::Stopped;
        let disabled = self.master.disable()?;
        self.goal_to_command();
        self.refresh_states(None);
        Ok(disabled)
    }

    /// Quick stop of every drive via the controlword.
    pub fn quick_stop(&mut self) {
        self.master.quick_stop();
    }

    /// One bus cycle: sleeps to its deadline, then runs it with the set points submitted
    /// so far.
    pub fn cycle(&mut self) -> Result<&JointStates, CanError> {
        let deadline_ns = self.master.await_deadline();
        self.run_cycle(deadline_ns)
    }

    /// Sleeps to the next deadline of the bus cycle: submit what came meanwhile, then
    /// [`run_cycle`](Self::run_cycle) it, so a set point reaches the bus within one period.
    pub fn await_deadline(&mut self) -> u64 {
        self.master.await_deadline()
    }

    /// The cycle of `deadline_ns`: a set point waiting starts being spread over its span
    /// (with what the previous one still had to add, over the longer of their remaining
    /// spans), the goal advances by one cycle's share, the master moves the command
    /// towards it within the limits.
    pub fn run_cycle(&mut self, deadline_ns: u64) -> Result<&JointStates, CanError> {
        let config = self.master.config();
        let stale_cycles = u64::from(config.stream.stale_cycles);
        let stop_cycles = stale_cycles + config.cycles_for_ms(config.stream.stop_after_ms);
        let mut applied = None;
        if self.master.mode() != MasterMode::Operational
            || matches!(self.stream, StreamState::Stopped | StreamState::Refused)
        {
            self.pending = None;
        }
        if let Some(set_point) = self.pending.take() {
            for (remaining, increment) in self.remaining.iter_mut().zip(set_point.increments) {
                *remaining += increment;
            }
            // What is left of the previous one is not hurried: spread over the longer of
            // the two spans.
            self.remaining_cycles = self
                .remaining_cycles
                .max(config.cycles_for_span_ns(set_point.span_ns));
            self.last_sequence = Some(set_point.sequence);
            self.stream = StreamState::Fresh;
            self.cycles_since_set_point = 0;
            applied = Some(set_point.capture_time_ns);
        } else {
            self.cycles_since_set_point += 1;
            if self.stream == StreamState::Fresh && self.cycles_since_set_point >= stale_cycles {
                self.stream = StreamState::Holding;
            }
            if self.stream == StreamState::Holding && self.cycles_since_set_point >= stop_cycles {
                tracing::warn!("set-point stream stale: controlled stop");
                self.stream = StreamState::Stopped;
            }
        }
        if self.stream == StreamState::Fresh && self.remaining_cycles > 0 {
            let share = f64::from(self.remaining_cycles);
            for (joint, limits) in config.joints.iter().enumerate() {
                let step = self.remaining[joint] / share;
                self.remaining[joint] -= step;
                // Clamped so the goal never winds up beyond a limit the command cannot
                // follow to.
                self.goal[joint] = (self.goal[joint] + step).clamp(limits.lower, limits.upper);
            }
            self.remaining_cycles -= 1;
        }
        let request = match self.stream {
            StreamState::Fresh => MotionRequest::Track(self.goal),
            _ => MotionRequest::Stop,
        };
        let report = self.master.run_cycle(deadline_ns, request)?;
        if self.stream != StreamState::Fresh || self.master.mode() != MasterMode::Operational {
            self.goal_to_command();
        }
        if self.disable_requested {
            let joints = self.master.joints();
            let at_rest = (0..joints).all(|joint| self.master.commanded(joint).velocity == 0.0);
            if at_rest || self.master.mode() != MasterMode::Operational {
                self.master.standby();
                self.disable_requested = false;
            }
        }
        if let Some(capture_ns) = applied {
            self.latency
                .record(report.write_ns.saturating_sub(capture_ns));
            self.applied_cycle = Some(report.cycle);
        }
        self.refresh_states(Some(report));
        Ok(&self.states)
    }

    fn refresh_states(&mut self, report: Option<CycleReport>) {
        let master = &self.master;
        let states = &mut self.states;
        if let Some(report) = report {
            states.cycle = report.cycle;
            states.deadline_ns = report.deadline_ns;
        }
        for joint in 0..master.joints() {
            let commanded = master.commanded(joint);
            states.position[joint] = master.actual(joint);
            states.commanded[joint] = commanded.position;
            states.goal[joint] = self.goal[joint];
            states.remaining[joint] = self.remaining[joint];
            states.velocity[joint] = commanded.velocity;
            states.drive_state[joint] = master.drive_state(joint);
            states.statusword[joint] = master.statusword(joint);
        }
        states.mode = master.mode();
        states.referenced = master.referenced();
        states.stream = self.stream;
        states.fault = master.fault();
        states.last_sequence = self.last_sequence;
        states.refusal = self.refusal;
        states.applied_cycle = self.applied_cycle;
        states.bus = master.stats();
        states.latency = self.latency;
    }

    pub fn states(&self) -> &JointStates {
        &self.states
    }

    pub fn master(&self) -> &Master<T> {
        &self.master
    }

    /// The master's clock (the time base of capture times).
    pub fn now_ns(&self) -> u64 {
        self.master.now_ns()
    }
}
