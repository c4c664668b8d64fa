//! The CiA 301/402 master: bring-up of every configured node, the cycle (RPDOs, SYNC, the
//! TPDOs of that SYNC), supervision into a latched fault with a typed reason, and the stop
//! paths. Fixed-size state only: a cycle does not allocate.

use std::time::{Duration, Instant};

use vservo_can::{BusError, CanError, CanFrame, CanTransport, ErrorState};

use crate::MAX_JOINTS;
use crate::clock::{Clock, CycleTimer};
use crate::config::{JointConfig, JointsConfig};
use crate::motion::{Motion, MotionLimits};
use vservo_canopen::cob::{self, Cob};
use vservo_canopen::nmt::{self, NmtCommand, NmtState};
use vservo_canopen::pdo::{self, Emergency, Rpdo1, Tpdo1};
use vservo_canopen::sdo::{self, AbortCode, Address, Request, Response, SdoError, Value};
use vservo_canopen::state::{self, Command, DriveState, status};

/// What the master does with the drives. Only the operator's [`Master::enable`] leads to
/// `Operational`: bring-up, a fault reset and a disable end in `Standby`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum MasterMode {
    /// Walking the drives to Switched On and holding them there (power stage ready, drive
    /// function off) until [`Master::enable`]. A drive in Fault is left in Fault: the fault
    /// latches and only [`Master::fault_reset`] resets it.
    #[default]
    Standby,
    /// The operator's fault reset: the rising edge of controlword bit 7, then on to
    /// Switched On; `Standby` when every drive is there.
    Resetting,
    /// The operator's enable: walking the drives to Operation Enabled, targets seeded from
    /// the actual positions.
    Enabling,
    /// The operator's homing: the drives whose profile homes run their homing method (mode
    /// 6, Operation Enabled, controlword bit 4), the others stay Switched On; `Standby` when
    /// every one is referenced.
    Homing,
    /// All drives follow the commanded targets.
    Operational,
    /// Quick stop commanded by request (controlword 0x02).
    QuickStop,
    /// A supervision fault latched; the drives are quick-stopped until a reset.
    Fault,
    /// Shutting down at rest (controlword Shutdown, 0x06): the drives leave Operation
    /// Enabled for Ready to Switch On, power stage off (see [`Master::disable`]).
    Disabled,
}

impl MasterMode {
    /// The drive state this mode walks every drive to, if it walks them.
    fn goal_state(self) -> Option<DriveState> {
        match self {
            Self::Standby | Self::Resetting => Some(DriveState::SwitchedOn),
            Self::Enabling => Some(DriveState::OperationEnabled),
            Self::Homing | Self::Operational | Self::QuickStop | Self::Fault | Self::Disabled => {
                None
            }
        }
    }
}

/// Why the master stopped the drives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaultReason {
    /// No heartbeat within the consumer time.
    HeartbeatLost,
    /// The heartbeat reports a state other than operational.
    NotOperational(NmtState),
    /// An emergency message with a non-zero error code.
    Emergency(Emergency),
    /// Statusword fault bit (or the drive is in Fault / Fault Reaction Active).
    DriveFault { statusword: u16 },
    /// The drive reports a following error (statusword bit 13).
    DriveFollowingError { statusword: u16 },
    /// |commanded − actual| beyond the window for longer than the configured time.
    FollowingError { commanded: f64, actual: f64 },
    /// No TPDO1 for this cycle's SYNC.
    MissingTpdo,
    /// The CAN controller went bus-off (a SocketCAN error frame): the master is off the
    /// bus. Carried by joint 0, node 0: it is every joint's.
    BusOff,
    /// Frames could not be sent in `timeouts.send_failure_cycles` consecutive cycles.
    SendFailed,
    /// Homing mode: the drive reports a homing error (statusword bit 13).
    HomingError { statusword: u16 },
    /// Homing not attained within the profile's `homing.timeout_ms`.
    HomingTimeout { state: DriveState },
    /// Homed, but the drive did not return to CSP, or its position now lies outside the
    /// joint's limits.
    HomingFailed { position: f64 },
    /// Another master is on the bus: a frame only a master sends (NMT, SYNC, an RPDO to one
    /// of our drives, a heartbeat as our node id) came from someone else (a socket never
    /// receives its own frames). Two masters would drive the same axes.
    ForeignMaster { cob_id: u16 },
    /// A state-machine transition did not happen within its time-out.
    TransitionTimeout { state: DriveState },
    /// The drive left Operation Enabled by itself.
    LeftOperationEnabled { state: DriveState },
}

/// A latched fault: which joint, when, why.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fault {
    pub joint: usize,
    pub node: u8,
    pub cycle: u64,
    pub reason: FaultReason,
}

impl FaultReason {
    /// Whether the fault is the bus's (every joint's), not one drive's.
    pub fn is_bus(&self) -> bool {
        matches!(
            self,
            Self::BusOff | Self::SendFailed | Self::ForeignMaster { .. }
        )
    }
}

/// For the operator: `vservoctl status`, the journal.
impl std::fmt::Display for FaultReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::HeartbeatLost => write!(f, "no heartbeat"),
            Self::NotOperational(state) => write!(f, "its heartbeat reports {state:?}"),
            Self::Emergency(emcy) => {
                write!(
                    f,
                    "EMCY {:#06x} {}, error register {:#04x}",
                    emcy.code,
                    emcy.description(),
                    emcy.register
                )?;
                let mut separator = " (";
                for name in pdo::error_register_names(emcy.register) {
                    write!(f, "{separator}{name}")?;
                    separator = ", ";
                }
                if separator == ", " {
                    write!(f, ")")?;
                }
                Ok(())
            }
            Self::DriveFault { statusword } => {
                write!(f, "drive fault (statusword {statusword:#06x})")
            }
            Self::DriveFollowingError { statusword } => {
                write!(f, "drive following error (statusword {statusword:#06x})")
            }
            Self::FollowingError { commanded, actual } => write!(
                f,
                "following error: commanded {commanded:.4}, actual {actual:.4}"
            ),
            Self::MissingTpdo => write!(f, "no TPDO for its SYNC"),
            Self::TransitionTimeout { state } => write!(f, "stuck in {state:?}"),
            Self::LeftOperationEnabled { state } => {
                write!(f, "left Operation Enabled for {state:?}")
            }
            Self::HomingError { statusword } => {
                write!(f, "homing error (statusword {statusword:#06x})")
            }
            Self::HomingTimeout { state } => write!(f, "homing not attained in time ({state:?})"),
            Self::HomingFailed { position } => write!(
                f,
                "homed, but not back in CSP within its limits (position {position:.4})"
            ),
            Self::BusOff => write!(f, "CAN controller bus-off"),
            Self::SendFailed => write!(f, "frames could not be sent (transmit queue full?)"),
            Self::ForeignMaster { cob_id } => {
                write!(f, "another master on the bus (COB-ID {cob_id:#05x})")
            }
        }
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.reason.is_bus() {
            write!(f, "bus: {} (cycle {})", self.reason, self.cycle)
        } else {
            write!(
                f,
                "joint {} (node {}): {} (cycle {})",
                self.joint + 1,
                self.node,
                self.reason,
                self.cycle
            )
        }
    }
}

fn hex_or_any(value: Option<u32>) -> String {
    value.map_or_else(|| "any".to_owned(), |v| format!("{v:#010x}"))
}

/// Objects the master writes when the drive has them and leaves out (with a warning) when
/// it does not: CiA 402 makes them optional, and drives without them exist.
const OPTIONAL_OBJECTS: [(u16, &str); 6] = [
    (0x1006, "communication cycle period"),
    (0x6065, "following error window"),
    (0x6066, "following error time-out"),
    (0x605a, "quick stop option code"),
    (0x6007, "abort connection option code"),
    (0x607d, "software position limit"),
];

/// The mask of the bytes `value` has (a read-back may come with more).
fn low_bytes_mask(value: Value) -> u32 {
    match value.bytes().len() {
        1 => 0xff,
        2 => 0xffff,
        3 => 0x00ff_ffff,
        _ => u32::MAX,
    }
}

