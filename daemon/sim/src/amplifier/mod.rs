//! Simulated CiA 402 amplifiers: one CANopen slave per joint on any [`CanTransport`], with
//! the object-dictionary subset of a CSP drive, an SDO server, NMT, boot-up and heartbeat
//! producer, a heartbeat consumer that quick-stops when the master falls silent, the drive
//! state machine, a first-order-lag servo with a following-error limit, and fault injection.

pub mod cell;
mod dictionary;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use vservo_can::{CanError, CanFrame, CanTransport};
use vservo_canopen::cob::Cob;
use vservo_canopen::nmt::{self, NmtCommand, NmtState};
use vservo_canopen::pdo::{Emergency, Rpdo1, Tpdo1};
use vservo_canopen::sdo::{AbortCode, Address, Request, Response};
use vservo_canopen::state::{Command, DriveState, status};
use vservo_joints::clock::Clock;
use vservo_math::robot::JointLag;

pub use dictionary::{Dictionary, PRODUCT_CODE, VENDOR_ID};

/// Frames one [`Amplifier::poll`] handles at most, so the time-driven duties still run under
/// a flood.
const MAX_FRAMES_PER_POLL: usize = 64;

/// EMCY codes this drive sends (CiA 301 / 402).
pub const EMCY_HEARTBEAT: u16 = 0x8130;
pub const EMCY_FOLLOWING_ERROR: u16 = 0x8611;

/// The simulated drive's physical side.
#[derive(Clone, Copy, Debug)]
pub struct AmplifierConfig {
    pub node_id: u8,
    /// Position at power-on (counts).
    pub initial_position: i32,
    /// The position loop, following the target like a first-order lag.
    pub servo: JointLag,
    /// Default following-error window (counts) until the master writes 0x6065.
    pub following_window: u32,
}

/// Faults a test can inject; shared with the running amplifier.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Injection {
    /// Sent once as EMCY with this error code.
    pub emergency: Option<u16>,
    /// Enter Fault Reaction Active → Fault (cleared by a fault reset).
    pub trip_fault: bool,
    /// Statusword warning bit while set.
    pub warning: bool,
    /// No heartbeats while set.
    pub heartbeat_stopped: bool,
    /// No TPDOs while set.
    pub tpdo_silent: bool,
    /// The drive refuses every transition into this state.
    pub refuse_state: Option<DriveState>,
    /// Every SDO access to this object is aborted with this code (NO_OBJECT: a drive
    /// without it).
    pub sdo_abort: Option<(Address, AbortCode)>,
    /// Writes to this object are aborted as read-only; reads answer its value.
    pub read_only: Option<Address>,
    /// The servo stops following (a jammed joint): a following error builds up.
    pub stalled: bool,
    /// A power loss: the drive boots again (boot-up message, pre-operational, its PDOs and
    /// heartbeat unconfigured, Switch On Disabled), keeping its position. Taken once.
    pub reboot: bool,
}

/// What a test can observe of a running amplifier.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AmplifierStatus {
    pub nmt: Option<NmtState>,
    pub state: DriveState,
    pub statusword: u16,
    pub target: i32,
    pub actual: i32,
    pub syncs: u64,
    /// The heartbeat consumer saw the master fall silent and quick-stopped the drive.
    pub master_lost: bool,
    /// Largest |target change| between two SYNCs while enabled, and the target range seen.
    pub max_target_step: u32,
    pub min_target: i32,
    pub max_target: i32,
    /// The bus configuration the master wrote: TPDO1's COB-ID (0x1800:1), whether every
    /// other PDO is invalid, the communication cycle period (0x1006, µs) and the
    /// interpolation period (0x60C2 value, ms).
    pub tpdo_cob: u32,
    pub other_pdos_disabled: bool,
    pub cycle_period_us: u32,
    pub interpolation_ms: u8,
    pub quick_stop_deceleration: u32,
}

/// Controlword bit 4 in homing mode: homing operation start.
const HOMING_START: u16 = 1 << 4;
/// Statusword bits 12 and 13 in homing mode.
const HOMING_ATTAINED: u16 = 1 << 12;
const HOMING_ERROR: u16 = 1 << 13;