/// Frames read after the TPDO window closed, at most: what was already queued (a bus that
/// keeps them coming cannot hold the cycle).
const MAX_READ_AFTER_WINDOW: usize = 4 * MAX_JOINTS;

/// Joints as a bit set, shown as their indices ("1, 4").
struct JointSet(u32);

impl std::fmt::Display for JointSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut separator = "";
        for joint in (0..u32::BITS).filter(|j| self.0 & 1 << j != 0) {
            write!(f, "{separator}{joint}")?;
            separator = ", ";
        }
        Ok(())
    }
}

/// Counters of the bus traffic and the cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BusStats {
    pub cycles: u64,
    pub frames_sent: u64,
    pub frames_received: u64,
    pub send_errors: u64,
    /// TPDOs that did not arrive within their cycle's window, counted per drive.
    pub missing_tpdos: u64,
    /// Cycles in which at least one drive's TPDO did not arrive within the window.
    pub incomplete_cycles: u64,
    /// TPDOs that arrived outside their SYNC's collection window.
    pub late_tpdos: u64,
    pub emergencies: u64,
    /// Times a drive raised its statusword warning bit (bit 7): a warning is counted and
    /// shown, not a fault — the drive still runs (CiA 402 §6.2).
    pub warnings: u64,
    /// Cycle deadlines skipped because a cycle ran late.
    pub overruns: u64,
    /// Cyclic frames that could not be sent (dropped, counted in `send_errors` too).
    pub dropped_frames: u64,
    /// Error frames from the CAN controller, and the error state they last reported.
    pub error_frames: u64,
    pub error_state: ErrorState,
    /// How long every drive took to answer a SYNC, over the complete cycles.
    pub answers: AnswerTimes,
}

/// Width of one bucket of [`AnswerTimes`].
const ANSWER_BUCKET_NS: u64 = 250_000;
/// Buckets of [`AnswerTimes`]: 250 µs each up to 10 ms, the last one open-ended.
const ANSWER_BUCKETS: usize = 41;

/// A histogram of the time from SYNC to the last drive's TPDO (fixed buckets, so recording
/// never allocates): how much of the TPDO window the drives use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AnswerTimes {
    counts: [u64; ANSWER_BUCKETS],
    max_ns: u64,
}

impl Default for AnswerTimes {
    fn default() -> Self {
        Self {
            counts: [0; ANSWER_BUCKETS],
            max_ns: 0,
        }
    }
}

impl AnswerTimes {
    pub fn record(&mut self, elapsed: Duration) {
        let ns = u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX);
        let bucket = usize::try_from(ns / ANSWER_BUCKET_NS)
            .map_or(ANSWER_BUCKETS - 1, |b| b.min(ANSWER_BUCKETS - 1));
        self.counts[bucket] += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    pub fn count(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// The upper edge of the bucket holding the `q` quantile (nearest rank), at most the
    /// maximum; `None` before the first record.
    pub fn quantile(&self, q: f64) -> Option<Duration> {
        let count = self.count();
        if count == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * count as f64).ceil() as u64).max(1);
        let mut seen = 0;
        let bucket = self.counts.iter().position(|&c| {
            seen += c;
            seen >= rank
        })?;
        if bucket == ANSWER_BUCKETS - 1 {
            return Some(self.max());
        }
        let edge = (bucket as u64 + 1) * ANSWER_BUCKET_NS;
        Some(Duration::from_nanos(edge.min(self.max_ns)))
    }

    pub fn max(&self) -> Duration {
        Duration::from_nanos(self.max_ns)
    }
}

impl std::fmt::Display for AnswerTimes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |d: Option<Duration>| d.map_or(f64::NAN, |d| d.as_secs_f64() * 1e3);
        write!(
            f,
            "p50 <= {:.2} ms, p99 <= {:.2} ms, max {:.2} ms over {} cycles",
            ms(self.quantile(0.5)),
            ms(self.quantile(0.99)),
            self.max().as_secs_f64() * 1e3,
            self.count()
        )
    }
}

/// The motion asked of the joints for one cycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MotionRequest {
    /// Move towards these joint positions (rad), within the limits.
    Track([f64; MAX_JOINTS]),
    /// Ramp to zero velocity and hold (controlled stop).
    Stop,
}

/// What one cycle did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CycleReport {
    pub cycle: u64,
    /// The cycle's deadline on the master's clock.
    pub deadline_ns: u64,
    /// When the RPDOs were written (master clock).
    pub write_ns: u64,
    pub mode: MasterMode,
    /// A fault latched in this cycle.
    pub new_fault: Option<Fault>,
}

/// Why bring-up failed.
#[derive(Debug, thiserror::Error)]
pub enum BringUpError {
    #[error("joint {joint:?} (node {node}): no boot-up or heartbeat within {timeout_ms} ms")]
    BootTimeout {
        joint: String,
        node: u8,
        timeout_ms: u64,
    },
    #[error("joint {joint:?} (node {node}): {error}")]
    Sdo {
        joint: String,
        node: u8,
        error: SdoError,
    },
    #[error(
        "joint {joint:?} (node {node}): modes of operation display is still {display}, not {mode}, {timeout_ms} ms after 0x6060 was written"
    )]
    ModeNotConfirmed {
        joint: String,
        node: u8,
        mode: i8,
        display: i32,
        timeout_ms: u64,
    },
    #[error(
        "joint {joint:?} (node {node}): supported drive modes (0x6502) {supported:#010x} lack {mode}"
    )]
    ModeNotSupported {
        mode: &'static str,
        joint: String,
        node: u8,
        supported: u32,
    },
    #[error(
        "joint {joint:?} (node {node}): the drive is vendor {found_vendor:#010x} product {found_product:#010x} (0x1018), its profile {profile:?} wants vendor {} product {} — wrong drive on this node id?",
        hex_or_any(*.want_vendor), hex_or_any(*.want_product)
    )]
    WrongIdentity {
        joint: String,
        node: u8,
        profile: String,
        want_vendor: Option<u32>,
        want_product: Option<u32>,
        found_vendor: u32,
        found_product: u32,
    },
    #[error(
        "joint {joint:?} (node {node}): {what} {address} holds {held:#x} and is read-only; {wanted:#x} is needed"
    )]
    ReadOnlyDiffers {
        joint: String,
        node: u8,
        what: String,
        address: Address,
        wanted: u32,
        held: u32,
    },
    #[error(
        "joint {joint:?} (node {node}): {what} {address}: wrote {wrote:#x}, the drive reads back {read:#x}"
    )]
    ReadBackDiffers {
        joint: String,
        node: u8,
        what: String,
        address: Address,
        wrote: u32,
        read: u32,
    },
    #[error("joint {joint:?} (node {node}): actual position {position} rad outside the limits")]
    OutsideLimits {
        joint: String,
        node: u8,
        position: f64,
    },
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    #[error(transparent)]
    Bus(#[from] CanError),
}

/// Why [`Master::enable`] was refused.
#[derive(Debug, thiserror::Error)]
pub enum EnableError {
    #[error("a fault is latched ({0}): fault-reset first")]
    Faulted(Fault),
    #[error("joint {} (node {node}) is {state:?}, not Switched On yet", .joint + 1)]
    NotSwitchedOn {
        joint: usize,
        node: u8,
        state: DriveState,
    },
    #[error("the drives are being reset, homed or disabled")]
    Busy,
    /// The joint's profile homes, and it has not been homed since bring-up.
    #[error("joint {} (node {node}) is not referenced: vservoctl home first", .joint + 1)]
    NotReferenced { joint: usize, node: u8 },
    /// [`Master::home`] without a drive whose profile homes.
    #[error("no drive's profile homes")]
    NothingToHome,
    /// Switching a drive to homing mode failed.
    #[error(transparent)]
    HomingMode(#[from] BringUpError),
    /// While walking to Operation Enabled ([`Master::run_until_enabled`]).
    #[error("fault while enabling: {0}")]
    FaultWhileEnabling(Fault),
    #[error(transparent)]
    Bus(#[from] CanError),
}

#[derive(Clone, Copy, Debug, Default)]
struct Drive {
    node: u8,
    limits: Option<MotionLimits>,
    motion: Motion,
    controlword: u16,
    statusword: u16,
    state: DriveState,
    actual: i32,
    tpdo_seen: bool,
    /// Consecutive cycles without this drive's TPDO1.
    missing_tpdo_cycles: u32,
    last_heartbeat_ns: u64,
    heartbeat_state: Option<NmtState>,
    emergency: Option<Emergency>,
    following_error_cycles: u64,
    state_since_cycle: u64,
    /// The position is referenced: no homing in its profile, or homed since bring-up.
    referenced: bool,
    /// A boot-up came after bring-up (the drive reset itself: power loss): it lost its
    /// configuration, and a fault reset configures it again.
    rebooted: bool,
    /// This homing run reported "homing attained".
    homed: bool,
}

/// The next command towards Operation Enabled, never the fault-reset edge: a drive that
/// faults on the way latches (see `supervise`), only the operator's fault reset resets it.
fn enable_step(state: DriveState, last: u16) -> Command {
    state::next_enable_command(state, last)
        .filter(|command| *command != Command::FaultReset)
        .unwrap_or(Command::EnableOperation)
}

/// Modes of operation (0x6060).
const MODE_HOMING: i8 = 6;
const MODE_CSP: i8 = 8;
/// Controlword bit 4 in homing mode: homing operation start.
const HOMING_START: u16 = 1 << 4;
/// Statusword bits 12 and 13 in homing mode: homing attained, homing error.
const HOMING_ATTAINED: u16 = 1 << 12;
const HOMING_ERROR: u16 = 1 << 13;

/// How long one frame may wait for room in a full transmit queue: the cycle's frames (an
/// RPDO per joint, SYNC, the heartbeat) together never wait longer than one period.
pub fn send_timeout(cycle_ns: u64) -> Duration {
    Duration::from_nanos(cycle_ns / (MAX_JOINTS as u64 + 2))
}

/// The master of one bus.
pub struct Master<T: CanTransport> {
    bus: T,
    clock: Box<dyn Clock>,
    config: JointsConfig,
    joints: usize,
    drives: [Drive; MAX_JOINTS],
    timer: CycleTimer,
    mode: MasterMode,
    fault: Option<Fault>,
    stats: BusStats,
    cycle: u64,
    next_heartbeat_ns: u64,
    /// Until every node was started: heartbeats may still tell of pre-operational.
    bringing_up: bool,
    /// A frame of this cycle could not be sent; consecutive such cycles.
    send_failed: bool,
    send_failure_cycles: u32,
    /// This cycle's SYNC went out (the TPDOs are expected).
    sync_sent: bool,
    /// The COB-ID of the first frame another master sent, until a fault reset.
    foreign_master: Option<u16>,
    /// When the operator's homing began.
    homing_since_cycle: u64,
}

impl<T: CanTransport> std::fmt::Debug for Master<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Master")
            .field("mode", &self.mode)
            .field("cycle", &self.cycle)
            .field("fault", &self.fault)
            .finish()
    }
}

impl<T: CanTransport> Master<T> {
    /// Brings every configured node up, configures it and walks it to Switched On, where it
    /// waits for the operator's [`enable`](Self::enable) (see docs/joints.md). Never enables
    /// and never resets a fault: a drive found in Fault latches a fault this master carries
    /// (the operator's [`fault_reset`](Self::fault_reset) clears it), so a restarted driver
    /// powers nothing by itself.
    pub fn bring_up(
        config: JointsConfig,
        bus: T,
        clock: Box<dyn Clock>,
    ) -> Result<Self, BringUpError> {
        config.validate()?;
        let mut drives = [Drive::default(); MAX_JOINTS];
        for (drive, joint) in drives.iter_mut().zip(&config.joints) {
            drive.node = joint.node_id;
            drive.limits = Some(MotionLimits::from(joint));
        }
        let now = clock.now_ns();
        let mut master = Self {
            bus,
            timer: CycleTimer::new(config.cycle_ns(), now),
            joints: config.joints.len(),
            config,
            clock,
            drives,
            mode: MasterMode::Standby,
            fault: None,
            stats: BusStats::default(),
            cycle: 0,
            next_heartbeat_ns: now,
            bringing_up: true,
            send_failed: false,
            send_failure_cycles: 0,
            sync_sent: false,
            foreign_master: None,
            homing_since_cycle: 0,
        };
        master.await_boot()?;
        for joint in 0..master.joints {
            master.configure(joint)?;
        }
        for joint in 0..master.joints {
            let node = master.drives[joint].node;
            master.send(&NmtCommand::Start.frame(node))?;
        }
        // Heartbeats are judged from now on, not from the boot-up wait.
        let now = master.clock.now_ns();
        for drive in master.active_drives_mut() {
            drive.last_heartbeat_ns = now;
        }
        master.run_until_standby()?;
        Ok(master)
    }

    fn active_drives_mut(&mut self) -> impl Iterator<Item = &mut Drive> {
        self.drives[..self.joints].iter_mut()
    }