/// One simulated amplifier on a bus.
pub struct Amplifier<T: CanTransport> {
    bus: T,
    clock: Arc<dyn Clock>,
    config: AmplifierConfig,
    od: Dictionary,
    nmt: NmtState,
    state: DriveState,
    position: f64,
    pending_target: Option<i32>,
    last_controlword: u16,
    next_heartbeat_ns: u64,
    master_heard_ns: Option<u64>,
    following_since_ns: Option<u64>,
    following_error: bool,
    faulted: bool,
    homing: Homing,
    injection: Arc<Mutex<Injection>>,
    status: Arc<Mutex<AmplifierStatus>>,
}

/// Homing mode (0x6060 = 6): where the drive's homing stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Homing {
    /// Not started (or bit 4 fell): statusword bits 12 and 13 clear.
    Idle,
    /// Done: the position is the home offset (bit 12, homing attained; bit 10).
    Attained,
    /// The method is not one this drive runs (bit 13, homing error).
    Error,
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

impl<T: CanTransport> Amplifier<T> {
    /// Powers on: boot-up message, then pre-operational, state Switch On Disabled.
    pub fn new(config: AmplifierConfig, bus: T, clock: Arc<dyn Clock>) -> Result<Self, CanError> {
        let mut amplifier = Self {
            bus,
            clock,
            od: Dictionary::new(
                config.node_id,
                config.initial_position,
                config.following_window,
            ),
            config,
            nmt: NmtState::PreOperational,
            state: DriveState::SwitchOnDisabled,
            position: f64::from(config.initial_position),
            pending_target: None,
            last_controlword: 0,
            next_heartbeat_ns: 0,
            master_heard_ns: None,
            following_since_ns: None,
            following_error: false,
            faulted: false,
            homing: Homing::Idle,
            injection: Arc::default(),
            status: Arc::default(),
        };
        amplifier.boot()?;
        Ok(amplifier)
    }

    /// The handle through which tests inject faults.
    pub fn injection(&self) -> Arc<Mutex<Injection>> {
        self.injection.clone()
    }

    pub fn status(&self) -> AmplifierStatus {
        *lock(&self.status)
    }

    fn node(&self) -> u8 {
        self.config.node_id
    }

    /// Communication reset: boot-up, PDO and heartbeat parameters to power-on values.
    fn boot(&mut self) -> Result<(), CanError> {
        let keep = self.od.clone();
        self.od = Dictionary::new(self.node(), keep.actual, self.config.following_window);
        self.od.mode = keep.mode;
        self.od.position_min = keep.position_min;
        self.od.position_max = keep.position_max;
        self.nmt = NmtState::PreOperational;
        self.master_heard_ns = None;
        self.bus
            .send(&nmt::heartbeat_frame(self.node(), NmtState::BootUp))?;
        self.publish();
        Ok(())
    }

    /// Handles the frames waiting (up to `timeout` for the first), then the time-driven
    /// duties. Everything already queued is handled before the heartbeat consumer judges the
    /// master: after a stall of this thread the master's heartbeats are in the queue, and
    /// the master did not fall silent.
    pub fn poll(&mut self, timeout: Duration) -> Result<(), CanError> {
        let mut wait = timeout;
        for _ in 0..MAX_FRAMES_PER_POLL {
            let Some(frame) = self.bus.receive(wait)? else {
                break;
            };
            self.handle(&frame)?;
            wait = Duration::ZERO;
        }
        self.tick()?;
        self.publish();
        Ok(())
    }