    fn joint_config(&self, joint: usize) -> &JointConfig {
        &self.config.joints[joint]
    }

    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        match self.bus.send(frame) {
            Ok(()) => {
                self.stats.frames_sent += 1;
                Ok(())
            }
            Err(error) => {
                self.stats.send_errors += 1;
                Err(error)
            }
        }
    }

    /// Resets communication of every node and waits for each one's boot-up or heartbeat.
    fn await_boot(&mut self) -> Result<(), BringUpError> {
        for joint in 0..self.joints {
            let node = self.drives[joint].node;
            self.send(&NmtCommand::ResetCommunication.frame(node))?;
        }
        let timeout = Duration::from_millis(self.config.timeouts.boot_ms);
        let deadline = Instant::now() + timeout;
        let mut seen = [false; MAX_JOINTS];
        while !seen[..self.joints].iter().all(|s| *s) {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                let joint = seen.iter().position(|s| !s).unwrap_or(0);
                return Err(BringUpError::BootTimeout {
                    joint: self.joint_config(joint).name.clone(),
                    node: self.drives[joint].node,
                    timeout_ms: self.config.timeouts.boot_ms,
                });
            }
            if let Some(frame) = self.bus.receive(remaining)? {
                self.stats.frames_received += 1;
                if let Some((node, _)) = nmt::decode_heartbeat(&frame)
                    && let Some(joint) = self.joint_of(node)
                {
                    seen[joint] = true;
                }
            }
        }
        Ok(())
    }

    fn joint_of(&self, node: u8) -> Option<usize> {
        self.drives[..self.joints]
            .iter()
            .position(|d| d.node == node)
    }

    /// One expedited transfer with the configured time-out; other frames are observed.
    fn sdo(&mut self, joint: usize, request: Request) -> Result<Response, BringUpError> {
        let node = self.drives[joint].node;
        self.send(&request.frame(node))?;
        let deadline = Instant::now() + Duration::from_millis(self.config.timeouts.sdo_ms);
        let error = |master: &Self, error| BringUpError::Sdo {
            joint: master.config.joints[joint].name.clone(),
            node,
            error,
        };
        loop {
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Err(error(
                    self,
                    SdoError::Timeout {
                        address: request.address(),
                    },
                ));
            }
            let Some(frame) = self.bus.receive(remaining)? else {
                continue;
            };
            self.stats.frames_received += 1;
            match sdo::match_response(&request, node, &frame) {
                Some(Ok(response)) => return Ok(response),
                Some(Err(source)) => return Err(error(self, source)),
                None => self.observe(&frame, false),
            }
        }
    }

    /// Writes one object. A read-only object that already holds the value is accepted (CiA
    /// 301 allows fixed values, e.g. a fixed PDO mapping); one that holds another value is
    /// refused, naming both.
    fn write(
        &mut self,
        joint: usize,
        index: u16,
        sub: u8,
        value: Value,
    ) -> Result<(), BringUpError> {
        let address = Address::new(index, sub);
        match self.sdo(joint, Request::Write(address, value)) {
            Ok(_) => Ok(()),
            Err(BringUpError::Sdo {
                error:
                    SdoError::Aborted {
                        code: AbortCode::READ_ONLY,
                        ..
                    },
                ..
            }) => {
                let held = self.read(joint, index, sub)?;
                let mask = low_bytes_mask(value);
                if held.as_u32() & mask == value.as_u32() & mask {
                    return Ok(());
                }
                Err(BringUpError::ReadOnlyDiffers {
                    joint: self.joint_config(joint).name.clone(),
                    node: self.drives[joint].node,
                    what: "object".into(),
                    address,
                    wanted: value.as_u32() & mask,
                    held: held.as_u32() & mask,
                })
            }
            Err(error) => Err(error),
        }
    }

    /// [`write`](Self::write) of an object in [`OPTIONAL_OBJECTS`]: a drive without it gets
    /// a warning and goes on. Returns whether the drive has it.
    fn write_optional(
        &mut self,
        joint: usize,
        index: u16,
        sub: u8,
        value: Value,
    ) -> Result<bool, BringUpError> {
        match self.write(joint, index, sub, value) {
            Err(BringUpError::Sdo {
                error: SdoError::Aborted { code, .. },
                ..
            }) if code == AbortCode::NO_OBJECT || code == AbortCode::NO_SUBINDEX => {
                let what = OPTIONAL_OBJECTS
                    .iter()
                    .find(|(i, _)| *i == index)
                    .map_or("optional object", |(_, name)| name);
                tracing::warn!(
                    joint = self.joint_config(joint).name,
                    node = self.drives[joint].node,
                    "the drive has no {what} ({}): not written",
                    Address::new(index, sub)
                );
                Ok(false)
            }
            other => other.map(|()| true),
        }
    }

    /// A read that tolerates an absent object (`None`).
    fn read_if_present(
        &mut self,
        joint: usize,
        index: u16,
        sub: u8,
    ) -> Result<Option<Value>, BringUpError> {
        match self.read(joint, index, sub) {
            Ok(value) => Ok(Some(value)),
            Err(BringUpError::Sdo {
                error: SdoError::Aborted { code, .. },
                ..
            }) if code == AbortCode::NO_OBJECT || code == AbortCode::NO_SUBINDEX => Ok(None),
            Err(error) => Err(error),
        }
    }

    fn read(&mut self, joint: usize, index: u16, sub: u8) -> Result<Value, BringUpError> {
        match self.sdo(joint, Request::Read(Address::new(index, sub)))? {
            Response::Read(_, value) => Ok(value),
            _ => Err(BringUpError::Sdo {
                joint: self.joint_config(joint).name.clone(),
                node: self.drives[joint].node,
                error: SdoError::Unsupported {
                    address: Address::new(index, sub),
                    command: 0x60,
                },
            }),
        }
    }

    /// The SDO configuration of one node in pre-operational (see docs/joints.md,
    /// "Bring-up"): identity, modes, the bus cycle, the PDOs, limits and supervision
    /// objects, the profile's init SDOs, then the actual position.
    fn configure(&mut self, joint: usize) -> Result<(), BringUpError> {
        let node = self.drives[joint].node;
        let cfg = self.joint_config(joint).clone();
        let hb = self.config.heartbeat.clone();
        self.check_identity(joint)?;
        if let Some(supported) = self.read_if_present(joint, 0x6502, 0)? {
            const CSP: u32 = 1 << 7;
            const HOMING: u32 = 1 << 5;
            for (bit, needed, mode) in [
                (CSP, true, "cyclic synchronous position (bit 7)"),
                (
                    HOMING,
                    cfg.profile.homing.is_some(),
                    "homing (bit 5), which its profile uses",
                ),
            ] {
                if needed && supported.as_u32() & bit == 0 {
                    return Err(BringUpError::ModeNotSupported {
                        mode,
                        joint: cfg.name,
                        node,
                        supported: supported.as_u32(),
                    });
                }
            }
        }
        self.write(joint, 0x6060, 0, Value::i8(MODE_CSP))?;
        self.await_mode(joint, MODE_CSP)?;
        if let Some(homing) = &cfg.profile.homing {
            self.write(joint, 0x6098, 0, Value::i8(homing.method))?;
            self.write(joint, 0x6099, 1, Value::u32(homing.speed_switch))?;
            self.write(joint, 0x6099, 2, Value::u32(homing.speed_zero))?;
            if homing.acceleration != 0 {
                self.write(joint, 0x609a, 0, Value::u32(homing.acceleration))?;
            }
            self.write(joint, 0x607c, 0, Value::i32(homing.offset))?;
        }
        self.write(
            joint,
            0x60c2,
            1,
            Value::u8(self.config.cycle_ms.min(255) as u8),
        )?;
        self.write(joint, 0x60c2, 2, Value::i8(-3))?;
        self.write_optional(joint, 0x1006, 0, Value::u32(self.config.cycle_us()))?;
        for (comm, map, base, entries) in [
            (0x1400, 0x1600, cob::RPDO1_BASE, &pdo::RPDO1_MAPPING[..]),
            (0x1800, 0x1a00, cob::TPDO1_BASE, &pdo::TPDO1_MAPPING[..]),
        ] {
            self.configure_pdo(joint, comm, map, u32::from(base) + u32::from(node), entries)?;
        }
        // RPDO/TPDO 2-4 at factory settings would send or take data nobody configured.
        for n in 1..4 {
            self.disable_pdo(joint, 0x1400 + n)?;
            self.disable_pdo(joint, 0x1800 + n)?;
        }
        let (low, high) = (cfg.to_counts(cfg.lower), cfg.to_counts(cfg.upper));
        if self.write_optional(joint, 0x607d, 1, Value::i32(low.min(high)))? {
            self.write_optional(joint, 0x607d, 2, Value::i32(low.max(high)))?;
        }
        let window = (cfg.following_error_rad * cfg.counts_per_rad).abs().round() as u32;
        self.write_optional(joint, 0x6065, 0, Value::u32(window))?;
        self.write_optional(joint, 0x6066, 0, Value::u16(cfg.following_error_timeout_ms))?;
        // Quick stop: slow down on the quick-stop ramp, then Switch On Disabled.
        self.write_optional(joint, 0x605a, 0, Value::i16(2))?;
        // Abort connection (heartbeat of the master lost): quick stop.
        self.write_optional(joint, 0x6007, 0, Value::i16(3))?;
        self.write(joint, 0x1017, 0, Value::u16(hb.drive_producer_ms))?;
        let consumer = (u32::from(hb.master_node_id) << 16) | u32::from(hb.drive_consumer_ms);
        self.write(joint, 0x1016, 1, Value::u32(consumer))?;
        for sdo in &cfg.profile.init {
            let value = Value::new(&sdo.bytes()).unwrap_or_default();
            self.write(joint, sdo.index, sdo.sub, value)?;
            let read = self.read(joint, sdo.index, sdo.sub)?;
            let mask = low_bytes_mask(value);
            if read.as_u32() & mask != value.as_u32() & mask {
                return Err(BringUpError::ReadBackDiffers {
                    joint: cfg.name,
                    node,
                    what: format!("init SDO {:?}", sdo.name),
                    address: Address::new(sdo.index, sdo.sub),
                    wrote: value.as_u32() & mask,
                    read: read.as_u32() & mask,
                });
            }
        }
        let actual = self.read(joint, 0x6064, 0)?.as_i32();
        let position = cfg.to_rad(actual);
        // An incremental position means nothing before homing.
        let referenced = cfg.profile.homing.is_none();
        self.drives[joint].referenced = referenced;
        if referenced && (position < cfg.lower || position > cfg.upper) {
            return Err(BringUpError::OutsideLimits {
                joint: cfg.name,
                node,
                position,
            });
        }
        let drive = &mut self.drives[joint];
        drive.actual = actual;
        drive.motion = Motion {
            position,
            velocity: 0.0,
        };
        Ok(())
    }

    /// 0x1018 vendor and product: logged, and checked against the profile's. A swapped
    /// node id would otherwise drive the wrong axis.
    fn check_identity(&mut self, joint: usize) -> Result<(), BringUpError> {
        // CiA 301 makes only the vendor id mandatory.
        let vendor = self.read(joint, 0x1018, 1)?.as_u32();
        let product = self
            .read_if_present(joint, 0x1018, 2)?
            .map_or(0, |value| value.as_u32());
        let cfg = self.joint_config(joint);
        tracing::info!(
            joint = cfg.name,
            node = cfg.node_id,
            "drive identity: vendor {vendor:#010x} product {product:#010x}"
        );
        let profile = &cfg.profile;
        let differs = |want: Option<u32>, found| want.is_some_and(|want| want != found);
        if differs(profile.vendor_id, vendor) || differs(profile.product_code, product) {
            return Err(BringUpError::WrongIdentity {
                joint: cfg.name.clone(),
                node: cfg.node_id,
                profile: cfg.profile_name.clone().unwrap_or_default(),
                want_vendor: profile.vendor_id,
                want_product: profile.product_code,
                found_vendor: vendor,
                found_product: product,
            });
        }
        Ok(())
    }

    /// Polls 0x6061 until it shows `mode`: a drive may take a while to switch modes.
    fn await_mode(&mut self, joint: usize, mode: i8) -> Result<(), BringUpError> {
        let timeout_ms = self.config.timeouts.transition_ms;
        let deadline = Instant::now() + Duration::from_millis(timeout_ms);
        loop {
            let display = self.read(joint, 0x6061, 0)?.as_i32();
            if display == i32::from(mode) {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(BringUpError::ModeNotConfirmed {
                    joint: self.joint_config(joint).name.clone(),
                    node: self.drives[joint].node,
                    mode,
                    display,
                    timeout_ms,
                });
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// One PDO: disabled, synchronous (every SYNC), mapped as `entries`, enabled at
    /// `cob_id`. Bit 30 of the COB-ID (RTR) is kept as the drive has it; a mapping the drive
    /// already holds (a fixed, read-only one included) is not rewritten.
    fn configure_pdo(
        &mut self,
        joint: usize,
        comm: u16,
        map: u16,
        cob_id: u32,
        entries: &[u32],
    ) -> Result<(), BringUpError> {
        const INVALID: u32 = 0x8000_0000;
        const NO_RTR: u32 = 0x4000_0000;
        let current = self.read(joint, comm, 1)?.as_u32();
        let cob_id = cob_id | (current & NO_RTR);
        if current & INVALID == 0 {
            self.write(joint, comm, 1, Value::u32(current | INVALID))?;
        }
        self.write(joint, comm, 2, Value::u8(1))?;
        let count = self.read(joint, map, 0)?.as_u32();
        let mut mapped = count as usize == entries.len();
        for (sub, entry) in (1u8..).zip(entries) {
            if !mapped {
                break;
            }
            mapped = self.read(joint, map, sub)?.as_u32() == *entry;
        }
        if !mapped {
            self.write(joint, map, 0, Value::u8(0))?;
            for (sub, entry) in (1u8..).zip(entries) {
                self.write(joint, map, sub, Value::u32(*entry))?;
            }
            self.write(joint, map, 0, Value::u8(entries.len() as u8))?;
        }
        self.write(joint, comm, 1, Value::u32(cob_id))
    }

    /// Sets the invalid bit of a PDO the master does not use; a drive without it is fine.
    fn disable_pdo(&mut self, joint: usize, comm: u16) -> Result<(), BringUpError> {
        const INVALID: u32 = 0x8000_0000;
        match self.read_if_present(joint, comm, 1)? {
            Some(current) if current.as_u32() & INVALID == 0 => {
                self.write(joint, comm, 1, Value::u32(current.as_u32() | INVALID))
            }
            _ => Ok(()),
        }
    }

    /// Cycles until every drive is Switched On or a fault latched (then the master stays
    /// up in `Fault`, for the operator to see and reset). Three transitions at most, each
    /// with its own time-out: the supervision ends this.
    fn run_until_standby(&mut self) -> Result<(), CanError> {
        // The first cycle's heartbeats may still be from before NMT start.
        self.cycle(MotionRequest::Stop)?;
        self.bringing_up = false;
        loop {
            if self.fault.is_some() {
                tracing::error!(fault = ?self.fault, "a drive faulted at bring-up: left in Fault until the operator's fault reset");
                return Ok(());
            }
            if self.all_in(DriveState::SwitchedOn) {
                return Ok(());
            }
            self.cycle(MotionRequest::Stop)?;
        }
    }

    fn all_in(&self, state: DriveState) -> bool {
        self.drives[..self.joints].iter().all(|d| d.state == state)
    }

    /// Cycles (holding still) until [`enable`](Self::enable) has every drive in Operation
    /// Enabled: for tools and tests that drive the master themselves.
    pub fn run_until_enabled(&mut self) -> Result<(), EnableError> {
        self.enable()?;
        while self.mode != MasterMode::Operational {
            if let Some(fault) = self.cycle(MotionRequest::Stop)?.new_fault {
                return Err(EnableError::FaultWhileEnabling(fault));
            }
        }
        Ok(())
    }

    /// A cyclic frame: a failure (a full transmit queue, a controller down) drops it and is
    /// counted, the cycle goes on; consecutive failing cycles fault (see `supervise`).
    fn send_cyclic(&mut self, frame: &CanFrame) -> bool {
        let sent = self.send(frame).is_ok();
        if !sent {
            self.stats.dropped_frames += 1;
            self.send_failed = true;
        }
        sent
    }

    /// An error frame from the CAN controller: counted, and the error state it reports
    /// kept (bus-off faults in `supervise`).
    fn observe_bus_error(&mut self, error: &BusError) {
        self.stats.error_frames += 1;
        if let Some(state) = error.error_state()
            && state != self.stats.error_state
        {
            tracing::warn!(from = ?self.stats.error_state, to = ?state, "CAN controller error state");
            self.stats.error_state = state;
        }
    }

    /// The COB-ID of `frame` if only a master sends it: then it is another master's.
    fn master_only(&self, frame: &CanFrame) -> Option<u16> {
        let ours = match Cob::of(frame) {
            Cob::Nmt | Cob::Sync => true,
            Cob::Rpdo1(node) => self.joint_of(node).is_some(),
            Cob::Heartbeat(node) => node == self.config.heartbeat.master_node_id,
            _ => false,
        };
        ours.then(|| frame.id().map_or(0, |id| id.raw() as u16))
    }

    /// Handles a frame outside the TPDO collection: heartbeats, emergencies, late TPDOs,
    /// error frames, another master's frames.
    fn observe(&mut self, frame: &CanFrame, collecting: bool) {
        if let CanFrame::Error(error) = frame {
            self.observe_bus_error(error);
            return;
        }
        if let Some(cob_id) = self.master_only(frame) {
            if self.foreign_master.is_none() {
                tracing::error!(
                    cob_id = format_args!("{cob_id:#05x}"),
                    "a frame only a master sends, from someone else: another master on the bus"
                );
                self.foreign_master = Some(cob_id);
            }
            return;
        }
        let now = self.clock.now_ns();
        if let Some((node, state)) = nmt::decode_heartbeat(frame) {
            if let Some(joint) = self.joint_of(node) {
                let drive = &mut self.drives[joint];
                drive.last_heartbeat_ns = now;
                if !self.bringing_up && state == NmtState::BootUp {
                    drive.rebooted = true;
                }
                // At bring-up a heartbeat may still tell of pre-operational from before NMT
                // start; the state is judged only from heartbeats sent afterwards.
                drive.heartbeat_state = (!self.bringing_up).then_some(state);
            }
        } else if let Some((node, emergency)) = Emergency::decode(frame) {
            if let Some(joint) = self.joint_of(node) {
                self.stats.emergencies += 1;
                tracing::warn!(
                    joint,
                    node,
                    code = emergency.code,
                    register = emergency.register,
                    class = emergency.class(),
                    "EMCY"
                );
                if emergency.code != 0 {
                    self.drives[joint].emergency = Some(emergency);
                }
            }
        } else if let Some((node, tpdo)) = Tpdo1::decode(frame)
            && let Some(joint) = self.joint_of(node)
        {
            if collecting && !self.drives[joint].tpdo_seen {
                let drive = &mut self.drives[joint];
                drive.tpdo_seen = true;
                if tpdo.statusword & status::WARNING != 0 && drive.statusword & status::WARNING == 0
                {
                    self.stats.warnings += 1;
                    tracing::warn!(joint, node, statusword = tpdo.statusword, "drive warning");
                }
                drive.statusword = tpdo.statusword;
                drive.actual = tpdo.actual;
                let state = DriveState::from_statusword(tpdo.statusword);
                if state != drive.state {
                    drive.state = state;
                    drive.state_since_cycle = self.cycle;
                }
            } else {
                self.stats.late_tpdos += 1;
            }
        }
    }

    /// One bus cycle: wait for the deadline, send RPDOs and SYNC, collect, supervise.
    pub fn cycle(&mut self, request: MotionRequest) -> Result<CycleReport, CanError> {
        let deadline_ns = self.await_deadline();
        self.run_cycle(deadline_ns, request)
    }

    /// Sleeps to the next deadline of the constant-period bus cycle and returns it; the
    /// caller then decides the request and runs that cycle with [`run_cycle`](Self::run_cycle).
    pub fn await_deadline(&mut self) -> u64 {
        self.timer.wait(self.clock.as_ref())
    }

    /// When the next [`cycle`](Self::cycle) runs (master clock).
    pub fn next_deadline_ns(&self) -> u64 {
        self.timer.next_deadline_ns()
    }

    /// The cycle of `deadline_ns` (from [`await_deadline`](Self::await_deadline)): RPDOs,
    /// SYNC, the TPDOs of that SYNC, supervision.
    pub fn run_cycle(
        &mut self,
        deadline_ns: u64,
        request: MotionRequest,
    ) -> Result<CycleReport, CanError> {
        self.stats.overruns = self.timer.overruns();
        self.cycle += 1;
        self.stats.cycles = self.cycle;
        while let Some(frame) = self.bus.receive(Duration::ZERO)? {
            self.stats.frames_received += 1;
            self.observe(&frame, false);
        }
        self.send_failed = false;
        let now = self.clock.now_ns();
        if now >= self.next_heartbeat_ns {
            let beat =
                nmt::heartbeat_frame(self.config.heartbeat.master_node_id, NmtState::Operational);
            self.send_cyclic(&beat);
            self.next_heartbeat_ns =
                now + u64::from(self.config.heartbeat.master_producer_ms) * 1_000_000;
        }
        self.plan(request);
        for joint in 0..self.joints {
            let drive = &self.drives[joint];
            let rpdo = Rpdo1 {
                controlword: drive.controlword,
                target: self.config.joints[joint].to_counts(drive.motion.position),
            };
            let frame = rpdo.frame(drive.node);
            self.send_cyclic(&frame);
        }
        let write_ns = self.clock.now_ns();
        // Without a SYNC no drive answers: nothing to wait for, and no TPDO is missing.
        self.sync_sent = self.send_cyclic(&pdo::sync_frame());
        self.collect()?;
        let new_fault = self.supervise();
        if self.mode == MasterMode::Enabling && self.all_in(DriveState::OperationEnabled) {
            tracing::info!("every drive in Operation Enabled: operational");
            self.mode = MasterMode::Operational;
        }
        if self.mode == MasterMode::Homing
            && self.all_in(DriveState::SwitchedOn)
            && (0..self.joints).all(|joint| {
                self.drives[joint].homed || self.config.joints[joint].profile.homing.is_none()
            })
        {
            self.finish_homing();
        }
        if self.mode == MasterMode::Resetting && self.all_in(DriveState::SwitchedOn) {
            tracing::info!("faults reset, every drive Switched On: standby (enable needed)");
            self.mode = MasterMode::Standby;
        }
        Ok(CycleReport {
            cycle: self.cycle,
            deadline_ns,
            write_ns,
            mode: self.mode,
            new_fault,
        })
    }

    /// Sets each drive's controlword and commanded motion for this cycle.
    fn plan(&mut self, request: MotionRequest) {
        let dt = self.config.cycle_s();
        for joint in 0..self.joints {
            let to_rad = self.config.joints[joint].to_rad(self.drives[joint].actual);
            let drive = &mut self.drives[joint];
            let Some(limits) = drive.limits else { continue };
            // Seeded from the actual position until enabled: enabling never jumps.
            let seeded = Motion {
                position: to_rad.clamp(limits.lower, limits.upper),
                velocity: 0.0,
            };
            match self.mode {
                MasterMode::Standby | MasterMode::Resetting => {
                    drive.motion = seeded;
                    let reset = self.mode == MasterMode::Resetting;
                    let command =
                        state::next_switch_on_command(drive.state, drive.controlword, reset)
                            .unwrap_or(Command::SwitchOn);
                    drive.controlword = command.controlword();
                }
                MasterMode::Homing => {
                    drive.motion = seeded;
                    let homes = self.config.joints[joint].profile.homing.is_some();
                    let command = if !homes || drive.homed {
                        state::next_switch_on_command(drive.state, drive.controlword, false)
                            .unwrap_or(Command::SwitchOn)
                    } else {
                        enable_step(drive.state, drive.controlword)
                    };
                    let mut word = command.controlword();
                    // Bit 4 rises once the drive is in Operation Enabled: the start.
                    if homes
                        && !drive.homed
                        && drive.state == DriveState::OperationEnabled
                        && drive.controlword & 0x0f == 0x0f
                    {
                        word |= HOMING_START;
                    }
                    drive.controlword = word;
                }
                MasterMode::Enabling => {
                    if drive.state != DriveState::OperationEnabled {
                        drive.motion = seeded;
                    }
                    // A drive that faults now latches (see `supervise`): no reset here.
                    drive.controlword = enable_step(drive.state, drive.controlword).controlword();
                }
                MasterMode::Operational => {
                    match request {
                        MotionRequest::Track(targets) => {
                            limits.step_towards(&mut drive.motion, targets[joint], dt)
                        }
                        MotionRequest::Stop => limits.step_velocity(&mut drive.motion, 0.0, dt),
                    }
                    drive.controlword = Command::EnableOperation.controlword();
                }
                MasterMode::QuickStop | MasterMode::Fault => {
                    drive.motion.velocity = 0.0;
                    drive.controlword = Command::QuickStop.controlword();
                }
                MasterMode::Disabled => {
                    drive.motion.velocity = 0.0;
                    drive.controlword = Command::Shutdown.controlword();
                }
            }
        }
    }

    /// Receives until every drive's TPDO1 of this SYNC is in or the window closes.
    fn collect(&mut self) -> Result<(), CanError> {
        for drive in self.active_drives_mut() {
            drive.tpdo_seen = false;
        }
        let window = if self.sync_sent {
            Duration::from_millis(self.config.timeouts.tpdo_window_ms)
        } else {
            Duration::ZERO
        };
        let start = Instant::now();
        let deadline = start + window;
        let mut read_after_window = 0;
        while !self.drives[..self.joints].iter().all(|d| d.tpdo_seen) {
            // Once the window is over, only what is already queued is read (`receive` with a
            // zero time-out): an answer that came in time but found this thread descheduled
            // still counts — the master's lateness is not the drive's.
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                if read_after_window == MAX_READ_AFTER_WINDOW {
                    break;
                }
                read_after_window += 1;
            }
            let Some(frame) = self.bus.receive(remaining)? else {
                break;
            };
            self.stats.frames_received += 1;
            self.observe(&frame, true);
        }
        let collected_for = start.elapsed();
        let missing = self.drives[..self.joints]
            .iter()
            .enumerate()
            .filter(|(_, d)| !d.tpdo_seen)
            .fold(0u32, |mask, (joint, _)| mask | 1 << joint);
        if missing == 0 {
            self.stats.answers.record(collected_for);
        } else if self.sync_sent {
            // Rare by design; the line (which formats, so allocates) is its only cost.
            tracing::warn!(
                cycle = self.cycle,
                joints = %JointSet(missing),
                window_ms = self.config.timeouts.tpdo_window_ms,
                collected_for_ms = collected_for.as_secs_f64() * 1e3,
                "bus cycle incomplete: no TPDO within the window"
            );
        }
        Ok(())
    }

    /// Checks every drive; latches the first fault and quick-stops all drives on it.
    fn supervise(&mut self) -> Option<Fault> {
        let now = self.clock.now_ns();
        let consumer_ns = u64::from(self.config.heartbeat.master_consumer_ms) * 1_000_000;
        let transition_cycles = self
            .config
            .cycles_for_ms(self.config.timeouts.transition_ms);
        let mut found = None;
        let mut incomplete = false;
        self.send_failure_cycles = if self.send_failed {
            self.send_failure_cycles + 1
        } else {
            0
        };
        let bus_reason = if self.stats.error_state == ErrorState::BusOff {
            Some(FaultReason::BusOff)
        } else if let Some(cob_id) = self.foreign_master {
            Some(FaultReason::ForeignMaster { cob_id })
        } else if self.send_failure_cycles >= self.config.timeouts.send_failure_cycles {
            Some(FaultReason::SendFailed)
        } else {
            None
        };
        if let Some(reason) = bus_reason
            && self.fault.is_none()
        {
            found = Some(Fault {
                joint: 0,
                node: 0,
                cycle: self.cycle,
                reason,
            });
        }
        for joint in 0..self.joints {
            let drive = &mut self.drives[joint];
            let cfg = &self.config.joints[joint];
            if drive.tpdo_seen {
                drive.missing_tpdo_cycles = 0;
            } else if self.sync_sent {
                self.stats.missing_tpdos += 1;
                incomplete = true;
                drive.missing_tpdo_cycles += 1;
            }
            let actual = cfg.to_rad(drive.actual);
            let following = (drive.motion.position - actual).abs() > cfg.following_error_rad;
            if following && self.mode == MasterMode::Operational && drive.tpdo_seen {
                drive.following_error_cycles += 1;
            } else {
                drive.following_error_cycles = 0;
            }
            let following_limit = self
                .config
                .cycles_for_ms(cfg.following_error_timeout_ms.into());
            let word = drive.statusword;
            let reason = if now.saturating_sub(drive.last_heartbeat_ns) > consumer_ns {
                Some(FaultReason::HeartbeatLost)
            } else if let Some(state) = drive
                .heartbeat_state
                .filter(|s| *s != NmtState::Operational)
            {
                Some(FaultReason::NotOperational(state))
            } else if let Some(emergency) = drive.emergency.take() {
                Some(FaultReason::Emergency(emergency))
            } else if drive.missing_tpdo_cycles >= self.config.timeouts.missing_tpdo_cycles {
                Some(FaultReason::MissingTpdo)
            } else if self.mode == MasterMode::Homing {
                let homing = cfg.profile.homing.as_ref();
                let limit = homing.map_or(0, |h| self.config.cycles_for_ms(h.timeout_ms));
                if word & status::FAULT != 0 {
                    Some(FaultReason::DriveFault { statusword: word })
                } else if homing.is_none() || drive.homed {
                    None
                } else if drive.state == DriveState::OperationEnabled && word & HOMING_ERROR != 0 {
                    Some(FaultReason::HomingError { statusword: word })
                } else if drive.state == DriveState::OperationEnabled
                    && drive.controlword & HOMING_START != 0
                    && word & (HOMING_ATTAINED | status::TARGET_REACHED)
                        == HOMING_ATTAINED | status::TARGET_REACHED
                {
                    tracing::info!(joint = cfg.name, "homing attained");
                    drive.homed = true;
                    None
                } else {
                    // Walking to Operation Enabled, then the method itself.
                    (self.cycle - self.homing_since_cycle >= transition_cycles + limit)
                        .then_some(FaultReason::HomingTimeout { state: drive.state })
                }
            } else if let Some(goal) = self.mode.goal_state() {
                let in_fault = word & status::FAULT != 0;
                if in_fault && self.mode != MasterMode::Resetting {
                    Some(FaultReason::DriveFault { statusword: word })
                } else {
                    (drive.state != goal
                        && self.cycle - drive.state_since_cycle >= transition_cycles)
                        .then_some(FaultReason::TransitionTimeout { state: drive.state })
                }
            } else if self.mode != MasterMode::Operational {
                None
            } else if word & status::FAULT != 0 {
                Some(FaultReason::DriveFault { statusword: word })
            } else if word & status::FOLLOWING_ERROR != 0 {
                Some(FaultReason::DriveFollowingError { statusword: word })
            } else if drive.state != DriveState::OperationEnabled {
                Some(FaultReason::LeftOperationEnabled { state: drive.state })
            } else if drive.following_error_cycles >= following_limit {
                Some(FaultReason::FollowingError {
                    commanded: drive.motion.position,
                    actual,
                })
            } else {
                None
            };
            if let Some(reason) = reason
                && found.is_none()
                && self.fault.is_none()
            {
                found = Some(Fault {
                    joint,
                    node: drive.node,
                    cycle: self.cycle,
                    reason,
                });
            }
        }
        if incomplete {
            self.stats.incomplete_cycles += 1;
        }
        if let Some(fault) = found {
            tracing::error!(?fault, "joint fault: quick-stopping all drives");
            self.fault = Some(fault);
            self.mode = MasterMode::Fault;
        }
        found
    }

    /// At the end of a controlled stop (the joints at rest): controlword Shutdown to every
    /// drive, cycle by cycle, until each reports Ready to Switch On (or Switch On Disabled),
    /// at most `timeouts.transition_ms`. Returns whether every drive is disabled; a drive
    /// that does not follow is left to its heartbeat consumer (it quick-stops when the
    /// master's heartbeat ends).
    pub fn disable(&mut self) -> Result<bool, CanError> {
        if self.mode != MasterMode::Fault {
            self.mode = MasterMode::Disabled;
        }
        let cycles = self
            .config
            .cycles_for_ms(self.config.timeouts.transition_ms);
        for _ in 0..=cycles {
            self.cycle(MotionRequest::Stop)?;
            let disabled = self.drives[..self.joints].iter().all(|drive| {
                matches!(
                    drive.state,
                    DriveState::ReadyToSwitchOn | DriveState::SwitchOnDisabled
                )
            });
            if disabled {
                return Ok(true);
            }
        }
        Ok(false)
    }

    /// Quick stop of every drive (controlword 0x02) until [`Self::standby`] (or a fault
    /// reset, after a fault).
    pub fn quick_stop(&mut self) {
        if self.mode != MasterMode::Fault {
            self.mode = MasterMode::QuickStop;
        }
    }

    /// The operator's enable: from `Standby` with every drive Switched On, on to Operation
    /// Enabled (`Enabling`, then `Operational`), holding where the joints are. Refused with
    /// a latched fault or while a drive is not yet Switched On; already enabled is fine.
    pub fn enable(&mut self) -> Result<(), EnableError> {
        match self.mode {
            MasterMode::Enabling | MasterMode::Operational => return Ok(()),
            MasterMode::Fault => return Err(self.faulted()),
            MasterMode::Resetting
            | MasterMode::Homing
            | MasterMode::Disabled
            | MasterMode::QuickStop => {
                return Err(EnableError::Busy);
            }
            MasterMode::Standby => {}
        }
        if let Some(joint) = (0..self.joints).find(|&j| !self.drives[j].referenced) {
            return Err(EnableError::NotReferenced {
                joint,
                node: self.drives[joint].node,
            });
        }
        self.every_drive_switched_on()?;
        tracing::info!("operator enable: drives to Operation Enabled");
        self.enter(MasterMode::Enabling);
        Ok(())
    }

    /// The operator's homing: from `Standby` with every drive Switched On, each drive whose
    /// profile homes is switched to homing mode (SDO, between two cycles: the drives stand
    /// still) and `Homing` runs its method; the master returns to `Standby` with those
    /// drives in CSP again and referenced. Drives without homing are left Switched On.
    pub fn home(&mut self) -> Result<(), EnableError> {
        match self.mode {
            MasterMode::Standby => {}
            MasterMode::Fault => return Err(self.faulted()),
            _ => return Err(EnableError::Busy),
        }
        self.every_drive_switched_on()?;
        let homes =
            |master: &Self, joint: usize| master.joint_config(joint).profile.homing.is_some();
        if !(0..self.joints).any(|joint| homes(self, joint)) {
            return Err(EnableError::NothingToHome);
        }
        for joint in 0..self.joints {
            if !homes(self, joint) {
                continue;
            }
            self.write(joint, 0x6060, 0, Value::i8(MODE_HOMING))?;
            self.await_mode(joint, MODE_HOMING)?;
            self.drives[joint].homed = false;
            self.drives[joint].referenced = false;
        }
        tracing::info!("operator homing");
        self.enter(MasterMode::Homing);
        Ok(())
    }

    /// `NotSwitchedOn` for the first drive not in Switched On.
    fn every_drive_switched_on(&self) -> Result<(), EnableError> {
        match (0..self.joints).find(|&j| self.drives[j].state != DriveState::SwitchedOn) {
            Some(joint) => Err(EnableError::NotSwitchedOn {
                joint,
                node: self.drives[joint].node,
                state: self.drives[joint].state,
            }),
            None => Ok(()),
        }
    }

    fn faulted(&self) -> EnableError {
        EnableError::Faulted(self.fault.expect("Fault mode carries its fault"))
    }

    /// Whether every joint's position is referenced (see [`home`](Self::home)).
    pub fn referenced(&self) -> bool {
        self.drives[..self.joints].iter().all(|d| d.referenced)
    }

    /// Every homing drive attained and back in Switched On: CSP again, checked against the
    /// limits, referenced; `Standby`. A drive that does not follow latches `HomingFailed`.
    fn finish_homing(&mut self) {
        for joint in 0..self.joints {
            if self.joint_config(joint).profile.homing.is_none() {
                continue;
            }
            let back = self
                .write(joint, 0x6060, 0, Value::i8(MODE_CSP))
                .and_then(|()| self.await_mode(joint, MODE_CSP));
            let position = self.actual(joint);
            let cfg = self.joint_config(joint);
            let within = position >= cfg.lower && position <= cfg.upper;
            if let Err(error) = &back {
                tracing::error!(joint = cfg.name, %error, "back to CSP after homing");
            }
            if back.is_err() || !within {
                let fault = Fault {
                    joint,
                    node: self.drives[joint].node,
                    cycle: self.cycle,
                    reason: FaultReason::HomingFailed { position },
                };
                tracing::error!(%fault, "homing failed: quick-stopping all drives");
                self.fault = Some(fault);
                self.mode = MasterMode::Fault;
                return;
            }
            self.drives[joint].referenced = true;
        }
        tracing::info!("every joint referenced: standby (enable needed)");
        self.enter(MasterMode::Standby);
    }

    /// The operator's fault reset: clears the latched fault and walks every drive back to
    /// Switched On (the fault-reset edge of bit 7 for those in Fault) — `Resetting`, then
    /// `Standby`; [`enable`](Self::enable) is still needed. A drive that booted again since
    /// bring-up is configured again first, as at bring-up (SDO, between two cycles; the
    /// drives are quick-stopped), and started. Returns whether a fault was latched (without
    /// one nothing changes); a drive that cannot be configured keeps the fault.
    pub fn fault_reset(&mut self) -> Result<bool, BringUpError> {
        if self.mode != MasterMode::Fault {
            return Ok(false);
        }
        for joint in 0..self.joints {
            if !self.drives[joint].rebooted {
                continue;
            }
            tracing::info!(
                joint = self.joint_config(joint).name,
                "the drive booted again: configuring it as at bring-up"
            );
            self.configure(joint)?;
            let node = self.drives[joint].node;
            self.send(&NmtCommand::Start.frame(node))?;
            let now = self.clock.now_ns();
            let drive = &mut self.drives[joint];
            drive.rebooted = false;
            drive.heartbeat_state = None;
            drive.last_heartbeat_ns = now;
            drive.missing_tpdo_cycles = 0;
        }
        tracing::info!(fault = ?self.fault, "operator fault reset");
        self.fault = None;
        self.foreign_master = None;
        self.enter(MasterMode::Resetting);
        Ok(true)
    }

    /// The operator's disable (the joints at rest): every drive back to Switched On
    /// (Disable Operation), `Standby`. Nothing to do in `Standby`, `Resetting`, `Fault` or
    /// `Disabled`; returns whether the mode changed.
    pub fn standby(&mut self) -> bool {
        if !matches!(
            self.mode,
            MasterMode::Enabling | MasterMode::Operational | MasterMode::QuickStop
        ) {
            return false;
        }
        tracing::info!("operator disable: drives to Switched On");
        self.enter(MasterMode::Standby);
        true
    }

    /// Starts `mode` afresh: transition time-outs count from now, old emergencies and
    /// following errors forgotten, targets seeded from the actual positions.
    fn enter(&mut self, mode: MasterMode) {
        self.mode = mode;
        let cycle = self.cycle;
        self.homing_since_cycle = cycle;
        for joint in 0..self.joints {
            let actual = self.actual(joint);
            let drive = &mut self.drives[joint];
            drive.emergency = None;
            drive.following_error_cycles = 0;
            drive.state_since_cycle = cycle;
            // Restart from standstill where the joint is, whatever was commanded before.
            if let Some(limits) = drive.limits {
                drive.motion = Motion {
                    position: actual.clamp(limits.lower, limits.upper),
                    velocity: 0.0,
                };
            }
        }
    }

    pub fn mode(&self) -> MasterMode {
        self.mode
    }

    pub fn fault(&self) -> Option<Fault> {
        self.fault
    }

    pub fn stats(&self) -> BusStats {
        self.stats
    }

    pub fn joints(&self) -> usize {
        self.joints
    }

    pub fn config(&self) -> &JointsConfig {
        &self.config
    }

    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// The commanded motion of `joint` (rad, rad/s).
    pub fn commanded(&self, joint: usize) -> Motion {
        self.drives[joint].motion
    }

    /// The last reported actual position of `joint` (rad).
    pub fn actual(&self, joint: usize) -> f64 {
        self.config.joints[joint].to_rad(self.drives[joint].actual)
    }

    pub fn drive_state(&self, joint: usize) -> DriveState {
        self.drives[joint].state
    }

    pub fn statusword(&self, joint: usize) -> u16 {
        self.drives[joint].statusword
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_read_as_the_operator_needs_them() {
        let emergency = Fault {
            joint: 1,
            node: 2,
            cycle: 7,
            reason: FaultReason::Emergency(Emergency {
                code: 0x2310,
                register: 0x03,
                vendor: [0; 5],
            }),
        };
        assert_eq!(
            emergency.to_string(),
            "joint 2 (node 2): EMCY 0x2310 continuous over-current, error register 0x03 (generic, current) (cycle 7)"
        );
        let bus = Fault {
            joint: 0,
            node: 0,
            cycle: 9,
            reason: FaultReason::ForeignMaster { cob_id: 0x080 },
        };
        assert_eq!(
            bus.to_string(),
            "bus: another master on the bus (COB-ID 0x080) (cycle 9)"
        );
    }

    #[test]
    fn answer_times_give_bucket_edges_capped_by_the_maximum() {
        let mut times = AnswerTimes::default();
        assert_eq!(times.quantile(0.5), None);
        for us in [100, 200, 300, 400, 1_100] {
            times.record(Duration::from_micros(us));
        }
        times.record(Duration::from_millis(30));
        assert_eq!(times.count(), 6);
        // Ranks 3 of 6: the third is 300 µs, in the bucket 250..500 µs.
        assert_eq!(times.quantile(0.5), Some(Duration::from_micros(500)));
        // The 30 ms answer is in the open last bucket: its edge is capped by the maximum.
        assert_eq!(times.quantile(0.99), Some(Duration::from_millis(30)));
        assert_eq!(times.max(), Duration::from_millis(30));
        let mut small = AnswerTimes::default();
        small.record(Duration::from_micros(120));
        assert_eq!(small.quantile(1.0), Some(Duration::from_micros(120)));
    }
}