    fn handle(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let node = self.node();
        match Cob::of(frame) {
            Cob::Nmt => {
                if let Some((command, target)) = nmt::decode_command(frame)
                    && (target == 0 || target == node)
                {
                    self.nmt_command(command)?;
                }
            }
            Cob::Sync if self.nmt == NmtState::Operational => {
                // Like a drive's own control cycle: faults raised since the last SYNC show
                // in this SYNC's TPDO, even when frames keep the poll loop from its tick.
                // (The heartbeat consumer still judges only in the tick, after the queue.)
                self.raise_injected_faults()?;
                self.sync()?
            }
            Cob::Rpdo1(n) if n == node && self.nmt == NmtState::Operational => {
                if self.od.rpdo_active()
                    && let Some(rpdo) = Rpdo1::decode(node, frame)
                {
                    self.controlword(rpdo.controlword)?;
                    self.pending_target = Some(rpdo.target);
                }
            }
            Cob::SdoRequest(n) if n == node && self.nmt != NmtState::Stopped => {
                self.sdo(frame.payload())?
            }
            Cob::Heartbeat(n) => {
                let consumer_node = ((self.od.consumer >> 16) & 0x7f) as u8;
                if n == consumer_node && self.od.consumer & 0xffff != 0 {
                    self.master_heard_ns = Some(self.clock.now_ns());
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn nmt_command(&mut self, command: NmtCommand) -> Result<(), CanError> {
        match command {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::EnterPreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode | NmtCommand::ResetCommunication => self.boot()?,
        }
        Ok(())
    }

    fn sdo(&mut self, payload: &[u8]) -> Result<(), CanError> {
        let injected = lock(&self.injection).sdo_abort;
        let response = match Request::decode(payload) {
            Err((address, code)) => Response::Aborted(address, code),
            Ok(request) if injected.is_some_and(|(a, _)| a == request.address()) => {
                let code = injected.map_or(AbortCode::GENERAL, |(_, code)| code);
                Response::Aborted(request.address(), code)
            }
            Ok(Request::Write(address, _)) if lock(&self.injection).read_only == Some(address) => {
                Response::Aborted(address, AbortCode::READ_ONLY)
            }
            Ok(Request::Read(address)) => match self.od.read(address) {
                Ok(value) => Response::Read(address, value),
                Err(code) => Response::Aborted(address, code),
            },
            Ok(Request::Write(address, value)) => {
                let result = self.od.write(address, value);
                if result.is_ok() && address == Address::new(0x6040, 0) {
                    self.controlword(self.od.controlword)?;
                }
                match result {
                    Ok(()) => Response::Written(address),
                    Err(code) => Response::Aborted(address, code),
                }
            }
        };
        self.send(&response.frame(self.node()))
    }

    fn enter(&mut self, next: DriveState) {
        if lock(&self.injection).refuse_state == Some(next) {
            return;
        }
        let enabling =
            next == DriveState::OperationEnabled && self.state != DriveState::OperationEnabled;
        if enabling || next == DriveState::QuickStopActive {
            // CSP: enabling holds the current position until the first target arrives; the
            // simulated quick-stop ramp stops the joint where it is.
            self.od.target = self.od.actual;
            self.pending_target = None;
        }
        self.state = next;
    }

    fn controlword(&mut self, word: u16) -> Result<(), CanError> {
        let rising_reset = word & 0x80 != 0 && self.last_controlword & 0x80 == 0;
        self.last_controlword = word;
        self.od.controlword = word;
        use DriveState as S;
        if rising_reset && self.state == S::Fault {
            self.faulted = false;
            self.following_error = false;
            self.following_since_ns = None;
            lock(&self.injection).trip_fault = false;
            self.od.error_register = 0;
            self.enter(S::SwitchOnDisabled);
            let reset = Emergency {
                code: 0,
                register: 0,
                vendor: [0; 5],
            };
            return self.send(&reset.frame(self.node()));
        }
        if word & 0x80 != 0 {
            return Ok(());
        }
        let Some(command) = Command::from_controlword(word) else {
            return Ok(());
        };
        let next = match (self.state, command) {
            (S::Fault | S::FaultReactionActive, _) => None,
            (S::SwitchOnDisabled, Command::Shutdown) => Some(S::ReadyToSwitchOn),
            (S::ReadyToSwitchOn, Command::SwitchOn) => Some(S::SwitchedOn),
            (S::SwitchedOn, Command::EnableOperation) => Some(S::OperationEnabled),
            (S::SwitchedOn | S::OperationEnabled, Command::Shutdown) => Some(S::ReadyToSwitchOn),
            (S::OperationEnabled, Command::SwitchOn) => Some(S::SwitchedOn),
            (S::OperationEnabled, Command::QuickStop) => Some(S::QuickStopActive),
            (
                S::ReadyToSwitchOn | S::SwitchedOn | S::QuickStopActive,
                Command::QuickStop | Command::DisableVoltage,
            ) => Some(S::SwitchOnDisabled),
            (S::OperationEnabled, Command::DisableVoltage) => Some(S::SwitchOnDisabled),
            _ => None,
        };
        if let Some(next) = next {
            self.enter(next);
        }
        Ok(())
    }

    fn quick_stop(&mut self) {
        if self.state == DriveState::OperationEnabled {
            self.enter(DriveState::QuickStopActive);
        }
    }

    fn fault(&mut self, code: Option<u16>) -> Result<(), CanError> {
        if self.faulted {
            return Ok(());
        }
        self.faulted = true;
        self.od.error_register |= 0x01;
        self.state = DriveState::FaultReactionActive;
        self.od.target = self.od.actual;
        self.pending_target = None;
        if let Some(code) = code {
            let emcy = Emergency {
                code,
                register: self.od.error_register,
                vendor: [0; 5],
            };
            self.send(&emcy.frame(self.node()))?;
        }
        Ok(())
    }

    /// SYNC: apply the target, advance the servo one interpolation period, report.
    fn sync(&mut self) -> Result<(), CanError> {
        let now = self.clock.now_ns();
        let injection = lock(&self.injection).clone();
        if self.state == DriveState::FaultReactionActive {
            self.state = DriveState::Fault;
        }
        if self.state == DriveState::QuickStopActive && matches!(self.od.quick_stop_option, 1..=3) {
            // The simulated joint stops within one period on the quick-stop ramp.
            self.state = DriveState::SwitchOnDisabled;
        }
        let enabled = self.state == DriveState::OperationEnabled;
        let homing_mode = self.od.mode == dictionary::MODE_HOMING;
        if homing_mode {
            // The target is not followed in homing mode.
            self.pending_target = None;
            let start = enabled && self.od.controlword & HOMING_START != 0;
            self.homing = match (start, self.homing) {
                (false, _) => Homing::Idle,
                (true, Homing::Idle)
                    if dictionary::HOMING_ON_CURRENT_POSITION.contains(&self.od.homing_method) =>
                {
                    // The current position becomes the home offset: the encoder is
                    // referenced, the joint does not move.
                    self.position = f64::from(self.od.home_offset);
                    self.od.target = self.od.home_offset;
                    Homing::Attained
                }
                (true, Homing::Idle) => Homing::Error,
                (true, done) => done,
            };
        } else {
            self.homing = Homing::Idle;
        }
        if let Some(target) = self.pending_target.take()
            && enabled
        {
            let target = target.clamp(self.od.position_min, self.od.position_max);
            let mut status = lock(&self.status);
            let step = target.abs_diff(self.od.target);
            status.max_target_step = status.max_target_step.max(step);
            status.min_target = status.min_target.min(target);
            status.max_target = status.max_target.max(target);
            drop(status);
            self.od.target = target;
        }
        if enabled && !homing_mode && !injection.stalled {
            let keep = self.config.servo.retained_fraction(self.od.cycle_s());
            let target = f64::from(self.od.target);
            let before = self.position;
            self.position = target + (self.position - target) * keep;
            self.od.velocity = ((self.position - before) / self.od.cycle_s()) as i32;
        } else {
            self.od.velocity = 0;
        }
        self.od.actual = self.position.round() as i32;
        let error = self.od.target.abs_diff(self.od.actual);
        if enabled && !homing_mode && error > self.od.following_window {
            let since = *self.following_since_ns.get_or_insert(now);
            if now - since > u64::from(self.od.following_timeout_ms) * 1_000_000 {
                self.following_error = true;
                self.fault(Some(EMCY_FOLLOWING_ERROR))?;
            }
        } else if !self.faulted {
            self.following_since_ns = None;
        }
        lock(&self.status).syncs += 1;
        // Heartbeat before the TPDO, so the master sees it within the same SYNC.
        self.heartbeat(now, &injection)?;
        if self.od.tpdo_active() && !injection.tpdo_silent {
            let tpdo = Tpdo1 {
                statusword: self.statusword(&injection),
                actual: self.od.actual,
            };
            self.send(&tpdo.frame(self.node()))?;
        }
        Ok(())
    }

    fn statusword(&mut self, injection: &Injection) -> u16 {
        let mut word = self.state.statusword_bits() | status::REMOTE;
        if self.od.mode == dictionary::MODE_HOMING {
            // Bits 10, 12 and 13 mean target reached, homing attained, homing error here.
            match self.homing {
                Homing::Attained => word |= status::TARGET_REACHED | HOMING_ATTAINED,
                Homing::Error => word |= HOMING_ERROR,
                Homing::Idle => {}
            }
        } else if self.state == DriveState::OperationEnabled {
            word |= status::FOLLOWING_TARGET;
            if self.od.target == self.od.actual {
                word |= status::TARGET_REACHED;
            }
        }
        if injection.warning {
            word |= status::WARNING;
        }
        if self.following_error {
            word |= status::FOLLOWING_ERROR;
        }
        self.od.statusword = word;
        word
    }

    fn heartbeat(&mut self, now: u64, injection: &Injection) -> Result<(), CanError> {
        let period = u64::from(self.od.producer_ms) * 1_000_000;
        if period == 0 || injection.heartbeat_stopped || now < self.next_heartbeat_ns {
            return Ok(());
        }
        self.next_heartbeat_ns = now + period;
        self.send(&nmt::heartbeat_frame(self.node(), self.nmt))
    }

    /// Raises what the test injected since the last call (an emergency once, the fault bit)
    /// and returns the injection as it stands.
    fn raise_injected_faults(&mut self) -> Result<Injection, CanError> {
        let injection = {
            let mut injection = lock(&self.injection);
            let snapshot = injection.clone();
            injection.emergency = None;
            injection.reboot = false;
            snapshot
        };
        if injection.reboot {
            self.state = DriveState::SwitchOnDisabled;
            self.faulted = false;
            self.boot()?;
        }
        if let Some(code) = injection.emergency {
            let emcy = Emergency {
                code,
                register: self.od.error_register | 0x80,
                vendor: [0; 5],
            };
            self.send(&emcy.frame(self.node()))?;
        }
        if injection.trip_fault {
            self.fault(None)?;
        }
        Ok(injection)
    }

    /// Time-driven duties: injected faults, heartbeat producer and consumer.
    fn tick(&mut self) -> Result<(), CanError> {
        let now = self.clock.now_ns();
        let injection = self.raise_injected_faults()?;
        let consumer_ns = u64::from(self.od.consumer & 0xffff) * 1_000_000;
        if let Some(heard) = self.master_heard_ns
            && consumer_ns > 0
            && now.saturating_sub(heard) > consumer_ns
        {
            // Abort connection option 3: quick stop; report the heartbeat error.
            self.master_heard_ns = None;
            lock(&self.status).master_lost = true;
            if self.od.abort_connection_option == 3 {
                self.quick_stop();
            }
            let emcy = Emergency {
                code: EMCY_HEARTBEAT,
                register: 0x10,
                vendor: [0; 5],
            };
            self.send(&emcy.frame(self.node()))?;
        }
        self.heartbeat(now, &injection)
    }

    /// Every frame goes out after the status snapshot is published, so a test that has seen
    /// a frame never reads a snapshot older than it.
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        self.publish();
        self.bus.send(frame)
    }

    fn publish(&self) {
        let mut status = lock(&self.status);
        status.nmt = Some(self.nmt);
        status.state = self.state;
        status.statusword = self.od.statusword;
        status.target = self.od.target;
        status.actual = self.od.actual;
        status.tpdo_cob = self.od.tpdo_cob;
        status.other_pdos_disabled = self.od.other_pdos_disabled();
        status.cycle_period_us = self.od.cycle_period_us;
        status.interpolation_ms = self.od.interpolation_value;
        status.quick_stop_deceleration = self.od.quick_stop_deceleration;
        if status.syncs == 0 {
            status.min_target = self.od.target;
            status.max_target = self.od.target;
        }
    }

    /// The target position the drive follows (counts).
    pub fn target(&self) -> i32 {
        self.od.target
    }

    pub fn dictionary(&self) -> &Dictionary {
        &self.od
    }

    /// Runs `poll` until `stop` is set.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<(), CanError> {
        while !stop.load(Ordering::Relaxed) {
            self.poll(Duration::from_millis(1))?;
        }
        Ok(())
    }
}

/// An amplifier running on its own thread.
pub struct AmplifierHandle {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<(), CanError>>>,
    injection: Arc<Mutex<Injection>>,
    status: Arc<Mutex<AmplifierStatus>>,
}

impl AmplifierHandle {
    /// Powers the amplifier on (boot-up) and runs it on a new thread.
    pub fn spawn<T: CanTransport + Send + 'static>(
        config: AmplifierConfig,
        bus: T,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, CanError> {
        let mut amplifier = Amplifier::new(config, bus, clock)?;
        let stop = Arc::new(AtomicBool::new(false));
        let injection = amplifier.injection();
        let status = amplifier.status.clone();
        let thread = {
            let stop = stop.clone();
            std::thread::spawn(move || amplifier.run(&stop))
        };
        Ok(Self {
            stop,
            thread: Some(thread),
            injection,
            status,
        })
    }

    /// Changes the injected faults.
    pub fn inject(&self, change: impl FnOnce(&mut Injection)) {
        change(&mut lock(&self.injection));
    }

    pub fn status(&self) -> AmplifierStatus {
        *lock(&self.status)
    }

    /// Stops the thread and returns how the amplifier ended.
    pub fn shut_down(mut self) -> Result<(), CanError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(result)) => result,
            _ => Ok(()),
        }
    }
}

impl Drop for AmplifierHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

#[cfg(test)]
mod tests;
